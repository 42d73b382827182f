"""Case sets: generation that survives bad seeds, stratified by occlusion, remade from its
manifest to the same arrangements (within 1e-6); the packaged cases found from any working
directory."""

import json
import pathlib
import subprocess
import sys

import pytest

from apeg_mjx.cases import DEFAULT_CASES, CaseSetConfig, load_cases, make_cases, stratum

SMALL = pathlib.Path(__file__).parent / "data" / "cases_small" / "severe"


def _config_of(manifest: dict, **kw) -> CaseSetConfig:
    return CaseSetConfig(level=manifest["level"], count=manifest["count"], seed=manifest["seed"],
                         objects=manifest["objects"], stratified=manifest["stratified"],
                         workers=1, **kw)


@pytest.fixture(scope="module")
def remade(tmp_path_factory):
    manifest = json.loads((SMALL / "manifest.json").read_text())
    out = tmp_path_factory.mktemp("remade") / "severe"
    make_cases(out, _config_of(manifest))
    return manifest, out


def _same_case_text(new: str, old: str, tol: float = 1e-6) -> bool:
    """Equal line by line and word by word, numbers within ``tol`` (m and quaternion units):
    settling on another CPU rounds otherwise, 1e-12 to 1e-9 apart (seen on two x86 hosts)."""
    def close(x, y):
        try:
            return abs(float(x) - float(y)) <= tol
        except ValueError:
            return x == y

    a, b = new.splitlines(), old.splitlines()
    return len(a) == len(b) and all(
        len(u.split()) == len(v.split()) and all(map(close, u.split(), v.split()))
        for u, v in zip(a, b))


def test_a_committed_set_is_remade_from_its_manifest_to_the_same_arrangements(remade):
    manifest, out = remade
    for case in manifest["cases"]:
        new, old = (out / case["file"]).read_text(), (SMALL / case["file"]).read_text()
        assert _same_case_text(new, old), case
    last = old.split()[-1]  # a quaternion component: moved by 1e-3, the check fails
    assert not _same_case_text(old[:old.rindex(last)] + repr(float(last) + 1e-3) + "\n", old)
    again = json.loads((out / "manifest.json").read_text())
    for key in ("package_version", "commit", "command"):
        again.pop(key), manifest.pop(key)
    assert again == manifest


def test_stratified_set_holds_a_case_per_occlusion_stratum(remade):
    manifest, out = remade
    occ = [c["initial_occlusion"] for c in manifest["cases"]]
    assert sorted(stratum(o, True) for o in occ) == [0, 1, 2]
    assert len(load_cases(out)) == 3
    # every skipped seed says why, and the used and skipped seeds are the seeds tried in order
    seeds = sorted([c["seed"] for c in manifest["cases"]] + [s["seed"] for s in
                                                            manifest["skipped"]])
    assert seeds == list(range(manifest["seed"], seeds[-1] + 1))
    assert all("stratum" in s["reason"] for s in manifest["skipped"])


def test_a_seed_that_cannot_be_settled_is_skipped_and_the_count_still_written(tmp_path,
                                                                               monkeypatch):
    from apeg_mjx.scene_gen import scene

    real = scene.generate_scene

    def flaky(cfg, *a, **kw):
        if cfg.seed == 1:
            raise scene.SceneGenerationError("1 object(s) still outside the workspace; "
                                             "settings: {}")
        return real(cfg, *a, **kw)

    monkeypatch.setattr(scene, "generate_scene", flaky)
    make_cases(tmp_path / "s", CaseSetConfig("severe", count=2, seed=0, objects=8, workers=1))
    m = json.loads((tmp_path / "s" / "manifest.json").read_text())
    assert [c["seed"] for c in m["cases"]] == [0, 2]
    assert m["skipped"] == [{"seed": 1, "reason": "1 object(s) still outside the workspace"}]
    assert sorted(p.name for p in (tmp_path / "s").glob("case_*.txt")) == ["case_00.txt",
                                                                            "case_01.txt"]


def test_unmeetable_count_is_an_error_that_writes_nothing(tmp_path):
    cfg = CaseSetConfig("severe", count=3, seed=0, objects=8, stratified=True, max_seeds=5,
                        workers=1)
    with pytest.raises(ValueError, match=r"--make-count 3 \(--make-max-seeds 5\): seeds 0..4 "
                       r"gave 1 of 1, 1 of 1, 0 of 1 arrangement\(s\) per occlusion stratum"):
        make_cases(tmp_path / "s", cfg)
    assert not (tmp_path / "s").exists() or not any((tmp_path / "s").iterdir())
    with pytest.raises(ValueError, match="CaseSetConfig.count=0 is outside"):
        CaseSetConfig(count=0)
    with pytest.raises(ValueError, match="CaseSetConfig.objects=41 is outside"):
        CaseSetConfig(objects=41)
    with pytest.raises(ValueError, match="max_seeds=2 is below count=3"):
        CaseSetConfig(count=3, max_seeds=2)


def test_a_folder_with_cases_is_refused_unless_replaced_and_stale_files_go(tmp_path):
    folder = tmp_path / "severe"
    folder.mkdir()
    for name in ("case_00.txt", "case_01.txt", "case_02.txt"):
        (folder / name).write_bytes((SMALL / name).read_bytes())
    with pytest.raises(ValueError, match="already holds 3 case files; pass --make-replace"):
        make_cases(folder, CaseSetConfig("severe", count=1, seed=0, objects=8, workers=1))
    make_cases(folder, CaseSetConfig("severe", count=1, seed=0, objects=8, replace=True,
                                     workers=1))
    assert [p.name for p in folder.glob("case_*.txt")] == ["case_00.txt"]
    assert json.loads((folder / "manifest.json").read_text())["count"] == 1


def test_packaged_cases_are_found_from_another_working_directory(tmp_path):
    code = ("from apeg_mjx.protocol import EvalConfig; from apeg_mjx.cases import load_cases; "
            "c = EvalConfig().cases_path; print(len(load_cases(c / 'moderate')), "
            "len(load_cases(c / 'severe')))")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[-2:] == ["30", "30"]
    for level in ("moderate", "severe"):
        m = json.loads((DEFAULT_CASES / level / "manifest.json").read_text())
        scenes = load_cases(DEFAULT_CASES / level)
        assert m["count"] == len(scenes) and m["level"] == level
        assert {len(s.object_names) for s in scenes} == {m["objects"]}


def test_no_case_seed_is_a_training_arrangement():
    """Case sets (the packaged ones included) and train's scene banks use disjoint seeds, so no
    policy is evaluated on arrangements it trained on; a case seed in train's range is refused."""
    from apeg_mjx.cases import TRAIN_SCENE_SEEDS
    from apeg_mjx.trainer import TrainConfig, scene_seeds

    case_seeds = set()
    for level in ("moderate", "severe"):
        m = json.loads((DEFAULT_CASES / level / "manifest.json").read_text())
        case_seeds |= {c["seed"] for c in m["cases"]} | {c["seed"] for c in m["skipped"]}
    assert case_seeds and max(case_seeds) < TRAIN_SCENE_SEEDS
    banks = [set(scene_seeds(TrainConfig(seed=s))) for s in (0, 1, 9_999)]
    assert all(min(b) >= TRAIN_SCENE_SEEDS for b in banks)
    assert not banks[0] & banks[1]  # runs of other seeds train on other arrangements
    with pytest.raises(ValueError, match=r"CaseSetConfig.seed=999995 .* stay below 1000000"):
        CaseSetConfig(seed=TRAIN_SCENE_SEEDS - 5, count=1)
    with pytest.raises(ValueError, match="TrainConfig.seed=-1"):
        TrainConfig(seed=-1)

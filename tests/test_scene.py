"""Settled clutter scenes: workspace, rest, penetration, determinism, instructions, case files."""

import dataclasses

import mujoco
import numpy as np
import pytest

from apeg_mjx.scene_gen import language
from apeg_mjx.scene_gen.case_file import CaseFileError, format_case, read_case, write_case
from apeg_mjx.scene_gen.occlusion import target_occlusion
from apeg_mjx.scene_gen.scene import (
    PENETRATION_TOLERANCE,
    SceneConfig,
    SceneGenerationError,
    build_spec,
    generate_scene,
    scene_set,
    scene_xml,
)

REST_DISPLACEMENT = 0.005  # m: a settled object moves less than this in the next 0.5 s


def _sim(scene):
    model = build_spec(scene, visual_meshes=False).compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


@pytest.mark.parametrize("which", ["moderate_scene", "severe_scene"])
def test_settled_scene_is_inside_at_rest_and_not_interpenetrating(which, request):
    scene = request.getfixturevalue(which)
    half = 0.5 * scene.workspace_size
    assert np.all(np.abs(scene.poses[:, :2]) <= half)
    assert np.all(scene.poses[:, 2] > 0.0)
    model, data = _sim(scene)
    assert data.ncon > len(scene.object_names)  # the objects rest on the table and each other
    depth = max(-data.contact[k].dist for k in range(data.ncon))
    assert depth < PENETRATION_TOLERANCE, depth
    start = data.qpos.reshape(-1, 7)[:, :3].copy()
    for _ in range(int(0.5 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    moved = np.linalg.norm(data.qpos.reshape(-1, 7)[:, :3] - start, axis=1)
    assert moved.max() < REST_DISPLACEMENT, (moved.max(), scene.object_names[int(moved.argmax())])


def test_targets_are_every_matching_object(moderate_scene, severe_scene, catalog):
    for scene in (moderate_scene, severe_scene):
        expect = tuple(i for i, n in enumerate(scene.object_names)
                       if catalog[n].matches(scene.keyword))
        assert scene.target_ids == expect and len(expect) >= 1
        assert language.parse_keyword(scene.instruction, catalog) == scene.keyword
        assert any(t.format(keyword=scene.keyword) == scene.instruction
                   for t in language.templates_for(scene.keyword))


@pytest.mark.slow
def test_severe_clutter_hides_the_target_more():
    """Same objects and seeds 0-3: severe placement leaves the targets more occluded from above."""
    rates = {c: [target_occlusion(generate_scene(SceneConfig(objects=30, seed=k, clutter=c,
                                                             settle_seconds=1.0)))
                 for k in range(4)] for c in ("moderate", "severe")}
    assert np.mean(rates["severe"]) > np.mean(rates["moderate"]) + 0.1, rates


def test_occlusion_rate_of_an_unoccluded_and_a_covered_target():
    """Analytic cases: a lone box is fully visible from above; a box under a plate is hidden."""
    from apeg_mjx.scene_gen.scene import Scene

    lone = Scene("Give me the dice", "dice", ("dice",), np.array([[0, 0, 0.0125, 1, 0, 0, 0]]),
                 (0,))
    assert target_occlusion(lone) == 0.0
    covered = Scene("Give me the dice", "dice", ("dice", "box_cracker"),
                    np.array([[0, 0, 0.0125, 1, 0, 0, 0],
                              [0, 0, 0.055, 0.7071067811865476, 0.7071067811865476, 0, 0]]), (0,))
    assert target_occlusion(covered) == 1.0


def test_same_seed_same_scene_byte_for_byte(moderate_scene, catalog):
    again = generate_scene(SceneConfig(objects=20, seed=0))
    assert again == moderate_scene
    assert scene_xml(again) == scene_xml(moderate_scene)
    assert format_case(again) == format_case(moderate_scene)
    other = generate_scene(SceneConfig(objects=20, seed=1))
    assert other != moderate_scene


def test_scene_set_shares_one_object_set_and_is_the_same_in_parallel():
    serial = scene_set(5, [3, 4, 5, 6], workers=1)
    parallel = scene_set(5, [3, 4, 5, 6], workers=2)  # spawned processes
    assert serial == parallel
    assert {s.object_names for s in serial} == {serial[0].object_names}
    assert serial[0] == generate_scene(SceneConfig(objects=5, seed=3))
    assert serial[1] == generate_scene(SceneConfig(objects=5, seed=4),
                                       object_names=serial[0].object_names)
    with pytest.raises(ValueError, match="scene_set workers=0"):
        scene_set(5, [1], workers=0)



def test_scene_set_of_a_count_skips_seeds_that_cannot_be_settled(monkeypatch):
    """train's bank: the first ``count`` seeds that settle, in order, the first one included;
    too few is an error naming the count."""
    import json

    from apeg_mjx.scene_gen import scene as scene_mod

    real = scene_mod.generate_scene

    def flaky(cfg, **kw):
        if cfg.seed in (3, 5):
            raise scene_mod.SceneGenerationError(f"seed {cfg.seed} cannot be settled")
        return real(cfg, **kw)

    monkeypatch.setattr(scene_mod, "generate_scene", flaky)
    got = scene_set(3, range(3, 10), workers=1, count=3)
    assert [json.loads(sc.settings)["seed"] for sc in got] == [4, 6, 7]
    assert {sc.object_names for sc in got} == {got[0].object_names}
    with pytest.raises(ValueError, match="only 2 of the 4 seeds 3..6 settle .* 3 were asked"):
        scene_set(3, range(3, 7), workers=1, count=3)
    with pytest.raises(scene_mod.SceneGenerationError):  # without a count every seed must settle
        scene_set(3, [4, 5], workers=1)

def test_case_file_round_trip(severe_scene, tmp_path):
    path = write_case(severe_scene, tmp_path / "case.txt")
    loaded = read_case(path)
    assert loaded == severe_scene
    assert scene_xml(loaded) == scene_xml(severe_scene)
    assert format_case(loaded) == path.read_text()


def test_scene_xml_loads_with_one_free_body_per_object(moderate_scene, tmp_path):
    path = tmp_path / "scene.xml"
    path.write_text(scene_xml(moderate_scene))
    model = mujoco.MjModel.from_xml_path(str(path))
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    assert len(free) == len(moderate_scene.object_names) == model.nbody - 1
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.qpos.reshape(-1, 7)[:, :3], moderate_scene.poses[:, :3],
                               atol=1e-6)


def test_user_instruction(catalog):
    scene = generate_scene(SceneConfig(objects=6, seed=2, instruction="Give me the banana",
                                       settle_seconds=0.5))
    assert scene.keyword == "banana" and scene.instruction == "Give me the banana"
    assert scene.target_ids and all(catalog[scene.object_names[t]].label == "banana"
                                    for t in scene.target_ids)
    assert language.parse_keyword("get something to hold other things", catalog) == \
        "hold other things"
    with pytest.raises(language.UnknownKeywordError, match="known keywords: .*banana"):
        generate_scene(SceneConfig(objects=6, seed=2, instruction="Give me the spaceship"))


@pytest.mark.parametrize("field,value", [("objects", 0), ("objects", 500), ("workspace_size", 5.0),
                                         ("clutter", "extreme"), ("max_target_fraction", 2.0)])
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"SceneConfig.{field}"):
        SceneConfig(**{field: value})


def test_impossible_scene_fails_clearly():
    cfg = SceneConfig(objects=14, seed=0, workspace_size=0.1, max_redrops=0, settle_seconds=0.3)
    with pytest.raises(SceneGenerationError, match="outside the 0.1 m workspace"):
        generate_scene(cfg)


def _case_lines(scene):
    return format_case(scene).splitlines()


@pytest.mark.parametrize("mutate,message", [
    (lambda L: ["# not a case"] + L[1:], "expected the header"),
    (lambda L: L[:5] + ["1 x"] + L[6:], "target ids must be integers"),
    (lambda L: L[:5] + ["99"] + L[6:], r"target ids \[99\] outside"),
    (lambda L: L[:6] + ["spaceship 0 0 0 1 0 0 0"] + L[7:], "unknown object model 'spaceship'"),
    (lambda L: L[:6] + [L[6].rsplit(" ", 1)[0]] + L[7:], r"8 fields"),
    (lambda L: L[:6] + [L[6].split()[0] + " 0 0 0 2 0 0 0"] + L[7:], "unit quaternion"),
])
def test_bad_case_file_names_file_and_line(moderate_scene, tmp_path, mutate, message):
    path = tmp_path / "bad.txt"
    path.write_text("\n".join(mutate(_case_lines(moderate_scene))) + "\n")
    with pytest.raises(CaseFileError, match=message) as err:
        read_case(path)
    assert str(path) in str(err.value)


def test_scene_rejects_inconsistent_fields(moderate_scene):
    with pytest.raises(ValueError, match="poses has shape"):
        dataclasses.replace(moderate_scene, poses=moderate_scene.poses[:3])


def _edited_case(tmp_path, edit):
    src = (DEFAULT_CASES_SMALL / "case_00.txt").read_text().splitlines()
    path = tmp_path / "case.txt"
    path.write_text("\n".join(edit(src)) + "\n")
    return path


DEFAULT_CASES_SMALL = (__import__("pathlib").Path(__file__).parent / "data" / "cases_small"
                       / "severe")


def _object_line(lines, k=0):
    return next(i for i, s in enumerate(lines) if len(s.split()) == 8 and not s.startswith("#")) + k


def _with(lines, i, text):
    return lines[:i] + [text] + lines[i + 1:]


def _at_height(lines, z):
    i = _object_line(lines)
    return _with(lines, i, " ".join(lines[i].split()[:3]) + f" {z} 1 0 0 0")


@pytest.mark.parametrize("edit,message", [
    (lambda L: [("# keyword: spaceship" if s.startswith("# keyword") else s) for s in L],
     "keyword 'spaceship' is not one of the catalog's"),
    (lambda L: _with(L, _object_line(L) - 1, "0 1 2"), r"target ids \[0, 1, 2\] are not the "
     "objects matching"),
    (lambda L: _at_height(L, 100),
     r"is not over the 0.4 m workspace"),
    (lambda L: _at_height(L, -0.05),
     r"between the table and 1.0 m"),
    (lambda L: L[:-1], r"7 object lines, but its settings header says 8 objects"),
])
def test_bad_case_files_are_refused_by_line(tmp_path, edit, message):
    from apeg_mjx.scene_gen.case_file import CaseFileError

    with pytest.raises(CaseFileError, match=message):
        read_case(_edited_case(tmp_path, edit))


def test_a_name_the_case_format_cannot_hold_is_refused():
    import dataclasses

    from apeg_mjx.scene_gen.case_file import CaseFileError

    scene = read_case(DEFAULT_CASES_SMALL / "case_00.txt")
    bad = dataclasses.replace(scene, object_names=("#box",) + scene.object_names[1:])
    with pytest.raises(CaseFileError, match="'#box' cannot go into a case file"):
        format_case(bad)

"""Bad input and stale folders are refused with a message naming them, before any compile."""

import json

import numpy as np
import pytest

from apeg_mjx import eval as eval_cli
from apeg_mjx import train as train_cli
from apeg_mjx.io_utils import prepare_output
from apeg_mjx.protocol import EvalConfig


@pytest.fixture
def no_compile(monkeypatch):
    """Fails a test that gets as far as building a level's (or a training run's) programs."""
    def refuse(*a, **kw):
        raise AssertionError("reached the compile")

    monkeypatch.setattr(eval_cli, "LevelRunner", refuse)
    monkeypatch.setattr(train_cli, "_trainer", refuse)


def test_eval_folder_of_another_configuration_is_refused(tmp_path, capsys, no_compile):
    out = tmp_path / "eval"
    prepare_output(out, eval_cli.run_settings(EvalConfig(out=str(out), seed=7,
                                                         methods=("fixed_view",))))
    assert eval_cli.main(["--out", str(out), "--methods", "fixed_view", "--seed", "8"]) == 2
    err = capsys.readouterr().err
    assert "holds results of other settings (seed: 7 there, 8 now)" in err
    assert eval_cli.main(["--out", str(out), "--methods", "apeg", "--seed", "7"]) == 2
    assert "methods: ['fixed_view'] there, ['apeg'] now" in capsys.readouterr().err
    # island sleeping changes the episodes: an awake folder refuses a sleeping run, by name
    assert eval_cli.main(["--out", str(out), "--methods", "fixed_view", "--seed", "7",
                          "--impl", "c", "--sleep-tolerance", "0.03"]) == 2
    err = capsys.readouterr().err
    assert "holds results of other settings" in err and "sleep" in err
    old = tmp_path / "old"
    old.mkdir()
    (old / "episodes.csv").write_text("level,round\n")
    assert eval_cli.main(["--out", str(old), "--methods", "fixed_view"]) == 2
    assert "holds episodes.csv but no settings.json" in capsys.readouterr().err


def test_eval_bad_policy_out_and_record_fail_before_the_compile(tmp_path, capsys, no_compile):
    from flax import serialization

    from apeg_mjx.dsac.agent import DSAC

    args = ["--methods", "apeg", "--levels", "moderate"]
    assert eval_cli.main(args + ["--out", str(tmp_path / "a"),
                                 "--policy", str(tmp_path / "missing.msgpack")]) == 2
    assert "missing.msgpack does not exist" in capsys.readouterr().err
    # the right keys, one leaf of the wrong shape
    params = {"params": {k: v for k, v in DSAC().actor_template()["params"].items()}}
    params = __import__("jax").tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), params)
    first = sorted(params["params"])[0]
    leaf = params["params"][first]
    key = sorted(leaf)[0]
    while isinstance(leaf[key], dict):
        leaf, key = leaf[key], sorted(leaf[key])[0]
    leaf[key] = np.zeros(leaf[key].shape + (2,), leaf[key].dtype)
    bad = tmp_path / "bad.msgpack"
    bad.write_bytes(serialization.to_bytes(params))
    assert eval_cli.main(args + ["--out", str(tmp_path / "b"), "--policy", str(bad)]) == 2
    assert "bad.msgpack: array" in capsys.readouterr().err
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert eval_cli.main(args + ["--out", str(afile)]) == 2
    assert f"--out {afile} is a file, not a folder" in capsys.readouterr().err
    assert eval_cli.main(args + ["--out", "/proc/apeg_x"]) == 2
    assert "--out /proc/apeg_x: cannot create it" in capsys.readouterr().err
    assert eval_cli.main(args + ["--out", str(tmp_path / "c"), "--record",
                                 str(afile / "x.rrd")]) == 2
    assert "--record" in capsys.readouterr().err


def test_eval_corrupt_results_are_named(tmp_path, capsys, no_compile):
    out = tmp_path / "eval"
    prepare_output(out, eval_cli.run_settings(EvalConfig(out=str(out))))
    (out / "episodes.csv").write_text("nothing,like,it\n1,2,3\n")
    assert eval_cli.main(["--out", str(out)]) == 2
    assert "episodes.csv is not an episodes file of this version" in capsys.readouterr().err
    (out / "episodes.csv").unlink()
    (out / "timing.json").write_text("{not json")
    assert eval_cli.main(["--out", str(out)]) == 2
    assert "timing.json is not readable JSON" in capsys.readouterr().err


def test_leftover_temp_files_are_removed(tmp_path):
    out = tmp_path / "eval"
    out.mkdir()
    (out / ".episodes.csv.abc123.tmp").write_text("half")
    prepare_output(out, {"a": 1})
    assert not list(out.glob(".*.tmp"))
    prepare_output(out, {"a": 1})  # the same settings: accepted


def test_train_resume_of_missing_or_garbage_checkpoint_fails_before_the_compile(
        tmp_path, capsys, no_compile):
    out = tmp_path / "t"
    assert train_cli.main(["--out", str(out), "--resume"]) == 2
    assert "config.json is missing" in capsys.readouterr().err
    out.mkdir(exist_ok=True)
    rec = train_cli._config_record(*[c() for c in (train_cli.TrainConfig,
                                                    train_cli.DSACConfig,
                                                    train_cli.LoopConfig,
                                                    train_cli.EnvConfig)])
    rec = json.loads(json.dumps(rec))
    (out / "config.json").write_text(json.dumps(rec))
    assert train_cli.main(["--out", str(out), "--resume"]) == 2
    assert "--resume: no file at" in capsys.readouterr().err
    (out / train_cli.CHECKPOINT).write_bytes(b"\x00garbage")
    assert train_cli.main(["--out", str(out), "--resume"]) == 2
    assert "is not a readable checkpoint" in capsys.readouterr().err
    # How the work is split may change on resume, and be absent from an older run's config.
    del rec["loop"]["propose_chunk"]
    (out / "config.json").write_text(json.dumps(rec))
    assert train_cli.main(["--out", str(out), "--resume", "--propose-chunk", "8"]) == 2
    assert "is not a readable checkpoint" in capsys.readouterr().err
    del rec["loop"]["declutter_radius"]  # a config of an older version
    (out / "config.json").write_text(json.dumps(rec))
    assert train_cli.main(["--out", str(out), "--resume"]) == 2
    assert "has no setting loop.declutter_radius: the run was made by an older version" in (
        capsys.readouterr().err)


def test_train_resume_of_a_checkpoint_of_other_shapes_fails_before_the_compile(
        tmp_path, capsys, monkeypatch):
    from apeg_mjx.checkpoint import save_tree

    def refuse(*a, **kw):
        raise AssertionError("reached the compile")

    monkeypatch.setattr(train_cli.Trainer, "compile", refuse)
    tiny = dict(num_envs=2, objects=2, scenes=2, eval_scenes=1, batch_size=2,
                replay_capacity=16, eval_rounds=0)
    out = tmp_path / "t"
    cfg = train_cli.TrainConfig(out=str(out), resume=True, **tiny)
    rec = train_cli._config_record(cfg, train_cli.DSACConfig(), train_cli.LoopConfig(),
                                   train_cli.EnvConfig())
    out.mkdir()
    (out / "config.json").write_text(json.dumps(rec))
    save_tree(out / train_cli.CHECKPOINT, {"agent": np.zeros(3, np.float32)})
    flags = [f"--{k.replace('_', '-')}={v}" for k, v in tiny.items()]
    assert train_cli.main(flags + ["--out", str(out), "--resume"]) == 2
    assert "does not hold this configuration's arrays" in capsys.readouterr().err


def test_eval_settings_from_a_checkout_without_installed_metadata(monkeypatch):
    """Run from a checkout on PYTHONPATH (as on the GPU host) there is no apeg-mjx metadata:
    the settings record no version instead of stopping the run."""
    import importlib.metadata

    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", missing)
    settings = eval_cli.run_settings(EvalConfig(methods=("fixed_view",)))
    assert settings["package_version"] is None and settings["methods"] == ["fixed_view"]

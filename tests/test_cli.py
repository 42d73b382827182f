"""The scene_gen command line, in the exact forms the README and later issues use."""

import subprocess
import sys

import mujoco
import pytest


def _run(*args):
    return subprocess.run([sys.executable, "-m", "apeg_mjx.scene_gen", *args],
                          capture_output=True, text=True)


@pytest.mark.slow
def test_scene_command_writes_loadable_deterministic_files(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        r = _run("--objects", "20", "--seed", "0", "--out", str(out))
        assert r.returncode == 0, r.stderr
    for name in ("scene.xml", "case.txt", "scene.png"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert (a / "scene.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    model = mujoco.MjModel.from_xml_path(str(a / "scene.xml"))
    n_free = sum(model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE for j in range(model.njnt))
    assert n_free == 20
    # A case file rebuilds the same scene.
    r = _run("--case", str(a / "case.txt"), "--out", str(tmp_path / "c"), "--no-png")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "c" / "scene.xml").read_bytes() == (a / "scene.xml").read_bytes()


def test_bad_instruction_lists_keywords_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    r = _run("--objects", "5", "--instruction", "Give me the spaceship", "--out", str(out))
    assert r.returncode == 2
    assert "names no known keyword" in r.stderr and "banana" in r.stderr
    assert not out.exists()


def test_bad_flag_value_is_named(tmp_path):
    r = _run("--objects", "0", "--out", str(tmp_path))
    assert r.returncode == 2 and "SceneConfig.objects=0" in r.stderr


def test_help_texts_read_cleanly():
    """--help of the three commands: no reStructuredText literals, no tuple reprs or build-
    machine paths as defaults, flag groups named for people, every flag with a help text, and
    no backend offered that cannot run here."""
    import importlib
    import importlib.util
    import re

    for module in ("apeg_mjx.eval", "apeg_mjx.train", "apeg_mjx.scene_gen"):
        r = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True,
                           text=True, env={"COLUMNS": "200", "PATH": ""})
        assert r.returncode == 0, (module, r.stderr)
        text = r.stdout
        assert "``" not in text and "====" not in text, module
        assert "(default: (" not in text and "(default: /" not in text, module
        assert not re.search(r"^\w+Config:$", text, re.M), module
        parser = importlib.import_module(
            module + (".__main__" if module.endswith("scene_gen") else ""))._parser()
        bare = [a.option_strings for a in parser._actions if not a.help]
        assert not bare, f"{module}: flags without help: {bare}"
        if importlib.util.find_spec("warp") is None:
            assert "warp}" not in text and ",warp" not in text, module


def test_log_console_does_not_wrap_long_lines_in_a_file(monkeypatch, capsys):
    """Progress lines written to a log (not a terminal) stay whole: 160 columns, or $COLUMNS."""
    from apeg_mjx.reports import console

    monkeypatch.delenv("COLUMNS", raising=False)
    line = "severe: cycle 10/15 of batch 3/5 in 45.3 s, target grasped in 115 of 300 episodes"
    assert len(line) > 80
    c = console()
    assert c.width == 160
    c.print(line)
    assert capsys.readouterr().out == line + "\n"
    monkeypatch.setenv("COLUMNS", "97")
    assert console().width == 97

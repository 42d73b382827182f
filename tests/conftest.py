"""Shared fixtures: scenes are generated once per test session (settling costs seconds)."""

import importlib.util
import os
import pathlib

import pytest  # noqa: E402

# Before JAX starts its CPU client: the package sets the CPU thread pool size (its __init__
# explains the deadlock that avoids).
import apeg_mjx  # noqa: E402,F401

# JAX's persistent compilation cache: MJX compiles take 15-60 s on a CPU; reuse them across runs.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      str(pathlib.Path.home() / ".cache" / "apeg_mjx" / "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")

# The physics backends a backend-parametrized fixture runs on: MJX-JAX and MJX-Warp compile for
# minutes on a CPU (slow); warp needs warp-lang (in the test extra), and says so where missing.
NO_WARP = pytest.mark.skipif(importlib.util.find_spec("warp") is None,
                              reason="warp-lang is not installed: pip install '.[test]'")
WARP = pytest.param("warp", marks=[pytest.mark.slow, NO_WARP])
BACKENDS = ["c", pytest.param("jax", marks=pytest.mark.slow), WARP]


ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def experiment_script():
    """``load(name)``: the script experiments/<name>.py as a module (they are scripts, not a
    package), for tests of their functions."""
    def load(name):
        spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    return load


# A test process peaks at about 6.3 GB (the quick evaluation's compile): a worker per core, at
# most one per 8 GiB of memory.
WORKER_MEMORY = 8 << 30


def pytest_xdist_auto_num_workers(config):
    """``-n auto``'s worker count: this machine's usable cores, capped by its memory."""
    memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    return max(1, min(len(os.sched_getaffinity(0)), memory // WORKER_MEMORY))


@pytest.fixture(scope="session")
def catalog():
    from apeg_mjx.scene_gen.catalog import builtin_catalog

    return builtin_catalog()


@pytest.fixture(scope="session")
def moderate_scene():
    from apeg_mjx.scene_gen.scene import SceneConfig, generate_scene

    return generate_scene(SceneConfig(objects=20, seed=0))


@pytest.fixture(scope="session")
def severe_scene():
    from apeg_mjx.scene_gen.scene import SceneConfig, generate_scene

    return generate_scene(SceneConfig(objects=30, seed=1))

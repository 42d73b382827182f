"""Atomic file writes: a temp file in the same folder, then ``os.replace``.

A crash or bad input mid-write never leaves a half-written result or checkpoint behind.
"""

from __future__ import annotations

import os
import pathlib
import tempfile


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; results are ordinary files
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> pathlib.Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def enable_jax_cache() -> None:
    """JAX's persistent compilation cache (MJX compiles take minutes): ``$APEG_MJX_JAX_CACHE``
    or ``~/.cache/apeg_mjx/jax``. For the commands; tests set it in ``tests/conftest.py``."""
    import jax

    cache = os.environ.get("APEG_MJX_JAX_CACHE", os.path.expanduser("~/.cache/apeg_mjx/jax"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def write_benchmark_json(path: str | os.PathLike, rows: list[dict]) -> pathlib.Path:
    """A benchmark's rows with the device, host and JAX version they were measured on."""
    import json
    import platform

    import jax

    return atomic_write_text(path, json.dumps(
        {"device": jax.devices()[0].device_kind, "host": platform.node(),
         "jax": jax.__version__, "rows": rows}, indent=2) + "\n")

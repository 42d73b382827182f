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


SETTINGS_FILE = "settings.json"


def check_writable_file(path: pathlib.Path, what: str) -> None:
    """A ``ValueError`` naming ``what`` and ``path`` unless a file can be written there (its
    folder is created)."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise ValueError(f"{what} {path} is a folder; give a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise ValueError(f"{what} {path}: cannot write in {path.parent} "
                         f"({e.strerror or e})") from e


def prepare_output(folder: pathlib.Path, settings: dict, what: str = "--out") -> pathlib.Path:
    """``folder`` made (and checked writable) for the results of one configuration: leftover
    temp files of killed atomic writes are removed; ``settings`` (JSON-able) go to
    ``folder/settings.json``, or where that file exists must equal it, else a ``ValueError``
    names the differing settings. A folder with results but no settings file is refused."""
    import json

    folder = pathlib.Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{what} {folder} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{what} {folder}: cannot create it ({e.strerror or e})") from e
    check_writable_file(folder / SETTINGS_FILE, what)
    for tmp in folder.glob(".*.tmp"):  # an atomic write killed before its rename
        tmp.unlink(missing_ok=True)
    path = folder / SETTINGS_FILE
    settings = json.loads(json.dumps(settings))
    if not path.exists():
        others = [p.name for p in folder.iterdir() if p.is_file()]
        if others:
            raise ValueError(f"{what} {folder} holds {', '.join(sorted(others)[:4])} but no "
                             f"{SETTINGS_FILE} (another tool's or an older version's run); "
                             f"choose another {what}")
        atomic_write_text(path, json.dumps(settings, indent=2, sort_keys=True) + "\n")
        return folder
    try:
        saved = json.loads(path.read_text())
    except ValueError as e:
        raise ValueError(f"{path} is not readable JSON ({e}); choose another {what}") from e

    def flat(d, pre=""):
        return {k2: v2 for k, v in d.items() for k2, v2 in
                (flat(v, f"{pre}{k}.").items() if isinstance(v, dict) else [(pre + k, v)])}

    a, b = flat(saved), flat(settings)
    diff = [f"{k}: {a.get(k)!r} there, {b.get(k)!r} now" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]
    if diff:
        raise ValueError(f"{what} {folder} holds results of other settings ("
                         + "; ".join(diff[:6]) + ("; ..." if len(diff) > 6 else "")
                         + f"); run with those settings or choose another {what}")
    return folder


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

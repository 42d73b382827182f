"""Pytrees on disk: a (sharded, possibly multi-host) pytree as one msgpack file of
``{tree path: array}`` plus JSON metadata, written atomically by process 0, read back against a
template (paths, shapes and dtypes must match) and placed on the template's shardings, so a
file written on one device count loads on another. ``flax.serialization`` does the encoding.
"""

from __future__ import annotations

import json
import pathlib

import jax
import numpy as np
from flax import serialization

from apeg_mjx.io_utils import atomic_write_bytes
from apeg_mjx.sharding import is_main_process, put, to_host

META_KEY = "__meta__"  # no tree path (jax.tree_util.keystr) looks like this


def _paths(tree) -> tuple[list[str], list, object]:
    flat, treedef = jax.tree_util.tree_flatten_with_path(tree)
    return [jax.tree_util.keystr(p) for p, _ in flat], [x for _, x in flat], treedef


def save_tree(path, tree, meta: dict | None = None) -> None:
    """``tree`` gathered to the host and written to ``path`` by process 0, keyed by each leaf's
    tree path, with ``meta`` (a JSON-able dict) beside the leaves."""
    keys, leaves, _ = _paths(to_host(tree))
    out = {k: np.asarray(x) for k, x in zip(keys, leaves)}
    if meta is not None:
        out[META_KEY] = json.dumps(meta, sort_keys=True)
    if is_main_process():
        atomic_write_bytes(path, serialization.msgpack_serialize(out))


def _read(path, what: str) -> dict:
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what}: no file at {path}")
    try:
        saved = serialization.msgpack_restore(path.read_bytes())
    except Exception as e:
        raise ValueError(f"{what}: {path} is not a readable checkpoint ({e})") from e
    if not isinstance(saved, dict):
        raise ValueError(f"{what}: {path} is not a checkpoint of arrays by tree path")
    return saved


def check_readable(path, what: str = "checkpoint") -> None:
    """Errors as ``load_tree``'s for a missing or unreadable file, without a template (so
    before anything is compiled)."""
    _read(path, what)


def _restore(path, template, what: str, prefix: str = ""):
    """The file's arrays in ``template``'s order, checked, its tree structure and meta.
    ``prefix``: ``template`` is the subtree (or the one leaf) at this tree path of the saved
    tree (the file's other arrays are ignored)."""
    path = pathlib.Path(path)
    saved = _read(path, what)
    meta = json.loads(saved.pop(META_KEY)) if META_KEY in saved else None
    if prefix:
        saved = {k[len(prefix):]: v for k, v in saved.items()
                 if k.startswith(prefix) and k[len(prefix):len(prefix) + 1] in (".", "[", "")}
        if not saved:
            raise ValueError(f"{what}: {path} holds no {prefix[1:]!r} arrays")
    keys, leaves, treedef = _paths(template)
    missing = [k for k in keys if k not in saved]
    extra = sorted(set(saved) - set(keys))
    if missing or extra:
        raise ValueError(f"{what}: {path} does not hold this configuration's arrays (missing "
                         f"{missing[:3]}{'...' if len(missing) > 3 else ''}, unexpected "
                         f"{extra[:3]}{'...' if len(extra) > 3 else ''})")
    restored = []
    for k, ref in zip(keys, leaves):
        x = np.asarray(saved[k])
        if x.shape != tuple(ref.shape) or x.dtype != ref.dtype:
            raise ValueError(f"{what}: array {k} of {path} is {x.dtype}{list(x.shape)}, this "
                             f"configuration needs {ref.dtype}{list(ref.shape)}")
        restored.append(x)
    return restored, treedef, meta


def check_tree(path, template, what: str = "checkpoint", prefix: str = "") -> None:
    """``load_tree``'s checks (paths, shapes, dtypes) against a ``template`` that may hold
    ``jax.ShapeDtypeStruct`` leaves (``jax.eval_shape``: nothing compiled), nothing placed."""
    _restore(path, template, what, prefix)


def load_tree(path, template, shardings, what: str = "checkpoint", prefix: str = ""):
    """``(tree, meta)`` from ``save_tree``'s file: every leaf of ``template`` must be in it at
    its tree path (below ``prefix``, e.g. ``".agent"``: one field of a saved dataclass) with
    the same shape and dtype; placed with ``shardings`` (a prefix of the tree). Errors name
    ``what``, the file and the bad array."""
    restored, treedef, meta = _restore(path, template, what, prefix)
    return put(jax.tree_util.tree_unflatten(treedef, restored), shardings), meta

"""Frozen, validated config dataclasses and the command-line flags generated from them.

A config field ``foo_bar: float = 1.0`` with ``metadata={"help": ...}`` becomes ``--foo-bar``.
Validation lives in each config's ``__post_init__`` and raises ``ValueError`` naming the field,
the value and the allowed range, so a bad flag and a bad programmatic value fail the same way.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing


def field(default, help: str, **kw):
    """A dataclass field with a help text for its generated flag."""
    return dataclasses.field(default=default, metadata={"help": help, **kw})


def check_range(name: str, value, lo=None, hi=None) -> None:
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        lo_s = "-inf" if lo is None else lo
        hi_s = "inf" if hi is None else hi
        raise ValueError(f"{name}={value!r} is outside the allowed range [{lo_s}, {hi_s}]")


def check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"{name}={value!r} is not one of {tuple(choices)}")


def _shown(value) -> str:
    """A default as a user types it on the command line."""
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, tuple):
        return " ".join(map(str, value))
    return repr(value) if value == "" else str(value)


def add_flags(parser, cls, title: str | None = None, prefix: str = "") -> None:
    """Add one ``--flag`` per field of the dataclass ``cls`` (``--PREFIX-flag`` with a
    ``prefix``; in an argument group ``title`` where given); a field's ``choices`` metadata
    limits its values (each item's, for tuples)."""
    if title is not None:
        parser = parser.add_argument_group(title)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        typ = hints[f.name]
        dest = _dest(f.name, prefix)
        flag = "--" + dest.replace("_", "-")
        help_ = f.metadata.get("help", "") + f" (default: {_shown(f.default)})"
        choices = f.metadata.get("choices")
        if typ is bool:
            parser.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction,
                                default=f.default, help=help_)
        elif typing.get_origin(typ) is tuple:
            inner = typing.get_args(typ)[0]
            parser.add_argument(flag, dest=dest, type=inner, nargs="+", default=f.default,
                                choices=choices, help=help_,
                                metavar=("{" + ",".join(choices) + "}") if choices else None)
        else:
            parser.add_argument(flag, dest=dest, type=typ, default=f.default, choices=choices,
                                help=help_)


def cli_description(doc: str) -> str:
    """A module docstring as ``--help`` text: reStructuredText literals (````x````) and table
    rules (``===``) dropped."""
    lines = [ln for ln in doc.replace("``", "").splitlines()
             if not set(ln.strip()) <= {"=", " "} or not ln.strip()]
    return "\n".join(lines).strip() + "\n"


def _dest(name: str, prefix: str) -> str:
    return (prefix.rstrip("-").replace("-", "_") + "_" + name) if prefix else name


def from_flags(cls, namespace: argparse.Namespace, prefix: str = ""):
    """Build ``cls`` from parsed flags (validation runs in its ``__post_init__``); ``prefix``
    as given to ``add_flags``."""
    kw = {}
    for f in dataclasses.fields(cls):
        dest = _dest(f.name, prefix)
        if f.init and hasattr(namespace, dest):
            v = getattr(namespace, dest)
            kw[f.name] = tuple(v) if isinstance(v, list) else v
    return cls(**kw)

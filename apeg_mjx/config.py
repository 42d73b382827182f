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


def add_flags(parser: argparse.ArgumentParser, cls) -> None:
    """Add one ``--flag`` per field of the dataclass ``cls``."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        typ = hints[f.name]
        flag = "--" + f.name.replace("_", "-")
        help_ = f.metadata.get("help", "") + f" (default: {f.default!r})"
        if typ is bool:
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction,
                                default=f.default, help=help_)
        elif typing.get_origin(typ) is tuple:
            inner = typing.get_args(typ)[0]
            parser.add_argument(flag, dest=f.name, type=inner, nargs="+", default=f.default,
                                help=help_)
        else:
            choices = f.metadata.get("choices")
            parser.add_argument(flag, dest=f.name, type=typ, default=f.default, choices=choices,
                                help=help_)


def from_flags(cls, namespace: argparse.Namespace):
    """Build ``cls`` from parsed flags (validation runs in its ``__post_init__``)."""
    kw = {}
    for f in dataclasses.fields(cls):
        if f.init and hasattr(namespace, f.name):
            v = getattr(namespace, f.name)
            kw[f.name] = tuple(v) if isinstance(v, list) else v
    return cls(**kw)

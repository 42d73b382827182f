"""The fixed grasps' outcomes with the env's matrix products in float32 and in emulated TF32.

On an NVIDIA GPU of the Ampere generation or later, XLA computes a float32 matrix product at
JAX's default precision in TensorFloat-32: each input rounded to a 10-bit mantissa (about 5e-4
relative), the sum in float32. This script reproduces that on the CPU, where XLA always
multiplies in float32, by rounding both inputs of every ``dot_general`` the env traces to TF32
(``tf32``), and executes the same grasps (``grasp_steps.fixed_grasps``: the moderate cases'
most confident candidates, made once in float32) both ways on the ``c`` backend, whose physics
is MuJoCo C and so the same in both: what differs is the JAX part of a grasp (the IK of the
kinematic moves and their checks). Printed: outcomes (success / failure / infeasible / no
grasp) and the share of grasps whose outcome and lifted object agree.

    python experiments/matmul_precision.py [--grasps 96] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from rich.table import Table

from apeg_mjx import reports
from apeg_mjx.cases import DEFAULT_CASES, load_cases
from apeg_mjx.io_utils import atomic_write_text
from apeg_mjx.physics import default_threads

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_backends import agreement, time_backend  # noqa: E402
from grasp_steps import fixed_grasps  # noqa: E402

console = reports.console()


def tf32(x):
    """``x`` rounded to TensorFloat-32 (8-bit exponent, 10-bit mantissa), half away from zero,
    with the derivative of the identity (the tangents are rounded where they are multiplied);
    other dtypes as they are."""
    if x.dtype != jnp.float32:
        return x
    primal = lax.stop_gradient(x)
    bits = lax.bitcast_convert_type(primal, jnp.uint32)
    bits = (bits + jnp.uint32(0x1000)) & jnp.uint32(0xFFFFE000)
    return x + (lax.bitcast_convert_type(bits, jnp.float32) - primal)


def gpu_rounds(precision) -> bool:
    """Whether a GPU multiplies a float32 product of this ``dot_general`` precision in TF32:
    at the default (None), DEFAULT and HIGH; HIGHEST and explicit algorithms are float32."""
    return precision is None or (isinstance(precision, tuple)
                                 and lax.Precision.HIGHEST not in precision)


@contextlib.contextmanager
def tf32_products(default_precision: str | None = "package"):
    """Every ``dot_general`` traced inside whose precision a GPU runs in TF32 (``gpu_rounds``)
    rounds its float32 inputs to TF32 first. ``default_precision``: the
    ``jax_default_matmul_precision`` inside ("package": apeg_mjx's, None: JAX's own default).
    Jit caches are cleared on entry and exit (the rounding is invisible to their keys)."""
    from jax._src.lax import lax as lax_internal

    prim = lax_internal.dot_general_p
    bind = prim.bind
    solve = jnp.linalg.solve

    def rounded(lhs, rhs, *, precision, **params):
        if gpu_rounds(precision):
            lhs, rhs = tf32(lhs), tf32(rhs)
        return bind(lhs, rhs, precision=precision, **params)

    prim.bind = rounded
    # jnp.linalg.solve traces its matrix product for a transpose that the rounding has not;
    # the same LU solve without it (its forward values never use that product):
    jnp.linalg.solve = lambda a, b: jax.scipy.linalg.lu_solve(jax.scipy.linalg.lu_factor(a), b)
    ctx = (contextlib.nullcontext() if default_precision == "package"
           else jax.default_matmul_precision(default_precision))
    jax.clear_caches()
    try:
        with ctx:
            yield
    finally:
        del prim.bind  # the class's bind again
        jnp.linalg.solve = solve
        jax.clear_caches()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--grasps", type=int, default=96, help="fixed grasps executed each way")
    p.add_argument("--per-case", type=int, default=40, help="fixed grasps per case (at most)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    scenes = load_cases(DEFAULT_CASES / "moderate")
    world, case, act, _ = fixed_grasps(scenes, args.per_case)
    n = min(args.grasps, len(case))
    grasps = (case[:n], jax.tree.map(lambda x: np.asarray(x)[:n], act))
    rows = {}
    modes = {"float32 (CPU)": contextlib.nullcontext(),
             "TF32 at JAX's default precision": tf32_products(None),
             f"TF32 at apeg_mjx's ({jax.config.jax_default_matmul_precision})": tf32_products()}
    for name, ctx in modes.items():
        with ctx:
            rows[name] = time_backend(world, scenes, grasps, "c", default_threads(), n, 1)
        console.log(f"{name}: S/F/I/N {rows[name]['outcomes']}")
    t = Table(title=f"{n} fixed grasps of the moderate cases, c backend: matrix-product precision")
    for c in ("products", "success", "failure", "infeasible", "no grasp", "agree with float32"):
        t.add_column(c, justify="right")
    for name, r in rows.items():
        t.add_row(name, *map(str, r["outcomes"]), f"{agreement(r, rows['float32 (CPU)']):.3f}")
    console.print(t)
    if args.json:
        atomic_write_text(args.json, json.dumps({"grasps": n, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

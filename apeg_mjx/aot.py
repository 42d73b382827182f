"""Ahead-of-time compilation of several jitted programs side by side.

XLA releases the GIL while it compiles, so programs of different shapes compile in parallel
threads on a many-core host; tracing and lowering hold the GIL and run one after another here.
On a CPU backend ``default_workers`` gives one worker: every program is compiled (and written
to JAX's persistent cache) in the calling thread, which avoids a crash of the cache write in
a pool thread (experiments/README.md, "Notes from the code").
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Hashable, Mapping

import jax


def compile_concurrently(jobs: Mapping[Hashable, Callable[[dict], "jax.stages.Lowered"]],
                         workers: int = 1, log=print) -> dict:
    """``{key: (compiled, compile_seconds)}`` for ``{key: lambda lowered: jitted.lower(...)}``.

    Jobs are lowered in order in the calling thread; each gets the dict of the programs lowered
    before it, so a program whose inputs are another's outputs lowers with that one's
    ``out_info`` (shapes and shardings) instead of tracing it again. Each lowered program is
    handed to a pool of ``workers`` threads to compile as soon as it exists.
    ``compile_seconds`` is the job's XLA compile wall time, shared with up to ``workers - 1``
    other compiles (with ``workers=1``: the plain cold compile time); lowering times and the
    total are logged.
    """
    if workers < 1:
        raise ValueError(f"compile_concurrently: workers must be >= 1, got {workers}")
    if workers == 1:
        return _compile_in_this_thread(jobs, log)

    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures, lowered = {}, {}
        for key, make_lowered in jobs.items():
            t0 = time.perf_counter()
            lowered[key] = make_lowered(lowered)
            log(f"lowered {key}: {time.perf_counter() - t0:.1f} s")
            futures[key] = pool.submit(_compile_one, key, lowered[key], log)
        done = {k: f.result() for k, f in futures.items()}
    log(f"lowered and compiled {len(jobs)} programs in {time.perf_counter() - start:.1f} s "
        f"({workers} compiles at a time)")
    return done


def _compile_one(key, lowered, log):
    t0 = time.perf_counter()
    compiled = lowered.compile()
    seconds = time.perf_counter() - t0
    log(f"compiled {key}: {seconds:.1f} s")
    return compiled, seconds


def _compile_in_this_thread(jobs, log) -> dict:
    start, lowered, done = time.perf_counter(), {}, {}
    for key, make_lowered in jobs.items():
        t0 = time.perf_counter()
        lowered[key] = make_lowered(lowered)
        log(f"lowered {key}: {time.perf_counter() - t0:.1f} s")
        done[key] = _compile_one(key, lowered[key], log)
    log(f"lowered and compiled {len(jobs)} programs in {time.perf_counter() - start:.1f} s "
        "(one after another, in this thread)")
    return done


def default_workers(requested: int, programs: int) -> int:
    """``requested`` compiles at once, or for 0 (auto): 1 on a CPU backend (see the module
    docstring), else one per program."""
    if requested < 0:
        raise ValueError(f"compile workers must be >= 0 (0 = auto), got {requested}")
    if requested:
        return requested
    return 1 if jax.default_backend() == "cpu" else max(programs, 1)


def memory_gib(compiled) -> dict | None:
    """XLA's estimate of a compiled program's device memory in GiB: ``arguments`` (inputs it
    reads; unused ones are pruned by jit), ``outputs``, ``donated`` (outputs written over donated
    inputs), ``temporaries`` and ``peak`` = arguments + outputs - donated + temporaries; None
    where the backend reports none."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # backends without buffer statistics
        return None
    if m is None:
        return None
    g = {k: v / 2 ** 30 for k, v in (
        ("arguments", m.argument_size_in_bytes), ("outputs", m.output_size_in_bytes),
        ("donated", m.alias_size_in_bytes), ("temporaries", m.temp_size_in_bytes))}
    g["peak"] = g["arguments"] + g["outputs"] - g["donated"] + g["temporaries"]
    return g


def peak_gib(compiled) -> float | None:
    """``memory_gib(compiled)["peak"]``, or None."""
    g = memory_gib(compiled)
    return None if g is None else g["peak"]

"""apeg_mjx.aot: programs compiled side by side compute what jax.jit computes."""

import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apeg_mjx.aot import compile_concurrently, default_workers


@pytest.mark.parametrize("workers", [1, 3])
def test_concurrent_compiles_match_jit_and_keep_order_dependencies(workers):
    f = jax.jit(lambda x: jnp.sin(x) @ x.T)
    g = jax.jit(lambda x: jnp.cumsum(x, axis=0) * 2.0)
    xs = {n: jnp.arange(n * 3, dtype=jnp.float32).reshape(n, 3) / 7.0 for n in (2, 5)}
    jobs = {}
    for n in xs:
        jobs["f", n] = lambda lowered, n=n: f.lower(xs[n])
        # lowered after ("f", n): its input shape comes from f's lowered output
        jobs["g", n] = lambda lowered, n=n: g.lower(lowered["f", n].out_info)
    done = compile_concurrently(jobs, workers=workers, log=lambda msg: None)
    assert set(done) == set(jobs)
    for n, x in xs.items():
        fx = done["f", n][0](x)
        np.testing.assert_allclose(fx, f(x), rtol=1e-6)
        np.testing.assert_allclose(done["g", n][0](fx), g(f(x)), rtol=1e-6)
        assert done["f", n][1] >= 0.0
    with pytest.raises(TypeError):  # a compiled program is for the shape it was lowered for
        done["f", 2][0](xs[5])


def test_one_worker_compiles_in_the_calling_thread():
    """workers=1 starts no thread (the CPU default: a pool thread's cache write crashed)."""
    seen = []

    def lower(lowered):
        seen.append(threading.current_thread())
        return jax.jit(jnp.cos).lower(jnp.ones(3))

    compile_concurrently({"a": lower, "b": lower}, workers=1,
                         log=lambda msg: seen.append(threading.current_thread()))
    assert set(seen) == {threading.current_thread()}
    assert default_workers(0, 3) == (1 if jax.default_backend() == "cpu" else 3)
    assert default_workers(5, 3) == 5


def test_workers_must_be_positive():
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        compile_concurrently({}, workers=0)
    with pytest.raises(ValueError, match="0 = auto"):
        default_workers(-1, 3)

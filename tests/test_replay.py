"""The on-device replay buffer: circular writes, skipped rows, uniform sampling."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apeg_mjx.dsac import replay


def _batch(start, n):
    v = jnp.arange(start, start + n, dtype=jnp.float32)
    return {"x": v, "pair": {"y": jnp.stack([v, -v], -1)}}


def test_writes_wrap_around_and_keep_the_newest():
    buf = replay.init({"x": jnp.zeros(()), "pair": {"y": jnp.zeros(2)}}, capacity=5)
    buf = replay.add(buf, _batch(0, 3))
    assert int(buf.size) == 3 and int(buf.ptr) == 3
    buf = replay.add(buf, _batch(3, 4))  # 3, 4 fill rows 3, 4; 5, 6 overwrite rows 0, 1
    assert int(buf.size) == 5 and int(buf.ptr) == 2
    np.testing.assert_array_equal(buf.data["x"], [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(buf.data["pair"]["y"][:, 1], [-5, -6, -2, -3, -4])


def test_invalid_rows_are_skipped_in_order():
    buf = replay.init({"x": jnp.zeros(()), "pair": {"y": jnp.zeros(2)}}, capacity=4)
    buf = jax.jit(replay.add)(buf, _batch(10, 4), jnp.array([True, False, True, False]))
    assert int(buf.size) == 2 and int(buf.ptr) == 2
    np.testing.assert_array_equal(buf.data["x"][:2], [10, 12])
    np.testing.assert_array_equal(buf.data["x"][2:], [0, 0])


def test_sampling_covers_only_the_filled_rows_uniformly():
    buf = replay.init({"x": jnp.zeros(()), "pair": {"y": jnp.zeros(2)}}, capacity=100)
    buf = replay.add(buf, _batch(1, 10))
    s = replay.sample(buf, jax.random.PRNGKey(0), 20000)
    x = np.asarray(s["x"])
    assert set(np.unique(x)) == set(range(1, 11))
    counts = np.bincount(x.astype(int), minlength=11)[1:]
    assert np.all(np.abs(counts / 20000 - 0.1) < 0.01)  # 10 % each, binomial sd 0.2 %
    np.testing.assert_array_equal(s["pair"]["y"][:, 0], x)  # rows stay whole


def test_bad_sizes_are_errors():
    with pytest.raises(ValueError, match="capacity"):
        replay.init({"x": jnp.zeros(())}, 0)
    buf = replay.init({"x": jnp.zeros(())}, 2)
    with pytest.raises(ValueError, match="does not fit"):
        replay.add(buf, {"x": jnp.zeros(3)})

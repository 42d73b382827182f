"""Checkpoint files: arrays keyed by tree path, checked against the template."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apeg_mjx.checkpoint import load_tree, save_tree

ONE = jax.sharding.SingleDeviceSharding(jax.devices()[0])


def _tree(seed=0):
    r = np.random.default_rng(seed)
    return {"actor": {"w": r.normal(size=(3, 4)).astype(np.float32)},
            "critic": {"w": r.normal(size=(3, 4)).astype(np.float32)},
            "step": np.int32(seed)}


def test_round_trip_keeps_every_leaf_at_its_path_and_the_metadata(tmp_path):
    tree = _tree(1)
    save_tree(tmp_path / "c.msgpack", tree, {"cycle": 3})
    got, meta = load_tree(tmp_path / "c.msgpack", _tree(0), ONE)
    assert meta == {"cycle": 3}
    for k in ("actor", "critic"):
        np.testing.assert_array_equal(np.asarray(got[k]["w"]), tree[k]["w"])
    assert int(got["step"]) == 1 and not (tmp_path / "c.msgpack.tmp").exists()


def test_same_shaped_leaves_of_another_tree_are_refused_not_swapped(tmp_path):
    save_tree(tmp_path / "c.msgpack", _tree(1))
    other = {"critic": {"w": jnp.zeros((3, 4))}, "target": {"w": jnp.zeros((3, 4))},
             "step": jnp.int32(0)}
    with pytest.raises(ValueError, match=r"missing \[\"\['target'\]\['w'\]\"\]"):
        load_tree(tmp_path / "c.msgpack", other, ONE, "--resume")


def test_wrong_shape_or_dtype_names_the_array_and_file(tmp_path):
    save_tree(tmp_path / "c.msgpack", _tree(1))
    bad = _tree(0)
    bad["critic"]["w"] = np.zeros((4, 4), np.float32)
    with pytest.raises(ValueError, match=r"array \['critic'\]\['w'\] of .*c.msgpack is "
                       r"float32\[3, 4\], this configuration needs float32\[4, 4\]"):
        load_tree(tmp_path / "c.msgpack", bad, ONE)
    bad = _tree(0)
    bad["step"] = np.float32(0)
    with pytest.raises(ValueError, match=r"array \['step'\] .* int32\[\]"):
        load_tree(tmp_path / "c.msgpack", bad, ONE)


def test_missing_or_garbage_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="policy: no file at"):
        load_tree(tmp_path / "none.msgpack", _tree(), ONE, "policy")
    (tmp_path / "junk.msgpack").write_bytes(b"\x00not msgpack at all")
    with pytest.raises(ValueError, match="junk.msgpack is not a readable checkpoint"):
        load_tree(tmp_path / "junk.msgpack", _tree(), ONE)


def test_a_subtree_or_one_leaf_loads_by_its_prefix_and_a_near_name_does_not(tmp_path):
    tree = _tree(2)
    save_tree(tmp_path / "c.msgpack", tree)
    critic = load_tree(tmp_path / "c.msgpack", {"w": np.zeros((3, 4), np.float32)}, ONE,
                       prefix="['critic']")[0]
    np.testing.assert_array_equal(np.asarray(critic["w"]), tree["critic"]["w"])
    assert int(load_tree(tmp_path / "c.msgpack", np.int32(0), ONE, prefix="['step']")[0]) == 2
    with pytest.raises(ValueError, match="holds no"):
        load_tree(tmp_path / "c.msgpack", np.int32(0), ONE, prefix="['st']")

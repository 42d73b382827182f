"""The env axis sharded over devices and hosts with ``jax.sharding``.

One 1-D ``Mesh`` with axis ``"env"`` over the chosen devices (all local devices of every process
by default). Arrays with a leading env axis (env states, proposals, replay rows, SAC batches)
are split along it; network parameters, optimiser state, RNG keys and counters are replicated.
``jax.jit`` partitions the programs from these shardings (GSPMD), so a sharded program computes
what the one-device program computes: the SAC loss is a mean over a batch that is itself sharded,
which makes the gradient mean a cross-device reduction (the only change is float summation order).

Multi-host: every process runs the same command; ``jax.distributed.initialize`` joins them
(coordinator address, process count and id from the flags below or JAX's usual environment
variables, ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``, or a cluster
JAX detects itself, such as SLURM). Process 0 writes the files.
"""

from __future__ import annotations

import dataclasses
import functools
import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from apeg_mjx.config import check_range, field

ENV_AXIS = "env"


@dataclasses.dataclass(frozen=True)
class DistConfig:
    """Devices and hosts the env batch is spread over."""

    devices: int = field(0, "devices the env axis is sharded over (0 = all devices of all hosts)")
    coordinator: str = field("", "multi-host: coordinator address host:port (or set "
                             "JAX_COORDINATOR_ADDRESS)")
    num_processes: int = field(0, "multi-host: number of processes (0 = from the environment)")
    process_id: int = field(-1, "multi-host: this process's id (-1 = from the environment)")

    def __post_init__(self):
        check_range("DistConfig.devices", self.devices, 0, 1 << 16)
        check_range("DistConfig.num_processes", self.num_processes, 0, 1 << 16)
        check_range("DistConfig.process_id", self.process_id, -1, 1 << 16)
        if self.coordinator and ":" not in self.coordinator:
            raise ValueError(f"DistConfig.coordinator={self.coordinator!r} is not host:port")


def initialize(cfg: DistConfig) -> bool:
    """Join the processes of a multi-host run (before any other JAX call); False when the
    flags and the environment describe a single process."""
    env_multi = any(os.environ.get(k) for k in ("JAX_COORDINATOR_ADDRESS", "SLURM_JOB_ID"))
    if not (cfg.coordinator or cfg.num_processes > 1 or env_multi):
        return False
    jax.distributed.initialize(
        coordinator_address=cfg.coordinator or None,
        num_processes=cfg.num_processes or None,
        process_id=cfg.process_id if cfg.process_id >= 0 else None)
    return True


def make_mesh(devices: int = 0) -> Mesh:
    """A mesh with axis ``env`` over the first ``devices`` devices (0 = all of them)."""
    avail = jax.devices()
    n = devices or len(avail)
    if n > len(avail):
        raise ValueError(f"--devices={devices}: only {len(avail)} devices are visible "
                         f"({avail[0].platform})")
    if jax.process_count() > 1 and n != len(avail):
        raise ValueError(f"--devices={devices}: a multi-host run uses every device of every "
                         f"process ({len(avail)}); pass 0")
    return Mesh(np.asarray(avail[:n]), (ENV_AXIS,))


def traced_in_mesh(fn, mesh: Mesh):
    """``fn`` traced under ``mesh``'s abstract mesh (wrap it before ``jax.jit``).

    Arrays made inside then carry the same abstract mesh in their types as the sharded inputs,
    so the env's nested jits see one argument type and reuse one trace; otherwise each is traced
    once for input-derived and once for made arrays (see ``GraspEnv.__init__``).
    """
    abstract = mesh.abstract_mesh

    @functools.wraps(fn)
    def wrapped(*args):
        with jax.sharding.use_abstract_mesh(abstract):
            return fn(*args)

    return wrapped


def check_divisible(name: str, value: int, mesh: Mesh) -> None:
    """Env-axis sizes must split evenly over the mesh's devices."""
    n = mesh.devices.size
    if value % n:
        raise ValueError(f"{name}={value} is not a multiple of the {n} devices it is sharded "
                         f"over (--devices)")


def env_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis split over the mesh."""
    return NamedSharding(mesh, PartitionSpec(ENV_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def put(tree, shardings):
    """Host values (numpy or jax arrays, same on every process) placed with ``shardings`` (one
    sharding, or a pytree prefix of ``tree`` whose leaves are shardings); works across hosts,
    where each process fills its own shards."""
    def one(x, s):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, s, lambda idx: x[idx])

    return jax.tree_util.tree_map(
        lambda s, sub: jax.tree_util.tree_map(lambda x: one(x, s), sub), shardings, tree,
        is_leaf=lambda s: isinstance(s, jax.sharding.Sharding))


def to_host(tree):
    """The whole (possibly sharded, possibly multi-host) pytree as numpy arrays on every
    process."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(tree, tiled=True)


def is_main_process() -> bool:
    """The process that writes files (process 0)."""
    return jax.process_index() == 0



def agreed(flag: bool) -> bool:
    """Process 0's decision on every process (each measures its own clock)."""
    if jax.process_count() == 1:
        return flag
    from jax.experimental import multihost_utils

    return bool(multihost_utils.broadcast_one_to_all(np.asarray(flag)))

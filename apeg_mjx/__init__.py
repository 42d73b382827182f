"""apeg-mjx: APeG's active-perception, language-guided grasping in JAX / MuJoCo-MJX."""

import os
import sys

# XLA CPU deadlock, found with gdb on a hung eval (2-core CPU, jax 0.10.2): MJX's dense
# Cholesky factorizations lower to LAPACK custom calls whose batched kernel (jaxlib's
# ParallelBatchMap) schedules its slices on XLA's intra-op thread pool and then blocks a pool
# thread until they finish. When the thunk executor runs as many such calls at once as the pool
# has threads (the pool defaults to one thread per core: 2 here), every thread waits for work
# that no thread is free to run. `tests/test_cpu_runtime.py` reproduces it with concurrent
# batched Cholesky calls (4 of them hang a 2-thread pool). PJRT_NPROC sizes that pool; with 32
# threads 64 concurrent calls still finish (measured), and the idle threads cost nothing on the
# GPU, where the host pool runs no such kernels. Set before JAX creates its CPU client.
CPU_INTRA_OP_THREADS = 32
os.environ.setdefault("PJRT_NPROC", str(CPU_INTRA_OP_THREADS))

# Matrix products in float32 on every device: at JAX's default precision an NVIDIA GPU (Ampere
# and later) multiplies float32 matrices in TensorFloat-32 (10-bit mantissa), enough to put the
# IK's forward kinematics outside its 1 mm tolerance and reachable grasps out as infeasible
# (experiments/matmul_precision.py). A user's JAX_DEFAULT_MATMUL_PRECISION is kept.
MATMUL_PRECISION = os.environ.setdefault("JAX_DEFAULT_MATMUL_PRECISION", "highest")
if "jax" in sys.modules:  # imported before this package: its flags have read the environment
    sys.modules["jax"].config.update("jax_default_matmul_precision", MATMUL_PRECISION)

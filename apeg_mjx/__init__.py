"""apeg-mjx: APeG's active-perception, language-guided grasping in JAX / MuJoCo-MJX."""

import os

# XLA's CPU runtime can deadlock (every thread parked on a futex, no progress) while running
# the large vmapped MJX programs here: seen three times on the 2-core CPU (a train iteration,
# eval cycles), also with single-threaded Eigen alone. Both flags below are the known
# workarounds (XLA CPU issues with multi-threaded Eigen and the thunk runtime). Set before JAX
# creates its CPU client; no effect on GPUs. Not yet proven sufficient.
CPU_XLA_FLAGS = ("--xla_cpu_multi_thread_eigen=false", "--xla_cpu_use_thunk_runtime=false")
for _flag in CPU_XLA_FLAGS:
    if _flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _flag).strip()


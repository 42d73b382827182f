"""apeg-mjx: APeG's active-perception, language-guided grasping in JAX / MuJoCo-MJX."""

import os

# XLA's multi-threaded Eigen pool on the CPU can deadlock (every thread parked on a futex, no
# progress) after compiling the large vmapped MJX programs here: seen twice on the 2-core CPU
# (a train iteration, an eval cycle). Single-threaded Eigen avoids it (a known XLA CPU issue;
# about 15 % slower). Set before JAX creates its CPU client; no effect on GPUs.
_FLAG = "--xla_cpu_multi_thread_eigen=false"
if _FLAG.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

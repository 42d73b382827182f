"""XLA CPU runtime: the package's thread-pool setting keeps concurrent batched LAPACK calls
(MJX's Cholesky factorizations) from deadlocking (apeg_mjx/__init__.py explains the cause).

The program runs in a fresh interpreter because the pool size is fixed when JAX starts its CPU
client. Without the setting (PJRT_NPROC unset, 2 cores) this program hung on its first execution
with 4 concurrent calls (measured on the project's 2-core CPU, jax 0.10.2).
"""

import os
import subprocess
import sys

CONCURRENT_CHOLESKY = """
import apeg_mjx  # sets the CPU pool size before JAX starts
import jax, jax.numpy as jnp

@jax.jit
def factor_all(mats):
    return [jnp.linalg.cholesky(m @ jnp.swapaxes(m, -1, -2) + 64.0 * jnp.eye(64)) for m in mats]

mats = [jax.random.normal(jax.random.PRNGKey(i), (256, 64, 64)) for i in range(8)]
for step in range(20):
    factors = jax.block_until_ready(factor_all([m + step for m in mats]))
l0 = factors[0][0]
print("residual", float(jnp.abs(l0 @ l0.T - (mats[0][0] + 19) @ (mats[0][0] + 19).T
                               - 64.0 * jnp.eye(64)).max()))
"""


def test_concurrent_batched_cholesky_finishes():
    env = {k: v for k, v in os.environ.items() if k not in ("PJRT_NPROC", "NPROC")}
    env["JAX_PLATFORMS"] = "cpu"
    try:
        done = subprocess.run([sys.executable, "-c", CONCURRENT_CHOLESKY], env=env, timeout=300,
                              capture_output=True, text=True)
    except subprocess.TimeoutExpired:
        raise AssertionError("8 concurrent batched Cholesky calls did not finish in 300 s: the "
                             "XLA CPU intra-op pool deadlocked (see apeg_mjx/__init__.py)")
    assert done.returncode == 0, done.stderr[-2000:]
    residual = float(done.stdout.split("residual")[1])
    assert residual < 1e-2  # the factors are real Cholesky factors (entries ~ 100)

# The backend benchmark on the GPU host; BENCH_ARGS replaces the sweep (e.g. "--levels moderate
# --c 0:1024 --jax-batch 256 --reps 1" where little device time is left), BENCH_S bounds it.
# JAX_BG (e.g. "--levels moderate --jax-batch 256") then starts, in its own process session so
# that it outlives the call, the compilation of those MJX-JAX rows into JAX's persistent cache
# (it outlasts one call): a later call on the warm machine times them from the cache with
# BENCH_ARGS "--levels moderate --c --jax-batch 256". It takes no GPU memory ahead (no
# preallocation) and JAX_BG_CORES of the host's cores (4; the last ones: later calls' timings
# keep the rest); its log is /tmp/jax_bg.log, shown by setup.sh at every call.
# XLA autotunes on the GPU while it compiles (MJX-JAX at batch 1 024 asked for 53.8 GiB), so the
# calls while it compiles must not hold the GPU's memory: c rows, not warp rows (a JAX process
# preallocates 75 % of it, and the background compile runs out of memory beside one).
# JAX_BG_TIMED=1 instead times those rows in the background (into /tmp/bench_jax.json: at 30
# objects compile, reset and one batch of MJX-JAX's grasps outlast a call); every later call's
# table (bench.sh, warp.sh) merges the rows it has finished. Rows timed while it runs share the
# GPU with it (warp.sh then leaves JAX's memory unpreallocated), which the note must say.
source experiments/device/setup.sh
timeout ${BENCH_S:-540} python experiments/bench_backends.py \
  ${BENCH_ARGS:---levels moderate severe --c 1:32 0:1024 --jax-batch 256 --reps 2} \
  --json /tmp/bench.json --merge /tmp/bench_jax.json 2>&1 | tee -a /tmp/bench.log
cp /tmp/bench.json $OUT/bench_backends_gpu.json; cp /tmp/bench.log $OUT/bench_backends_gpu.log
if [ -n "${JAX_BG:-}" ]; then
  n=${JAX_BG_CORES:-4}; pin=""; command -v taskset > /dev/null && pin="taskset -c $(($(nproc) - n))-$(($(nproc) - 1))"
  # Its own copy of the packages and of the code: later calls unpack warp-lang into /tmp/site
  # and replace the checkout while it compiles (JAX's cache key strips source locations).
  rm -rf /tmp/bg && mkdir -p /tmp/bg && cp -r /tmp/site /tmp/bg/site && cp -r apeg_mjx experiments /tmp/bg/
  mode=--compile-only; [ -n "${JAX_BG_TIMED:-}" ] && mode="--json /tmp/bench_jax.json"
  (cd /tmp/bg && setsid nohup env XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=/tmp/bg/site:/tmp/bg \
    $pin python experiments/bench_backends.py --c $JAX_BG $mode > /tmp/jax_bg.log 2>&1 < /dev/null &)
  echo "MJX-JAX rows started in the background ($mode): $JAX_BG"
fi

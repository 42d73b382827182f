# The backend benchmark on the GPU host; BENCH_ARGS replaces the sweep (e.g. "--levels moderate
# --c 0:1024 --jax-batch 256 --reps 1" where little device time is left), BENCH_S bounds it.
source experiments/device/setup.sh
timeout ${BENCH_S:-540} python experiments/bench_backends.py \
  ${BENCH_ARGS:---levels moderate severe --c 1:32 0:1024 --jax-batch 256 --reps 2} \
  --json /tmp/bench.json 2>&1 | tee -a /tmp/bench.log
cp /tmp/bench.json $OUT/bench_backends_gpu.json; cp /tmp/bench.log $OUT/bench_backends_gpu.log

source experiments/device/setup.sh
timeout ${BENCH_S:-300} python experiments/bench_backends.py --levels moderate \
  --c 0:1024 1:32 --jax-batch 256 --reps 2 --json /tmp/bench.json 2>&1 | tee -a /tmp/bench.log
cp /tmp/bench.json $OUT/bench_backends_gpu.json; cp /tmp/bench.log $OUT/bench_backends_gpu.log

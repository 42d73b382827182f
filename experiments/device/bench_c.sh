source experiments/device/setup.sh
timeout ${BENCH_S:-170} python experiments/bench_backends.py --levels moderate \
  --c 0:1024 --jax-batch 256 --reps 1 --json /tmp/bench.json 2>&1 | tee -a /tmp/bench.log
cp /tmp/bench.json $OUT/bench_backends_gpu.json; cp /tmp/bench.log $OUT/bench_backends_gpu.log

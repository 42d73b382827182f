# Issue 31 on the GPU host: the warp-lang 1.18.0 wheel (149 MB) travels as four carried parts
# (.warpa with .whl on the first call, then .warpb, .warpc, .warpd, one a call on the warm
# machine; setup.sh gathers them in /tmp/warp-parts). Once all four are there: joined, sha256
# checked against the local wheel's, installed to /tmp/site; then WARP_ARGS for the backend
# benchmark (default: warp rows, awake and sleeping, added to bench.sh's json).
source experiments/device/setup.sh
W=/tmp/warp-parts
WHEEL=/tmp/warp_lang-1.18.0-py3-none-manylinux_2_28_x86_64.whl
SHA=090962bfae7dd22ade0d8e0258f41635e0e58980f15bcc9e7a7d312819dfe440
if [ ! -d /tmp/site/warp ]; then
  for p in warpa warpb warpc warpd; do
    [ -f $W/$p ] || { echo "part $p not here yet: carry .${p} next"; exit 0; }; done
  cat $W/warpa $W/warpb $W/warpc $W/warpd > $WHEEL
  echo "$SHA  $WHEEL" | sha256sum -c || exit 4
  python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site $WHEEL || exit 5
fi
python -c "import warp; warp.init(); print('warp', warp.__version__, 'CUDA devices', warp.get_cuda_device_count())" || exit 6
[ -f /tmp/bench.json ] || echo '{"rows": []}' > /tmp/bench.json
timeout ${WARP_S:-500} python experiments/bench_backends.py \
  ${WARP_ARGS:---levels moderate --c --jax-batch --warp-batch 256 --warp-sleep 0.03 --reps 1} \
  --json /tmp/bench.json 2>&1 | tee -a /tmp/warp.log
cp /tmp/bench.json $OUT/bench_backends_gpu.json; cp /tmp/warp.log $OUT/bench_backends_warp_gpu.log

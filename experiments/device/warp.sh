# Issue 31 on the GPU host: warp-lang 1.18.0 (a 149 MB wheel) travels as the xz tarball of its
# unpacked files (about 101 MB) in the carried parts made by warp_parts.sh: .warpa (with the
# tarball's sha256 and the list of parts) with .whl on the first call, then .warpb, .warpc, ...,
# one a call on the warm machine (setup.sh gathers them in /tmp/warp-parts). Once all are there:
# the tarball's sha256 checked, unpacked into /tmp/site, every file checked against the wheel's
# RECORD; then WARP_ARGS for the backend benchmark (default: c on every core and warp at two
# batches, both levels, side by side on this host, into the json that bench.sh also fills).
# WARP_ARGS replaces the whole list: name --jax-batch with no value, or an MJX row at batch 2
# runs too.
source experiments/device/setup.sh
W=/tmp/warp-parts
if [ ! -d /tmp/site/warp ]; then
  [ -f $W/parts ] || { echo "no part list: carry .warpa (with .whl on a fresh machine)"; exit 0; }
  for p in $(cat $W/parts); do
    [ -f $W/$p ] || { echo "part $p not here yet: carry .${p} next"; exit 0; }; done
  (cd $W && cat $(cat parts)) > /tmp/warp.tar.xz
  echo "$(cat $W/sha256)  /tmp/warp.tar.xz" | sha256sum -c || exit 4
  python3 -c "import tarfile; tarfile.open('/tmp/warp.tar.xz').extractall('/tmp/site')" || exit 5
  python3 - <<'PY' || exit 5
import base64, csv, glob, hashlib, os
record = glob.glob("/tmp/site/warp_lang-1.18.0.dist-info/RECORD")[0]
bad = 0
for path, digest, _ in csv.reader(open(record)):
    if digest.startswith("sha256="):
        h = hashlib.sha256(open(os.path.join("/tmp/site", path), "rb").read()).digest()
        bad += base64.urlsafe_b64encode(h).rstrip(b"=").decode() != digest[7:]
print("warp files against the wheel's RECORD:", "all equal" if not bad else f"{bad} differ")
raise SystemExit(bad > 0)
PY
fi
python -c "import warp; warp.init(); print('warp', warp.__version__, 'CUDA devices', warp.get_cuda_device_count())" || exit 6
[ -f /tmp/bench.json ] || echo '{"rows": []}' > /tmp/bench.json
# Beside a background MJX-JAX process (bench.sh JAX_BG) Warp's graphs need the memory that JAX
# would preallocate.
pgrep -f "bench_backends.py --c" > /dev/null && export XLA_PYTHON_CLIENT_PREALLOCATE=false
timeout ${WARP_S:-500} python experiments/bench_backends.py \
  ${WARP_ARGS:---levels moderate severe --c 0:1024 --jax-batch --warp-batch 256 1024 --reps 1} \
  --json /tmp/bench.json --merge /tmp/bench_jax.json 2>&1 | tee -a /tmp/warp.log
cp /tmp/bench.json $OUT/bench_backends_gpu.json; cp /tmp/warp.log $OUT/bench_backends_warp_gpu.log

#!/usr/bin/env bash
# Makes the carried parts of warp-lang 1.18.0 for warp.sh (the GPU image has no warp and a call
# carries at most 64 MiB): the wheel (149 MB) unzipped and packed as a reproducible xz tarball
# (about 101 MB; its entries are the wheel's top folders, so unpacking leaves /tmp/site's own
# mode and mtime alone), cut into .warpa (11 MB, carried with the 31 MB of .whl), .warpb
# (45 MB) and .warpc (the rest, 45 MB), one a call beside the checkout's files (about 18 MB:
# the call's 64 MiB hold all of it), each a `part` file; .warpa also holds the tarball's
# sha256, which warp.sh checks before unpacking.
# Usage, from the project root, with the wheel downloaded (pip download warp-lang==1.18.0 for
# Python 3.12, manylinux_2_28_x86_64): experiments/device/warp_parts.sh WHEEL [A_BYTES B_BYTES]
set -euo pipefail
wheel=$(realpath "$1"); a=${2:-11000000}; b=${3:-45000000}
cd "$(git rev-parse --show-toplevel)"
for d in .warpa .warpb .warpc; do
  grep -qx "/$d/" .git/info/exclude 2>/dev/null || echo "/$d/" >> .git/info/exclude; done
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
python3 -c "import sys, zipfile; zipfile.ZipFile(sys.argv[1]).extractall(sys.argv[2])" "$wheel" "$tmp/x"
tar --sort=name --mtime=@0 --owner=0 --group=0 --numeric-owner -cf - -C "$tmp/x" \
  $(ls "$tmp/x") \
  | xz -9 -T2 > "$tmp/warp.tar.xz"
rm -rf .warpa .warpb .warpc; mkdir .warpa .warpb .warpc
python3 - "$tmp/warp.tar.xz" "$a" "$b" <<'PY'
import sys
data = open(sys.argv[1], "rb").read()
a, b = int(sys.argv[2]), int(sys.argv[3])
for name, piece in ((".warpa", data[:a]), (".warpb", data[a:a + b]), (".warpc", data[a + b:])):
    open(f"{name}/part", "wb").write(piece)
PY
(cd "$tmp" && sha256sum warp.tar.xz | cut -d' ' -f1) > .warpa/sha256
ls -l .warpa/part .warpb/part .warpc/part; echo "sha256 $(cat .warpa/sha256)"

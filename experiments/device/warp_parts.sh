#!/usr/bin/env bash
# Makes the carried parts of warp-lang 1.18.0 for warp.sh (the GPU image has no warp and a call
# carries at most 64 MiB with the checkout's files, 21 MB in session 50 and growing): the wheel
# (149 MB) unzipped and packed as a reproducible xz tarball (about 101 MB; its entries are the
# wheel's top folders, so unpacking leaves /tmp/site's own mode and mtime alone), cut into .warpa
# (A_BYTES, default 10 MB, carried with the 31 MB of .whl) and then .warpb, .warpc, ... of at
# most PART_BYTES each (default 38 MB: four parts in all), one a call, each a `part` file.
# .warpa also holds the tarball's sha256, which warp.sh checks before unpacking, and `parts`,
# the parts' names in order.
# Usage, from the project root, with the wheel downloaded (pip download warp-lang==1.18.0 for
# Python 3.12, manylinux_2_28_x86_64): experiments/device/warp_parts.sh WHEEL [A_BYTES PART_BYTES]
set -euo pipefail
wheel=$(realpath "$1"); a=${2:-10000000}; b=${3:-38000000}
cd "$(git rev-parse --show-toplevel)"
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
python3 -c "import sys, zipfile; zipfile.ZipFile(sys.argv[1]).extractall(sys.argv[2])" "$wheel" "$tmp/x"
tar --sort=name --mtime=@0 --owner=0 --group=0 --numeric-owner -cf - -C "$tmp/x" \
  $(ls "$tmp/x") \
  | xz -9 -T2 > "$tmp/warp.tar.xz"
rm -rf .warp?
python3 - "$tmp/warp.tar.xz" "$a" "$b" <<'PY'
import os, string, sys
data = open(sys.argv[1], "rb").read()
a, b = int(sys.argv[2]), int(sys.argv[3])
pieces = [data[:a]] + [data[i:i + b] for i in range(a, len(data), b)]
names = [f"warp{letter}" for letter in string.ascii_lowercase[:len(pieces)]]
for name, piece in zip(names, pieces):
    os.makedirs(f".{name}")
    open(f".{name}/part", "wb").write(piece)
open(".warpa/parts", "w").write(" ".join(names) + "\n")
PY
for d in .warp?; do
  grep -qx "/$d/" .git/info/exclude 2>/dev/null || echo "/$d/" >> .git/info/exclude; done
(cd "$tmp" && sha256sum warp.tar.xz | cut -d' ' -f1) > .warpa/sha256
ls -l .warp?/part; echo "parts: $(cat .warpa/parts); sha256 $(cat .warpa/sha256)"

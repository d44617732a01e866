#!/usr/bin/env bash
# Repack what stage_device.sh staged so that the GPU machine needs two `device` calls instead of four.
# The warp-lang wheel is a zip (deflate): 149 MB, of which warp.so is 115 MB. Unpacked and recompressed
# with xz -9 (its examples/ and tests/ left out) it is ~100 MB, so with the small wheels (~13 MB), the
# kernel cache (~12 MB) and the tree slimmed by `slim_tree.sh hide` (~1.5 MB) it fits in two calls.
# Run from the repository root after stage_device.sh (~4 min on the 2-core CPU machine, xz):
#
#   bash benchmarks/pack_device.sh
#
# It writes (git-ignored) .device-wheels/x1 (the first part of warp.tar.xz) and .device-wheels/x2 (the
# rest, the small wheels and install_xz.sh, which checks the archive's sha256, unpacks it into /tmp/site
# and installs the wheels there with pip --no-deps), and prints the two calls:
#   carry [".device-wheels/x1"]:                mkdir -p /tmp/dw && cp .device-wheels/x1/* /tmp/dw/
#   carry [".device-wheels/x2", ".warp-cache"]: test -d /tmp/dw && cp .device-wheels/x2/* /tmp/dw/ &&
#                                               bash /tmp/dw/install_xz.sh && <work>
# The parts are sized to the tree as it is when this script runs: run it after `slim_tree.sh hide`.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
MiB=1048576 cap=$((63 * MiB))  # what one call may carry (64 MiB), less a margin
d=.device-wheels
n=$(ls -d "$d"/p* 2>/dev/null | wc -l)
[ "$n" -ge 2 ] && [ -f "$d/p$n/install.sh" ] || { echo "run benchmarks/stage_device.sh first" >&2; exit 1; }
[ -d .warp-cache ] || { echo "no .warp-cache: run benchmarks/stage_device.sh (KEEP_CACHE=1 keeps one)" >&2; exit 1; }
tree=$(git ls-files -z | du -cb --files0-from=- | tail -1 | cut -f1)
find .warp-cache -name "*.cu" -delete  # Warp loads a cached module from its .cubin and .meta alone
cache=$(du -sb .warp-cache | cut -f1)
whl=$(basename "$(ls "$d"/p1/warp_lang-*.whl.part.*)" | sed 's/\.part\..*//')
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
cat "$d"/p*/"$whl".part.* > "$tmp/$whl"
grep -q "$(sha256sum "$tmp/$whl" | cut -d' ' -f1)" "$d/p$n/install.sh"  # the wheel stage_device.sh checked
mkdir "$tmp/site" && (cd "$tmp/site" && python3 -m zipfile -e "../$whl" . && rm -rf warp/examples warp/tests)
tar -C "$tmp/site" -cf - . | xz -9 -T0 > "$tmp/warp.tar.xz"
sum=$(sha256sum "$tmp/warp.tar.xz" | cut -d' ' -f1)
rm -rf "$d/x1" "$d/x2" && mkdir -p "$d/x1" "$d/x2"
first=$((cap - tree))
head -c "$first" "$tmp/warp.tar.xz" > "$d/x1/warp.tar.xz.part.0"
tail -c +"$((first + 1))" "$tmp/warp.tar.xz" > "$d/x2/warp.tar.xz.part.1"
find "$d/p$n" -name "*.whl" -exec cp {} "$d/x2/" \;
cat > "$d/x2/install_xz.sh" <<EOF
#!/usr/bin/env bash
# Written by benchmarks/pack_device.sh: reassemble warp.tar.xz, unpack it into /tmp/site, install the wheels.
set -euo pipefail
cd /tmp/dw
cat warp.tar.xz.part.0 warp.tar.xz.part.1 > warp.tar.xz
echo "$sum  warp.tar.xz" | sha256sum -c -
mkdir -p /tmp/site
python3 -c "import sys, tarfile; tarfile.open('warp.tar.xz', 'r:xz').extractall('/tmp/site')"
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site ./*.whl
python3 -c "import sys; sys.path.insert(0, '/tmp/site'); import warp, newton, torchrl, tensordict; print('staged:', warp.__version__, newton.__version__, torchrl.__version__, tensordict.__version__)"
EOF
chmod +x "$d/x2/install_xz.sh"
x2=$(( $(du -sb "$d/x2" | cut -f1) + cache + tree ))
echo "archive $(du -b "$tmp/warp.tar.xz" | cut -f1) B; call 1 carries $((tree + first)) B, call 2 $x2 B (cap $cap)"
[ "$x2" -le "$cap" ] || { echo "call 2 is too large: slim the tree (slim_tree.sh hide) or the cache" >&2; exit 1; }
echo 'call 1: carry [".device-wheels/x1"]: mkdir -p /tmp/dw && cp .device-wheels/x1/* /tmp/dw/'
echo 'call 2: carry [".device-wheels/x2", ".warp-cache"]: test -d /tmp/dw && cp .device-wheels/x2/* /tmp/dw/ && bash /tmp/dw/install_xz.sh && <work>'
echo 'every call that runs code: export PYTHONPATH=/tmp/site:$PWD WARP_CACHE_PATH=$PWD/.warp-cache PYTHONUNBUFFERED=1'

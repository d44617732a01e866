#!/usr/bin/env bash
# Prepare everything the GPU machine needs, in folders that consecutive `device` calls can each carry
# beside this working tree (a call carries 64 MiB in all, the tracked tree included). Run from the
# repository root with the venv active:
#
#   bash benchmarks/stage_device.sh        # ~15-20 min on the 2-core CPU machine (wheels 1 min, the rest cubins)
#   KEEP_CACHE=1 bash benchmarks/stage_device.sh   # keeps an existing .warp-cache compiled at this code
#
# It writes (git-ignored, so they do NOT survive into a later session's fresh checkout):
#   .device-wheels/p1..pN  the warp-lang wheel in N parts sized to fit beside the tree (checked by its
#                          sha256 on the device); the small wheels, newton and install.sh in pN;
#   .warp-cache            the fused Ant and Humanoid kernels, the level solver's module and the generated
#                          level kernels (fused_levels) compiled for sm_90 (cubins only; no NVRTC wait on
#                          the device).
# Then N calls back to back (the machine is released after 30 s idle; if a call says the machine was
# taken back, start again from call 1). It prints them; the first is
#   carry [".device-wheels/p1"]:  mkdir -p /tmp/dw && cp .device-wheels/p1/* /tmp/dw/
# the middle ones `test -d /tmp/dw && cp .device-wheels/pK/* /tmp/dw/` (the test fails at once on a fresh
# machine, i.e. after a take-back), the last, carrying pN: `test -d /tmp/dw && cp .device-wheels/pN/*
# /tmp/dw/ && bash /tmp/dw/install.sh && <work>`, with, in every call that runs code:
#   export PYTHONPATH=/tmp/site:$PWD WARP_CACHE_PATH=$PWD/.warp-cache PYTHONUNBUFFERED=1
# .warp-cache goes with the call of the smallest part if it fits there, else in a call of its own after
# the last part (the tracked tree grows over the sessions: session 15's no longer fitted beside p1 and the cache).
# To send fewer calls, `bash benchmarks/slim_tree.sh hide` before the device calls (docs/data and docs/figures
# out of the index; `slim_tree.sh restore` before any commit): the ~1.5 MB tree then takes two parts per call. The parts
# are sized to the tree as it is when this script runs: stage with the full tree, so that they also fit
# after `restore`. Fewer still: `bash benchmarks/pack_device.sh` after `hide` repacks the wheel as xz, so
# that everything, the cache included, travels in two calls (.device-wheels/x1, x2; see its header).
# Anything a later session needs (checkpoints to resume, policies to evaluate) must come back through
# $OUT and be committed: see docs/benchmarks.md, *Owed measurements*.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
"${PYTHON:-python}" -c "import warp, torchrl_shac" 2>/dev/null || {
  echo "stage_device.sh compiles the kernels with this repository's package: activate its venv first" \
       "(python -m venv .venv && . .venv/bin/activate && pip install torch==2.13.0 && pip install -e .)" >&2
  exit 1
}
MiB=1048576
tree=$(git ls-files -z | du -cb --files0-from=- | tail -1 | cut -f1)
part_mib=${PART_MIB:-$(( (62 * MiB - tree - 7 * MiB) / MiB ))}  # room for .warp-cache (~6 MiB) in one call
[ "$part_mib" -ge 8 ] || { echo "the tracked tree ($((tree / MiB)) MiB) leaves no room for the wheels" >&2; exit 1; }
bash ../shared/tools/stage-device-wheels.sh
cd .device-wheels
whl=$(basename "$(ls p1/warp_lang-*.whl.part.00)" .part.00)
cat p1/"$whl".part.* p2/"$whl".part.* p3/"$whl".part.* > "$whl"
grep -q "$(sha256sum "$whl" | cut -d' ' -f1)" p3/install.sh  # the wheel that install.sh checks
mkdir -p small && mv p2/*.whl p3/newton-*.whl p3/install.sh small/
rm -rf p1 p2 p3
split -b "${part_mib}M" -d "$whl" "$whl.part." && rm "$whl"
n=0; for part in "$whl".part.*; do n=$((n + 1)); mkdir -p "p$n"; mv "$part" "p$n/"; done
mv small/* "p$n/" && rmdir small
cd ..
if [ "${KEEP_CACHE:-0}" = 1 ] && [ -d .warp-cache ]; then  # a cache compiled at this code (~15 min of NVRTC saved)
  echo "keeping .warp-cache (KEEP_CACHE=1)"
else
  rm -rf .warp-cache  # only the current kernels: the call of the smallest part carries it
  "${PYTHON:-python}" benchmarks/precompile_cuda.py --envs ant humanoid --levels --fused-levels --arch 90 --cache .warp-cache
fi
find .warp-cache -name "*.cu" -delete  # Warp loads a cached module from its .cubin and .meta alone
echo "tree $((tree / MiB)) MiB; parts of $part_mib MiB:"; du -sh .device-wheels/p* .warp-cache
# the cache goes with the smallest part (pN holds the wheel's rest and the small wheels, ~13 MiB)
c=1; for k in $(seq 1 "$n"); do
  [ "$(du -sb ".device-wheels/p$k" | cut -f1)" -lt "$(du -sb ".device-wheels/p$c" | cut -f1)" ] && c=$k
done
need=$(( tree + $(du -sb ".device-wheels/p$c" | cut -f1) + $(du -sb .warp-cache | cut -f1) ))
if [ "$need" -gt $((62 * MiB)) ]; then  # too large beside any part: the cache gets a call of its own, last
  [ $(( tree + $(du -sb .warp-cache | cut -f1) )) -le $((62 * MiB)) ] || { echo ".warp-cache is too large" >&2; exit 1; }
  c=0
fi
for k in $(seq 1 "$n"); do
  carry="\".device-wheels/p$k\""; [ "$k" = "$c" ] && carry="$carry, \".warp-cache\""
  if [ "$k" = 1 ]; then cmd="mkdir -p /tmp/dw && cp .device-wheels/p1/* /tmp/dw/"
  else cmd="test -d /tmp/dw && cp .device-wheels/p$k/* /tmp/dw/"; fi
  [ "$k" = "$n" ] && cmd="$cmd && bash /tmp/dw/install.sh" && [ "$c" != 0 ] && cmd="$cmd && <work>"
  echo "call $k: carry [$carry]: $cmd"
done
if [ "$c" = 0 ]; then echo "call $((n + 1)): carry [\".warp-cache\"]: <work> (the cache does not fit beside a part)"; fi
echo "every call that runs code: export PYTHONPATH=/tmp/site:\$PWD WARP_CACHE_PATH=\$PWD/.warp-cache PYTHONUNBUFFERED=1"

#!/usr/bin/env bash
# Shrink what a `device` call sends while staging: `hide` takes docs/data (the committed run data,
# ~28 MB of the ~34 MB tracked tree) and docs/figures (~4 MB) out of the index and ignores them in
# .git/info/exclude, so the tree that travels is ~1.5 MB: two wheel parts fit in one call (session 25:
# p1+p2+the 8 MB cache subset, p3+p4, p5+p6, then p7 with the work), and pack_device.sh's two calls
# fit. `restore` puts them back. The files never leave the disk; only the index changes. Never commit
# between `hide` and `restore` (the commit would delete them): `hide` refuses to run twice, and
# `status` says which state the checkout is in. The GPU tests and benchmarks read neither folder.
#
#   bash benchmarks/slim_tree.sh hide|restore|status
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
ex=.git/info/exclude paths=(docs/data docs/figures)
hidden() { grep -qxF "/${paths[0]}/" "$ex" 2>/dev/null; }
case "${1:?usage: slim_tree.sh hide|restore|status}" in
  hide)
    hidden && { echo "${paths[*]} are already hidden: run 'restore' first" >&2; exit 1; }
    git diff --quiet HEAD -- "${paths[@]}" || { echo "${paths[*]} have uncommitted changes: commit them first" >&2; exit 1; }
    for p in "${paths[@]}"; do git rm --cached -r -q "$p" && echo "/$p/" >> "$ex"; done
    echo "hidden; tracked tree now $(git ls-files -z | du -cb --files0-from=- | tail -1 | cut -f1) bytes" ;;
  restore)
    for p in "${paths[@]}"; do git reset -q -- "$p" && sed -i "\#^/${p}/\$#d" "$ex"; done
    echo "restored" ;;
  status)
    if hidden; then echo "hidden (restore before committing)"; else echo "normal"; fi ;;
  *) echo "usage: slim_tree.sh hide|restore|status" >&2; exit 2 ;;
esac

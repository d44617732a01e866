#!/usr/bin/env bash
# Shrink what a `device` call sends while staging: `hide` takes docs/data (the committed run data,
# ~28 MB of the ~34 MB tracked tree) out of the index and ignores it in .git/info/exclude, so the tree
# that travels is ~6 MB and two wheel parts fit in one call (session 25: p1+p2+the 8 MB cache subset,
# p3+p4, p5+p6, then p7 with the work); `restore` puts it back. The files never leave the disk; only
# the index changes. Never commit between `hide` and `restore` (the commit would delete docs/data):
# `hide` refuses to run twice, and `status` says which state the checkout is in.
#
#   bash benchmarks/slim_tree.sh hide|restore|status
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
ex=.git/info/exclude line=/docs/data/
hidden() { grep -qxF "$line" "$ex" 2>/dev/null; }
case "${1:?usage: slim_tree.sh hide|restore|status}" in
  hide)
    hidden && { echo "docs/data is already hidden: run 'restore' first" >&2; exit 1; }
    git diff --quiet HEAD -- docs/data || { echo "docs/data has uncommitted changes: commit them first" >&2; exit 1; }
    git rm --cached -r -q docs/data && echo "$line" >> "$ex"
    echo "hidden; tracked tree now $(git ls-files -z | du -cb --files0-from=- | tail -1 | cut -f1) bytes" ;;
  restore)
    git reset -q -- docs/data && sed -i "\#^${line}\$#d" "$ex" && echo "restored" ;;
  status)
    if hidden; then echo "hidden (restore before committing)"; else echo "normal"; fi ;;
  *) echo "usage: slim_tree.sh hide|restore|status" >&2; exit 2 ;;
esac

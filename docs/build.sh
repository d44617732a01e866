#!/usr/bin/env bash
# Build the documentation site (warnings are errors) and run every code example of its pages.
#   pip install -e ".[docs]"   (with -c <(echo torch==X) to keep your torch build)
#   bash docs/build.sh         -> docs/_build/html/index.html
# TORCHRL_SHAC_DOCS_SLOW=1 also runs the slow examples (a tiny Ant training run).
set -euo pipefail
cd "$(dirname "$0")/.."
python -m sphinx -W --keep-going -b html -d docs/_build/doctrees docs docs/_build/html
python -m sphinx -W --keep-going -b doctest -d docs/_build/doctrees docs docs/_build/doctest

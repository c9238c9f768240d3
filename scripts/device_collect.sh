#!/usr/bin/env bash
# After a `scripts/device_run.sh` command: keep its state for the next command in
# .device_state/<name>/ (tracked by git, so it travels with the tree and, once committed
# before the session ends, outlives this checkout), merge its finished runs into
# registry/results.db, drop the merged runs' files from the state, and rebuild reports/ and
# registry/baselines/paper.json from it.
#   bash scripts/device_collect.sh <files_at of the device reply>
set -euo pipefail
cd "$(dirname "$0")/.."
FILES=${1:?the folder the device reply names as files_at}
TASRP=${TASRP:-.venv/bin/tasrp}
PYTHON=${PYTHON:-.venv/bin/python}
# The device call went from the light view; merging and reporting need the whole tree.
"$PYTHON" scripts/device_tree.py full
# A state comes whole (state-<name>.tar.gz) or, when larger than one returned file may be,
# in parts (state-<name>.tar.gz.part00, ...; scripts/device_state.py joins them).
shopt -s nullglob
for first in "$FILES"/state-*.tar.gz "$FILES"/state-*.tar.gz.part00; do
  archive=${first%.part00}
  name=$(basename "$archive" .tar.gz); name=${name#state-}
  "$PYTHON" scripts/device_state.py join "$archive" ".device_state/$name/state.tar.gz"
  work=$(mktemp -d)
  "$PYTHON" scripts/device_state.py unpack ".device_state/$name/state.tar.gz" "$work"
  "$TASRP" db merge "$work/tasrp.db" --into registry/results.db \
    --source-checkpoints "$work/checkpoints" --artifacts registry/artifacts
  rm -rf "$work"
  # The merged runs' files are in registry/artifacts now: the next slice need not carry them.
  "$PYTHON" scripts/device_state.py prune ".device_state/$name/state.tar.gz" registry/results.db
done
# The next slice carries the wheels and the light view of the tree (the states among it).
"$PYTHON" scripts/device_tree.py size
# The committed reports and paper baseline follow the merged database (tests/test_registry.py
# checks both): every paper grid with a done run is reported and gated (`runs list` prints
# nothing for a grid the database does not know yet).
grids=()
for grid in paper-main paper-noise paper-ablation; do
  if "$TASRP" runs list --db registry/results.db -e "$grid" --status done --json 2>/dev/null \
      | "$PYTHON" -c 'import json, sys; text = sys.stdin.read(); sys.exit(0 if text.strip() and json.loads(text) else 1)'; then
    grids+=(-e "$grid")
  fi
done
if (( ${#grids[@]} )); then
  "$TASRP" report --all --db registry/results.db "${grids[@]}" --out reports
  "$TASRP" check registry/baselines/paper.json --db registry/results.db "${grids[@]}" --update
fi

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
# The card's compiled programs go with the next slice (ignored by git, carried).
"$PYTHON" scripts/device_cache.py keep "$FILES" .device_cache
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
# The next slice carries the wheels, the compile caches and the light view of the tree (the
# states among it); a cache that would overflow the carry is dropped.
"$PYTHON" scripts/device_tree.py fit
# A paper grid that registry/results.db holds under an older spec than its file (paper-main,
# queued on 2026-12-15 before the fidelity pass) is queued again from the file once a grid of
# its file's spec has a done run: its old runs leave the grid (they stay as runs of their own
# config hash), so that no table or baseline mixes runs of the two settings.
PAPER_GRIDS=(experiments/paper-main.yaml experiments/paper-noise.yaml experiments/paper-ablation.yaml)
paper_grids() {  # stale | done: scripts/registry_grids.py's lines (a failure stops the collect)
  "$PYTHON" scripts/registry_grids.py "$1" registry/results.db "${PAPER_GRIDS[@]}"
}
stale=$(paper_grids stale)
if [ -n "$stale" ] && [ -n "$(paper_grids done)" ]; then
  while read -r grid; do
    "$TASRP" run "$grid" --queue-only --db registry/results.db
  done <<< "$stale"
fi
done_grids=$(paper_grids done)
# The committed reports and paper baseline follow the merged database (tests/test_registry.py
# checks both): every paper grid of its file's spec with a done run is reported and gated
# (while none has one, the reports of the older spec stay).
grids=()
for grid in $done_grids; do
  grids+=(-e "$grid")
done
if (( ${#grids[@]} )); then
  "$TASRP" report --all --db registry/results.db "${grids[@]}" --out reports
  "$TASRP" check registry/baselines/paper.json --db registry/results.db "${grids[@]}" --update
fi

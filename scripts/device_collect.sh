#!/usr/bin/env bash
# After a `scripts/device_run.sh` command: keep its state for the next command (carried as
# .device_state, ignored by git) and merge its finished runs into registry/results.db.
#   bash scripts/device_collect.sh <files_at of the device reply>
set -euo pipefail
cd "$(dirname "$0")/.."
FILES=${1:?the folder the device reply names as files_at}
TASRP=${TASRP:-.venv/bin/tasrp}
PYTHON=${PYTHON:-.venv/bin/python}
for archive in "$FILES"/state-*.tar.gz; do
  name=$(basename "$archive" .tar.gz); name=${name#state-}
  mkdir -p ".device_state/$name"
  cp "$archive" ".device_state/$name/state.tar.gz"
  work=$(mktemp -d)
  "$PYTHON" scripts/device_state.py unpack "$archive" "$work"
  "$TASRP" db merge "$work/tasrp.db" --into registry/results.db \
    --source-checkpoints "$work/checkpoints" --artifacts registry/artifacts
  rm -rf "$work"
done

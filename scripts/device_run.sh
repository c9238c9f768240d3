#!/usr/bin/env bash
# One device command of a grid that takes several (issue 7; docs/gpu.md "Long grids").
# Resumes from the carried state, runs the grid's workers for at most BUDGET seconds, then
# stops them (each checkpoints its run and puts it back in the queue) and packs the state
# into $OUT. Runs continue where they stopped in the next command, their envs reset (the env
# state does not travel: scripts/device_state.py).
#
#   device run, carrying .whl (the state in .device_state/ is tracked and travels with the tree):
#     TASRP_COMMIT=<sha> bash scripts/gpu.sh bash scripts/device_run.sh experiments/paper-main.yaml 380 [WORKERS [BATCH [STATE]]]
#   GRID may name several specs joined by commas (a.yaml,b.yaml): all are queued and trained
#   together (`tasrp run a.yaml b.yaml`), so a batch may hold runs of both; the first names
#   the log and the default state.
#   then here:
#     bash scripts/device_collect.sh <files_at>
#
# BUDGET leaves room, inside the 600 s command, for the wheels, an evaluation that is under
# way when the stop comes (it is not cut, unless the signal kills the compiler it waits on:
# the run then goes back to the queue; `tasrp run` is killed 150 s after the stop), and
# packing: at most about 420. (Measured on an H100, 2026-12-15: wheels, unpacking and
# packing a 30 MB state took 11 s of a 395 s command whose `tasrp run` had 384 s.)
set -uo pipefail
cd "$(dirname "$0")/.."
IFS=, read -ra GRIDS <<< "${1:?grid spec(s)}"
BUDGET=${2:?seconds}
# Workers on the one GPU (default 1). More than one share it without preallocating
# (tasrp.platform.executors.worker_environments): runs at 1,024 envs leave most of an H100 idle.
WORKERS=${3:-1}
# Runs of one batch key trained as one vmapped program per worker (`tasrp run --batch`; see
# docs/platform.md "Run batches"): default auto, as many as the GPU's free memory holds.
BATCH=${4:-auto}
NAMES=$(python3 -c "import sys, yaml; print(*(yaml.safe_load(open(p))['name'] for p in sys.argv[1:]))" "${GRIDS[@]}")
NAME=${NAMES%% *}
# The state the grid resumes from and packs into (default: the grid's name). Grids that
# share runs (paper-noise and paper-ablation hold paper-main's clean runs, by config hash)
# share one state, so a run is trained once for all of them: `... 380 1 auto paper`.
STATE_NAME=${5:-$NAME}
# Both folders can be moved for tests (tests/test_device_run.py); on the device keep the defaults.
STATE=${TASRP_DEVICE_STATE:-.device_state}/$STATE_NAME/state.tar.gz
# The same path in every command: recorded artifact paths stay valid.
WORK=${TASRP_DEVICE_WORK:-/tmp/tasrp-work}
# The work folder holds one state: it is kept when it already holds this one (an earlier
# grid of the same state in this command, whose database is newer than the carried state),
# else emptied and filled from the carried state alone, so that runs of another state are
# never packed (and merged) with this one nor an older state unpacked over a newer database.
if [ "$(cat "$WORK/state-name" 2>/dev/null)" != "$STATE_NAME" ]; then
  rm -rf "$WORK"
  mkdir -p "$WORK"
  if [ -f "$STATE" ]; then python3 scripts/device_state.py unpack "$STATE" "$WORK"; fi
  echo "$STATE_NAME" > "$WORK/state-name"
fi
# A fresh machine loads the programs an earlier command compiled on a card of this name
# (scripts/device_cache.py; gpu.sh names the card and the cache): its first chunk starts
# sooner. A bad archive costs the compile, not the slice.
CACHE=${JAX_COMPILATION_CACHE_DIR:-}
CARD=${TASRP_CARD:-}
CARRIED_CACHE=${TASRP_DEVICE_CACHE:-.device_cache}
carries_cache() { [ -n "$CACHE" ] && [ -n "$CARD" ]; }
if carries_cache; then
  python3 scripts/device_cache.py unpack --card "$CARD" "$CARRIED_CACHE" "$CACHE" \
    || echo "compile cache: the carried archive was not unpacked; this slice compiles afresh"
fi
started=$(date +%s)
# Worker logs written before this mark are an earlier command's (a warm machine keeps the
# work folder), already returned with that command's log.
touch "$WORK/slice-started"
# SIGINT makes `tasrp run` send SIGTERM to its workers and wait for their checkpoints.
# Three files come back (the device returns at most 8): the state, one log with the run
# summary, the run lists and the workers' logs, and the card's compile cache.
LOG="$OUT/log-$NAME.txt"
timeout -s INT -k 150 "$BUDGET" python3 -m tasrp.cli run "${GRIDS[@]}" --db "$WORK/tasrp.db" \
  --checkpoints "$WORK/checkpoints" --log-dir "$WORK/logs/$NAME" --workers "$WORKERS" --batch "$BATCH" --json \
  > "$LOG"
echo "tasrp run: exit $? after $(( $(date +%s) - started )) s" | tee -a "$LOG"
for name in $NAMES; do
  python3 -m tasrp.cli runs list --db "$WORK/tasrp.db" --experiment "$name" --json >> "$LOG"
done
python3 scripts/device_state.py pack "$WORK" "$OUT/state-$STATE_NAME.tar.gz"
if carries_cache; then
  python3 scripts/device_cache.py pack --card "$CARD" "$CACHE" "$OUT" | tee -a "$LOG"
fi
find "$WORK/logs/$NAME" -name '*.log' -newer "$WORK/slice-started" -exec cat {} + >> "$LOG" 2>/dev/null
tail -n 20 "$LOG"

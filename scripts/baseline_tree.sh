#!/usr/bin/env bash
# A/B timing in one device command: the tree of an earlier commit travels beside the
# working tree, so a change and its baseline run on the same card in the same call
# (the device tool's rule: timings compare only within one machine; docs/gpu.md).
#
#   here:       bash scripts/baseline_tree.sh make <commit>     # writes .baseline/ (ignored)
#   device run, carrying [".whl", ".baseline"]:
#               bash scripts/baseline_tree.sh run <command...>  # <command> in the baseline tree
#               TASRP_COMMIT=<sha> bash scripts/gpu.sh <command...>  # then in the working tree
# e.g. run python3 -m bench.batch_throughput --family tasrp:21 --name bt_before_gpu
set -euo pipefail
cd "$(dirname "$0")/.."
case "${1:-}" in
  make)
    commit=$(git rev-parse --verify "${2:?commit}^{commit}")
    rm -rf .baseline && mkdir .baseline
    git archive "$commit" tasrp bench scripts experiments pyproject.toml | tar -x -C .baseline
    echo "$commit" > .baseline/COMMIT
    echo ".baseline/ holds $commit; carry [\".whl\", \".baseline\"]"
    ;;
  run)
    shift
    [ -f .baseline/COMMIT ] || { echo "no .baseline/ (make it here first)" >&2; exit 2; }
    # The carry leaves links out: the wheels are linked on the device.
    ln -sfn ../.whl .baseline/.whl
    cd .baseline && TASRP_COMMIT=$(cat COMMIT) exec bash scripts/gpu.sh "$@"
    ;;
  *)
    echo "usage: baseline_tree.sh make <commit> | run <command...>" >&2
    exit 2
    ;;
esac

#!/usr/bin/env bash
# Train one run, or resume it if it was killed, or skip it if it finished; pinned to one core.
#
#   benchmarks/train_or_resume.sh CORE RUN_DIR [cmpo train options...]
#
# e.g. the three CMPO seeds of BENCHMARKS.md's "SAC, MBPO, AMPO and CMPO on basic":
#   for s in 0 1 2; do
#     benchmarks/train_or_resume.sh 0 runs/q-basic/cmpo-s$s --algo cmpo --env basic --seed $s \
#       --preset quick --train.no-progress
#   done
# Run from the repository root (it calls .venv/bin/cmpo); `make install` sets that up.
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "usage: $0 CORE RUN_DIR [cmpo train options...]" >&2
  exit 2
fi
core=$1 dir=$2
shift 2
if [ -f "$dir/summary.json" ]; then
  echo "$dir: finished, skipped"
elif [ -f "$dir/config.json" ]; then
  taskset -c "$core" .venv/bin/cmpo train --resume "$dir"
else
  taskset -c "$core" .venv/bin/cmpo train "$@" --out "$dir"
fi

#!/usr/bin/env bash
# Can a policy that sees nothing solve the randomized kitchen? For each task: record demonstrations in the
# random layout, precompute them with the offline preset, train state-only policies (`--levels none`, one per
# seed), and evaluate them and the expert from starts no recording used. Resumable: finished pieces are skipped.
#
#   scripts/experiments/state_only_probe.sh OUT RANGE TASK...      e.g. scripts/experiments/state_only_probe.sh probe 0.08 microwave "slide cabinet"
set -euo pipefail
[ $# -ge 3 ] || { echo "usage: $0 OUT RANGE TASK..." >&2; exit 2; }
H="$(cd "$(dirname "$0")/../.." && pwd)/.venv/bin/hodor"
OUT=$1 RANGE=$2
shift 2
DEMOS=${DEMOS:-25} STEPS=${STEPS:-2000} SEEDS=${SEEDS:-"0 1"} ROLLOUTS=${ROLLOUTS:-20}
mkdir -p "$OUT" && cd "$OUT"
for task in "$@"; do
  t=${task// /-}
  [ -d "data-$t" ] || $H sim record --task "$task" --episodes "$DEMOS" --seed 0 --layout random --layout-range "$RANGE" --out "data-$t"
  $H precompute --dataset "data-$t" --out "cache-$t.zarr" --preset offline --input-size 224  # resumes or skips
  for s in $SEEDS; do
    [ -f "run-$t-s$s/checkpoints/last/model.safetensors" ] ||
      $H train --cache "cache-$t.zarr" --out "run-$t-s$s" --levels none --steps "$STEPS" --seed "$s" --val-fraction 0 --device cpu --overwrite
    [ -f "eval-$t-s$s.json" ] || $H eval --checkpoint "run-$t-s$s" --task "$task" --episodes "$ROLLOUTS" --seed 100000 --out "eval-$t-s$s.json"
  done
  [ -f "expert-$t.json" ] ||
    $H eval --expert --task "$task" --layout random --layout-range "$RANGE" --episodes "$ROLLOUTS" --seed 100000 --out "expert-$t.json"
done

#!/usr/bin/env bash
# Does the weight average steady a policy? For one cell (a cache, a representation's --levels, a task), train
# each seed twice, with and without the EMA, keep a checkpoint every SAVE steps, evaluate every checkpoint from
# the same starts, and print each run's success per checkpoint and its checkpoint-to-checkpoint swing (the mean
# absolute change between consecutive checkpoints, as the bench report computes it). Resumable.
#
#   scripts/experiments/ema_swing.sh OUT CACHE TASK LEVELS      e.g. scripts/experiments/ema_swing.sh swing probe/cache-microwave.zarr microwave none
set -euo pipefail
[ $# -eq 4 ] || { echo "usage: $0 OUT CACHE TASK LEVELS" >&2; exit 2; }
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
H="$ROOT/.venv/bin/hodor"
OUT=$1 CACHE=$(realpath "$2") TASK=$3 LEVELS=$4
STEPS=${STEPS:-2000} SAVE=${SAVE:-400} SEEDS=${SEEDS:-"0 1 2"} ROLLOUTS=${ROLLOUTS:-20}
mkdir -p "$OUT" && cd "$OUT"
for ema in ema no-ema; do
  for s in $SEEDS; do
    run="run-$ema-s$s"
    [ -f "$run/checkpoints/step-$STEPS/model.safetensors" ] ||
      $H train --cache "$CACHE" --out "$run" --levels "$LEVELS" --steps "$STEPS" --save-every "$SAVE" --seed "$s" \
        --val-fraction 0 --device cpu --"$ema" --overwrite
    for step in $(seq "$SAVE" "$SAVE" "$STEPS"); do
      [ -f "eval-$ema-s$s-$step.json" ] ||
        $H eval --checkpoint "$run/checkpoints/step-$step" --task "$TASK" --episodes "$ROLLOUTS" --seed 100000 --out "eval-$ema-s$s-$step.json"
    done
  done
done
"$ROOT/.venv/bin/python" - "$STEPS" "$SAVE" $SEEDS <<'PY'
import json, sys
import numpy as np
steps, save, seeds = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
for ema in ("ema", "no-ema"):
    swings = []
    for s in seeds:
        rates = [json.load(open(f"eval-{ema}-s{s}-{k}.json"))["success_rate"] for k in range(save, steps + 1, save)]
        swings.append(float(np.mean(np.abs(np.diff(rates)))))
        print(f"{ema:>6} seed {s}: " + " ".join(f"{r:.2f}" for r in rates) + f"  swing {swings[-1]:.2f}")
    print(f"{ema:>6} mean swing {np.mean(swings):.3f}")
PY

"""Encoding time per frame of the two slot-feature modes (`--slot-features pooled | masked-crop`), in one run.

The same rendered kitchen frames (expert states of one task, in `ind`) go through the offline preset's encoder
once per mode, alternating modes for `--repeats` rounds so that both see the same machine load; the median
round's milliseconds per frame are reported by encoder stage (mask rendering, the whole-frame backbone pass,
parts, slot features: pooling, or the crops' backbone pass). Frames are rendered before timing.

    nice .venv/bin/python scripts/timing/slot_features.py --task "slide cabinet" --input-size 224
"""

import argparse
import json

import numpy as np


def main() -> None:
    from hodor_pre.precompute_config import SLOT_FEATURES, resolve_config
    from hodor_pre.source_types import EpisodeStart
    from hodor_pre.pipeline import EntityPlan, Pipeline
    from hodor_pre.simulators import STATE_KEY
    from hodor_bench.invariance import expert_record, expert_states
    from hodor_sim.objects import TASK_TEXT
    from hodor_sim.kitchen_replay import KitchenReplay

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="slide cabinet")
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--input-size", type=int, default=224)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    record = expert_record(args.task, 224)
    (states,) = expert_states(args.task, 1, args.frames, seed=0)  # (T, S)
    replay = KitchenReplay(record)
    renderer = replay.frames()
    images = np.stack([renderer.render(s) for s in states])  # (T, H, W, 3) uint8
    extras = [{STATE_KEY: s} for s in states]
    start = EpisodeStart(task=TASK_TEXT[args.task], active=np.ones(1, bool))
    pipelines = {
        mode: Pipeline(resolve_config("offline", {"slot_features": mode, "input_size": (args.input_size,) * 2, "device": args.device}),
                       EntityPlan([args.task], {}, "task"), replay)
        for mode in SLOT_FEATURES
    }
    rounds = {mode: [] for mode in SLOT_FEATURES}
    for _ in range(args.repeats):
        for mode, pipeline in pipelines.items():
            pipeline.timer.seconds.clear()
            with pipeline.timer("all"):
                pipeline.encoder.encode_episode(images, start, extras)
            rounds[mode].append({k: 1000 * v / len(images) for k, v in pipeline.timer.seconds.items()})
    result = {mode: sorted(r, key=lambda stages: stages["all"])[len(r) // 2] for mode, r in rounds.items()}
    print(json.dumps({"task": args.task, "frames": len(images), "input_size": args.input_size, "device": args.device,
                      "ms_per_frame": result}, indent=2))


if __name__ == "__main__":
    main()

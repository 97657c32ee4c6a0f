"""Part candidates per frame from SAM's whole-frame point grid and from the grid over the objects' boxes.

Kitchen frames: scripted-expert states of each task (in `ind`), rendered through the simulator's camera, whose
segmentation gives the objects' exact masks and so realistic boxes (the task's object, or with `--objects all`
every kitchen object). Both paths run on the same SAM embedding of each frame (`FrameSegmenter.automatic_masks`
and `part_masks`, as `SamTrackSource.part_candidates` calls them); only frames whose objects cover at most
`--max-cover` of the frame are measured. Reported per path: prompts and mask-decoder calls, which depend on the
grid and the boxes alone, not on the weights, and wall and process CPU time per frame, which do (on a shared
machine the CPU time is the steadier figure).

Only randomly initialised SAM exists offline: `--sam tiny-random` (the preset's small model) or `--sam
random-vit_b` (ViT-B's architecture: ViT-B's timings, with the automatic-mask filters off as in
timing/precompute.py, so every proposal is upsampled and scored, an upper bound). With random weights the masks
mean nothing, so the parts found are counted only with a real checkpoint (`--sam vit_b` or a path).

    nice -n 19 .venv/bin/python scripts/timing/part_prompts.py --sam tiny-random --frames 3
"""

import argparse
import json
import time

import numpy as np
import torch

RANDOM_VIT_B = "random-vit_b"


def load(name: str, device: str):
    """(SAM model, whether its weights are random)."""
    from segment_anything import sam_model_registry

    from hodor_pre.model_ids import TINY
    from hodor_pre.segmentation import load_sam

    if name == RANDOM_VIT_B:
        torch.manual_seed(0)
        return sam_model_registry["vit_b"](checkpoint=None).to(device).eval(), True
    return load_sam(name, device)[0], name == TINY


def count_decoder_calls(sam) -> list[int]:
    """Prompts per mask-decoder call, appended as they happen."""
    calls: list[int] = []
    sam.mask_decoder.register_forward_pre_hook(
        lambda module, args, kwargs: calls.append(len(kwargs["sparse_prompt_embeddings"])), with_kwargs=True
    )
    return calls


def kitchen_frames(task: str, objects: str, frames: int, size: int, seed: int):
    """(T, H, W, 3) uint8 frames of an expert episode of `task` and the objects' (T, K, H, W) bool masks."""
    from hodor_bench.invariance import expert_record, expert_states
    from hodor_sim.kitchen_replay import KitchenReplay

    replay = KitchenReplay(expert_record(task, size))
    (states,) = expert_states(task, 1, frames, seed=seed)  # (T, S)
    renderer = replay.frames()
    masker = replay.masks(replay.all_objects() if objects == "all" else [task])
    images = np.stack([renderer.render(s) for s in states])
    masks = np.stack([masker.render(s)[0] for s in states])
    return images, masks


def parts_found(whole: torch.Tensor, inside: torch.Tensor, masks: torch.Tensor, valid: torch.Tensor) -> tuple[int, int]:
    """(parts the whole-frame candidates give, how many of them the grid over the boxes finds at IoU > 0.9)."""
    from hodor_pre.parts import assign_parts
    from hodor_pre.stage_configs import PartRules

    a, b = (assign_parts(masks, valid, c, PartRules()) for c in (whole, inside))
    if not a.valid.any():
        return 0, 0
    x, y = a.masks[a.valid].flatten(1).float(), b.masks[b.valid].flatten(1).float()
    inter = x @ y.T
    iou = inter / (x.sum(1)[:, None] + y.sum(1)[None] - inter).clamp_min(1)
    return len(x), int((iou.amax(1) > 0.9).sum()) if len(y) else 0


def main() -> None:
    from hodor_pre.segmentation import FrameSegmenter
    from hodor_pre.stage_configs import AutoMaskConfig
    from hodor_sim.objects import TASK_TEXT

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sam", default="tiny-random", help=f"tiny-random, {RANDOM_VIT_B}, vit_b or a checkpoint path")
    parser.add_argument("--tasks", default=",".join(TASK_TEXT), help="comma-separated kitchen tasks")
    parser.add_argument("--objects", choices=("task", "all"), default="task", help="the task's object, or every kitchen object")
    parser.add_argument("--frames", type=int, default=3, help="frames per task, evenly spaced over its expert episode")
    parser.add_argument("--size", type=int, default=224, help="square frame size")
    parser.add_argument("--max-cover", type=float, default=0.2, help="measure frames whose objects cover at most this fraction")
    parser.add_argument("--points-per-side", type=int, default=32)
    parser.add_argument("--points-per-object", type=int, default=AutoMaskConfig.points_per_object)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    sam, random = load(args.sam, args.device)
    filters = {"pred_iou_thresh": 0.0, "stability_score_thresh": 0.0} if random else {}
    seg = FrameSegmenter(sam, AutoMaskConfig(points_per_side=args.points_per_side, points_per_object=args.points_per_object, **filters))
    calls = count_decoder_calls(sam)
    rows = []
    for task in args.tasks.split(","):
        images, object_masks = kitchen_frames(task.strip(), args.objects, args.frames, args.size, args.seed)
        for t, (image, masks) in enumerate(zip(images, torch.from_numpy(object_masks))):
            valid = masks.flatten(1).any(1)  # (K,)
            cover = float(masks.any(0).float().mean())
            if cover > args.max_cover:
                continue
            start = time.perf_counter()
            seg.select(seg.embed(image[None]), 0)
            row = {"task": task, "frame": t, "objects": int(valid.sum()), "cover": round(cover, 4),
                   "embed_s": time.perf_counter() - start}
            for path, propose in (("whole", seg.automatic_masks), ("inside", lambda: seg.part_masks(masks, valid))):
                calls.clear()
                start, cpu = time.perf_counter(), time.process_time()
                candidates, _ = propose()
                row[path] = {"prompts": sum(calls), "decoder_calls": len(calls), "candidates": len(candidates),
                             "seconds": time.perf_counter() - start, "cpu_seconds": time.process_time() - cpu}
                row[f"{path}_masks"] = candidates
            if not random:
                row["parts_whole"], row["parts_found"] = parts_found(row["whole_masks"], row["inside_masks"], masks, valid)
            del row["whole_masks"], row["inside_masks"]
            rows.append(row)
            print(json.dumps(row), flush=True)
    if not rows:
        raise SystemExit(f"no frame has its objects within --max-cover {args.max_cover}")
    mean = lambda path, key: float(np.mean([r[path][key] for r in rows]))  # noqa: E731
    summary = {
        "sam": args.sam, "weights": "random" if random else "pretrained", "device": args.device, "threads": torch.get_num_threads(),
        "frames": len(rows), "frame_size": args.size, "objects": args.objects, "cover_max": max(r["cover"] for r in rows),
        "points_per_side": args.points_per_side, "points_per_object": args.points_per_object,
        **{path: {key: mean(path, key) for key in ("prompts", "decoder_calls", "seconds", "cpu_seconds")} for path in ("whole", "inside")},
    }
    summary["prompt_ratio"] = summary["whole"]["prompts"] / summary["inside"]["prompts"]
    summary["decoder_call_ratio"] = summary["whole"]["decoder_calls"] / summary["inside"]["decoder_calls"]
    summary["time_ratio"] = summary["whole"]["seconds"] / summary["inside"]["seconds"]
    summary["cpu_time_ratio"] = summary["whole"]["cpu_seconds"] / summary["inside"]["cpu_seconds"]
    if not random:
        summary["parts_whole"] = sum(r["parts_whole"] for r in rows)
        summary["parts_found"] = sum(r["parts_found"] for r in rows)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()

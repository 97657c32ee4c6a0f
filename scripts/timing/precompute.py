"""Time per frame of each precompute stage with full-size, randomly initialised models.

DINOv2 ViT-B/14, SAM ViT-B and Grounding DINO tiny are built from their default configurations (no weights
exist offline) and run through the same adapters and encoder as `hodor precompute`. Random weights make
the *timings* representative, not the outputs. SAM's automatic-mask filters are switched off so that every
proposal is upsampled and scored, an upper bound on the part-discovery cost (real weights filter many
proposals out before upsampling).

    .venv/bin/python scripts/timing/precompute.py --frames 4 --device cpu
"""

import argparse
import json
import time

import numpy as np
import torch


def build_pipeline(device: str, points_per_side: int, points_per_object: int, batch_size: int):
    from segment_anything import sam_model_registry
    from transformers import Dinov2Config, Dinov2Model, GroundingDinoConfig, GroundingDinoForObjectDetection, GroundingDinoImageProcessor, GroundingDinoProcessor

    from hodor_pre.backbone import Dinov2Backbone
    from hodor_pre.detection import GroundingDinoDetector, char_wordpiece_tokenizer
    from hodor_pre.encoder import SlotTreeEncoder
    from hodor_pre.models import Provenance
    from hodor_pre.segmentation import FrameSegmenter
    from hodor_pre.source_types import StageTimer
    from hodor_pre.sources import SamTrackSource
    from hodor_pre.stage_configs import AutoMaskConfig, PartRules
    from hodor_pre.tracking import LabelPropagationTracker

    torch.manual_seed(0)
    random = Provenance(id="random-init")
    backbone = Dinov2Backbone(Dinov2Model(Dinov2Config()), random, (224, 224), device)  # ViT-B/14 defaults
    sam = sam_model_registry["vit_b"](checkpoint=None).to(device).eval()
    # Grounding DINO tiny's configuration (Swin-T, BERT-base text encoder) with the real image processor;
    # the character-level tokenizer makes prompts longer than WordPiece would, so text cost is not understated.
    detector = GroundingDinoDetector(
        GroundingDinoForObjectDetection(GroundingDinoConfig()),
        GroundingDinoProcessor(image_processor=GroundingDinoImageProcessor(), tokenizer=char_wordpiece_tokenizer()),
        random, device, box_threshold=0.0,
    )
    timer = StageTimer()
    entities = ["red block", "blue bowl"]
    auto = AutoMaskConfig(points_per_side=points_per_side, points_per_object=points_per_object, pred_iou_thresh=0.0,
                          stability_score_thresh=0.0)
    source = SamTrackSource(FrameSegmenter(sam, auto), LabelPropagationTracker(), entities, detector, timer=timer)
    encoder = SlotTreeEncoder(backbone, source, len(entities), PartRules(), (112, 112), timer=timer)
    return encoder, timer, entities


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=4)
    parser.add_argument("--size", type=int, default=224, help="square frame size")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--points-per-side", type=int, default=32, help="the whole frame's grid, which gives the part prompts with --points-per-object 0")
    parser.add_argument("--points-per-object", type=int, default=8, help="part prompts per side of each object's box (0: the whole frame's grid)")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    from hodor_pre.source_types import EpisodeStart
    from hodor_testing.toy_dataset import draw_scene

    encoder, timer, entities = build_pipeline(args.device, args.points_per_side, args.points_per_object, args.batch_size)
    frames = np.stack([
        draw_scene(args.size, np.array([0.3 + 0.4 * t / max(1, args.frames - 1), 0.4]), np.array([0.7, 0.7]), (220, 40, 40), 1.0)
        for t in range(args.frames)
    ])
    episode = EpisodeStart(task="put the red block in the blue bowl", active=np.ones(len(entities), bool))
    start = time.perf_counter()
    encoder.encode_episode(frames, episode, batch_size=args.batch_size)
    wall = time.perf_counter() - start
    stages = dict(timer.seconds)
    model = sum(stages.values())
    per_frame = {k: 1000 * v / args.frames for k, v in sorted(stages.items(), key=lambda kv: -kv[1])}
    report = {
        "device": args.device, "frames": args.frames, "frame_size": args.size, "points_per_side": args.points_per_side,
        "points_per_object": args.points_per_object,
        "threads": torch.get_num_threads(), "ms_per_frame": per_frame, "wall_ms_per_frame": 1000 * wall / args.frames,
        "overhead": wall / model,
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(f"{args.frames} frames of {args.size}x{args.size} on {args.device} ({report['threads']} threads), "
          + (f"SAM part prompts {args.points_per_object}x{args.points_per_object} per object box" if args.points_per_object
             else f"SAM part prompts {args.points_per_side}x{args.points_per_side} over the frame"))
    for stage, ms in per_frame.items():
        print(f"  {stage:<12} {ms:9.1f} ms/frame")
    print(f"  {'total':<12} {report['wall_ms_per_frame']:9.1f} ms/frame; overhead (wall / timed stages) {report['overhead']:.3f}")
    print("  (detect runs on the first frame only; its per-frame figure is that cost spread over the frames)")


if __name__ == "__main__":
    main()

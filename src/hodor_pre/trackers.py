"""Trackers: what carries an episode's first-frame object masks through its later frames.

`Tracker` is the interface the object source drives (sources.py): `reset(frame, masks, valid)` on an episode's
first frame, `step(frame)` on every later one, in order, and `correct(masks, valid)` when re-detection hands
back corrected masks for the frame just stepped. Masks are (K, H, W) bool at image resolution, validity (K,)
bool; an object the tracker does not find on a frame is invalid there, never a made-up mask. `build_tracker`
makes the tracker a name and settings describe (`PrecomputeConfig.tracker`):

- `propagate`: label propagation over the backbone's patch features (tracking.py), no weights of its own; an
  object is invalid on the frames where it is not found and comes back when it is found again (only a correction
  drops one for good).
- `sam2`: SAM 2's video predictor (transformers' `Sam2VideoModel`, streamed one frame at a time, as
  Grounded-SAM-2 tracks detections). The paper tracks with XMem, like SAM 2 a memory-based video object
  segmenter.

How SAM 2 is prompted, corrected and kept bounded over long episodes, and why: docs/methods/tracking.md.
"""

from __future__ import annotations

from typing import Protocol

import torch

from hodor_schemas import HodorError

from .model_ids import SAM2_BASE_PLUS, TINY
from .models import Provenance, build_tiny, hf_from_pretrained, hf_provenance
from .precompute_config import TRACKERS
from .source_types import FrameInput
from .stage_configs import TrackerConfig
from .tracking import LabelPropagationTracker


class Tracker(Protocol):
    """Carries K object masks through an episode, one frame at a time."""

    def reset(self, frame: FrameInput, masks: torch.Tensor, valid: torch.Tensor) -> None:
        """Start an episode on its first frame: masks (K, H, W) bool at the frame's resolution, valid (K,) bool."""

    def step(self, frame: FrameInput) -> tuple[torch.Tensor, torch.Tensor]:
        """The next frame's masks (K, H, W) bool and validity (K,) bool."""

    def correct(self, masks: torch.Tensor, valid: torch.Tensor) -> None:
        """Replace the tracks on the frame just stepped (or reset) with corrected masks (K, H, W) bool and validity
        (K,) bool: a valid object is tracked on from its mask, an invalid one is not on this frame. To keep a track
        the correction does not change, pass the mask `step` returned."""

    def fork(self) -> "Tracker":
        """A tracker over the same model with no track: another episode's, tracked alongside this one's."""


def build_tracker(
    name: str, device: str = "cpu", *, propagation: TrackerConfig | None = None, sam2_model: str = SAM2_BASE_PLUS,
    precision: str = "float32", seed: int = 0,
) -> tuple[Tracker, Provenance | None]:
    """The tracker `name` (`propagate` or `sam2`) and the provenance of its model (None: it has none).

    propagation: label propagation's settings (None: the defaults); sam2_model: SAM 2 video checkpoint by hub id or
    local directory, or `tiny-random`; precision: `float32` or `bfloat16`, what SAM 2 computes in; seed: of
    tiny-random weights."""
    if name == "propagate":
        return LabelPropagationTracker(propagation), None
    if name == "sam2":
        model, processor, provenance = load_sam2_video(sam2_model, device, seed)
        return Sam2Tracker(model, processor, device, precision), provenance
    raise HodorError(f"unknown tracker {name!r}: choose one of {', '.join(TRACKERS)}")


def load_sam2_video(name: str, device: str, seed: int = 0):
    """A SAM 2 video model, its processor and provenance: hub id or local directory, or `tiny-random`."""
    from transformers import AutoConfig, Sam2VideoModel, Sam2VideoProcessor

    if name == TINY:
        model, processor = _tiny_sam2_video(seed)
        provenance = Provenance(id=TINY, seed=seed)
    else:
        config = hf_from_pretrained(AutoConfig, name, "SAM 2 video model config")
        if config.model_type != "sam2_video":
            raise HodorError(
                f"`sam2_model` {name!r} is a {config.model_type} model: use a SAM 2 video checkpoint (for example {SAM2_BASE_PLUS})"
            )
        model = hf_from_pretrained(Sam2VideoModel, name, "SAM 2 video model", config=config)
        processor = hf_from_pretrained(Sam2VideoProcessor, name, "SAM 2 video processor")
        provenance = hf_provenance(name)
    return model.to(device).eval(), processor, provenance


def _tiny_sam2_video(seed: int):
    """A small random SAM 2 video model and its processor, at 64 px.

    The Hiera stages are transformers' own SAM 2 tests' (hidden size 12, stage widths 12 to 96), one block per stage
    and 64 px instead of 128 for speed. The memory parts cannot shrink as far: the video model's memory attention
    reads 64-channel memories whatever its config says, and object pointers are split into memory-width pieces, so
    the FPN width (and with it prompt encoder, mask decoder, memory attention and encoder) is 128, twice 64.
    """
    from transformers import (
        Sam2HieraDetConfig, Sam2ImageProcessor, Sam2VideoConfig, Sam2VideoMaskDecoderConfig, Sam2VideoModel,
        Sam2VideoProcessor, Sam2VideoPromptEncoderConfig, Sam2VideoVideoProcessor, Sam2VisionConfig,
    )

    size, width = 64, 128
    grids = [[size // 4, size // 4], [size // 8, size // 8], [size // 16, size // 16]]  # strides 4, 8, 16
    config = Sam2VideoConfig(
        vision_config=Sam2VisionConfig(
            backbone_config=Sam2HieraDetConfig(
                hidden_size=12, image_size=size, blocks_per_stage=[1, 1, 1, 1], embed_dim_per_stage=[12, 24, 48, 96],
            ),
            backbone_channel_list=[96, 48, 24, 12], backbone_feature_sizes=grids, fpn_hidden_size=width,
        ),
        prompt_encoder_config=Sam2VideoPromptEncoderConfig(hidden_size=width, image_size=size, patch_size=16, mask_input_channels=8),
        mask_decoder_config=Sam2VideoMaskDecoderConfig(hidden_size=width, mlp_dim=64, num_attention_heads=4, iou_head_hidden_dim=32),
        image_size=size, memory_attention_hidden_size=width, memory_attention_num_layers=1,
        memory_attention_feed_forward_hidden_size=64, memory_attention_rope_feat_sizes=grids[-1],
        memory_encoder_hidden_size=width, mask_downsampler_embed_dim=width, memory_fuser_embed_dim=width,
        memory_fuser_intermediate_dim=64,
    )
    processor = Sam2VideoProcessor(
        image_processor=Sam2ImageProcessor(size={"height": size, "width": size}, mask_size={"height": size // 4, "width": size // 4}),
        video_processor=Sam2VideoVideoProcessor(size={"height": size, "width": size}),
    )
    return build_tiny(seed, lambda: Sam2VideoModel(config)), processor


class Sam2Tracker:
    """SAM 2's video predictor as a `Tracker`: one streaming session per episode, frames pushed one at a time."""

    def __init__(self, model, processor, device: str = "cpu", precision: str = "float32"):
        """model, processor: a `Sam2VideoModel` and its `Sam2VideoProcessor` (`load_sam2_video`); precision:
        `float32` or `bfloat16` (autocast), as `PrecomputeConfig.precision`."""
        self.model = model
        self.processor = processor
        self.device = torch.device(device)
        self.precision = precision
        # The memory bank reads the last num_maskmem - 1 frames, object pointers the last
        # max_object_pointers_in_encoder - 1: outputs older than both are never read again.
        self.horizon = max(model.config.num_maskmem, model.config.max_object_pointers_in_encoder)

    def fork(self) -> "Sam2Tracker":
        return Sam2Tracker(self.model, self.processor, str(self.device), self.precision)

    def reset(self, frame: FrameInput, masks: torch.Tensor, valid: torch.Tensor) -> None:
        if masks.ndim != 3 or valid.shape != masks.shape[:1]:
            raise ValueError(f"expected masks (K, H, W) and valid (K,), got {tuple(masks.shape)}, {tuple(valid.shape)}")
        self.session = self.processor.init_video_session(inference_device=self.device, dtype=torch.float32)
        self.image_size = tuple(masks.shape[1:])  # (H, W)
        self.t = 0
        self.pixels = self._pixels(frame)
        self.masks = torch.zeros(masks.shape, dtype=torch.bool)  # what the tracker reports for frame t
        self.valid = torch.zeros(valid.shape, dtype=torch.bool)
        self.correct(masks, valid)

    def step(self, frame: FrameInput) -> tuple[torch.Tensor, torch.Tensor]:
        self.t += 1
        self.pixels = self._pixels(frame)
        if self.session.get_obj_num():
            self._run()
        else:  # nothing to track yet: keep the frame for a correction on it
            self.session.add_new_frame(self.pixels, self.t)
        self._forget()
        return self.masks.clone(), self.valid.clone()

    def correct(self, masks: torch.Tensor, valid: torch.Tensor) -> None:
        if tuple(masks.shape) != tuple(self.masks.shape) or valid.shape != self.valid.shape:
            raise ValueError(f"expected masks {tuple(self.masks.shape)} and valid {tuple(self.valid.shape)}, got {tuple(masks.shape)}")
        masks = masks.cpu() & valid.cpu()[:, None, None]
        changed = (valid.cpu() != self.valid) | (masks != self.masks).flatten(1).any(1)  # (K,)
        # An object never tracked that the correction leaves invalid has nothing to prompt.
        ids = [k for k in changed.nonzero().flatten().tolist() if valid[k] or k in self.session.obj_ids]
        if ids:
            self.processor.add_inputs_to_inference_session(self.session, frame_idx=self.t, obj_ids=ids, input_masks=list(masks[ids]))
            self._run()

    # -- helpers ------------------------------------------------------------------------------------------------

    def _pixels(self, frame: FrameInput) -> torch.Tensor:
        """(H, W, 3) uint8 -> (3, S, S) the model's input, S its image size."""
        if tuple(frame.image.shape[:2]) != self.image_size:
            raise ValueError(f"expected a {self.image_size} frame, got {tuple(frame.image.shape[:2])}")
        return self.processor(images=frame.image, device=self.device, return_tensors="pt").pixel_values[0]

    @torch.inference_mode()
    def _run(self) -> None:
        """Run SAM 2 on frame t (pushed with it) for every object of the session; the masks and validity it reports."""
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.precision == "bfloat16"):
            out = self.model(inference_session=self.session, frame_idx=self.t, frame=self.pixels)
        logits = out.pred_masks.float()  # (N, 1, h, w) at the model's mask resolution, N objects of the session
        masks = self.processor.post_process_masks([logits], original_sizes=[self.image_size])[0][:, 0].cpu()  # (N, H, W)
        present = (out.object_score_logits.float().flatten().cpu() > 0) & masks.flatten(1).any(1)  # (N,)
        ids = torch.as_tensor(out.object_ids, dtype=torch.long)
        self.masks.zero_()
        self.valid.zero_()
        self.masks[ids] = masks & present[:, None, None]
        self.valid[ids] = present

    def _forget(self) -> None:
        """Drop what the model will not read again: earlier frames' pixels (their features are computed) and
        non-conditioning outputs beyond the memory and object-pointer windows."""
        frames = self.session.processed_frames
        for t in [t for t in frames if t < self.t]:
            del frames[t]
        for outputs in self.session.output_dict_per_obj.values():
            tracked = outputs["non_cond_frame_outputs"]
            for t in [t for t in tracked if t <= self.t - self.horizon]:
                del tracked[t]

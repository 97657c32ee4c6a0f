"""SAM through segment-anything: box-prompted object masks, and automatic masks (part candidates).

One `SamPredictor` embeds each frame once; the same embedding answers the box prompts of the first frame
and the point grid of the automatic mask generator.

`FrameSegmenter.automatic_masks` is the library's `SamAutomaticMaskGenerator` for a single full-frame
crop, batched and kept on tensors: the library encodes every surviving mask to RLE and concatenates
Python lists, which costs more than the model on small images; the filters, thresholds and NMS here are
the library's own functions, applied in the same order, and a test checks the masks equal the library's.

Part candidates from a grid over the objects (`AutoMaskConfig.points_per_object`, the default), a departure
from the paper, which runs the whole-frame generator: only a mask lying more than half inside a task object
can become a part (parts.py), so the prompts are laid where such masks are, points_per_object x
points_per_object of segment-anything's grid mapped into each object's box, all objects' points through the
decoder together in batches, then the same filters and the same NMS over them all. That is K x n^2 prompts
for K objects instead of points_per_side^2 (1024 by default), whatever the objects' sizes, and a small object
gets as many points as a large one where the whole-frame grid gives it a few or none
(`scripts/timing/part_prompts.py` measures both). A mask prompted from a point outside every object's box is not
proposed, even where most of it lies inside an object; SAM's masks usually contain their prompt point, so
such a mask is one that reaches well outside its object's box. `points_per_object = 0` is the paper's
whole-frame grid (and what caches recorded before this setting meant). Proposing objects (`--objects all`)
searches the whole frame's grid on the first frame: there are no objects yet to sample inside.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hodor_schemas import HodorError
from hodor_schemas.errors import describe

from .model_ids import TINY
from .models import Provenance, build_tiny, file_sha256, hub_offline, model_dir
from .pooling import masks_to_boxes
from .stage_configs import AutoMaskConfig

# Official segment-anything checkpoints (file name, download address, MD5). Each file's name ends with the first
# six hex digits of its MD5 (sam_vit_b_01ec64: 01ec64...), the only digest the project gives; the full MD5s,
# which match those prefixes, are the ones other projects check these downloads against. A download must match
# its MD5. The provenance records the sha256 of the file loaded.
SAM_CHECKPOINTS = {
    "vit_b": ("sam_vit_b_01ec64.pth", "https://dl.fbaipublicfiles.com/segment_anything/sam_vit_b_01ec64.pth",
              "01ec64d29a2fca3f0661936605ae66f8"),
    "vit_l": ("sam_vit_l_0b3195.pth", "https://dl.fbaipublicfiles.com/segment_anything/sam_vit_l_0b3195.pth",
              "0b3195507c641ddb6910d2bb5adee89c"),
    "vit_h": ("sam_vit_h_4b8939.pth", "https://dl.fbaipublicfiles.com/segment_anything/sam_vit_h_4b8939.pth",
              "4b8939a88964f0f4ff5f5b2642c598a6"),
}

DOWNLOAD_TIMEOUT_S = 60
"""Seconds a download waits for the server (to connect, and for each read) before it fails."""


def resolve_sam_checkpoint(name: str) -> tuple[str, Path]:
    """Map `vit_b` / `vit_l` / `vit_h` or a checkpoint path to (model type, checkpoint file)."""
    if name in SAM_CHECKPOINTS:
        return name, official_checkpoint(name)
    path = Path(name)
    if not path.is_file():
        raise HodorError(f"SAM checkpoint {name!r} not found: pass vit_b, vit_l, vit_h or the path of an official checkpoint")
    for model_type in SAM_CHECKPOINTS:
        if model_type in path.name:
            return model_type, path
    raise HodorError(f"cannot tell the SAM model type of {path.name}: keep the official file name (sam_vit_b_...)")


def official_checkpoint(model_type: str) -> Path:
    """The official checkpoint in $HODOR_MODEL_DIR, downloaded there first unless HF_HUB_OFFLINE is set."""
    filename, url, md5 = SAM_CHECKPOINTS[model_type]
    path = model_dir() / filename
    if not path.exists():
        if hub_offline():
            raise HodorError(
                f"SAM checkpoint {filename} is not in $HODOR_MODEL_DIR ({path.parent}) and HF_HUB_OFFLINE forbids "
                f"downloading it: put {url} there, or pass `sam` PATH"
            )
        fetch_checkpoint(url, path, md5)
    return path


def fetch_checkpoint(url: str, path: Path, md5: str) -> None:
    """Download `url` to `path` through a temporary file beside it, renamed only once complete and of the official
    `md5`: a download that fails, is cut off or differs leaves nothing behind."""
    from http.client import HTTPException

    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # A name of its own, so that two runs downloading at once do not write into one file.
        handle, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
        os.close(handle)
        download(url, Path(tmp))
        with open(tmp, "rb") as f:
            got = hashlib.file_digest(f, "md5").hexdigest()
        if got != md5:
            raise HodorError(f"the download of {url} has MD5 {got}, not the official {md5}: try again, or fetch it and pass `sam` PATH")
        os.replace(tmp, path)
    except (OSError, HTTPException) as exc:  # unreachable, timed out, cut off, refused, or not writable
        raise HodorError(
            f"SAM checkpoint {path.name} is not in {path.parent} and cannot be downloaded here ({describe(exc)}): "
            f"fetch {url} and pass `sam` PATH (or put it in $HODOR_MODEL_DIR)"
        ) from None
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


def download(url: str, dest: Path) -> None:
    """Stream `url` into `dest` with a progress bar; a server silent for DOWNLOAD_TIMEOUT_S seconds fails it."""
    import urllib.request

    from tqdm import tqdm

    with urllib.request.urlopen(url, timeout=DOWNLOAD_TIMEOUT_S) as response, open(dest, "wb") as out:
        total = int(response.headers.get("Content-Length") or 0) or None
        with tqdm(total=total, unit="B", unit_scale=True, desc=url.rsplit("/", 1)[-1]) as bar:
            for block in iter(lambda: response.read(1 << 20), b""):
                out.write(block)
                bar.update(len(block))


def load_sam(name: str, device: str, seed: int = 0):
    """A segment-anything `Sam` model and its provenance."""
    from segment_anything import sam_model_registry
    from segment_anything.modeling import ImageEncoderViT, MaskDecoder, PromptEncoder, Sam, TwoWayTransformer

    if name == TINY:
        def build():
            # Same classes as the official models, at 256 px and width 32 instead of 1024 px and 768.
            dim, size, patch = 32, 256, 16
            return Sam(
                image_encoder=ImageEncoderViT(
                    img_size=size, patch_size=patch, embed_dim=dim, depth=2, num_heads=2, mlp_ratio=2.0,
                    out_chans=dim, qkv_bias=True, use_rel_pos=True, global_attn_indexes=(1,), window_size=4,
                ),
                prompt_encoder=PromptEncoder(
                    embed_dim=dim, image_embedding_size=(size // patch, size // patch),
                    input_image_size=(size, size), mask_in_chans=8,
                ),
                mask_decoder=MaskDecoder(
                    num_multimask_outputs=3,
                    transformer=TwoWayTransformer(depth=1, embedding_dim=dim, mlp_dim=64, num_heads=2),
                    transformer_dim=dim, iou_head_depth=2, iou_head_hidden_dim=32,
                ),
            )
        return build_tiny(seed, build).to(device).eval(), Provenance(id=TINY, seed=seed)
    model_type, path = resolve_sam_checkpoint(name)
    # segment-anything's builder calls torch.load without map_location; build empty and load here instead.
    sam = sam_model_registry[model_type](checkpoint=None)
    try:
        sam.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
    except Exception as exc:  # not a checkpoint, damaged, or another model's weights
        raise HodorError(
            f"SAM checkpoint {path} cannot be loaded as SAM {model_type} ({describe(exc)}): "
            "pass an official segment-anything checkpoint (vit_b, vit_l, vit_h) under its official file name"
        ) from None
    return sam.to(device).eval(), Provenance(id=f"sam-{model_type}", sha256=file_sha256(path))




def box_point_grid(boxes: np.ndarray, n_per_side: int) -> np.ndarray:
    """segment-anything's n x n point grid mapped into each box: boxes (K, 4) pixel x0, y0, x1, y1 -> points
    (K * n^2, 2) pixel x, y, box by box. A box spanning n x n cells of the whole frame's grid gets exactly those
    cells' points."""
    from segment_anything.utils.amg import build_point_grid

    grid = build_point_grid(n_per_side)  # (n^2, 2) in [0, 1], x then y
    corner, size = boxes[:, None, :2], boxes[:, None, 2:] - boxes[:, None, :2]  # (K, 1, 2) each
    return (corner + grid[None] * size).reshape(-1, 2)


@dataclass
class FrameEmbeddings:
    """SAM image embeddings of a batch of equally sized frames."""

    features: torch.Tensor  # (B, C, h', w')
    input_size: tuple[int, int]  # frame size after SAM's resize of the longest side
    frame_size: tuple[int, int]  # (H, W)


class FrameSegmenter:
    """SAM over frames: `embed` a batch once, then `select` a frame and ask box prompts and one automatic pass."""

    def __init__(self, sam, auto: AutoMaskConfig, precision: str = "float32"):
        """precision: `float32` or `bfloat16`, what the image encoder computes in (`PrecomputeConfig.precision`)."""
        from segment_anything import SamPredictor
        from segment_anything.utils.amg import build_point_grid

        self.predictor = SamPredictor(sam)
        self.auto = auto
        self.precision = precision
        self.point_grid = build_point_grid(auto.points_per_side)  # (P, 2) in [0, 1], x then y
        self.frame_size: tuple[int, int] = (0, 0)

    @torch.no_grad()
    def embed(self, frames: np.ndarray) -> FrameEmbeddings:
        """frames: (B, H, W, 3) uint8 RGB. SamPredictor.set_image for a whole batch in one encoder call."""
        p = self.predictor
        resized = np.stack([p.transform.apply_image(f) for f in frames])  # (B, h', w', 3)
        x = torch.as_tensor(resized, device=p.device).permute(0, 3, 1, 2).contiguous()
        with torch.autocast(p.device.type, dtype=torch.bfloat16, enabled=self.precision == "bfloat16"):
            features = p.model.image_encoder(p.model.preprocess(x))
        return FrameEmbeddings(features.float(), tuple(x.shape[-2:]), tuple(frames.shape[1:3]))

    def select(self, embeddings: FrameEmbeddings, index: int) -> None:
        """Make frame `index` of a batch the predictor's current image."""
        p = self.predictor
        p.reset_image()
        p.features = embeddings.features[index : index + 1]
        p.original_size, p.input_size = embeddings.frame_size, embeddings.input_size
        p.is_image_set = True
        self.frame_size = embeddings.frame_size

    @torch.no_grad()
    def box_masks(self, boxes: np.ndarray) -> torch.Tensor:
        """boxes: (K, 4) pixel x0, y0, x1, y1 -> (K, H, W) bool, one mask per box."""
        h, w = self.frame_size
        if len(boxes) == 0:
            return torch.zeros((0, h, w), dtype=torch.bool)
        b = torch.as_tensor(boxes, dtype=torch.float32, device=self.predictor.device)
        b = self.predictor.transform.apply_boxes_torch(b, self.frame_size)
        masks, _, _ = self.predictor.predict_torch(None, None, boxes=b, multimask_output=False)
        return masks[:, 0].cpu()

    def part_masks(self, object_masks: torch.Tensor, object_valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The automatic masks the parts of these objects are chosen from: object_masks (K, H, W) bool and
        object_valid (K,) bool -> as `automatic_masks`, its grid over the boxes of the valid, nonempty objects
        (the whole frame's with points_per_object 0)."""
        if not self.auto.points_per_object:
            return self.automatic_masks()
        h, w = self.frame_size
        present = object_valid & object_masks.flatten(1).any(1)
        boxes = masks_to_boxes(object_masks[present]) * torch.tensor([w, h, w, h])  # (k, 4) pixels
        return self.automatic_masks(boxes.numpy())

    @torch.no_grad()
    def automatic_masks(self, boxes: np.ndarray | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """All masks the point grid proposes: (N, H, W) bool and their predicted IoU (N,), in NMS order.

        boxes: None for the whole frame's grid (points_per_side), or (K, 4) pixel x0, y0, x1, y1 for
        points_per_object x points_per_object points in each box, all boxes' points batched together."""
        from segment_anything.utils.amg import batched_mask_to_box, calculate_stability_score
        from torchvision.ops.boxes import batched_nms

        h, w = self.frame_size
        cfg, predictor = self.auto, self.predictor
        points = self.point_grid * np.array([[w, h]]) if boxes is None else box_point_grid(boxes, cfg.points_per_object)
        kept_masks, kept_iou = [], []
        model = predictor.model
        for start in range(0, len(points), cfg.points_per_batch):
            batch = predictor.transform.apply_coords(points[start : start + cfg.points_per_batch], (h, w))
            coords = torch.as_tensor(batch, dtype=torch.float32, device=predictor.device)[:, None, :]  # (B, 1, 2)
            labels = torch.ones(coords.shape[:2], dtype=torch.int, device=predictor.device)  # (B, 1)
            # predict_torch's body, with the predicted-IoU filter moved before upsampling: the IoU head does
            # not depend on the upsampled masks, so the result is the same and most masks are never upsampled.
            sparse, dense = model.prompt_encoder(points=(coords, labels), boxes=None, masks=None)
            low_res, iou = model.mask_decoder(
                image_embeddings=predictor.features, image_pe=model.prompt_encoder.get_dense_pe(),
                sparse_prompt_embeddings=sparse, dense_prompt_embeddings=dense, multimask_output=True,
            )
            low_res, iou = low_res.flatten(0, 1)[:, None], iou.flatten(0, 1)  # (3B, 1, h', w'), (3B,)
            if cfg.pred_iou_thresh > 0:  # the library skips a filter whose threshold is 0
                keep = iou > cfg.pred_iou_thresh
                low_res, iou = low_res[keep], iou[keep]
            logits = model.postprocess_masks(low_res, predictor.input_size, predictor.original_size)[:, 0]  # (n, H, W)
            if cfg.stability_score_thresh > 0:
                stability = calculate_stability_score(logits, model.mask_threshold, cfg.stability_score_offset)
                keep = stability >= cfg.stability_score_thresh
                logits, iou = logits[keep], iou[keep]
            kept_masks.append((logits > model.mask_threshold).cpu())
            kept_iou.append(iou.cpu())
        if not kept_masks:  # no box to sample in
            return torch.zeros((0, h, w), dtype=torch.bool), torch.zeros(0)
        masks, iou = torch.cat(kept_masks), torch.cat(kept_iou)
        if len(masks) == 0:
            return masks, iou
        # The library drops boxes that touch a crop's edge unless that edge is the frame's; with the
        # whole frame as the only crop that filter keeps everything, so it is not repeated here.
        boxes = batched_mask_to_box(masks).float()
        keep = batched_nms(boxes, iou, torch.zeros(len(boxes)), iou_threshold=cfg.box_nms_thresh)
        return masks[keep], iou[keep]

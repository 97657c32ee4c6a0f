"""Open-vocabulary detection of the task's objects on a frame (transformers).

Grounding DINO (default `IDEA-Research/grounding-dino-tiny`) or OWLv2 (`google/owlv2-*`). Each entity is
its own query, so a detection belongs to an entity by construction rather than by matching the
detector's decoded label text back to names: Grounding DINO gets one prompt per entity (a batch of the
same frame), OWLv2 one text query per entity. For each entity the best-scoring box is kept when its
score reaches the box threshold; otherwise the entity is not found on that frame. The threshold is the
detector's own unless given: OWLv2's scores run much lower than Grounding DINO's.

Since every entity is looked for on its own, two entities can take the same object (a "bowl" query and a
"blue bowl" query both find the blue bowl). Entities therefore choose in order of their best score, and each
takes its best box that is not a duplicate of one already taken (`best_boxes`).
"""

from __future__ import annotations

import string
from dataclasses import dataclass

import numpy as np
import torch

from hodor_schemas import HodorError

from .model_ids import TINY, TINY_OWLV2
from .models import Provenance, build_tiny, hf_from_pretrained, hf_provenance

@dataclass
class Detections:
    boxes: np.ndarray  # (K, 4) pixel x0, y0, x1, y1 (zeros where not found)
    scores: np.ndarray  # (K,) score of each entity's box, or its best score where not found
    found: np.ndarray  # (K,) bool


DUPLICATE_IOU = 0.7
"""Two entities' boxes that overlap by more than this IoU are one object claimed twice."""


def best_boxes(scores: torch.Tensor, boxes: torch.Tensor, frame_size: tuple[int, int], box_scale: tuple[float, float], threshold: float) -> Detections:
    """Pick each entity's best query, one object per entity.

    scores: (K, Q) per-entity query scores in [0, 1]; boxes: (K, Q, 4) normalised cx, cy, w, h;
    box_scale: (sx, sy) pixels per normalised unit (the frame size, or the padded square for OWLv2).
    Boxes are clipped to the frame. Entities choose in order of their best score: each takes its best box
    that reaches the threshold and overlaps no box already taken by IoU > DUPLICATE_IOU, or none. `scores`
    holds the taken box's score, or the entity's best score where it found none.
    """
    from torchvision.ops import box_iou

    k = scores.shape[0]
    if k == 0 or scores.shape[1] == 0:
        return Detections(np.zeros((k, 4), np.float32), np.zeros(k, np.float32), np.zeros(k, bool))
    xyxy = _pixel_boxes(boxes, frame_size, box_scale)  # (K, Q, 4)
    usable = (scores >= threshold) & (xyxy[..., 2] > xyxy[..., 0]) & (xyxy[..., 3] > xyxy[..., 1])  # (K, Q)
    top = scores.amax(1)
    out = Detections(np.zeros((k, 4), np.float32), top.numpy().astype(np.float32), np.zeros(k, bool))
    taken = torch.zeros((0, 4), dtype=xyxy.dtype)
    for i in torch.argsort(top, descending=True, stable=True).tolist():
        free = usable[i] & (box_iou(xyxy[i], taken) <= DUPLICATE_IOU).all(1)  # (Q,)
        if free.any():
            q = torch.where(free, scores[i], -1.0).argmax()
            out.boxes[i], out.scores[i], out.found[i] = xyxy[i, q].numpy(), float(scores[i, q]), True
            taken = torch.cat([taken, xyxy[i, q][None]])
    return out


def _pixel_boxes(boxes: torch.Tensor, frame_size: tuple[int, int], box_scale: tuple[float, float]) -> torch.Tensor:
    """(..., 4) normalised cx, cy, w, h -> pixel x0, y0, x1, y1 clipped to the (h, w) frame."""
    h, w = frame_size
    sx, sy = box_scale
    cx, cy, bw, bh = boxes.unbind(-1)
    xyxy = torch.stack([(cx - bw / 2) * sx, (cy - bh / 2) * sy, (cx + bw / 2) * sx, (cy + bh / 2) * sy], -1)
    return torch.minimum(xyxy.clamp_min(0), torch.tensor([w, h, w, h], dtype=xyxy.dtype))


class Detector:
    """Common interface: `detector(frame, names) -> Detections`, one row per name."""

    DEFAULT_THRESHOLD: float
    """The box threshold when none is given."""

    def __init__(self, model, processor, provenance: Provenance, device: str, box_threshold: float | None):
        """box_threshold: minimum score of a detection (None: the detector's DEFAULT_THRESHOLD)."""
        self.model = model.to(device).eval()
        self.processor = processor
        self.provenance = provenance
        self.device = torch.device(device)
        self.box_threshold = self.DEFAULT_THRESHOLD if box_threshold is None else box_threshold

    @torch.no_grad()
    def __call__(self, frame: np.ndarray, names: list[str]) -> Detections:
        scores, boxes, scale = self._scores(frame, names)
        return best_boxes(scores.float().cpu(), boxes.float().cpu(), frame.shape[:2], scale, self.box_threshold)

    def _scores(self, frame: np.ndarray, names: list[str]) -> tuple[torch.Tensor, torch.Tensor, tuple[float, float]]:
        raise NotImplementedError


class GroundingDinoDetector(Detector):
    DEFAULT_THRESHOLD = 0.35  # Grounding DINO's demo default

    def _scores(self, frame, names):
        h, w = frame.shape[:2]
        prompts = [f"{name}." for name in names]  # Grounding DINO expects lower-case phrases ending in "."
        inputs = self.processor(images=[frame] * len(names), text=prompts, return_tensors="pt", padding=True).to(self.device)
        out = self.model(**inputs)
        # A query's score for an entity is its best logit over the entity's own tokens (not [CLS], [SEP],
        # the final "." or padding).
        tok = self.processor.tokenizer
        ids = inputs["input_ids"]
        ignore = torch.tensor(sorted(set(tok.all_special_ids) | {tok.convert_tokens_to_ids(".")}), device=ids.device)
        name_tokens = (inputs["attention_mask"].bool() & ~torch.isin(ids, ignore))[:, None, :]  # (K, 1, L)
        logits = out.logits[:, :, : ids.shape[1]].sigmoid()  # (K, Q, L)
        scores = torch.where(name_tokens, logits, 0.0).amax(-1)  # (K, Q)
        return scores, out.pred_boxes, (float(w), float(h))


class Owlv2Detector(Detector):
    # transformers' OWLv2 example and post-processing default; OWLv2's scores of real objects are often
    # under 0.35, where Grounding DINO's threshold would find nothing.
    DEFAULT_THRESHOLD = 0.1

    def _scores(self, frame, names):
        h, w = frame.shape[:2]
        inputs = self.processor(text=[names], images=[frame], return_tensors="pt", padding=True).to(self.device)
        out = self.model(**inputs)
        scores = out.logits[0].sigmoid().T  # (K, Q)
        boxes = out.pred_boxes[0][None].expand(len(names), -1, -1)  # (K, Q, 4)
        # OWLv2 pads the frame to a square at the bottom and right; its boxes are relative to that square.
        side = float(max(h, w))
        return scores, boxes, (side, side)


def char_wordpiece_tokenizer():
    """A character-level WordPiece tokenizer: every lower-case word tokenises without a downloaded vocab."""
    from transformers import BertTokenizerFast

    chars = list(string.ascii_lowercase + string.digits + ".,-'")
    vocab = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]"] + chars + [f"##{c}" for c in chars]
    return BertTokenizerFast(vocab={t: i for i, t in enumerate(vocab)}, do_lower_case=True)


def _tiny_grounding_dino(seed: int):
    from transformers import (
        BertConfig, GroundingDinoConfig, GroundingDinoForObjectDetection, GroundingDinoImageProcessor,
        GroundingDinoProcessor, SwinConfig,
    )

    tokenizer = char_wordpiece_tokenizer()
    config = GroundingDinoConfig(
        backbone_config=SwinConfig(
            embed_dim=16, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1], window_size=7,
            out_features=["stage2", "stage3", "stage4"],
        ),
        text_config=BertConfig(
            vocab_size=tokenizer.vocab_size, hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
            intermediate_size=64, max_position_embeddings=256,
        ),
        d_model=32, encoder_layers=1, decoder_layers=2, encoder_ffn_dim=64, decoder_ffn_dim=64, num_queries=20,
        encoder_attention_heads=2, decoder_attention_heads=2, encoder_n_points=2, decoder_n_points=2,
    )
    processor = GroundingDinoProcessor(
        image_processor=GroundingDinoImageProcessor(size={"shortest_edge": 224, "longest_edge": 224}), tokenizer=tokenizer
    )
    return build_tiny(seed, lambda: GroundingDinoForObjectDetection(config)), processor


def _tiny_owlv2(seed: int):
    from transformers import CLIPTokenizer, Owlv2Config, Owlv2ForObjectDetection, Owlv2ImageProcessor, Owlv2Processor
    from transformers.convert_slow_tokenizer import bytes_to_unicode

    # A byte-level BPE vocabulary with no merges: every word tokenises byte by byte.
    units = list(bytes_to_unicode().values())
    vocab = units + [f"{u}</w>" for u in units] + ["<|startoftext|>", "<|endoftext|>"]
    tokenizer = CLIPTokenizer(vocab={t: i for i, t in enumerate(vocab)}, merges=[])
    config = Owlv2Config(
        text_config=dict(
            vocab_size=len(vocab), hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2,
            max_position_embeddings=32, bos_token_id=len(vocab) - 2, eos_token_id=len(vocab) - 1, pad_token_id=len(vocab) - 1,
        ),
        vision_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2, image_size=64, patch_size=16),
        projection_dim=32,
    )
    processor = Owlv2Processor(image_processor=Owlv2ImageProcessor(size={"height": 64, "width": 64}), tokenizer=tokenizer)
    return build_tiny(seed, lambda: Owlv2ForObjectDetection(config)), processor


def load_detector(name: str, device: str, box_threshold: float | None, seed: int = 0) -> Detector:
    """A Grounding DINO or OWLv2 detector by hub id or local path, or `tiny-random` / `tiny-random-owlv2`, with
    `box_threshold` (None: the detector's own default)."""
    if name == TINY:
        model, processor = _tiny_grounding_dino(seed)
        return GroundingDinoDetector(model, processor, Provenance(id=TINY, seed=seed), device, box_threshold)
    if name == TINY_OWLV2:
        model, processor = _tiny_owlv2(seed)
        return Owlv2Detector(model, processor, Provenance(id=TINY_OWLV2, seed=seed), device, box_threshold)
    from transformers import AutoModelForZeroShotObjectDetection, AutoProcessor

    model = hf_from_pretrained(AutoModelForZeroShotObjectDetection, name, "detector")
    processor = hf_from_pretrained(AutoProcessor, name, "detector processor")
    family = {"grounding-dino": GroundingDinoDetector, "owlv2": Owlv2Detector}.get(model.config.model_type)
    if family is None:
        raise HodorError(f"detector {name!r} is a {model.config.model_type} model: use a Grounding DINO or OWLv2 checkpoint")
    return family(model, processor, hf_provenance(name), device, box_threshold)

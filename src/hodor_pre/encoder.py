"""`SlotTreeEncoder`: frames in, HODOR slot trees out, the same way offline (precompute) and online (eval).

Per frame: the backbone gives a scene feature and a patch grid; an object source gives one mask per
entity (detected and segmented on the first frame, then tracked); part candidates (SAM's automatic masks,
prompted inside the objects' boxes) are assigned to objects by the part rules; every mask is turned into a
slot by pooling the patch grid over it (or, with `slot_features = "masked-crop"`, not in the paper, by
encoding its own masked crop: crops.py) and taking its tightest box.

Online use is `reset(first_frame, task)` then `step(frame)` per frame; `encode_episode` does the same for
a whole episode with the backbone and the SAM image encoder batched over frames, so the slots agree with
the online ones up to floating-point batching effects.
"""

from __future__ import annotations

import numpy as np
import torch

from hodor_schemas import SlotTree

from .backbone import Backbone, BackboneOutput
from .crops import masked_crop_features
from .parts import assign_parts
from .pooling import masks_to_boxes, pool_masks, resize_masks
from .source_types import EpisodeStart, FrameInput, ObjectSource, StageTimer
from .stage_configs import PartRules


class SlotTreeEncoder:
    def __init__(
        self,
        backbone: Backbone,
        source: ObjectSource,
        num_objects: int,
        parts: PartRules,
        mask_size: tuple[int, int],
        store_dense: bool = False,
        timer: StageTimer | None = None,
        slot_features: str = "pooled",
        crop_size: tuple[int, int] | None = None,
        read_objects: tuple[bool, ...] | None = None,
    ):
        """slot_features: `pooled` (the paper's) or `masked-crop` (`PrecomputeConfig.slot_features`), whose
        crops the backbone sees at `crop_size` (None: its input size). read_objects: (K,) the object slots
        whose object and part features are computed (None: all); the others come out as invalid slots. Online,
        a policy that reads one object of a cache of every object so pays for that one object's crops."""
        self.backbone = backbone
        self.source = source
        self.num_objects = num_objects
        self.parts = parts
        self.mask_size = mask_size
        self.store_dense = store_dense
        self.slot_features = slot_features
        self.crop_size = crop_size
        self.read_objects = None if read_objects is None else torch.as_tensor(read_objects, dtype=torch.bool)
        # A policy that reads no object or part slot (scene-only, online) gets trees whose every object and part
        # is invalid: the source is never asked, so no detector, SAM or tracker runs for it.
        self.asks_source = self.read_objects is None or bool(self.read_objects.any())
        self.timer = timer or StageTimer()
        self._started = False

    # -- online ---------------------------------------------------------------------------------------
    def reset(self, first_frame: np.ndarray, episode: EpisodeStart, extras: dict | None = None) -> SlotTree:
        """Start an episode on its first frame (H, W, 3) uint8 and return that frame's tree."""
        (tree,) = self._encode_batch(first_frame[None], [extras or {}], episode)
        return tree

    def step(self, frame: np.ndarray, extras: dict | None = None) -> SlotTree:
        """The next frame's tree; call after `reset`."""
        (tree,) = self._encode_batch(frame[None], [extras or {}], None)
        return tree

    def fork(self, backbone: Backbone | None = None) -> "SlotTreeEncoder":
        """An encoder over the same models (backbone, detector, SAM, tracker weights) for another episode
        encoded alongside this one (`encode_lockstep`), or another camera's: its source's episode state is its own.
        backbone: this encoder's backbone at another input size (`Backbone.resized`), for a camera seen at another."""
        return SlotTreeEncoder(
            backbone or self.backbone, self.source.fork(), self.num_objects, self.parts, self.mask_size, self.store_dense, self.timer,
            self.slot_features, self.crop_size, None if self.read_objects is None else tuple(self.read_objects.tolist()),
        )

    # -- offline --------------------------------------------------------------------------------------
    def encode_episode(
        self, frames: np.ndarray, episode: EpisodeStart, extras: list[dict] | None = None, batch_size: int = 8, progress=None
    ) -> SlotTree:
        """frames: (T, H, W, 3) uint8 -> the episode's trees with a leading T; `progress(n)` after each batch."""
        extras = extras or [{} for _ in range(len(frames))]
        trees: list[SlotTree] = []
        for start in range(0, len(frames), batch_size):
            stop = min(start + batch_size, len(frames))
            trees += self._encode_batch(frames[start:stop], extras[start:stop], episode if start == 0 else None)
            if progress is not None:
                progress(stop - start)
        return SlotTree.stack(trees)

    # -- shared ---------------------------------------------------------------------------------------
    def _encode_batch(self, frames: np.ndarray, extras: list[dict], episode: EpisodeStart | None) -> list[SlotTree]:
        with self.timer("backbone"):
            feats: BackboneOutput = self.backbone(frames)
        return self._encode_features(frames, feats, extras, episode)

    def _encode_features(self, frames: np.ndarray, feats: BackboneOutput, extras: list[dict], episode: EpisodeStart | None) -> list[SlotTree]:
        """The trees of consecutive frames (T, H, W, 3) of this encoder's episode, given their backbone output;
        `episode` starts the episode on the first of them (None: they continue it)."""
        if episode is None and not self._started:
            raise RuntimeError("call reset(first_frame, episode) before step(frame)")
        if self.asks_source:
            self.source.prepare(frames)
        trees = []
        for i, frame in enumerate(frames):
            inp = FrameInput(image=frame, patches=feats.patches[i], extras=extras[i])
            starts = i == 0 and episode is not None
            self._started |= starts
            if self.asks_source:
                obj_masks, obj_valid = self.source.start(inp, episode) if starts else self.source.follow(inp)
                candidates = self.source.part_candidates(inp, obj_masks, obj_valid)
            else:
                obj_masks = torch.zeros((self.num_objects, *frame.shape[:2]), dtype=torch.bool)  # (K, H, W)
                obj_valid = torch.zeros(self.num_objects, dtype=torch.bool)  # (K,)
                candidates = obj_masks[:0]  # (0, H, W)
            with self.timer("assign_parts"):
                part = assign_parts(obj_masks, obj_valid, candidates, self.parts)
            with self.timer("pool"):
                trees.append(self._tree(frame, feats.scene[i], feats.patches[i], obj_masks, obj_valid, part))
        return trees

    def _slot_features(self, frame: np.ndarray, patches: torch.Tensor, masks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """masks (N, H, W) bool -> features (N, D) and nonempty (N,) bool, in one backbone call for all crops."""
        if self.slot_features == "masked-crop":
            return masked_crop_features(self.backbone, frame, masks, self.crop_size)
        return pool_masks(patches, masks)

    def _tree(self, frame, scene, patches, obj_masks, obj_valid, part) -> SlotTree:
        k = obj_masks.shape[0]
        masks = torch.cat([obj_masks, part.masks])  # (K + P, H, W)
        if self.read_objects is not None:
            # An unread slot's mask is emptied: it gets no feature (and no crop) and so comes out invalid.
            read_part = (part.parent >= 0) & self.read_objects[part.parent.clamp(min=0)]  # (P,)
            masks = masks & torch.cat([self.read_objects, read_part])[:, None, None]
        feat, nonempty = self._slot_features(frame, patches, masks)  # (K + P, D), (K + P,)
        obj_feat, part_feat = feat[:k], feat[k:]
        obj_valid = obj_valid & nonempty[:k]
        part_valid = part.valid & nonempty[k:]
        return SlotTree(
            scene_feature=scene.numpy(),
            scene_box=np.array([0.0, 0.0, 1.0, 1.0], np.float32),
            object_feature=(obj_feat * obj_valid[:, None]).numpy(),
            object_box=(masks_to_boxes(obj_masks) * obj_valid[:, None]).numpy(),
            object_valid=obj_valid.numpy(),
            part_feature=(part_feat * part_valid[:, None]).numpy(),
            part_box=(masks_to_boxes(part.masks) * part_valid[:, None]).numpy(),
            part_valid=part_valid.numpy(),
            part_parent=torch.where(part_valid, part.parent, -1).numpy(),
            object_mask=resize_masks(obj_masks & obj_valid[:, None, None], self.mask_size).numpy(),
            part_mask=resize_masks(part.masks & part_valid[:, None, None], self.mask_size).numpy(),
            dense_feature=patches.numpy() if self.store_dense else None,
        )


def encode_lockstep(encoders: list[SlotTreeEncoder], frames: np.ndarray, extras: list[dict],
                    episodes: list[EpisodeStart | None]) -> list[SlotTree]:
    """One frame of each of B episodes stepped together (B environments): frames (B, H, W, 3) uint8, encoders[i]
    the encoder of episode i (forks of one encoder, sharing its backbone), episodes[i] its start on its first
    frame (None: a later frame). The backbone sees all B frames in one call; sources and slots go per episode
    (a masked-crop encoder's crops too), so each tree is the one its encoder alone gives, up to floating-point
    batching effects."""
    with encoders[0].timer("backbone"):
        feats: BackboneOutput = encoders[0].backbone(frames)
    return [
        encoder._encode_features(frames[i : i + 1], BackboneOutput(feats.scene[i : i + 1], feats.patches[i : i + 1]), [extras[i]], episodes[i])[0]
        for i, encoder in enumerate(encoders)
    ]

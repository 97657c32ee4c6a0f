"""SlotTreePolicy: a transformer over the tokens of a slot tree, trained by behaviour cloning (paper, section 4).

Every valid slot becomes one token: a projection of its feature plus a projection of its box, plus learned
embeddings for its level (the scene; object i; the parts of object i) and its camera. The proprioceptive state
is one more token (and, for the oracle, the simulator's privileged state another), and a learned CLS token is
prepended. A self-attention encoder runs over the token set, with invalid and padded slots masked out, and an
MLP head maps the result to H future actions. A policy with no camera reads the CLS and state tokens only: the
state-only baseline, trained by the same code.

`forward` and `predict` read a `Batch` of B frames (its fields: see batch.py).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import save_file
from torch import nn

from hodor_schemas import HodorError, SlotTree
from hodor_schemas.files import read_json, write_json_atomic
from hodor_schemas.slots import LEVEL_FIELDS, SLOT_FIELDS

from .batch import Batch
from .checkpoint import CONFIG_NAME, DAMAGED, MODEL_NAME, load_weights, resolve_checkpoint
from .config import PolicyConfig
from .lerobot_files import LEROBOT_TYPE, write_processors
from .normalize import Normalizer

FORMAT, FORMAT_VERSION = "hodor-policy", 1
"""config.json's `format` and `format_version`."""


class SelfAttention(nn.Module):
    def __init__(self, width: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.heads, self.dropout = heads, dropout
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.resid_dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:  # x (B, N, W), keep (B, N) bool
        B, N, W = x.shape
        q, k, v = self.qkv(x).view(B, N, 3, self.heads, W // self.heads).permute(2, 0, 3, 1, 4)  # each (B, h, N, W/h)
        # Masked keys get zero attention weight, so invalid slots contribute nothing to any token.
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=keep[:, None, None, :], dropout_p=self.dropout if self.training else 0.0)
        return self.resid_dropout(self.proj(y.transpose(1, 2).reshape(B, N, W)))  # (B, N, W)


class Block(nn.Module):
    """Pre-norm transformer encoder layer."""

    def __init__(self, width: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.ln_1, self.ln_2 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.attn = SelfAttention(width, heads, dropout)
        self.mlp = nn.Sequential(nn.Linear(width, 4 * width), nn.GELU(), nn.Linear(4 * width, width), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:  # (B, N, W)
        x = x + self.attn(self.ln_1(x), keep)
        return x + self.mlp(self.ln_2(x))


@dataclass
class TokenGroup:
    """A run of consecutive tokens of one kind, and how the concat head reads their outputs."""

    tokens: torch.Tensor  # (B, n, W)
    keep: torch.Tensor  # (B, n) bool: valid slots
    parent: torch.Tensor | None = None  # (B, n) long, parts only: the object whose part each token is


def masked_mse(pred: torch.Tensor, target: torch.Tensor, is_pad: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the (B, H, A) actions whose (B, H) targets are not padding."""
    keep = (~is_pad).to(pred.dtype)  # (B, H)
    return ((pred - target).pow(2).mean(-1) * keep).sum() / keep.sum().clamp(min=1)


def _features(proj_in: int, width: int) -> nn.Sequential:
    # Departure from the paper: features are layer-normalised before their projection, so that the token
    # scale does not depend on the backbone (a CLS token and pooled patch features differ by orders of magnitude).
    return nn.Sequential(nn.LayerNorm(proj_in), nn.Linear(proj_in, width))


def box_norm_key(camera: int, level: str) -> str:
    """Key of the box normaliser of camera `camera`'s (its index in PolicyConfig.cameras) object or part slots."""
    return f"{camera}_{level}"


def _grid_boxes(gh: int, gw: int) -> torch.Tensor:
    """(gh * gw, 4) normalised boxes of the cells of a patch grid, row-major."""
    y, x = torch.meshgrid(torch.arange(gh), torch.arange(gw), indexing="ij")
    return torch.stack([x / gw, y / gh, (x + 1) / gw, (y + 1) / gh], -1).reshape(-1, 4).float()


def _single_frame(trees: dict[str, SlotTree] | None, state: np.ndarray | None) -> bool:
    """Whether select_action's inputs are one environment's frame (no leading batch dimension)."""
    if trees:
        return np.ndim(next(iter(trees.values())).scene_feature) == 1  # (Ds,) against (B, Ds)
    return state is None or np.ndim(state) == 1


def batch_rows(batch: Batch) -> int:
    """The number of frames (environments) of a batch made by `batch_from_trees`."""
    for value in (batch.get("state"), batch.get("privileged"), *(f for t in batch["trees"].values() for f in t.values())):
        if value is not None:
            return len(value)
    return 1  # a policy reading neither camera nor state acts on nothing but its CLS token


class SlotTreePolicy(nn.Module):
    """The slot-token policy. Training: `forward(batch) -> (loss, info)`. Online: `reset()`, then
    `select_action(trees, state)` every step. Files: `save_pretrained(dir)`, `from_pretrained(dir)`."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = c = config
        W, K = c.width, c.num_objects
        used = {level for cam in c.cameras for level in cam.levels}
        self.cls_token = nn.Parameter(torch.zeros(1, 1, W))
        self.camera_embed = nn.Parameter(torch.zeros(len(c.cameras), W))
        # Level embeddings: one for the scene, one per object index, one per parent object shared by all of
        # its parts (parts carry no index of their own: they are an unordered set), one for dense patches.
        sizes = {"scene": 1, "objects": K, "parts": K, "dense": 1}
        self.level_embed = nn.ParameterDict({level: nn.Parameter(torch.zeros(sizes[level], W)) for level in sizes if level in used})
        self.box_proj = nn.Linear(4, W) if c.cameras else None  # (a state-only policy reads no box)
        # Object and part boxes normalised with the training frames' statistics (the scene box and the dense grid's
        # are the same on every frame, so they stay raw).
        self.box_norm = nn.ModuleDict({
            box_norm_key(i, level): Normalizer(4) for i, cam in enumerate(c.cameras) for level in ("objects", "parts")
            if level in cam.levels and c.box_normalization
        })
        # Per camera, one projection for the scene feature (the global token, which may be of another width)
        # and one shared by object, part and dense features (the same patch features, pooled differently).
        self.scene_proj = nn.ModuleDict({str(i): _features(cam.scene_dim, W) for i, cam in enumerate(c.cameras) if "scene" in cam.levels})
        self.slot_proj = nn.ModuleDict({
            str(i): _features(cam.slot_dim, W) for i, cam in enumerate(c.cameras) if {"objects", "parts", "dense"} & set(cam.levels)
        })
        for i, cam in enumerate(c.cameras):
            if "dense" in cam.levels:
                self.register_buffer(f"grid_boxes_{i}", _grid_boxes(*cam.dense_grid), persistent=False)
        if c.object_slots:
            objects = torch.tensor(c.object_slots)
            m = c.parts_per_object
            self.register_buffer("object_index", objects, persistent=False)  # (K,) cache object slots read
            self.register_buffer("part_index", (objects[:, None] * m + torch.arange(m)).flatten(), persistent=False)  # (K*M,)
            self.register_buffer("part_owner", torch.arange(len(objects)).repeat_interleave(m), persistent=False)  # (K*M,)
        self.state_proj = nn.Linear(c.state_dim, W) if c.state_dim else None
        self.privileged_proj = nn.Linear(c.privileged_dim, W) if c.privileged_dim else None
        self.blocks = nn.ModuleList(Block(W, c.heads, c.dropout) for _ in range(c.layers))
        self.ln_f = nn.LayerNorm(W)
        dims = [W * (self.head_tokens() if c.head == "concat" else 1), *c.head_hidden]
        self.head = nn.Sequential(*[m for a, b in zip(dims, dims[1:]) for m in (nn.Linear(a, b), nn.ReLU())],
                                  nn.Linear(dims[-1], c.horizon * c.action_dim))
        self.action_norm = Normalizer(c.action_dim)
        self.state_norm = Normalizer(c.state_dim) if c.state_dim else None
        self.privileged_norm = Normalizer(c.privileged_dim) if c.privileged_dim else None
        self.apply(self._init_weights)
        for p in (self.cls_token, self.camera_embed, *self.level_embed.values()):
            nn.init.normal_(p, std=0.02)
        self._queues: dict[int, deque[np.ndarray]] = {}  # per environment slot: the actions left of its last chunk, each (A,)
        self._chunks: dict[int, deque[np.ndarray]] = {}  # temporal ensembling, per slot: its live chunks, oldest first, each (H, A)
        self.metadata: dict[str, Any] = {}
        """What `from_pretrained` read from config.json besides the policy config."""

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, nn.Linear):
            nn.init.normal_(module.weight, std=0.02)
            nn.init.zeros_(module.bias)

    def head_tokens(self) -> int:
        """Token positions the concat head reads: CLS, state, privileged state, and per camera its scene, dense
        patches, K objects and K pooled part sets."""
        c = self.config
        per_level = {"scene": 1, "objects": c.num_objects, "parts": c.num_objects}
        n = 1 + (c.state_dim > 0) + (c.privileged_dim > 0)
        for cam in c.cameras:
            n += sum(cam.dense_grid[0] * cam.dense_grid[1] if level == "dense" else per_level[level] for level in cam.levels)
        return n

    # ---- tokens -------------------------------------------------------------------------------------------

    def token_groups(self, batch: Batch) -> list[TokenGroup]:
        """The batch as token groups, in the fixed order CLS, state, privileged state, then per camera scene, dense,
        objects, parts."""
        c = self.config
        any_input = batch["trees"][c.cameras[0].key] if c.cameras else {k: batch[k] for k in ("state", "privileged") if k in batch}
        B = next(iter(any_input.values())).shape[0]
        device = self.cls_token.device
        always = torch.ones(B, 1, dtype=torch.bool, device=device)
        groups = [TokenGroup(self.cls_token.expand(B, -1, -1), always)]
        if self.state_proj is not None:
            state = self.state_norm(batch["state"].float())  # (B, S)
            groups.append(TokenGroup(self.state_proj(state)[:, None], always))
        if self.privileged_proj is not None:
            privileged = self.privileged_norm(batch["privileged"].float())  # (B, E)
            groups.append(TokenGroup(self.privileged_proj(privileged)[:, None], always))
        for i, cam in enumerate(c.cameras):
            tree, cam_embed = self._read_objects(batch["trees"][cam.key]), self.camera_embed[i]
            if "scene" in cam.levels:
                tok = self.scene_proj[str(i)](tree["scene_feature"].float()) + self.box_proj(tree["scene_box"].float())  # (B, W)
                groups.append(TokenGroup((tok + self.level_embed["scene"][0] + cam_embed)[:, None], always))
            if "dense" in cam.levels:
                feature = tree["dense_feature"].float().flatten(1, 2)  # (B, gh*gw, D)
                tok = self.slot_proj[str(i)](feature) + self.box_proj(getattr(self, f"grid_boxes_{i}"))  # (B, G, W)
                groups.append(TokenGroup(tok + self.level_embed["dense"][0] + cam_embed, always.expand(B, feature.shape[1])))
            if "objects" in cam.levels:
                valid = tree["object_valid"].bool()  # (B, K)
                tok = self._slot_tokens(i, "objects", tree["object_feature"], tree["object_box"], valid)  # (B, K, W)
                groups.append(TokenGroup(tok + self.level_embed["objects"] + cam_embed, valid))
            if "parts" in cam.levels:
                parent = tree["part_parent"].long()  # (B, P)
                valid = tree["part_valid"].bool() & (parent >= 0)  # (B, P)
                parent = parent.clamp(min=0)
                tok = self._slot_tokens(i, "parts", tree["part_feature"], tree["part_box"], valid)  # (B, P, W)
                groups.append(TokenGroup(tok + self.level_embed["parts"][parent] + cam_embed, valid, parent))
        return groups

    def _read_objects(self, tree: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The object and part slots the policy reads (config.object_slots), parents renumbered to them."""
        if not self.config.object_slots:
            return tree
        out = dict(tree)
        for name in ("object_feature", "object_box", "object_valid"):
            if name in tree:
                out[name] = tree[name][:, self.object_index]  # (B, K, ...)
        for name in ("part_feature", "part_box", "part_valid"):
            if name in tree:
                out[name] = tree[name][:, self.part_index]  # (B, K*M, ...)
        if "part_parent" in tree:
            # A valid part in object k's slots has parent k (a cache index): it becomes k's position here.
            out["part_parent"] = torch.where(tree["part_parent"][:, self.part_index] >= 0, self.part_owner, -1)  # (B, K*M)
        return out

    def _slot_tokens(self, camera: int, level: str, feature: torch.Tensor, box: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        # Invalid slots are zeroed before anything reads them, so whatever they hold (even NaN) cannot reach
        # the output or the gradients; attention masking and the head then ignore them.
        keep = valid[..., None]
        feature = torch.where(keep, feature.float(), 0.0)  # (B, n, D)
        norm = self.box_norm[box_norm_key(camera, level)] if self.config.box_normalization else None
        box = torch.where(keep, box.float() if norm is None else norm(box.float()), 0.0)  # (B, n, 4)
        return self.slot_proj[str(camera)](feature) + self.box_proj(box)  # (B, n, W)

    # ---- model --------------------------------------------------------------------------------------------

    def predict(self, batch: Batch) -> torch.Tensor:
        """Normalised action chunk (B, H, A)."""
        groups = self.token_groups(batch)
        x = torch.cat([g.tokens for g in groups], 1)  # (B, N, W)
        keep = torch.cat([g.keep for g in groups], 1)  # (B, N)
        for block in self.blocks:
            x = block(x, keep)
        x = self.ln_f(x)  # (B, N, W)
        if self.config.head == "cls":
            head_in = x[:, 0]  # (B, W)
        else:
            head_in = torch.cat([p.flatten(1) for p in self._concat_pieces(x, groups)], 1)  # (B, head_tokens * W)
        return self.head(head_in).view(-1, self.config.horizon, self.config.action_dim)  # (B, H, A)

    def _concat_pieces(self, x: torch.Tensor, groups: list[TokenGroup]) -> list[torch.Tensor]:
        """Output tokens in a fixed layout for the concat head, invalid positions zeroed.

        Departure from a plain concatenation: a plain concat would make the head depend on the order of an
        object's parts, which are an unordered set. Each object's part outputs are therefore reduced to their
        masked mean before concatenation (zero for an object without valid parts), which keeps the head input
        size fixed (K part vectors per camera, whatever the number of part slots) and permutation invariant.
        """
        pieces, start = [], 0
        for g in groups:
            out = x[:, start:start + g.keep.shape[1]]  # (B, n, W)
            start += g.keep.shape[1]
            if g.parent is None:
                pieces.append(torch.where(g.keep[..., None], out, 0.0))  # (B, n, W)
            else:
                member = (g.parent[..., None] == torch.arange(self.config.num_objects, device=x.device)) & g.keep[..., None]  # (B, P, K)
                member = member.to(out.dtype)
                pieces.append(torch.einsum("bpk,bpw->bkw", member, out) / member.sum(1).clamp(min=1)[..., None])  # (B, K, W)
        return pieces

    def forward(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Training entry: behaviour-cloning loss (MSE on normalised actions, padding excluded) and logs."""
        pred = self.predict(batch)  # (B, H, A)
        loss = masked_mse(pred.float(), self.action_norm(batch["action"].float()), batch["action_is_pad"])
        return loss, {"loss": loss.detach()}

    @torch.no_grad()
    def predict_action_chunk(self, batch: Batch) -> torch.Tensor:
        """Unnormalised actions (B, H, A)."""
        return self.action_norm.unnormalize(self.predict(batch).float())

    # ---- online interface ---------------------------------------------------------------------------------
    # Acting keeps, per environment, the actions queued from its last chunk and its live chunks (temporal
    # ensembling), so B environments stepped in lockstep share one model call per step; an environment is
    # named by its slot, the index its caller gives it (`envs`), and a slot whose episode ends is reset alone.

    def reset(self, envs: Sequence[int] | None = None) -> None:
        """Forget queued actions and ensembled chunks: of every environment (None), or of the listed slots only
        (the others' episodes go on); call at the start of every episode."""
        if envs is None:
            self._queues.clear()
            self._chunks.clear()
        for slot in envs or ():
            self._queues.pop(slot, None)
            self._chunks.pop(slot, None)

    @torch.no_grad()
    def select_action(self, trees: dict[str, SlotTree] | None = None, state: np.ndarray | None = None,
                      privileged: np.ndarray | None = None, envs: Sequence[int] | None = None) -> np.ndarray:
        """Unnormalised actions for the current frame of one environment, (A,), or of B environments, (B, A).

        `trees` maps each of the policy's cameras to that frame's slot tree, as the online encoder produces it
        (None for a policy without cameras); `state` is the proprioceptive state, needed when the policy has a
        state token, `privileged` the privileged state of the oracle. One environment's inputs have no leading
        dimension (a tree of one frame, state (S,), privileged (E,)); B environments' have a leading B (their
        trees `SlotTree.stack`ed, state (B, S), privileged (B, E)), and `envs` names their slots (default
        0..B-1). With action chunking, a slot's chunk is predicted when its queue is empty and its first
        `n_action_steps` actions are executed one call at a time; with temporal ensembling, a chunk is predicted
        every call.
        """
        single = _single_frame(trees, state)
        if single:
            trees = {cam: SlotTree.stack([tree]) for cam, tree in (trees or {}).items()}
            state = None if state is None else np.asarray(state)[None]
            privileged = None if privileged is None else np.asarray(privileged)[None]
        batch = self.batch_from_trees(trees, state, privileged)
        rows = batch_rows(batch)
        slots = list(range(rows)) if envs is None else list(envs)
        if len(slots) != rows:
            raise HodorError(f"select_action got {rows} frames for {len(slots)} environment slots: pass one slot per frame")
        if self.config.temporal_ensemble:
            chunks = self.predict_action_chunk(batch).cpu().numpy()  # (B, H, A)
            actions = np.stack([self._ensembled(self._chunks.setdefault(s, deque()), chunk) for s, chunk in zip(slots, chunks)])
        else:
            queues = [self._queues.setdefault(s, deque()) for s in slots]
            if not all(queues):
                chunks = self.predict_action_chunk(batch).cpu().numpy()  # (B, H, A)
                for queue, chunk in zip(queues, chunks):
                    if not queue:
                        queue.extend(chunk[: self.config.n_action_steps])
            actions = np.stack([queue.popleft() for queue in queues])  # (B, A)
        return actions[0] if single else actions

    def _ensembled(self, live: deque, chunk: np.ndarray) -> np.ndarray:
        """ACT's temporal ensemble of one environment: its live chunks' predictions for this step (chunk i,
        predicted i steps ago counted from the oldest, gives its action at its own age), weighted
        exp(-coeff x i), oldest first. live: that environment's chunks, oldest first, each (H, A)."""
        live.append(chunk)  # (H, A)
        if len(live) > self.config.horizon:
            live.popleft()  # its predictions end before this step
        n = len(live)
        actions = np.stack([c[n - 1 - i] for i, c in enumerate(live)])  # (n, A), oldest chunk first
        weights = np.exp(-self.config.temporal_ensemble_coeff * np.arange(n))  # (n,)
        return (weights @ actions / weights.sum()).astype(np.float32)  # (A,)

    def batch_from_trees(self, trees: dict[str, SlotTree] | None, state: np.ndarray | None = None,
                         privileged: np.ndarray | None = None) -> Batch:
        """A batch of B frames (one per environment) from trees whose fields have a leading B, state (B, S) and
        privileged (B, E), with the dtypes the cache stores (so online features are rounded exactly as training
        features were)."""
        c, device = self.config, self.cls_token.device
        trees = trees or {}
        batch: Batch = {"trees": {}}
        for cam in c.cameras:
            if cam.key not in trees:
                raise HodorError(f"select_action got no tree for camera {cam.key}; the policy reads {', '.join(x.key for x in c.cameras)}")
            tree = trees[cam.key]
            expected = max(c.object_slots) + 1 if c.object_slots else c.num_objects
            slots = tree.object_valid.shape[1:]
            if "objects" in cam.levels and (slots[0] < expected or not c.object_slots and slots != (expected,)):
                raise HodorError(f"camera {cam.key}: tree has object slots {slots}, the policy expects ({expected},)")
            if "dense" in cam.levels and tree.dense_feature is None:
                raise HodorError(f"camera {cam.key}: the policy reads dense features but the tree carries none (encoder without store_dense)")
            fields = {}
            for name in (n for level in cam.levels for n in LEVEL_FIELDS[level]):
                value = np.asarray(getattr(tree, name))
                stored = SLOT_FIELDS[name].dtype
                if np.issubdtype(stored, np.floating):  # features and boxes; flags and parent indices are exact as given
                    value = value.astype(stored)
                fields[name] = torch.from_numpy(np.ascontiguousarray(value)).to(device)
            batch["trees"][cam.key] = fields
        if c.state_dim:
            if state is None:
                raise HodorError(f"this policy reads a {c.state_dim}-d state: pass state to select_action")
            batch["state"] = torch.as_tensor(np.asarray(state, np.float32).reshape(-1, c.state_dim), device=device)
        if c.privileged_dim:
            if privileged is None:
                raise HodorError(f"this policy (an oracle) reads a {c.privileged_dim}-d privileged state: pass privileged to select_action")
            batch["privileged"] = torch.as_tensor(np.asarray(privileged, np.float32).reshape(-1, c.privileged_dim), device=device)
        rows = {len(v) for v in (*(f for t in batch["trees"].values() for f in t.values()), batch.get("state"), batch.get("privileged")) if v is not None}
        if len(rows) > 1:
            raise HodorError(f"select_action got inputs of different batch sizes {sorted(rows)}: pass one frame per environment in each")
        return batch

    # ---- files --------------------------------------------------------------------------------------------

    def save_pretrained(self, folder: str | Path, metadata: dict[str, Any] | None = None) -> None:
        """Write `model.safetensors` (weights and normalisation buffers) and `config.json` (policy config plus
        `metadata`, e.g. the encoder settings and provenance of the cache it was trained on), and LeRobot's
        processor files, which with config.json's `type` make the folder one that LeRobot loads (lerobot_files)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        metadata = metadata or {}
        tensors = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}
        save_file(tensors, str(folder / MODEL_NAME), metadata={"format": "pt", "for_results": str(metadata.get("for_results", True)).lower()})
        write_json_atomic(folder / CONFIG_NAME, {"type": LEROBOT_TYPE, "format": FORMAT, "format_version": FORMAT_VERSION,
                                                 "policy": self.config.to_dict(), **metadata})
        write_processors(folder)

    @classmethod
    def from_pretrained(cls, path: str | Path, device: str | torch.device = "cpu") -> "SlotTreePolicy":
        """Load a policy from a checkpoint folder or a run folder (its last checkpoint), in eval mode.

        The rest of config.json (encoder settings, provenance, training step, ...) is kept in `.metadata`.
        """
        folder = resolve_checkpoint(path)
        meta = read_json(folder / CONFIG_NAME, DAMAGED)
        if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
            raise HodorError(f"{folder / CONFIG_NAME} is not a version-1 hodor policy config: pass a checkpoint written by "
                             "hodor train or lerobot-train (its checkpoints/N/pretrained_model)")
        policy = cls(PolicyConfig.from_dict(meta.pop("policy")))
        load_weights(policy, folder / MODEL_NAME)
        policy.metadata = {k: v for k, v in meta.items() if k not in ("format", "format_version", "type")}
        return policy.to(device).eval()

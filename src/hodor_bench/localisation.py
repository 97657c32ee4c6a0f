"""`hodor diagnose localisation`: how well a representation's slot tokens say where the furniture stands.

In the random layout a policy succeeds only if it finds the furniture's offset from the camera (the experts
need it to about 1 cm). This diagnostic asks whether the slots carry it at all, before any policy is trained:
for each representation and camera it regresses the episode's offset (the first two columns of the cache's
`frames/privileged`) on the inputs the policy's tokens are made of, each level's features and boxes as the
cache stores them, and reports the error on episodes the regression never saw. The probe is ridge regression on standardised inputs, its
penalty chosen by cross-validation inside the training episodes: a linear read-out, so an error here is an
upper bound of what the policy's own layers could decode, and an error near `mean_guess_cm` (the training
episodes' mean offset for every frame) means the tokens carry no position.

Inputs per frame and camera, as the policy's token groups (hodor_train.policy): the scene feature and box;
each object slot's feature, box and validity; each object's parts as the masked mean of their features and
boxes and their count (the concat head pools an object's parts the same way). `object-boxes`, the object
slots' boxes and validity alone, is no representation of the bench: it shows what the boxes carry.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import zarr

from hodor_schemas import HodorError, open_cache, spec_from_cache
from hodor_schemas.slots import field_path
from hodor_sim.furniture import LAYOUT_SIZE

INPUTS = {
    "hodor": ("scene", "objects", "parts"),
    "no-parts": ("scene", "objects"),
    "scene-only": ("scene",),
    "object-boxes": ("object_boxes",),
}
"""Representations probed, by the bench's names (hodor_bench.representations), as the levels their inputs come from."""

FOLDS = 5
"""Held-out folds of episodes: every episode is predicted once, by a probe fit on the other folds."""
INNER_FOLDS = 4
ALPHAS = tuple(10.0 ** np.arange(-5, 5))
"""Ridge penalties tried (on standardised inputs, relative to the number of training frames)."""


@dataclass
class LocalisationReport:
    cache: str
    episodes: int
    frames: int
    folds: int
    mean_guess_cm: float
    """Error of predicting every held-out frame as the training episodes' mean offset (a probe that learned nothing)."""
    representations: dict[str, dict] = field(default_factory=dict)
    """name -> {levels, error_cm: {camera: mean Euclidean error, cm}, rmse_cm: {camera: [x, y]}, alpha: {camera: [per fold]}}."""


def level_inputs(root: zarr.Group, camera: str, levels: tuple[str, ...], slots: tuple[int, ...], parts_per_object: int) -> np.ndarray:
    """(T, F) float64: the per-frame inputs of `levels` of one camera, for the object slots `slots`."""
    read = lambda name: root[field_path(camera, name)][:]  # noqa: E731 (one array of the camera)
    columns = []
    if "scene" in levels:
        columns += [read("scene_feature"), read("scene_box")]
    if {"objects", "object_boxes"} & set(levels):
        valid = read("object_valid")[:, slots]  # (T, k)
        box = np.where(valid[..., None], read("object_box")[:, slots], 0)  # (T, k, 4)
        columns += [box.reshape(len(valid), -1), valid]
        if "objects" in levels:
            columns.append(np.where(valid[..., None], read("object_feature")[:, slots], 0).reshape(len(valid), -1))  # (T, k*D)
    if "parts" in levels:
        m = parts_per_object
        rows = np.concatenate([np.arange(k * m, (k + 1) * m) for k in slots])
        valid = (read("part_valid") & (read("part_parent") >= 0))[:, rows].reshape(-1, len(slots), m)  # (T, k, M)
        count = valid.sum(-1, keepdims=True)  # (T, k, 1)
        for name in ("part_feature", "part_box"):
            value = read(name)[:, rows].astype(np.float64).reshape(len(valid), len(slots), m, -1)  # (T, k, M, n)
            columns.append((np.where(valid[..., None], value, 0).sum(2) / np.maximum(count, 1)).reshape(len(valid), -1))
        columns.append(count[..., 0])
    return np.concatenate([np.asarray(c, np.float64).reshape(len(c), -1) for c in columns], 1)


def _ridge_fit(x: np.ndarray, y: np.ndarray, alphas: tuple[float, ...]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """For each penalty, (mean, scale, weights, intercept) of ridge on standardised x; one SVD for all of them."""
    mean, scale = x.mean(0), x.std(0)
    scale[scale < 1e-8] = 1.0
    z = (x - mean) / scale  # (n, F)
    u, s, vt = np.linalg.svd(z, full_matrices=False)
    uty = u.T @ (y - y.mean(0))  # (r, 2)
    fits = []
    for alpha in alphas:
        shrink = s / (s ** 2 + alpha * len(x))  # (r,)
        fits.append((mean, scale, vt.T @ (shrink[:, None] * uty), y.mean(0)))
    return fits


def _predict(fit, x: np.ndarray) -> np.ndarray:
    mean, scale, weights, intercept = fit
    return ((x - mean) / scale) @ weights + intercept  # (n, 2)


def _folds(episodes: np.ndarray, k: int) -> np.ndarray:
    """Fold of each frame: its episode's position in episode order, modulo k."""
    order = {e: i % k for i, e in enumerate(np.unique(episodes))}
    return np.array([order[e] for e in episodes])


def held_out_predictions(x: np.ndarray, y: np.ndarray, episodes: np.ndarray, progress=None) -> tuple[np.ndarray, list[float]]:
    """(T, 2) predictions of every frame by a probe fit on the other folds' episodes, and each fold's penalty,
    chosen by the error over inner folds of the training episodes."""
    folds, predictions, chosen = _folds(episodes, FOLDS), np.zeros_like(y), []
    for fold in range(FOLDS):
        train, test = folds != fold, folds == fold
        inner = _folds(episodes[train], INNER_FOLDS)
        errors = np.zeros(len(ALPHAS))
        for k in range(INNER_FOLDS):
            fits = _ridge_fit(x[train][inner != k], y[train][inner != k], ALPHAS)
            errors += [np.linalg.norm(_predict(f, x[train][inner == k]) - y[train][inner == k], axis=1).sum() for f in fits]
        alpha = ALPHAS[int(np.argmin(errors))]
        predictions[test] = _predict(_ridge_fit(x[train], y[train], (alpha,))[0], x[test])
        chosen.append(alpha)
        if progress is not None:
            progress()
    return predictions, chosen


def diagnose_localisation(cache: str, representations: tuple[str, ...] = tuple(INPUTS), objects: tuple[str, ...] = (),
                          progress=None) -> LocalisationReport:
    """Held-out localisation error of each representation's inputs, per camera of the cache; `progress(total)` is
    called once with the number of folds to fit (FOLDS per representation and camera), then `progress()` after each."""
    root = open_cache(cache)
    spec = spec_from_cache(root)
    if not spec.privileged_dim:
        raise HodorError(f"{cache} holds no privileged state to localise: precompute a recording made by `hodor sim record` "
                         "in the random layout (it stores the furniture offset)")
    unknown = [name for name in representations if name not in INPUTS]
    if unknown or not representations:
        raise HodorError(f"unknown representation {unknown[0] if unknown else ''!r}: choose among {', '.join(INPUTS)}")
    missing = [name for name in objects if name not in spec.entities]
    if missing:
        raise HodorError(f"object {missing[0]!r} is not in the cache: its entities are {', '.join(spec.entities)}")
    if len(spec.episodes) < 2 * FOLDS:
        raise HodorError(f"{cache} has {len(spec.episodes)} episodes; the held-out probe needs at least {2 * FOLDS}")
    y = root["frames/privileged"][:, :LAYOUT_SIZE].astype(np.float64)  # (T, 2) metres: the offset, before the reach
    episodes = root["frames/episode_index"][:]
    folds = _folds(episodes, FOLDS)
    guess = np.zeros_like(y)
    for fold in range(FOLDS):
        guess[folds == fold] = y[folds != fold].mean(0)
    report = LocalisationReport(cache=str(cache), episodes=len(spec.episodes), frames=len(y), folds=FOLDS,
                                mean_guess_cm=float(100 * np.linalg.norm(guess - y, axis=1).mean()))
    slots = tuple(spec.entities.index(n) for n in objects) if objects else tuple(range(spec.num_objects))
    if progress is not None:
        progress(FOLDS * len(representations) * len(spec.cameras))
    for name in representations:
        levels = INPUTS[name]
        entry = {"levels": ",".join(levels), "objects": [spec.entities[k] for k in slots], "error_cm": {}, "rmse_cm": {}, "alpha": {}}
        for cam in spec.cameras:
            x = level_inputs(root, cam.key, levels, slots, spec.max_parts)
            predictions, alphas = held_out_predictions(x, y, episodes, progress)
            error = predictions - y
            entry["error_cm"][cam.key] = float(100 * np.linalg.norm(error, axis=1).mean())
            entry["rmse_cm"][cam.key] = [float(v) for v in 100 * np.sqrt((error ** 2).mean(0))]
            entry["alpha"][cam.key] = alphas
        report.representations[name] = entry
    return report


def format_report(report: LocalisationReport) -> str:
    lines = [f"held-out error of the furniture offset, cm ({report.episodes} episodes, {report.frames} frames, "
             f"{report.folds} folds of episodes; the training mean for every frame: {report.mean_guess_cm:.2f})"]
    for name, entry in report.representations.items():
        for camera, error in entry["error_cm"].items():
            x, y = entry["rmse_cm"][camera]
            lines.append(f"  {name:<22} {camera:<28} {error:6.2f}   (rmse x {x:.2f}, y {y:.2f})")
    return "\n".join(lines)

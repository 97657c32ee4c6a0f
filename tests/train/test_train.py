"""The training loop: run folder, determinism, resume, the moving average of the weights, ablations, learning."""

import json
import os
import shutil
import signal
from dataclasses import replace

import numpy as np
import pytest
import torch
import zarr
from safetensors.torch import load_file

from hodor_schemas import HodorError
from hodor_testing.synthetic_cache import make_synthetic_cache
from hodor_train.checkpoint import MODEL_NAME
from hodor_train.ema import ema_decay
from hodor_train.policy import SlotTreePolicy
from hodor_train.train import load_run, lr_at, train

quiet = {"progress": False, "log": lambda message: None}


def weights(run, checkpoint="last"):
    return load_file(str(run / "checkpoints" / checkpoint / "model.safetensors"))


def raw_weights(run):
    """The raw weights training continues from, where the checkpoint holds their moving average."""
    return load_file(str(run / "checkpoints" / "last" / "training_state" / "weights.safetensors"))


def metrics(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def assert_same_weights(a, b):
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_run_folder_holds_metrics_checkpoints_and_provenance(small_cache, tmp_path, configs):
    run = train(*configs(small_cache, tmp_path / "run"), **quiet)
    rows = metrics(run)
    assert [r["step"] for r in rows] == [1, 5, 10, 15, 20] and all("loss" in r for r in rows)
    assert {"val_loss", "val_mean_action_loss"} <= rows[-1].keys() and "val_loss" in rows[2]
    for folder in ("last", "step-10", "step-20"):
        assert {p.name for p in (run / "checkpoints" / folder).iterdir()} >= {"model.safetensors", "config.json"}
    assert (run / "checkpoints" / "last" / "training_state" / "state.safetensors").is_file()
    assert any((run / "tb").iterdir())
    config = json.loads((run / "checkpoints" / "last" / "config.json").read_text())
    assert config["step"] == 20 and config["for_results"] is False and "not a result" not in config["not_a_result"]
    assert config["encoder"]["config"]["synthetic"]["seed"] == 0 and config["encoder"]["models"]["backbone"]["id"] == "synthetic"
    assert config["encoder"]["entities"] == ["eggplant", "pot", "spoon"]
    assert (run / "NOT_A_RESULT.txt").is_file()
    policy = SlotTreePolicy.from_pretrained(run)
    assert policy.metadata["step"] == 20 and policy.metadata["for_results"] is False
    assert_same_weights(policy.state_dict(), weights(run))


def test_same_seed_same_weights_and_resume_matches_an_uninterrupted_run(small_cache, tmp_path, monkeypatch, configs):
    full = train(*configs(small_cache, tmp_path / "full"), **quiet)
    again = train(*configs(small_cache, tmp_path / "again"), **quiet)
    assert_same_weights(weights(full), weights(again))

    # Press Ctrl-C during step 13 (mid-epoch, off the save grid): the run saves after that step and stops.
    def interrupt_at_13(step, cfg):
        if step == 13:
            os.kill(os.getpid(), signal.SIGINT)
        return lr_at(step, cfg)

    cfg, policy_cfg = configs(small_cache, tmp_path / "split")
    with monkeypatch.context() as patch:
        patch.setattr("hodor_train.train.lr_at", interrupt_at_13)
        with pytest.raises(KeyboardInterrupt):
            train(cfg, policy_cfg, **quiet)
    assert metrics(tmp_path / "split")[-1]["step"] == 10 and json.loads((tmp_path / "split" / "checkpoints" / "last" / "config.json").read_text())["step"] == 13
    # Fewer steps than planned would cut the learning-rate schedule short: refused, the run untouched.
    with pytest.raises(HodorError, match="planned for 20 steps: resume it with `steps` 20"):
        train(replace(cfg, steps=16), policy_cfg, resume=True, **quiet)
    train(cfg, policy_cfg, resume=True, **quiet)
    assert_same_weights(weights(full), weights(tmp_path / "split"))  # the moving averages
    assert_same_weights(raw_weights(full), raw_weights(tmp_path / "split"))
    assert metrics(full) == [{**r, "steps_per_s": f["steps_per_s"]} for r, f in zip(metrics(tmp_path / "split"), metrics(full))]


def test_a_run_killed_without_warning_resumes_from_its_last_resume_point(small_cache, tmp_path, monkeypatch, configs):
    """resume_every updates checkpoints/last between the kept checkpoints: a run killed (no Ctrl-C, no save) during
    step 15 resumes from step 12 to the weights of an uninterrupted run, and keeps no step-12 checkpoint."""
    full = train(*configs(small_cache, tmp_path / "full"), **quiet)

    class Killed(BaseException):
        pass

    def kill_at_15(step, cfg):
        if step == 15:
            raise Killed
        return lr_at(step, cfg)

    cfg, policy_cfg = configs(small_cache, tmp_path / "killed", resume_every=4)
    with monkeypatch.context() as patch:
        patch.setattr("hodor_train.train.lr_at", kill_at_15)
        with pytest.raises(Killed):
            train(cfg, policy_cfg, **quiet)
    checkpoints = tmp_path / "killed" / "checkpoints"
    assert json.loads((checkpoints / "last" / "config.json").read_text())["step"] == 12
    assert sorted(p.name for p in checkpoints.iterdir()) == ["last", "step-10"]
    train(cfg, policy_cfg, resume=True, **quiet)
    assert_same_weights(weights(full), weights(tmp_path / "killed"))
    assert_same_weights(raw_weights(full), raw_weights(tmp_path / "killed"))


POWER, MAX_DECAY = 0.75, 0.9999
"""TrainConfig's EMA defaults, which the runs below use."""


def average_by_hand(history, parameters):
    """The EMA after the steps of `history` (step -> raw weights), starting as the raw weights of its first step:
    parameters averaged in float64, buffers taken from the last step."""
    first, *steps = sorted(history)
    average = {k: v.double() for k, v in history[first].items()}
    for step in steps:
        decay = ema_decay(step, POWER, MAX_DECAY)
        average = {k: decay * average[k] + (1 - decay) * history[step][k].double() if k in parameters else history[step][k]
                   for k in average}
    return average


def assert_close_weights(a, b):
    assert a.keys() == b.keys()
    for key in a:
        assert torch.allclose(a[key].double(), b[key].double(), rtol=1e-5, atol=1e-7), key


def test_ema_decay_copies_at_the_first_step_then_grows_to_its_maximum():
    assert ema_decay(1, POWER, MAX_DECAY) == 0.0
    assert ema_decay(2, POWER, MAX_DECAY) == pytest.approx(1 - 2 ** -0.75)
    assert ema_decay(10**9, POWER, MAX_DECAY) == MAX_DECAY


def test_checkpoints_hold_the_average_of_the_raw_weights_and_with_no_ema_the_raw_weights(small_cache, tmp_path, configs):
    off = train(*configs(small_cache, tmp_path / "off", steps=6, save_every=1, val_every=3, ema=False), **quiet)
    cfg, policy_cfg = configs(small_cache, tmp_path / "on", steps=6, save_every=1, val_every=3)
    on = train(cfg, policy_cfg, **quiet)
    parameters = dict(SlotTreePolicy(policy_cfg).named_parameters()).keys()

    # The average does not change training: the raw weights of both runs are the same, and --no-ema saves them.
    assert not (off / "checkpoints" / "last" / "training_state" / "weights.safetensors").exists()
    assert_same_weights(raw_weights(on), weights(off))
    history = {step: weights(off, f"step-{step}") for step in range(1, 7)}
    for k in range(1, 7):
        assert_close_weights(weights(on, f"step-{k}"), average_by_hand({s: history[s] for s in range(1, k + 1)}, parameters))
    assert_same_weights(weights(on, "step-1"), history[1])
    assert any(not torch.equal(weights(on)[k], weights(off)[k]) for k in parameters)

    rows_on, rows_off = metrics(on), metrics(off)
    assert rows_on[-1]["ema_decay"] == ema_decay(6, POWER, MAX_DECAY) and "ema_decay" not in rows_off[-1]
    assert rows_on[-1]["val_raw_loss"] == rows_off[-1]["val_loss"] and "val_raw_loss" not in rows_off[-1]
    assert rows_on[-1]["val_loss"] != rows_on[-1]["val_raw_loss"]
    assert json.loads((on / "config.json").read_text())["train"]["ema"] is True


def test_a_run_older_than_the_ema_resumes_with_the_average_starting_at_its_weights(small_cache, tmp_path, configs):
    # The reference: raw weights of every step of a run of 4 steps extended to 8 (--no-ema resumes too).
    cfg, policy_cfg = configs(small_cache, tmp_path / "off", steps=4, save_every=1, ema=False)
    train(cfg, policy_cfg, **quiet)
    cfg.steps = 8
    off = train(cfg, policy_cfg, resume=True, **quiet)

    # The same run with the EMA, stopped at step 4 and made as the previous release wrote it: raw weights in
    # model.safetensors, no training_state/weights.safetensors, no EMA settings in the configs.
    old = train(*configs(small_cache, tmp_path / "old", steps=4), **quiet)
    last = old / "checkpoints" / "last"
    shutil.move(last / "training_state" / "weights.safetensors", last / "model.safetensors")
    for path in (old / "config.json", last / "config.json"):
        config = json.loads(path.read_text())
        config["train"] = {k: v for k, v in config["train"].items() if not k.startswith("ema")}
        path.write_text(json.dumps(config))
    assert_same_weights(SlotTreePolicy.from_pretrained(old).state_dict(), weights(off, "step-4"))

    cfg, policy_cfg = load_run(old)
    assert cfg.ema
    cfg.steps = 8
    train(cfg, policy_cfg, resume=True, **quiet)
    assert_same_weights(raw_weights(old), weights(off))
    parameters = dict(SlotTreePolicy(policy_cfg).named_parameters()).keys()
    history = {step: weights(off, f"step-{step}") for step in range(4, 9)}
    assert_close_weights(weights(old), average_by_hand(history, parameters))


def test_resume_extends_a_finished_run_and_refuses_a_finished_one(small_cache, tmp_path, configs):
    cfg, policy_cfg = configs(small_cache, tmp_path / "run")
    train(cfg, policy_cfg, **quiet)
    with pytest.raises(HodorError, match="already reached step 20"):
        train(cfg, policy_cfg, resume=True, **quiet)
    cfg.steps = 25
    train(cfg, policy_cfg, resume=True, **quiet)
    assert metrics(tmp_path / "run")[-1]["step"] == 25
    assert json.loads((tmp_path / "run" / "config.json").read_text())["resumed"][0]["from_step"] == 20


def _killed_before_renames(folder):
    shutil.copytree(folder / "last", folder / ".last.tmp")
    (folder / ".last.tmp" / MODEL_NAME).unlink()  # the new checkpoint half written


def _killed_between_renames(folder):
    shutil.copytree(folder / "last", folder / ".last.tmp")
    (folder / "last").rename(folder / "last.old")  # no `last` at all


def _killed_after_renames(folder):
    shutil.copytree(folder / "last", folder / "last.old")  # the replaced checkpoint not yet removed


def _killed_removing_the_old(folder):
    _killed_after_renames(folder)
    (folder / "last.old" / MODEL_NAME).unlink()  # partly removed


@pytest.mark.parametrize("kill", [_killed_before_renames, _killed_between_renames, _killed_after_renames, _killed_removing_the_old])
def test_a_save_killed_at_any_point_still_resumes(small_cache, tmp_path, configs, kill):
    """Whatever a kill during the save of checkpoints/last leaves (replace_dir: write .last.tmp, rename last to
    last.old, rename .last.tmp to last, remove last.old), --resume continues from a complete checkpoint to the
    weights of a resume after a clean save, and the next saves leave nothing behind."""
    for run in ("clean", "killed"):
        cfg, policy_cfg = configs(small_cache, tmp_path / run)
        train(cfg, policy_cfg, **quiet)  # 20 steps
        folder = tmp_path / run / "checkpoints"
        if run == "killed":
            kill(folder)
        train(replace(cfg, steps=25), policy_cfg, resume=True, **quiet)
    assert not (folder / "last.old").exists() and not (folder / ".last.tmp").exists()
    assert_same_weights(weights(tmp_path / "clean"), weights(tmp_path / "killed"))


def test_a_run_saved_before_the_privileged_state_resumes(small_cache, tmp_path, configs):
    cfg, policy_cfg = configs(small_cache, tmp_path / "run", steps=4)
    train(cfg, policy_cfg, **quiet)
    path = tmp_path / "run" / "config.json"
    saved = json.loads(path.read_text())
    del saved["cache"]["spec"]["privileged_dim"]  # as a run written before the field existed
    path.write_text(json.dumps(saved))
    cfg.steps = 6
    train(cfg, policy_cfg, resume=True, **quiet)
    assert metrics(tmp_path / "run")[-1]["step"] == 6


def test_lr_schedule_warms_up_then_decays_to_the_minimum(small_cache, tmp_path, configs):
    cfg, _ = configs(small_cache, tmp_path, steps=100, warmup_steps=10, lr=1e-3, min_lr_ratio=0.1)
    assert lr_at(5, cfg) == pytest.approx(5e-4) and lr_at(10, cfg) == pytest.approx(1e-3)
    assert lr_at(100, cfg) == pytest.approx(1e-4) and lr_at(55, cfg) == pytest.approx(5.5e-4)


def test_existing_run_folder_needs_resume_or_overwrite(small_cache, tmp_path, configs):
    cfg, policy_cfg = configs(small_cache, tmp_path / "run", steps=2)
    train(cfg, policy_cfg, **quiet)
    with pytest.raises(HodorError, match="already exists: pass `resume`"):
        train(cfg, policy_cfg, **quiet)
    train(cfg, policy_cfg, overwrite=True, **quiet)
    assert [r["step"] for r in metrics(tmp_path / "run")] == [1, 2]
    other = tmp_path / "notes"
    other.mkdir()
    (other / "todo.txt").write_text("keep me")
    cfg.out = str(other)
    with pytest.raises(HodorError, match="not a hodor run folder"):
        train(cfg, policy_cfg, overwrite=True, **quiet)
    assert (other / "todo.txt").is_file()
    cfg.out = str(tmp_path / "nothing")
    with pytest.raises(HodorError, match="no checkpoints/last/ to resume from"):
        train(cfg, policy_cfg, resume=True, **quiet)


@pytest.mark.parametrize("levels,policy", [
    ("scene", {}),
    ("scene,objects", {"head": "cls", "head_hidden": (32,)}),
    ("dense", {"use_state": False}),
    ("scene,objects,parts", {"camera_levels": ("wrist=scene",), "horizon": 3, "n_action_steps": 2}),
])
def test_ablations_train_from_the_same_cache(small_cache, tmp_path, levels, policy, configs):
    run = train(*configs(small_cache, tmp_path / "run", levels=levels, policy=policy, steps=3), **quiet)
    loaded = SlotTreePolicy.from_pretrained(run)
    assert {c.key: c.levels for c in loaded.config.cameras}["observation.images.wrist"] == (("scene",) if "camera_levels" in policy else tuple(levels.split(",")))


def test_streamed_cache_trains_the_same_weights(small_cache, tmp_path, configs):
    memory = train(*configs(small_cache, tmp_path / "memory", steps=6, block_frames=4, shuffle_blocks=3), **quiet)
    stream = train(*configs(small_cache, tmp_path / "stream", steps=6, block_frames=4, shuffle_blocks=3, load="stream"), **quiet)
    assert_same_weights(weights(memory), weights(stream))


@pytest.mark.slow
def test_learns_the_object_box_and_the_scene_alone_cannot(box_cache, tmp_path, configs):
    results = {}
    for levels in ("scene,objects,parts", "scene"):
        run = train(*configs(box_cache, tmp_path / levels, levels=levels, policy={"use_state": False, "dropout": 0.0},
                             steps=300, batch_size=32, lr=1e-3, val_fraction=0.3, val_every=300, log_every=50), **quiet)
        results[levels] = metrics(run)[-1]
    full, scene = results["scene,objects,parts"], results["scene"]
    assert full["val_loss"] < 0.5 * full["val_mean_action_loss"]
    assert scene["val_loss"] > 0.8 * scene["val_mean_action_loss"] and scene["val_loss"] > 2 * full["val_loss"]


@pytest.mark.slow
def test_the_scene_alone_fits_when_the_scene_feature_carries_the_box(tmp_path, configs):
    cache = make_synthetic_cache(tmp_path / "scene-box.zarr", scene_carries_box=True)
    run = train(*configs(cache, tmp_path / "run", levels="scene", policy={"use_state": False, "dropout": 0.0},
                         steps=300, batch_size=32, lr=1e-3, val_fraction=0.3, val_every=300, log_every=50), **quiet)
    last = metrics(run)[-1]
    assert last["val_loss"] < 0.5 * last["val_mean_action_loss"]


def test_a_cache_without_state_trains_and_acts_without_it(tmp_path, configs):
    cache = make_synthetic_cache(tmp_path / "stateless.zarr", lengths=(6, 5, 7), state_dim=0)
    run = train(*configs(cache, tmp_path / "run", steps=3), **quiet)
    policy = SlotTreePolicy.from_pretrained(run)
    assert policy.config.state_dim == 0 and policy.state_proj is None
    from hodor_schemas import open_cache, read_tree

    root = open_cache(cache)
    trees = {key: read_tree(root, key, slice(0, 1)).frame(0) for key in root.attrs["cameras"]}
    assert policy.select_action(trees).shape == (7,)


@pytest.mark.parametrize("mode", ["mean_std", "min_max"])
@pytest.mark.parametrize("episodes", [(), (1, 3, 4)])
def test_a_checkpoint_normalises_with_the_statistics_of_its_episodes(small_cache, tmp_path, configs, mode, episodes):
    # Every episode of the cache, or only those of --episodes: a policy trained on a few demonstrations of a
    # larger cache must not carry the other demonstrations' action range. The held-out validation episodes
    # count, as they do in the cache's own statistics.
    run = train(*configs(small_cache, tmp_path / "run", levels="scene", policy={"normalization": mode}, episodes=episodes,
                         steps=2, log_every=1, val_every=2, save_every=2, read_workers=0), **quiet)
    root = zarr.open_group(str(small_cache), mode="r")
    assert root["episodes/index"][:].tolist() == list(range(6))  # dataset episode i is at position i
    starts, lengths = root["episodes/start"][:], root["episodes/length"][:]
    rows = np.concatenate([np.arange(starts[e], starts[e] + lengths[e]) for e in episodes or range(6)])
    policy = SlotTreePolicy.from_pretrained(run)
    for name, norm in (("action", policy.action_norm), ("state", policy.state_norm)):
        frames = root[f"frames/{name}"][:].astype(np.float64)
        x = frames[rows]
        if episodes:  # otherwise the cache's statistics would pass as well
            assert not np.allclose(x.mean(0), frames.mean(0), atol=1e-3), name
        if mode == "mean_std":
            shift, scale = x.mean(0), x.std(0)
        else:
            shift, scale = (x.max(0) + x.min(0)) / 2, (x.max(0) - x.min(0)) / 2
        np.testing.assert_allclose(norm.shift.numpy(), shift, rtol=1e-5, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(norm.scale.numpy(), scale, rtol=1e-5, atol=1e-6, err_msg=name)


def _state_action(trees, state):
    """Actions a fixed smooth function of the state (T, 7), which no slot carries."""
    weights = np.random.default_rng(7).normal(size=(state.shape[1], 7))
    return np.tanh(state @ weights).astype(np.float32)


def test_state_only_policy_learns_actions_of_the_state(tmp_path, configs):
    cache = make_synthetic_cache(tmp_path / "state.zarr", lengths=(30, 25, 35, 28), action_fn=_state_action)
    run = train(*configs(cache, tmp_path / "run", levels="none", policy={"dropout": 0.0}, steps=150, batch_size=32,
                         lr=1e-3, val_fraction=0.25, val_every=150, log_every=50, read_workers=0), **quiet)
    rows = metrics(run)
    assert rows[-1]["loss"] < 0.5 * rows[0]["loss"]
    assert rows[-1]["val_loss"] < 0.5 * rows[-1]["val_mean_action_loss"]
    policy = SlotTreePolicy.from_pretrained(run)
    assert policy.config.cameras == () and not any(k.startswith(("scene_proj", "slot_proj")) for k in policy.state_dict())
    assert policy.select_action(state=np.zeros(7, np.float32)).shape == (7,)


def test_levels_none_needs_the_state(tmp_path, configs):
    stateless = make_synthetic_cache(tmp_path / "stateless.zarr", lengths=(6, 5), state_dim=0)
    with pytest.raises(HodorError, match="only the state, but the cache has none"):
        configs(stateless, tmp_path / "run", levels="none")
    cache = make_synthetic_cache(tmp_path / "c.zarr", lengths=(6, 5))
    with pytest.raises(HodorError, match="nothing to read"):
        configs(cache, tmp_path / "run", levels="none", policy={"use_state": False})
    # A camera with levels none is left out; the others are read.
    _, policy_cfg = configs(cache, tmp_path / "run", levels="none", policy={"camera_levels": ("wrist=scene",)})
    assert [(c.key, c.levels) for c in policy_cfg.cameras] == [("observation.images.wrist", ("scene",))]


def test_a_non_finite_loss_stops_training_and_keeps_the_last_good_checkpoint(tmp_path, configs):
    cache = make_synthetic_cache(tmp_path / "c.zarr", lengths=(12, 9, 15))
    cfg, policy_cfg = configs(cache, tmp_path / "run", steps=4, save_every=4, log_every=2, val_fraction=0.0)
    train(cfg, policy_cfg, **quiet)
    good = weights(tmp_path / "run")
    root = zarr.open_group(str(cache), mode="r+")
    root["frames/action"][:] = np.nan  # the data goes bad after the first checkpoint
    cfg.steps = 8
    with pytest.raises(HodorError, match=r"not finite from step 5 \(NaN or inf\): checkpoints/last is step 4"):
        train(cfg, policy_cfg, resume=True, **quiet)
    assert_same_weights(weights(tmp_path / "run"), good)
    assert max(row["step"] for row in metrics(tmp_path / "run")) == 4

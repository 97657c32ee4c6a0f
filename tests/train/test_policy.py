"""The policy model: save/load, invariances, the online interface, config validation."""

import numpy as np
import pytest
import torch

from hodor_schemas import HodorError, SlotTree
from hodor_train.config import CameraInput, PolicyConfig
from hodor_train.policy import SlotTreePolicy

CAMERAS = (
    CameraInput("observation.images.top", ("scene", "objects", "parts"), scene_dim=12, slot_dim=8),
    CameraInput("observation.images.wrist", ("scene", "objects", "parts"), scene_dim=12, slot_dim=8),
)


def make_policy(head="concat", seed=0, **kw):
    torch.manual_seed(seed)
    # A single-step policy unless a test asks for chunks (hodor train's default executes chunks of 8 ensembled).
    kw = {"horizon": 1, "temporal_ensemble": False, **kw}
    cfg = PolicyConfig(cameras=kw.pop("cameras", CAMERAS), num_objects=3, action_dim=7, state_dim=kw.pop("state_dim", 7), width=32, heads=2,
                       head=head, head_hidden=(32,), dropout=0.0, **kw)
    policy = SlotTreePolicy(cfg).eval()
    rng = np.random.default_rng(seed)
    stats = {"mean": rng.normal(size=7), "std": rng.uniform(0.5, 2, 7), "min": -np.ones(7), "max": np.ones(7)}
    policy.action_norm.set_stats(stats, "mean_std")
    if policy.state_norm is not None:
        policy.state_norm.set_stats(stats, "mean_std")
    return policy


def test_save_and_load_are_bit_exact(tmp_path, random_batch):
    policy = make_policy()
    batch = random_batch(policy.config)
    policy.save_pretrained(tmp_path / "run" / "checkpoints" / "last", {"for_results": False, "encoder": {"preset": "tiny-random"}})
    for path in (tmp_path / "run", tmp_path / "run" / "checkpoints" / "last"):
        loaded = SlotTreePolicy.from_pretrained(path)
        assert loaded.config == policy.config
        assert loaded.metadata["encoder"] == {"preset": "tiny-random"}
        for (name, a), (_, b) in zip(policy.state_dict().items(), loaded.state_dict().items()):
            assert torch.equal(a, b), name
        assert torch.equal(policy.predict_action_chunk(batch), loaded.predict_action_chunk(batch))


def test_from_pretrained_rejects_a_folder_without_checkpoint(tmp_path):
    with pytest.raises(HodorError, match="holds no model.safetensors"):
        SlotTreePolicy.from_pretrained(tmp_path)


def _permute_parts(batch, perm):
    out = {**batch, "trees": {}}
    for cam, tree in batch["trees"].items():
        out["trees"][cam] = {k: v[:, perm] if k.startswith("part_") else v for k, v in tree.items()}
    return out


@pytest.mark.parametrize("head", ["concat", "cls"])
def test_output_is_invariant_to_the_order_of_parts(head, random_batch):
    policy = make_policy(head)
    batch = random_batch(policy.config, B=6)
    expected = policy.predict(batch)
    P = batch["trees"][CAMERAS[0].key]["part_valid"].shape[1]
    for seed in range(3):
        perm = torch.from_numpy(np.random.default_rng(seed).permutation(P))
        torch.testing.assert_close(policy.predict(_permute_parts(batch, perm)), expected, rtol=0, atol=1e-5)


@pytest.mark.parametrize("head", ["concat", "cls"])
def test_invalid_slots_change_nothing(head, random_batch):
    policy = make_policy(head)
    batch = random_batch(policy.config, B=6)
    expected = policy.predict(batch)

    g = torch.Generator().manual_seed(0)
    noisy = {**batch, "trees": {}}
    for cam, tree in batch["trees"].items():
        t = dict(tree)
        for level in ("object", "part"):
            invalid = ~t[f"{level}_valid"]
            t[f"{level}_feature"] = torch.where(invalid[..., None], 100 * torch.randn(t[f"{level}_feature"].shape, generator=g).half(), t[f"{level}_feature"])
            t[f"{level}_box"] = torch.where(invalid[..., None], torch.rand(t[f"{level}_box"].shape, generator=g), t[f"{level}_box"])
        # Five extra part slots, invalid, holding random features, boxes and even a parent index.
        B, D = t["part_feature"].shape[0], t["part_feature"].shape[2]
        t["part_feature"] = torch.cat([t["part_feature"], torch.randn(B, 5, D, generator=g).half()], 1)
        t["part_box"] = torch.cat([t["part_box"], torch.rand(B, 5, 4, generator=g)], 1)
        t["part_valid"] = torch.cat([t["part_valid"], torch.zeros(B, 5, dtype=torch.bool)], 1)
        t["part_parent"] = torch.cat([t["part_parent"], torch.randint(0, 3, (B, 5), generator=g, dtype=torch.int16)], 1)
        noisy["trees"][cam] = t
    torch.testing.assert_close(policy.predict(noisy), expected, rtol=0, atol=1e-5)


def test_every_level_and_the_state_reach_the_output(random_batch):
    policy = make_policy()
    batch = random_batch(policy.config, B=2)
    expected = policy.predict(batch)
    cam = CAMERAS[0].key
    for name in ("scene_feature", "object_box", "part_feature"):
        changed = {**batch, "trees": {**batch["trees"], cam: {**batch["trees"][cam], name: batch["trees"][cam][name] + 1}}}
        assert not torch.allclose(policy.predict(changed), expected), name
    assert not torch.allclose(policy.predict({**batch, "state": batch["state"] + 1}), expected)


@pytest.mark.parametrize("levels,head", [(("scene",), "concat"), (("scene", "objects"), "cls"), (("dense",), "concat"), (("scene", "dense"), "cls")])
def test_level_ablations_build_and_run(levels, head, random_batch):
    cameras = tuple(CameraInput(c.key, levels, c.scene_dim, c.slot_dim, dense_grid=(2, 3)) for c in CAMERAS)
    policy = make_policy(head, cameras=cameras)
    assert policy.predict(random_batch(policy.config, B=3)).shape == (3, 1, 7)


def _frame_trees(batch, b=0):
    trees = {}
    for cam, tree in batch["trees"].items():
        trees[cam] = SlotTree(**{k: v[b].numpy() for k, v in tree.items()})
    return trees


def test_select_action_executes_a_chunk_then_predicts_again(random_batch):
    policy = make_policy(horizon=4, n_action_steps=2)
    batch = random_batch(policy.config, B=1)
    chunk = policy.predict_action_chunk(batch)[0].numpy()  # (4, 7)
    trees, state = _frame_trees(batch), batch["state"][0].numpy()
    calls = []
    original = policy.predict
    policy.predict = lambda b: calls.append(1) or original(b)
    first = [policy.select_action(trees, state) for _ in range(2)]
    np.testing.assert_array_equal(np.stack(first), chunk[:2])
    assert first[0].shape == (7,) and len(calls) == 1
    policy.select_action(trees, state)
    assert len(calls) == 2
    policy.reset()
    np.testing.assert_array_equal(policy.select_action(trees, state), chunk[0])
    assert len(calls) == 3


def test_select_action_reports_missing_inputs(random_batch):
    policy = make_policy()
    batch = random_batch(policy.config, B=1)
    trees, state = _frame_trees(batch), batch["state"][0].numpy()
    with pytest.raises(HodorError, match="pass state"):
        policy.select_action(trees)
    with pytest.raises(HodorError, match="no tree for camera observation.images.wrist"):
        policy.select_action({CAMERAS[0].key: trees[CAMERAS[0].key]}, state)


@pytest.mark.parametrize("change,message", [
    ({"head": "mean"}, "unknown head"),
    ({"width": 30, "heads": 4}, "multiple of heads"),
    ({"horizon": 2, "n_action_steps": 3}, "n-action-steps"),
    ({"normalization": "zscore"}, "unknown normalization"),
    ({"cameras": (), "state_dim": 0}, "reads nothing"),
])
def test_policy_config_is_validated(change, message):
    base = {"cameras": CAMERAS, "num_objects": 3, "action_dim": 7, "state_dim": 7}
    with pytest.raises(HodorError, match=message):
        PolicyConfig(**{**base, **change})


def test_head_widths_default_to_the_paper():
    base = {"cameras": CAMERAS, "num_objects": 3, "action_dim": 7, "state_dim": 0}
    assert PolicyConfig(**base).head_hidden == (512, 256, 128)
    assert PolicyConfig(**base, head="cls").head_hidden == (1024, 1024)
    cfg = PolicyConfig(**base, horizon=5, temporal_ensemble=False)
    assert cfg.n_action_steps == 5 and PolicyConfig.from_dict(cfg.to_dict()) == cfg
    assert PolicyConfig(**base).n_action_steps == 1  # chunks of 8, ensembled: a chunk every step


def test_object_slots_read_one_object_of_a_larger_cache(random_batch):
    # A policy reading slot 1 of a 3-object cache computes what the same weights compute on a cache holding
    # only that object (its parts renumbered as object 0's).
    torch.manual_seed(0)
    common = dict(cameras=CAMERAS, action_dim=7, state_dim=7, width=32, heads=2, head_hidden=(32,), dropout=0.0)
    subset = SlotTreePolicy(PolicyConfig(num_objects=1, object_slots=(1,), parts_per_object=3, **common)).eval()
    alone = SlotTreePolicy(PolicyConfig(num_objects=1, **common)).eval()
    alone.load_state_dict(subset.state_dict())
    full = random_batch(PolicyConfig(num_objects=3, **common), B=5, seed=3)
    single = {"trees": {}, "state": full["state"]}
    for cam, tree in full["trees"].items():
        t = dict(tree)
        for name in ("object_feature", "object_box", "object_valid"):
            t[name] = tree[name][:, 1:2]
        for name in ("part_feature", "part_box", "part_valid"):
            t[name] = tree[name][:, 3:6]
        t["part_parent"] = torch.where(tree["part_parent"][:, 3:6] >= 0, 0, -1).to(tree["part_parent"].dtype)
        single["trees"][cam] = t
    torch.testing.assert_close(subset.predict(full), alone.predict(single))
    # The other objects' slots change nothing.
    changed = {"trees": {c: {**t, "object_feature": t["object_feature"] * 5} for c, t in full["trees"].items()}, "state": full["state"]}
    for c, t in changed["trees"].items():
        t["object_feature"][:, 1] = full["trees"][c]["object_feature"][:, 1]
    torch.testing.assert_close(subset.predict(changed), subset.predict(full))


def test_state_only_policy_saves_loads_bit_exactly_and_acts_without_trees(tmp_path, random_batch):
    policy = make_policy(cameras=())
    assert policy.head_tokens() == 2 and policy.box_proj is None  # CLS and state
    batch = random_batch(policy.config, B=1)
    policy.save_pretrained(tmp_path / "last")
    loaded = SlotTreePolicy.from_pretrained(tmp_path / "last")
    assert loaded.config == policy.config and loaded.config.cameras == ()
    assert policy.state_dict().keys() == loaded.state_dict().keys()
    for (name, a), (_, b) in zip(policy.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), name
    state = batch["state"][0].numpy()
    np.testing.assert_array_equal(loaded.select_action(state=state), policy.predict_action_chunk({"trees": {}, "state": batch["state"]})[0, 0].numpy())
    assert not np.allclose(loaded.select_action(state=state + 1), loaded.select_action(state=state))
    with pytest.raises(HodorError, match="pass state"):
        loaded.select_action()


def test_a_policy_without_state_acts_on_trees_alone(random_batch):
    policy = make_policy(state_dim=0)
    batch = random_batch(policy.config, B=1)
    assert policy.state_proj is None and policy.head_tokens() == 1 + 2 * (1 + 3 + 3)
    np.testing.assert_array_equal(policy.select_action(_frame_trees(batch)), policy.predict_action_chunk(batch)[0, 0].numpy())


def _oracle(seed=0, **kw):
    """A state-only policy with the privileged token (the bench's oracle), its normalisers set."""
    policy = make_policy(cameras=(), privileged_dim=2, seed=seed, **kw)
    policy.privileged_norm.set_stats({"mean": np.zeros(2), "std": np.full(2, 0.05), "min": -np.ones(2), "max": np.ones(2)}, "mean_std")
    return policy


def test_the_oracle_reads_its_privileged_state_and_round_trips(tmp_path):
    policy = _oracle()
    assert policy.head_tokens() == 3  # CLS, state, privileged state
    state, offset = np.linspace(-1, 1, 7).astype(np.float32), np.array([0.05, -0.03], np.float32)
    policy.save_pretrained(tmp_path / "last")
    loaded = SlotTreePolicy.from_pretrained(tmp_path / "last")
    assert loaded.config.privileged_dim == 2
    for (name, a), (_, b) in zip(policy.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), name
    np.testing.assert_array_equal(loaded.select_action(state=state, privileged=offset), policy.select_action(state=state, privileged=offset))
    # Where the furniture stands changes what the oracle does: the token reaches the output.
    assert not np.allclose(loaded.select_action(state=state, privileged=offset), loaded.select_action(state=state, privileged=-offset))
    with pytest.raises(HodorError, match="privileged state: pass privileged"):
        loaded.select_action(state=state)


def test_temporal_ensembling_averages_the_overlapping_chunks_with_acts_weights():
    coeff, H = 0.3, 4
    policy = _oracle(horizon=H, temporal_ensemble=True, temporal_ensemble_coeff=coeff)
    assert policy.config.n_action_steps == 1
    rng = np.random.default_rng(0)
    states = rng.normal(size=(7, 7)).astype(np.float32)
    offset = np.array([0.02, 0.01], np.float32)
    chunks = [policy.predict_action_chunk({"trees": {}, "state": torch.from_numpy(s[None]),
                                           "privileged": torch.from_numpy(offset[None])})[0].numpy() for s in states]  # each (H, A)
    policy.reset()
    executed = [policy.select_action(state=s, privileged=offset) for s in states]
    for t, action in enumerate(executed):
        # By hand: every chunk predicted at step s <= t with t - s < H gives its action t - s; the oldest weighs most.
        live = [s for s in range(t + 1) if t - s < H]
        weights = np.exp(-coeff * np.arange(len(live)))
        expected = sum(w * chunks[s][t - s] for w, s in zip(weights, live)) / weights.sum()
        np.testing.assert_allclose(action, expected, rtol=1e-5, atol=1e-6)
    policy.reset()  # a new episode starts with no chunk in memory
    np.testing.assert_allclose(policy.select_action(state=states[3], privileged=offset), chunks[3][0], rtol=1e-6)


@pytest.mark.parametrize("chunking", [{"horizon": 4, "temporal_ensemble": True, "temporal_ensemble_coeff": 0.3},
                                      {"horizon": 4, "n_action_steps": 3}])
def test_environments_acted_for_together_act_as_each_alone(chunking, random_batch):
    """B environments in one select_action call get the actions each would get alone, queue and ensemble kept per
    slot; resetting one slot starts its episode again and leaves the others' going on."""
    together, alone = make_policy(**chunking), make_policy(**chunking)
    frames = [random_batch(together.config, B=3) for _ in range(5)]  # 5 steps of 3 environments
    got, expected = [], []
    for t, batch in enumerate(frames):
        if t == 3:
            together.reset([1])  # environment 1 starts a new episode at step 3
        trees = {cam: SlotTree(**{k: v.numpy() for k, v in tree.items()}) for cam, tree in batch["trees"].items()}
        got.append(together.select_action(trees, batch["state"].numpy(), envs=[0, 1, 2]))  # (3, A)
        step = []
        for env in range(3):
            alone.reset()
            for s in range(3 if env == 1 and t >= 3 else 0, t + 1):  # replays env's episode so far, one environment
                action = alone.select_action(_frame_trees(frames[s], env), frames[s]["state"][env].numpy())
            step.append(action)
        expected.append(np.stack(step))
    assert got[0].shape == (3, 7)
    np.testing.assert_allclose(np.stack(got), np.stack(expected), rtol=1e-5, atol=1e-6)
    # Slots need not be 0..B-1: the rows of a call are the slots it names.
    together.reset()
    one = together.select_action(_frame_trees(frames[0], 2), frames[0]["state"][2].numpy())
    together.reset()
    trees = {cam: SlotTree(**{k: v[2:].numpy() for k, v in tree.items()}) for cam, tree in frames[0]["trees"].items()}
    np.testing.assert_allclose(together.select_action(trees, frames[0]["state"][2:].numpy(), envs=[7])[0], one, rtol=1e-5, atol=1e-6)
    with pytest.raises(HodorError, match="different batch sizes"):
        together.select_action(trees, frames[0]["state"][1:].numpy(), envs=[7])
    with pytest.raises(HodorError, match="3 frames for 1 environment slots"):
        together.select_action({cam: SlotTree.stack([t] * 3) for cam, t in _frame_trees(frames[0]).items()}, frames[0]["state"].numpy(), envs=[7])


def test_temporal_ensembling_needs_a_chunk_executed_one_step_at_a_time():
    base = {"cameras": (), "num_objects": 0, "action_dim": 7, "state_dim": 7}
    assert PolicyConfig(**base, horizon=8, temporal_ensemble=True).n_action_steps == 1
    with pytest.raises(HodorError, match="n-action-steps must be 1 .got 4.; turn the ensemble off"):
        PolicyConfig(**base, horizon=8, n_action_steps=4, temporal_ensemble=True)


def test_a_config_written_before_the_ensemble_executes_its_chunks_as_it_did():
    written = PolicyConfig(cameras=(), num_objects=0, action_dim=7, state_dim=7, horizon=8, n_action_steps=8, temporal_ensemble=False).to_dict()
    del written["temporal_ensemble"], written["temporal_ensemble_coeff"]
    loaded = PolicyConfig.from_dict(written)
    assert not loaded.temporal_ensemble and loaded.n_action_steps == 8


def test_boxes_enter_the_tokens_normalised_by_their_statistics(random_batch):
    policy = make_policy(box_normalization=True)
    mean, std = np.array([0.3, 0.4, 0.5, 0.6]), np.array([0.05, 0.02, 0.05, 0.02])
    for norm in policy.box_norm.values():
        norm.set_stats({"mean": mean, "std": std, "min": mean - 1, "max": mean + 1}, "mean_std")
    batch = random_batch(policy.config, B=2)
    tree = batch["trees"][CAMERAS[0].key]
    valid = tree["object_valid"].bool()
    tokens = policy._slot_tokens(0, "objects", tree["object_feature"], tree["object_box"], valid)
    by_hand = policy.slot_proj["0"](torch.where(valid[..., None], tree["object_feature"].float(), 0.0)) + policy.box_proj(
        torch.where(valid[..., None], (tree["object_box"].float() - torch.tensor(mean).float()) / torch.tensor(std).float(), 0.0))
    torch.testing.assert_close(tokens, by_hand)
    # A box 2 cm (a hundredth of the frame) to the right moves the normalised input by a fifth of a unit, not a hundredth.
    moved = {**tree, "object_box": tree["object_box"] + torch.tensor([0.01, 0.0, 0.01, 0.0])}
    shift = policy._slot_tokens(0, "objects", moved["object_feature"], moved["object_box"], valid) - tokens
    raw = make_policy(box_normalization=False)
    raw_shift = raw._slot_tokens(0, "objects", moved["object_feature"], moved["object_box"], valid) - raw._slot_tokens(
        0, "objects", tree["object_feature"], tree["object_box"], valid)
    assert shift[valid].norm() > 10 * raw_shift[valid].norm()


def test_box_statistics_come_from_the_valid_boxes_of_the_training_episodes(small_cache):
    import zarr

    from hodor_schemas import spec_from_cache
    from hodor_schemas.slots import field_path
    from hodor_train.config import policy_config_for_cache
    from hodor_train.data import box_stats

    root = zarr.open_group(str(small_cache), mode="r")
    cfg = policy_config_for_cache(spec_from_cache(root), width=32, heads=2)
    stats = box_stats(root, cfg, (1, 2))
    rows = np.r_[12:12 + 9 + 15]  # episodes 1 and 2 of lengths (12, 9, 15, ...)
    boxes = root[field_path(cfg.cameras[1].key, "part_box")][:][rows]
    valid = root[field_path(cfg.cameras[1].key, "part_valid")][:][rows]
    np.testing.assert_allclose(stats[(1, "parts")]["mean"], boxes[valid].mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats[(1, "parts")]["std"], boxes[valid].std(0), rtol=1e-4)
    assert set(stats) == {(0, "objects"), (0, "parts"), (1, "objects"), (1, "parts")}

"""Where does behaviour cloning reach the kitchen's experts? The oracle and blind policies, without rendering.

The bench's two brackets need no camera: the state-only policy reads the joint state, the oracle the joint
state plus the episode's furniture offset (what vision has to find), alone or, as the bench's now, with the
task's target relative to the hand (`Cell.privileged_input`). Both are `SlotTreePolicy` (the bench's own
model, `--levels none`, with `--privileged` for the oracle), trained with `hodor train`'s optimiser, schedule
and moving average, and evaluated closed loop with `hodor eval`'s agent and step caps, from the bench's
evaluation seeds. Only the data path differs: demonstrations are collected in-process without rendering
(the expert's labels, the recording's action noise), so a cell costs minutes, not the hour a recording and
its precompute would. Each finished cell is a line of OUT/cells.jsonl and is skipped on a rerun, so an
interrupted plan resumes; demonstrations are kept in OUT/demos/.

    python scripts/experiments/bc_regime.py OUT --plan scale       # run a plan (see PLANS)
    python scripts/experiments/bc_regime.py OUT --plan longer --task "bottom burner" --seed 0   # some of its cells
    python scripts/experiments/bc_regime.py OUT --table            # the finished cells as a markdown table
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from hodor_schemas.cache_layout import frame_stats
from hodor_bench.bench import EVAL_SEED
from hodor_bench.evaluate import ExpertAgent, PolicyAgent, evaluate
from hodor_sim.experts import EXPERTS, CartesianController, ControllerConfig, make_expert
from hodor_sim.end_effector import EndEffectorExecutor
from hodor_sim.experts.base import ScriptedExpert
from hodor_sim.experts.tasks import BottomBurnerExpert, SwingDoorExpert
from hodor_sim.furniture import sample_offset
from hodor_sim.kitchen import ACTION_DIM, ACTION_HIGH, ACTION_LOW, ARM_DOF, KitchenConfig, KitchenEnv, episode_streams
from hodor_sim.record import RecordConfig
from hodor_train.config import PolicyConfig, TrainConfig
from hodor_train.data import action_targets
from hodor_train.ema import EMA
from hodor_train.policy import SlotTreePolicy
from hodor_train.train import lr_at, make_optimizer, seed_everything


@dataclass(frozen=True)
class Cell:
    """One trained and evaluated policy."""

    task: str = "microwave"
    demos: int = 100
    steps: int = 10_000
    privileged: bool = True
    """The oracle (joint state + furniture offset); False: the blind state-only policy."""
    privileged_input: str = "offset"
    """What the oracle is handed: `offset`, the furniture offset alone (2); `target`, the kitchen's
    `privileged_state` (5, the bench's), the offset with the task's target site relative to the hand at every step:
    the same knowledge, but in the frame the reach is made in, so that the policy need not learn the arm's forward
    kinematics to know how far the hand is from the knob."""
    horizon: int = 8
    temporal_ensemble_coeff: float | None = 0.01
    n_action_steps: int = 0
    seed: int = 0
    batch_size: int = 64
    lr: float = 3e-4
    width: int = 256
    dropout: float = 0.1
    layout_range: float = 0.10
    demo_range: float | None = None
    """Half-width (m) of the demonstrations' layout offsets; None: `layout_range`, where the rollouts' are drawn. A
    wider one puts the rollouts' corners inside the demonstrations' range instead of on its edge."""
    layouts: str = "uniform"
    """How the demonstrations' furniture offsets are drawn: `uniform`, each from its seed independently (seeds 0, 1,
    ...); `stratified`, one in each cell of a sqrt(demos) x sqrt(demos) grid over the range (the first seeds whose
    offsets fall there, in a fixed shuffled order of the cells), so that no corner is left thin."""
    action_noise: float = RecordConfig.ACTION_NOISE
    noise_correlation: float = 0.0
    """AR(1) coefficient of the demonstrations' execution noise (stationary standard deviation `action_noise`): 0 is
    the recording's, independent at every step; near 1 it drifts the arm off the expert's path for several steps,
    whose clean labels then show the way back (DART's argument), which independent noise of the same size
    averages out within a step or two."""
    integral_gain: float = ControllerConfig.integral_gain
    """The demonstrating expert's integral gain, given explicitly: ControllerConfig's, which the cells were measured
    with, also where `hodor sim record`'s expert now has its own (the bottom burner's 0, found by these cells)."""
    swing_tolerances: tuple[float, float] = (0.015, 0.01)
    """The swing-door experts' entry and hook tolerances (m; `SwingDoorSpec`), given explicitly like the integral gain:
    the ones the cells were measured with first, also where `hodor sim record`'s hinge cabinet now has its own."""
    burner_turn: tuple[float, float | None] = (1.0, None)
    """The bottom burner expert's `turn` and `turn_lead` (rad), given explicitly the same way: (1.0, None) is the roll
    ramped over the turn's steps that the cells were measured with first."""
    actions: str = "joint"
    """`joint`: the kitchen's joint velocities (9), the expert's action. `ee`: the expert's end-effector target
    relative to the hand (position 3 m, rotation vector 3 rad, finger openings 2 m), executed by a Cartesian
    controller with the expert's gains and posture, in the demonstrations as in the rollouts: a furniture offset
    then shifts the target instead of changing the joint velocities nonlinearly across the arm's configuration.
    `compensated`: the joint velocities less the gravity feed-forward in them (`gravity_action`), which execution adds
    back from the simulator's state, as a real arm's own gravity compensation would: the policy predicts where the
    joints should go, not also the configuration-dependent offset that holds the arm up."""
    scripted_ready: bool = False
    """The expert's joint-space move to its `ready` pose (a fixed pose, whatever the layout) runs scripted in the
    demonstrations and the rollouts alike, as a reset to a home pose would: its steps are no training samples and
    the policy takes over from the script's next phase. A Cartesian move there, which the `ee` action space would
    make of it, leaves the microwave's arm on another branch in 16 of 26 episodes."""
    motion: bool = False
    """The state input also holds the joint state's change since the previous step (zero at an episode's first):
    two frames of history, which show how fast the arm moves."""
    rollouts: int = 20
    max_steps: int | None = None
    """The rollouts' step cap; None: `hodor eval`'s (twice the expert's mean episode length on the task)."""
    privileged_lag: int = 0
    """Steps by which the oracle's training input runs ahead of its frame: 1 hands each frame the next frame's
    privileged state (the last frame of an episode keeps its own), as `hodor sim record` stored it before the fix
    that reads it before the step; evaluation hands the current one. 0: aligned."""
    held_out: int = 0
    """Rollouts also run from the held-out starts (`HELD_OUT_SEED` on), on which no setting was chosen: every earlier
    knob was read on the bench's own starts, so their rates there are biased upwards by the choosing; 0: none."""

    def __post_init__(self) -> None:
        if self.motion and self.scripted_ready:
            raise ValueError("motion with scripted_ready: the change at the policy's first step would span the script's")

    @property
    def key(self) -> str:
        return json.dumps(_record(self), sort_keys=True)

    @property
    def demo_key(self) -> str:
        correlated = f"-c{self.noise_correlation}" if self.noise_correlation else ""
        space = f"-{self.actions}" if self.actions != "joint" else ""
        ready = "-ready" if self.scripted_ready else ""
        strata = f"-strata{self.demos}" if self.layouts == "stratified" else ""
        target = "-target" if self.privileged_input == "target" else ""
        tolerances = "-t{}-{}".format(*self.swing_tolerances) if self.swing_tolerances != (0.015, 0.01) else ""
        turn = "-turn{}-{}".format(*self.burner_turn) if self.burner_turn != (1.0, None) else ""
        return (f"{self.task.replace(' ', '-')}-r{self.demo_range or self.layout_range}-n{self.action_noise}{correlated}"
                f"-i{self.integral_gain}{space}{ready}{strata}{target}{tolerances}{turn}")


def privileged_input(cell: Cell, env: KitchenEnv) -> np.ndarray:
    """The oracle's privileged state at the env's current step (Cell.privileged_input): (2,) or (5,)."""
    return env.offset.astype(np.float32) if cell.privileged_input == "offset" else env.privileged_state()


def _record(cell: Cell) -> dict:
    """The cell as cells.jsonl records it; the settings added after the first cells (the step cap, the noise's
    correlation, the action space, the scripted move to `ready`, the motion input, the demonstrations' range and
    layouts) are not written at their defaults,
    so that the cells run before them keep their keys."""
    unset = {"max_steps": None, "noise_correlation": 0.0, "motion": False, "actions": "joint", "scripted_ready": False,
             "demo_range": None, "layouts": "uniform", "privileged_input": "offset", "held_out": 0,
             "privileged_lag": 0, "swing_tolerances": (0.015, 0.01),
             "burner_turn": (1.0, None)}
    return {k: v for k, v in asdict(cell).items() if not (k in unset and v == unset[k])}


def with_settings(expert: ScriptedExpert, swing_tolerances: tuple[float, float] | None,
                  burner_turn: tuple[float, float | None] | None) -> ScriptedExpert:
    """`expert` with a swing door's entry and hook tolerances (Cell.swing_tolerances) or the burner's turn and turn
    lead (Cell.burner_turn), on a subclass, so that the kitchen's own expert keeps its defaults; None, or an expert
    of another task: as it is."""
    if isinstance(expert, SwingDoorExpert) and swing_tolerances is not None:
        entry, hook = swing_tolerances
        settings = {"spec": replace(expert.spec, entry_tolerance=entry, hook_tolerance=hook)}
    elif isinstance(expert, BottomBurnerExpert) and burner_turn is not None:
        settings = dict(zip(("turn", "turn_lead"), burner_turn))
    else:
        return expert
    return type(type(expert).__name__, (type(expert),), settings)(expert.env, expert.controller.config)


def collect(cell: Cell, folder: Path, count: int) -> list[dict[str, np.ndarray]]:
    """`count` successful expert episodes of the cell's recording settings (seeds 0, 1, ...; failures skipped),
    as {state (T, 9), privileged (T, 2 or 5; Cell.privileged_input), action (T, 9), or (T, 8) end-effector targets}; kept in folder and extended
    when more are asked for. The seeds tried are kept too (`next_seed`), so the expert's rate shows."""
    path = folder / f"{cell.demo_key}.npz"
    episodes = []
    if path.is_file():
        with np.load(path) as f:
            episodes = [{k: f[f"{i}/{k}"] for k in ("state", "privileged", "action")} for i in range(int(f["count"]))]
        next_seed = int(np.load(path)["next_seed"])
    else:
        next_seed = 0
    if len(episodes) >= count:
        return episodes[:count]
    correlated = cell.noise_correlation > 0
    env = KitchenEnv(KitchenConfig(task=cell.task, render=False, layout="random", layout_range=cell.demo_range or cell.layout_range,
                                   action_noise=0.0 if correlated else cell.action_noise))
    expert = with_settings(make_expert(cell.task, env, ControllerConfig(integral_gain=cell.integral_gain)),
                           cell.swing_tolerances, cell.burner_turn)
    executor = EndEffectorExecutor(env, ControllerConfig(integral_gain=cell.integral_gain), type(expert).posture) if cell.actions == "ee" else None
    rho = cell.noise_correlation
    pools = stratified_seeds(cell.demo_range or cell.layout_range, count) if cell.layouts == "stratified" else None
    failures: dict[int, int] = {}
    while len(episodes) < count:
        # Stratified: the stratum's next seed after any that failed; next_seed then counts the attempts.
        k = len(episodes)
        seed = next_seed if pools is None else pools[k][failures.get(k, 0)]
        obs, states, actions, privileged = env.reset(seed=seed), [], [], []
        noise_rng, noise = np.random.default_rng(seed), np.zeros(ACTION_DIM)
        next_seed += 1
        expert.reset()
        if executor is not None:
            executor.reset()
        while True:
            if cell.scripted_ready and expert.phase == "ready":
                action = expert.act(obs)
            else:
                if executor is None:
                    label = action = expert.act(obs)
                    if cell.actions == "compensated":
                        label = action - gravity_action(expert.controller)
                else:
                    label = executor.label(expert.next_command())
                    action = executor.action(label)
                states.append(obs["state"])
                privileged.append(privileged_input(cell, env))
                actions.append(label)
            if correlated:  # executed with the drifting noise, labelled with the clean action
                noise = rho * noise + np.sqrt(1 - rho**2) * cell.action_noise * noise_rng.standard_normal(noise.shape)
            obs, _, success, info = env.step(action + noise if correlated else action)
            if success or info["truncated"]:
                break
        if success:
            episodes.append({"state": np.stack(states), "privileged": np.stack(privileged), "action": np.stack(actions)})
        else:
            failures[k] = failures.get(k, 0) + 1
    env.close()
    folder.mkdir(parents=True, exist_ok=True)
    arrays = {f"{i}/{k}": v for i, ep in enumerate(episodes) for k, v in ep.items()}
    scratch = path.with_suffix(f".{os.getpid()}.npz")  # plans running side by side may collect the same demonstrations
    np.savez(scratch, count=len(episodes), next_seed=next_seed, **arrays)
    scratch.rename(path)
    return episodes


def stratified_seeds(layout_range: float, count: int, per_stratum: int = 4) -> list[list[int]]:
    """For each cell of a sqrt(count)-sided grid over [-layout_range, layout_range]^2, in a fixed shuffled order (so
    that the first n demonstrations are spread too), the first `per_stratum` seeds whose random-layout offset
    (the episode's layout stream) falls in it."""
    side = round(count**0.5)
    if side * side != count:
        raise ValueError(f"stratified layouts need a square demonstration count, not {count}")
    pools: list[list[int]] = [[] for _ in range(count)]
    seed = 0
    while min(len(p) for p in pools) < per_stratum:
        x, y = np.clip(((sample_offset(episode_streams(seed)[2], layout_range) + layout_range) / (2 * layout_range) * side).astype(int), 0, side - 1)
        if len(pools[y * side + x]) < per_stratum:
            pools[y * side + x].append(seed)
        seed += 1
    return [pools[i] for i in np.random.default_rng(0).permutation(count)]


def gravity_action(controller: CartesianController) -> np.ndarray:
    """(9,) the part of a joint-velocity action that cancels gravity at the controller's env's current state (its
    feed-forward, `CartesianController.gravity_offset`); zero for the fingers."""
    arm = controller.gravity_offset() / controller.offset_per_action
    return np.concatenate([arm, np.zeros(ACTION_DIM - ARM_DOF)]).astype(np.float32)


def with_motion(states: np.ndarray) -> np.ndarray:
    """(T, S) joint states of an episode -> (T, 2S): each with its change since the previous step (zero at the first)."""
    return np.concatenate([states, states - np.concatenate([states[:1], states[:-1]])], axis=1)


class ProbeAgent(PolicyAgent):
    """`hodor eval`'s agent for a cell's policy: the state with its change (Cell.motion), the oracle's privileged
    input (Cell.privileged_input), the scripted move to `ready` (Cell.scripted_ready), and the end-effector action
    executed (Cell.actions `ee`), one kitchen at a time."""

    def __init__(self, policy, cell: Cell):
        super().__init__(policy, None, "")
        self.cell, self._previous, self._experts, self._executors, self._controllers = cell, {}, {}, {}, {}

    def reset(self, slot, obs, env):
        super().reset(slot, obs, env)
        cell = self.cell
        self._previous.pop(slot, None)
        if cell.scripted_ready:
            self._experts[slot] = make_expert(cell.task, env, ControllerConfig(integral_gain=cell.integral_gain))
        if cell.actions == "compensated":
            self._controllers[slot] = CartesianController(env)
        if cell.actions == "ee":
            self._executors[slot] = EndEffectorExecutor(env, ControllerConfig(integral_gain=cell.integral_gain), EXPERTS[cell.task].posture)

    def act(self, slots, obs, envs):
        (slot,), (o,) = slots, obs  # one kitchen at a time: the script and the policy take turns
        expert = self._experts.get(slot)
        if expert is not None and expert.phase == "ready":
            return expert.act(o)[None]  # (1, 9)
        if self.cell.motion:
            o = {**o, "state": np.concatenate([o["state"], o["state"] - self._previous.get(slot, o["state"])])}
            self._previous[slot] = obs[0]["state"]
        action = np.asarray(super().act(slots, [o], envs))  # (1, 9), or (1, 8) in the ee action space
        if self.cell.actions == "compensated":
            return np.clip(action + gravity_action(self._controllers[slot]), ACTION_LOW, ACTION_HIGH)
        return self._executors[slot].action(action[0])[None] if self.cell.actions == "ee" else action

    def privileged(self, envs) -> np.ndarray:
        return np.stack([privileged_input(self.cell, env) for env in envs])  # (1, 2 or 5)


def lagged(values: np.ndarray, lag: int) -> np.ndarray:
    """(T, E) an episode's values, each row replaced by the one `lag` rows later (the last rows repeat the final one)."""
    return values if lag == 0 else np.concatenate([values[lag:], np.repeat(values[-1:], min(lag, len(values)), axis=0)])


def train_policy(cell: Cell, episodes: list[dict[str, np.ndarray]]) -> SlotTreePolicy:
    """The cell's policy trained as `hodor train` trains one (AdamW, warm-up and cosine, clipping, EMA); returns
    the moving average, which is what a checkpoint holds."""
    seed_everything(cell.seed)
    state = np.concatenate([with_motion(ep["state"]) if cell.motion else ep["state"] for ep in episodes])  # (T, 9 or 18)
    # (T, 2 or 5); demonstrations kept before the `target` input hold one offset per episode.
    privileged = np.concatenate([lagged(np.broadcast_to(ep["privileged"], (len(ep["state"]), ep["privileged"].shape[-1])), cell.privileged_lag)
                                 for ep in episodes])
    action = np.concatenate([ep["action"] for ep in episodes])  # (T, 9), or (T, 8) end-effector actions
    lengths = np.array([len(ep["state"]) for ep in episodes])
    rows, pad = action_targets(np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths, cell.horizon)  # (T, H)
    config = PolicyConfig(cameras=(), num_objects=0, action_dim=action.shape[1], state_dim=state.shape[1],
                          privileged_dim=privileged.shape[1] if cell.privileged else 0, width=cell.width, dropout=cell.dropout,
                          horizon=cell.horizon, n_action_steps=cell.n_action_steps,
                          temporal_ensemble=cell.temporal_ensemble_coeff is not None,
                          temporal_ensemble_coeff=cell.temporal_ensemble_coeff or 0.0)
    policy = SlotTreePolicy(config)
    policy.action_norm.set_stats(frame_stats(action), config.normalization)
    policy.state_norm.set_stats(frame_stats(state), config.normalization)
    if cell.privileged:
        policy.privileged_norm.set_stats(frame_stats(privileged), config.normalization)
    cfg = TrainConfig(cache="-", out="-", steps=cell.steps, batch_size=cell.batch_size, lr=cell.lr, seed=cell.seed)
    optimizer = make_optimizer(policy, cfg)
    ema = EMA(policy, cfg.ema_power, cfg.ema_max_decay)
    data = {"state": torch.from_numpy(state), "privileged": torch.from_numpy(privileged),
            "action": torch.from_numpy(action[rows]), "action_is_pad": torch.from_numpy(pad)}
    order = np.random.default_rng(cell.seed)
    policy.train()
    for step in range(1, cell.steps + 1):
        take = torch.from_numpy(order.integers(0, len(state), cell.batch_size))
        batch = {"trees": {}, **{k: v[take] for k, v in data.items()}}
        for group in optimizer.param_groups:
            group["lr"] = lr_at(step, cfg)
        loss, _ = policy(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip)
        optimizer.step()
        ema.update(policy, step)
    return ema.model.eval()


def run_cell(cell: Cell, out: Path) -> dict:
    start = time.perf_counter()
    episodes = collect(cell, out / "demos", cell.demos)
    trained = time.perf_counter()
    policy = train_policy(cell, episodes)
    evaluated = time.perf_counter()
    env_cfg = KitchenConfig(task=cell.task, render=False, layout="random", layout_range=cell.layout_range)

    def outcomes(episodes: int, seed: int) -> dict:
        result = evaluate(lambda _env: ProbeAgent(policy, cell), env_cfg, episodes, seed, max_steps=cell.max_steps)
        return {"success_rate": result.success_rate, "successes": [e.success for e in result.per_episode],
                "steps": [e.steps for e in result.per_episode], "max_steps": result.max_steps}

    row = {"cell": _record(cell), **outcomes(cell.rollouts, EVAL_SEED)}
    if cell.held_out:
        row["held_out"] = outcomes(cell.held_out, HELD_OUT_SEED)
    row["seconds"] = {"demos": trained - start, "train": evaluated - trained, "eval": time.perf_counter() - evaluated}
    return row


def expert_rate(task: str, layout_range: float, rollouts: int) -> float:
    """The scripted expert from the same starts (no action noise), as `hodor eval --expert`."""
    env_cfg = KitchenConfig(task=task, render=False, layout="random", layout_range=layout_range)
    return evaluate(lambda _env: ExpertAgent(), env_cfg, rollouts, EVAL_SEED).success_rate


HELD_OUT_SEED = 200_000
"""First seed of the held-out starts (`Cell.held_out`): beyond the bench's 25 and the recordings'."""
BASE = Cell()
"""`hodor train`'s settings as they were (lr 3e-4, dropout 0.1) at the regime's starting point."""
TUNED = replace(BASE, lr=1e-3, dropout=0.0)
"""The optimisation the first knobs found (lr 1e-3, no dropout): the reference of the later plans."""
TASKS = ("microwave", "hinge cabinet", "bottom burner")
PLANS: dict[str, list[Cell]] = {
    # The starting point of the regime (100 demonstrations, 10 000 steps, chunks of 8 ensembled) with the bench's
    # own policy as hodor train then trained it: both brackets on the microwave, and the oracle at 25.
    "start": [*(replace(BASE, privileged=p, seed=s) for s in (0, 1) for p in (True, False)), replace(BASE, demos=25)],
    # The optimisation an MLP probe had used (lr 1e-3, no dropout).
    "knobs": [TUNED],
    # With it: both brackets on every headline task, how far demonstrations come down on the microwave, and what
    # dropout, the chunks with their ensemble, the learning rate and the expert's hidden integral term each do.
    "brackets": [replace(TUNED, task=t, privileged=p, seed=s) for t in TASKS for s in (0, 1) for p in (True, False)],
    "scale": [replace(TUNED, demos=n, seed=s) for s, n in ((0, 25), (0, 50), (1, 50), (1, 25))],
    "tuned-knobs": [replace(TUNED, **knob) for knob in (
        {"dropout": 0.1},
        {"horizon": 1, "temporal_ensemble_coeff": None},
        {"lr": 3e-4},
        {"integral_gain": 0.0},
    )],
    # The oracle's seed-to-seed spread on the hinge cabinet and the burner (0.70 / 0.95, 0.90 / 0.60): does it
    # come from too few updates, or from noisy ones?
    "longer": [replace(TUNED, task=t, seed=s, steps=20_000) for t in TASKS[1:] for s in (0, 1)],
    # The hinge cabinet's blind policy where its oracle now trains (20 000 steps).
    "longer-blind": [replace(TUNED, task="hinge cabinet", seed=s, steps=20_000, privileged=False) for s in (0, 1)],
    "bigger-batch": [replace(TUNED, task=t, seed=s, batch_size=256) for t in TASKS[1:] for s in (0, 1)],
    # The burner's failed rollouts reach the knob 3-8 cm off in height, which the layout does not move: is it the
    # label's hidden integral term, or too few states off the expert's path to learn the way back from?
    "burner-integral": [replace(TUNED, task="bottom burner", seed=s, integral_gain=0.0) for s in (0, 1)],
    # The bench's burner oracle, trained by `hodor train` on the same demonstrations, gets 0.72 / 0.80 where these
    # cells got 0.95 / 0.90: two more training seeds say how much of that is the seed.
    "burner-seeds": [replace(TUNED, task="bottom burner", seed=s, integral_gain=0.0) for s in (2, 3)],
    "burner-noise": [replace(TUNED, task="bottom burner", seed=s, integral_gain=0.0, action_noise=0.2) for s in (0, 1)],
    # Without the integral term on every task, both brackets: labels that are a function of what the policy sees.
    "no-integral": [replace(TUNED, task=t, seed=s, privileged=p, integral_gain=0.0) for t in TASKS for p in (True, False) for s in (0, 1)],
    # Without the integral term the experts take 92, 134 and 67 steps on the three tasks (expert_check.py, seeds
    # 5-14, +-10 cm, no action noise; 87, 102 and 74 with it): both brackets with caps of twice those.
    "no-integral-caps": [replace(TUNED, task=t, seed=s, privileged=p, integral_gain=0.0, max_steps=cap)
                         for t, cap in (("hinge cabinet", 268), ("bottom burner", 134), ("microwave", 184))
                         for p in (True, False) for s in (0, 1)],
    # How few demonstrations keep the burner's oracle at 0.9 without the integral term.
    "no-integral-scale": [replace(TUNED, task="bottom burner", seed=s, integral_gain=0.0, demos=50) for s in (0, 1)],
    # The hinge cabinet's oracle stays at 0.80 / 0.75 without the integral term; 20 000 steps had lifted it with it.
    "no-integral-longer": [replace(TUNED, task="hinge cabinet", seed=s, integral_gain=0.0, max_steps=268, steps=20_000) for s in (0, 1)],
    # At 25 demonstrations the microwave's oracle stays at 0.40 / 0.20: do longer chunks (fewer decisions per
    # episode for errors to compound over, as ACT argues) let fewer demonstrations suffice?
    "small-data-chunks": [replace(TUNED, demos=25, seed=s, horizon=h) for h in (16, 32) for s in (0, 1)],
    # 10 000 steps are 80 epochs of 100 demonstrations but 320 of 25: do fewer steps at the smaller counts (the same
    # epochs as at 100) keep the oracle from fitting its few demonstrations too closely?
    "small-data-steps": [replace(TUNED, demos=n, seed=s, steps=k) for n, k in ((25, 2500), (50, 5000)) for s in (0, 1)],
    # At 25 demonstrations: a smaller or larger model, and execution noise that drifts (DART-like) at the recording's
    # size and twice it.
    "small-data-knobs": [replace(TUNED, demos=25, seed=s, **knob) for knob in (
        {"width": 128}, {"width": 512},
        {"noise_correlation": 0.9}, {"noise_correlation": 0.9, "action_noise": 0.1},
    ) for s in (0, 1)],
    # Two frames of history (the joint state's change since the previous step) at 25 demonstrations.
    "small-data-motion": [replace(TUNED, demos=25, seed=s, motion=True) for s in (0, 1)],
    # The end-effector action space against the joint velocities at 25 demonstrations, on the microwave (with the
    # move to `ready` scripted in both, which its Cartesian execution cannot do) and on the burner.
    "small-data-ee": [replace(TUNED, demos=25, seed=s, actions=a, **task) for task in (
        {"task": "microwave", "scripted_ready": True}, {"task": "bottom burner", "integral_gain": 0.0},
    ) for a in ("ee", "joint") for s in (0, 1)],
    # The burner's oracle averages 0.81 over four training seeds at 100 demonstrations (0.95, 0.90, 0.65, 0.75):
    # which knob lifts it to 0.9 on all four? Seeds 2 and 3 (the low pair) first, then 0 and 1 for what holds.
    "burner-bracket": [replace(TUNED, task="bottom burner", seed=s, integral_gain=0.0, **knob) for s in (2, 3, 0, 1) for knob in (
        {"motion": True}, {"batch_size": 256}, {"width": 512}, {"steps": 20_000},
    )],
    # The burner's failed rollouts gather where the knob is 8-10 cm nearer the robot (y -8 to -10 cm, the range's
    # edge): demonstrations drawn over +-12 cm put those starts inside their range.
    "burner-coverage": [replace(TUNED, task="bottom burner", seed=s, integral_gain=0.0, demo_range=0.12) for s in (2, 3, 0, 1)],
    # Joint velocities without the gravity feed-forward, which execution adds back (Cell.actions `compensated`).
    "burner-compensated": [replace(TUNED, task="bottom burner", seed=s, integral_gain=0.0, actions="compensated") for s in (2, 3, 0, 1)],
    # The same on every headline task, both brackets, at each task's training steps and expert (the burner's without
    # the integral term, the hinge cabinet's 20 000 steps): can it be every task's action space?
    "compensated": [replace(TUNED, task=t, seed=s, privileged=p, actions="compensated", **knobs) for s in (0, 1)
                    for t, knobs in (("bottom burner", {"integral_gain": 0.0}), ("microwave", {}), ("hinge cabinet", {"steps": 20_000}))
                    for p in (True, False)],
    # The wider range with the compensated actions.
    "burner-coverage-compensated": [replace(TUNED, task="bottom burner", seed=s, integral_gain=0.0, demo_range=0.12,
                                            actions="compensated") for s in (0, 1, 2, 3)],
    # One demonstration in each cell of a 10 x 10 grid over the range, instead of 100 independent draws.
    "burner-stratified": [replace(TUNED, task="bottom burner", seed=s, integral_gain=0.0, layouts="stratified") for s in (2, 3, 0, 1)],
    # The burner's failed rollouts stop 3-4 cm short of the knob or close 2-5 cm off its height, which the offset
    # alone leaves the policy to infer through the arm's kinematics: the knob relative to the hand as well.
    "burner-target": [replace(TUNED, task="bottom burner", seed=s, integral_gain=0.0, privileged_input="target") for s in (2, 3, 0, 1)],
    # The same input on the other two tasks, at their training steps and experts.
    "target": [replace(TUNED, task=t, seed=s, privileged_input="target", **knobs) for t, knobs in (
        ("microwave", {}), ("hinge cabinet", {"steps": 20_000})) for s in (0, 1)],
    # With it, does less keep the oracle at 0.9: 50 demonstrations, or half the steps? (The bench's standard profile
    # measures 25.)
    "target-smaller": [replace(TUNED, task=t, seed=s, privileged_input="target", **knobs, **smaller)
                       for smaller in ({"demos": 50}, {"steps": 5000})
                       for t, knobs in (("microwave", {}), ("bottom burner", {"integral_gain": 0.0})) for s in (0, 1)],
    # The microwave's oracle with it over two more training seeds, at 10 000 steps and at half (where seeds 0 and 1 got
    # 1.00 / 1.00): the bench's own pair got 0.84 / 0.84, so is four seeds' mean above 0.9, and is half the training
    # the steadier?
    "target-seeds": [replace(TUNED, task="microwave", seed=s, privileged_input="target", steps=n) for n in (5000, 10_000) for s in (2, 3)],
    # The bench's microwave oracle gets 0.80 / 0.75 from 40 starts no setting was chosen on (seed 200000 on) against
    # 0.84 / 0.84 from its own: is the regime's 0.9 partly the choosing? The reference cells again with held-out
    # starts, then DART's remedy for compounding errors: execution noise that drifts the arm off the expert's path
    # for several steps (AR(1), coefficient 0.9), labelled with the clean action, so that the demonstrations show
    # the way back from where the learner's own errors lead.
    "held-out": [replace(TUNED, task="microwave", seed=s, privileged_input="target", held_out=40, **knobs) for knobs in (
        {}, {"noise_correlation": 0.9, "action_noise": 0.1}, {"noise_correlation": 0.9, "action_noise": 0.2}) for s in (0, 1)],
    # The other two tasks' oracles from the held-out starts, at their profile's steps and experts.
    "held-out-tasks": [replace(TUNED, task=t, seed=s, privileged_input="target", held_out=40, **knobs) for t, knobs in (
        ("bottom burner", {"integral_gain": 0.0}), ("hinge cabinet", {"steps": 20_000})) for s in (0, 1)],
    # The recording's former misalignment in a cell: each frame handed the next frame's reach.
    "misaligned": [replace(TUNED, task="microwave", seed=s, privileged_input="target", held_out=40, privileged_lag=1) for s in (0, 1)],
    # The hinge cabinet's expert with the entry and hook tolerances at which its phases end on where the hand is
    # rather than on their step limits (2.5 cm; held-out-tasks' hinge cells had 1.5 and 1 cm).
    "observed-phases": [replace(TUNED, task="hinge cabinet", steps=20_000, seed=s, privileged_input="target", held_out=40,
                                swing_tolerances=(0.025, 0.025)) for s in (0, 1)],
    # The bottom burner's turn to 1.2 rad (from 1.0, which left the expert's knob short on the far starts), with the
    # roll target ramped over the turn's steps or run 0.3 rad ahead of the hand's own roll.
    "burner-turn": [replace(TUNED, task="bottom burner", integral_gain=0.0, seed=s, privileged_input="target",
                            held_out=40, burner_turn=turn) for turn in ((1.2, None), (1.2, 0.3)) for s in (0, 1)],
    # The burner's oracle from the held-out starts fails at the corner of the range (x and y both below -6 cm) whatever
    # the expert: demonstrations over +-12 cm put that corner inside their range (`demo_range`), now with the reach.
    "held-out-range": [replace(TUNED, task="bottom burner", integral_gain=0.0, seed=s, privileged_input="target",
                               held_out=40, demo_range=0.12) for s in (0, 1)],
    # The same corner with end-effector actions: near the knob the label is then the expert's target relative to the
    # hand, which the reach input nearly is, instead of joint velocities that depend on where the arm is. The move to
    # `ready` runs scripted: a Cartesian one ends on the branch at joint 6's limit (BottomBurnerExpert), which left the
    # expert executed in this action space 100 successes in 125 episodes (100 in 101 with the scripted move).
    "held-out-ee": [replace(TUNED, task="bottom burner", integral_gain=0.0, seed=s, privileged_input="target",
                            held_out=40, actions="ee", scripted_ready=True) for s in (0, 1)],
    # The other two tasks' oracles in that action space, and the blind policies' (the same demonstrations).
    "held-out-ee-tasks": [replace(TUNED, task=t, seed=s, privileged_input="target", held_out=40, actions="ee",
                                  scripted_ready=True, **knobs) for t, knobs in (
        ("microwave", {}), ("hinge cabinet", {"steps": 20_000})) for s in (0, 1)],
    "held-out-ee-blind": [replace(TUNED, task=t, seed=s, privileged=False, privileged_input="target", held_out=40,
                                  actions="ee", scripted_ready=True, **knobs) for t, knobs in (
        ("bottom burner", {"integral_gain": 0.0}), ("microwave", {})) for s in (0, 1)],
    # Does 100 need 10 000 steps? Half the training would halve the bench.
    "fewer-steps": [replace(TUNED, task=t, seed=s, steps=5000, integral_gain=g)
                    for t, g in (("microwave", TUNED.integral_gain), ("bottom burner", 0.0)) for s in (0, 1)],
}
"""Every cell of docs/results.md's regime table is in one of these (the runs went in the order the table's
questions came up, several plans side by side)."""


def table(out: Path) -> str:
    """The finished cells as a markdown table, one row per cell with its training seeds' rates."""
    rows = [json.loads(line) for line in (out / "cells.jsonl").read_text().splitlines()]
    grouped: dict[str, list[dict]] = {}
    for row in rows:
        grouped.setdefault(json.dumps(dict(row["cell"], seed=None), sort_keys=True), []).append(row)
    lines = ["| task | demos | inputs | H | ensemble | lr | dropout | other | success per seed | minutes per cell |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    defaults = asdict(BASE)
    shown = {"task", "demos", "privileged", "privileged_input", "horizon", "temporal_ensemble_coeff", "lr", "dropout", "seed", "held_out"}
    inputs = {"offset": "state + offset", "target": "state + offset + reach"}
    order = lambda runs: (TASKS.index(runs[0]["cell"]["task"]), not runs[0]["cell"]["privileged"], -runs[0]["cell"]["demos"],  # noqa: E731
                          -runs[0]["cell"]["horizon"], runs[0]["cell"]["dropout"], -runs[0]["cell"]["lr"])
    for runs in sorted(grouped.values(), key=order):
        c = runs[0]["cell"]
        other = ", ".join(f"{k} {v}" for k, v in c.items() if k not in shown and v != defaults[k]) or "-"
        by_seed = sorted(runs, key=lambda r: r["cell"]["seed"])
        rates = " / ".join(f"{r['success_rate']:.2f}" for r in by_seed)
        if "held_out" in by_seed[0]:
            rates += f"; held out ({c['held_out']}): " + " / ".join(f"{r['held_out']['success_rate']:.3f}" for r in by_seed)
        minutes = sum(sum(r["seconds"].values()) for r in runs) / 60 / len(runs)
        lines.append(f"| {c['task']} | {c['demos']} | {inputs[c.get('privileged_input', 'offset')] if c['privileged'] else 'state'} | {c['horizon']} | "
                     f"{'yes' if c['temporal_ensemble_coeff'] is not None else 'no'} | {c['lr']:g} | {c['dropout']:g} | {other} | "
                     f"{rates} | {minutes:.0f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path)
    parser.add_argument("--plan", choices=PLANS, action="append", default=[])
    parser.add_argument("--table", action="store_true", help="print the finished cells as a markdown table")
    parser.add_argument("--experts", action="store_true", help="also evaluate the experts from the same starts")
    parser.add_argument("--task", choices=TASKS, action="append", default=[], help="only the plans' cells of this task")
    parser.add_argument("--seed", type=int, action="append", default=[],
                        help="only the plans' cells of this training seed (processes side by side take one seed each)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "cells.jsonl"
    if args.experts:
        for task in TASKS:
            print(json.dumps({"expert": task, "success_rate": expert_rate(task, BASE.layout_range, BASE.rollouts)}), flush=True)
    done = {json.dumps(json.loads(line)["cell"], sort_keys=True) for line in log.read_text().splitlines()} if log.is_file() else set()
    for name in args.plan:
        for cell in PLANS[name]:
            if cell.key in done or (args.task and cell.task not in args.task) or (args.seed and cell.seed not in args.seed):
                continue
            row = run_cell(cell, args.out)
            with log.open("a") as f:
                f.write(json.dumps(row) + "\n")
            done.add(cell.key)
            print(f"{name}: {cell.task} demos {cell.demos} steps {cell.steps} privileged {cell.privileged} seed {cell.seed}: "
                  f"{row['success_rate']:.2f} ({sum(row['seconds'].values()) / 60:.1f} min)", flush=True)
    if args.table and log.is_file():
        print(table(args.out))


if __name__ == "__main__":
    main()

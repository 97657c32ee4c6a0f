"""A trained checkpoint as an evaluation agent: its policy, the online encoder that feeds it, and its env.

`load_policy` is what `hodor eval` and the bench's evaluation jobs both load a checkpoint with. The bench
evaluates several checkpoints of one run, trained on one cache, and passes the first one's encoder on to
the next ones instead of building the same encoder again. A policy that reads no camera (the state-only
baseline) gets no encoder, and its env renders no frame: it runs without any foundation model.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from hodor_pre.online import OnlineEncoder
from hodor_schemas import EncoderRecord, HodorError
from hodor_train.policy import SlotTreePolicy

from .evaluate import PolicyAgent
from hodor_sim.end_effector import action_dim
from hodor_sim.kitchen import PRIVILEGED_SIZE, KitchenConfig, recorded_action_space
from hodor_sim.objects import TASK_TEXT


@dataclass
class PolicyCheckpoint:
    """A policy loaded for closed-loop evaluation in the kitchen."""

    policy: SlotTreePolicy
    encoder: OnlineEncoder | None
    """Builds the policy's slot trees from rendered frames, as precompute built its training cache; None for
    a policy that reads no camera."""
    sim: dict
    """The `simulator` record of the recording the policy was trained on (task, camera, image size, noise)."""

    @property
    def task(self) -> str:
        """The task the policy was trained on."""
        return self.sim["task"]

    @property
    def metadata(self) -> dict:
        """The checkpoint's config.json besides the policy settings (encoder record, provenance, step, ...)."""
        return self.policy.metadata

    def agent(self, task: str | None = None) -> PolicyAgent:
        """An agent that gives the policy `task`'s text (default: the trained task's)."""
        return PolicyAgent(self.policy, self.encoder, TASK_TEXT[task or self.task])

    def env_config(self, task: str | None = None, scene: str = "ind") -> KitchenConfig:
        """The evaluation env of `task` (default: the trained task) in `scene`, rendered as the recording was,
        or not rendered at all when the policy reads no camera."""
        return replace(KitchenConfig.for_recording(self.sim, task or self.task, scene), render=bool(self.policy.config.cameras))


def load_policy(checkpoint: str | Path, device="cpu", encoder: OnlineEncoder | None = None) -> PolicyCheckpoint:
    """Load a checkpoint folder, or a run folder (its last checkpoint), for evaluation on `device`.

    The online encoder is built from the checkpoint's encoder record, unless `encoder` is given: one
    already built for a checkpoint trained on the same cache (the caller vouches for that), which is
    then shared; a policy that reads no camera gets none. Raises a one-line HodorError for a policy not
    trained on a simulator recording, for one whose actions are not its recording's action space's, or for an
    oracle whose privileged state is not the kitchen's.
    """
    policy = SlotTreePolicy.from_pretrained(checkpoint, device=device)
    record = EncoderRecord.from_dict(policy.metadata.get("encoder") or {})
    if not record.simulator:
        raise HodorError(f"{checkpoint} was not trained on a simulator recording: `hodor eval` needs one made by `hodor sim record`")
    if policy.config.privileged_dim not in (0, PRIVILEGED_SIZE):
        raise HodorError(f"{checkpoint} is an oracle of a {policy.config.privileged_dim}-d privileged state, the kitchen's is "
                         f"{PRIVILEGED_SIZE}-d (the furniture offset and the target relative to the hand): record the dataset "
                         "again with `hodor sim record`, precompute it and train the oracle on that")
    space = recorded_action_space(record.simulator)
    if policy.config.action_dim != action_dim(space):
        raise HodorError(f"{checkpoint} acts in {policy.config.action_dim} dimensions, its recording's {space} action space "
                         f"takes {action_dim(space)}: the checkpoint and its encoder record come from different recordings")
    if not policy.config.cameras:
        encoder = None  # the state-only baseline: no foundation model to load
    elif encoder is None:
        # Only the slots the policy reads get features: a policy of one object pays for that object's crops.
        encoder = OnlineEncoder(record, device=device, read_objects=policy.config.object_slots_read(len(record.entities)))
    return PolicyCheckpoint(policy, encoder, record.simulator)

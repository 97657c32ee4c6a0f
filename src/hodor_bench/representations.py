"""The representations the bench compares, as the `--levels`, `--objects` and `--state` a policy is trained with.

- `hodor`: scene, the task's object and its parts (the full slot tree);
- `no-parts`: scene and the task's object ("multi-level" without parts);
- `scene-only`: the scene feature alone (the global-feature baseline);
- `no-task-conditioning`: scene, every simulator object and their parts instead of the task's;
- `state-only`: no camera at all, the joint state alone: what the demonstrations teach without seeing;
- `oracle`: no camera, the joint state and the kitchen's privileged state (the episode's furniture offset and the
  task's target relative to the hand, as the recording stores them): what a policy that localised the furniture
  and the hand perfectly would do;
- `<visual>-no-state`: each visual representation without the state token: what is learnt from seeing alone.

`state-only` and `oracle` bracket the representations: a representation no better than `state-only` has the
policy replay joint trajectories, one as good as `oracle` sees everything the task needs, and a
representation's gap closure, (rep - state-only) / (oracle - state-only), says how far between the two it
gets. A `-no-state` variant shows how much of its representation's success the image carries. These are this
bench's additions to the comparison of `hodor` with its three ablations.

`objects` is `task` (the run's task object) or `all` (every simulator object); `state` whether the policy
has a state token, `privileged` whether it has the privileged one. The order is the order of the bench's runs and of the report's rows and lines.
"""

from hodor_schemas import CacheSpec
from hodor_train.config import InputsConfig, PolicyConfig, policy_config_for_cache

VISUAL: dict[str, dict[str, str]] = {
    "hodor": {"levels": "scene,objects,parts", "objects": "task"},
    "no-parts": {"levels": "scene,objects", "objects": "task"},
    "scene-only": {"levels": "scene", "objects": "task"},
    "no-task-conditioning": {"levels": "scene,objects,parts", "objects": "all"},
}
"""The representations that read the camera, with the state token."""

REPRESENTATIONS: dict[str, dict[str, str | bool]] = {
    **{name: {**rep, "state": True, "privileged": False} for name, rep in VISUAL.items()},
    "state-only": {"levels": "none", "objects": "all", "state": True, "privileged": False},
    "oracle": {"levels": "none", "objects": "all", "state": True, "privileged": True},
    **{f"{name}-no-state": {**rep, "state": False, "privileged": False} for name, rep in VISUAL.items()},
}


def policy_config(name: str, task: str, spec: CacheSpec) -> PolicyConfig:
    """The inputs of representation `name` for a run on `task`, from a cache `spec` of every simulator object."""
    rep = REPRESENTATIONS[name]
    return policy_config_for_cache(spec, InputsConfig(levels=rep["levels"], objects=task if rep["objects"] == "task" else "",
                                                      use_state=rep["state"], use_privileged=rep["privileged"]))

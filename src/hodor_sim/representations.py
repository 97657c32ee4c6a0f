"""The representations the bench compares, as the `--levels` and `--objects` a policy is trained with.

- `hodor`: scene, the task's object and its parts (the full slot tree);
- `no-parts`: scene and the task's object ("multi-level" without parts);
- `scene-only`: the scene feature alone (the global-feature baseline);
- `no-task-conditioning`: scene, every simulator object and their parts instead of the task's.

`objects` is `task` (the run's task object) or `all` (every simulator object). The order is the order of
the bench's runs and of the report's rows and lines.
"""

REPRESENTATIONS: dict[str, dict[str, str]] = {
    "hodor": {"levels": "scene,objects,parts", "objects": "task"},
    "no-parts": {"levels": "scene,objects", "objects": "task"},
    "scene-only": {"levels": "scene", "objects": "task"},
    "no-task-conditioning": {"levels": "scene,objects,parts", "objects": "all"},
}

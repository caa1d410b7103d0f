"""Tasks: what a network is trained and scored on (depth, segmentation), registered by name; others come in
through the registry (netadapt.plugins.tasks)."""

from netadapt.plugins.tasks import Task, TaskSpec, create_task, get_task_spec, list_tasks, register_task
from netadapt.tasks import depth, segmentation  # noqa: F401  (register "depth" and "segmentation")

__all__ = ["Task", "TaskSpec", "create_task", "get_task_spec", "list_tasks", "register_task"]

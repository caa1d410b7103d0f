"""Tasks: what a network is trained and scored on (depth, segmentation; others through the registry)."""

from netadapt.tasks import depth, segmentation  # noqa: F401  (register "depth" and "segmentation")
from netadapt.tasks.registry import Task, TaskSpec, create_task, get_task_spec, list_tasks, register_task

__all__ = ["Task", "TaskSpec", "create_task", "get_task_spec", "list_tasks", "register_task"]

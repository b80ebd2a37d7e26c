"""Tasks and their environments: the left end of the package's data flow."""

from prefmoe.envs.tasks import TASKS, IQLDefaults, TaskSpec, get_task, list_tasks

__all__ = ["TASKS", "IQLDefaults", "TaskSpec", "get_task", "list_tasks"]

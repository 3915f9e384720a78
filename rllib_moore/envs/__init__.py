"""Multi-task environments: task sets, task-id observations, sub-envs pinned to tasks."""

from rllib_moore.envs.multitask import (
    OBS,
    TASK_ID,
    TASK_SET_BUILDERS,
    TaskSet,
    get_task_set,
    make_multitask_env,
    register_envs,
)

__all__ = [
    "OBS",
    "TASK_ID",
    "TASK_SET_BUILDERS",
    "TaskSet",
    "get_task_set",
    "make_multitask_env",
    "register_envs",
]

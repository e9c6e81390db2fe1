"""Task registry: the paper's seven tasks, by id (`list_tasks()`, `get_task(id)`)."""

from l2r_warp.task import TaskSpec

from tasks import car_leg, fly_walk, wheel_fly, wheel_leg

_REGISTRY: dict[str, TaskSpec] = {}


def register(task: TaskSpec) -> TaskSpec:
  if task.id in _REGISTRY:
    raise ValueError(f"task {task.id!r} is registered twice")
  _REGISTRY[task.id] = task
  return task


for _t in (fly_walk.MOUNT, fly_walk.PIT, car_leg.STAIRS, car_leg.NARROW, wheel_leg.TASK, wheel_fly.MOUNT, wheel_fly.SWIM):
  register(_t)

DEFAULT_TASK = "car-leg-stairs"


def list_tasks() -> list[str]:
  return list(_REGISTRY)


def get_task(task_id: str) -> TaskSpec:
  if task_id not in _REGISTRY:
    raise ValueError(f"unknown task {task_id!r}; registered tasks are {list_tasks()}")
  return _REGISTRY[task_id]

"""Task registry: the paper's seven tasks, by id (`list_tasks()`, `get_task(id)`), and tasks
declared in a file of one's own: `get_task("my_task.py")` (its `TASK`, or its one TaskSpec) or
`get_task("my_task.py:NAME")`, known by its TaskSpec's id once loaded (`list_tasks()` stays
the registered seven). Every CLI's `--task` takes either, e.g.
`--task examples/car_leg_stairs_roll_locked.py`."""

import hashlib
import importlib.util
import os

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


_MODULES: dict[str, object] = {}  # a task or controller file (absolute path) -> its module, imported once
_LOADED: dict[str, TaskSpec] = {}  # id -> a task file's TaskSpec


def get_task(task_id: str) -> TaskSpec:
  """A registered task by id, or the TaskSpec of a task file: PATH.py or PATH.py:NAME."""
  if task_id in _REGISTRY or task_id in _LOADED:
    return _REGISTRY.get(task_id) or _LOADED[task_id]
  path, sep, name = task_id.rpartition(":")
  if not (sep and path.endswith(".py")):
    path, name = task_id, ""
  if path.endswith(".py"):
    return load_task_file(path, name or None)
  raise ValueError(f"unknown task {task_id!r}; registered tasks are {list_tasks()}, or give a task file "
                   "PATH.py[:NAME]")


def import_file(path: str, what: str = "file"):
  """The module of a Python file (a task file, a controller file), imported once per absolute path;
  a missing file is a ValueError naming it as `what`."""
  full = os.path.abspath(path)
  if full not in _MODULES:
    if not os.path.isfile(full):
      raise ValueError(f"{what} {path!r} does not exist")
    spec = importlib.util.spec_from_file_location("l2r_task_file_" + hashlib.sha1(full.encode()).hexdigest()[:12], full)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    _MODULES[full] = module
  return _MODULES[full]


def load_task_file(path: str, name: str | None = None) -> TaskSpec:
  """Imports a task file; returns its TaskSpec (the attribute NAME if given, else TASK, else the
  file's only module-level TaskSpec), known by id from then on. The same file again: the same spec."""
  module = vars(import_file(path, "task file"))
  found = {k: v for k, v in module.items() if isinstance(v, TaskSpec)}
  asked = name or ("TASK" if "TASK" in module else None)
  if asked in module and asked not in found:  # the name is there, but not a TaskSpec
    raise ValueError(f"task file {path!r}: {asked} is of type {type(module[asked]).__name__}, not a TaskSpec "
                     "(l2r_warp.task.TaskSpec)")
  if name is None:
    name = "TASK" if "TASK" in found else (next(iter(found)) if len(found) == 1 else None)
  if name is None or name not in found:
    want = f"no TaskSpec named {name!r}" if name else "no TASK and not exactly one TaskSpec"
    raise ValueError(f"task file {path!r}: {want}; its TaskSpecs are {sorted(found)} (pick one with {path}:NAME)")
  task = found[name]
  if (_REGISTRY.get(task.id) or _LOADED.get(task.id) or task) is not task:
    raise ValueError(f"task file {path!r}: {name}.id {task.id!r} is already the id of another task; give the "
                     "variant its own id (dataclasses.replace(..., id='...'))")
  _LOADED[task.id] = task
  return task

import os
import sys

# the scripted controllers of examples/ (car_leg_scripted, car_leg_narrow_scripted) import by name
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "examples"))
# one kernel cache for every test run (first CPU compile of the MJWarp step takes ~1 minute)
os.environ.setdefault("WARP_CACHE_PATH", os.path.join(os.path.dirname(__file__), "..", ".warp_cache"))

import pytest  # noqa: E402
import torch  # noqa: E402

# scripts/test.sh runs the tests in parallel workers (pytest-xdist): the cores are shared among them
_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
torch.set_num_threads(max(1, min(2, (os.cpu_count() or 1) // _workers)))

G = 9.81


def free_bodies_xml(bodies: str, integrator: str = "Euler", timestep: float = 0.004, extra: str = "") -> str:
  """A model of free bodies that collide with nothing (contype = conaffinity = 0)."""
  return f"""<mujoco>
  <option timestep="{timestep}" integrator="{integrator}" gravity="0 0 -{G}"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>{bodies}</worldbody>{extra}
</mujoco>"""


@pytest.fixture
def device():
  return "cpu"


def _before_first_riser(offset: float, **fields):
  from car_leg_scripted import climber_env

  return climber_env(1, "cpu", offset, **fields)


def car_before_first_riser(offset: float):
  """car-leg-stairs' car (its expert configuration, motor commands) at rest `offset` m from the
  first riser (x 100; negative: before it), heading 0, in one CPU world: the stairs sub-task's
  start moved there, without spread, curriculum or random heading."""
  from tasks.car_leg import CAR

  return _before_first_riser(offset, expert=CAR, servo={}, warm_start=None)


def climber_before_first_riser(offset: float):
  """The same with the stair climber (its expert configuration and servos)."""
  return _before_first_riser(offset)

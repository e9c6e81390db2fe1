"""Wheel-leg: the small real robot (1.5 kg) with eight servos and four wheels (TASKS.md Sec. 5).

Our version, built with the travel direction along +x (the source's yaw -90 deg undone). A torso
box (1.116 kg); per leg two servo cranks (hinges about y, 0.05 m) with pivots at x = +-0.0415
(servos 1-4, "a"; ranges [-14.4, 180] deg front, [-180, 14.4] deg rear as in the source) and
x = +-0.0891 (servos 5-8, "b"; +-150 deg), at |y| = 0.11 and 0.08 (the source's 0.12 moved in
so that the robot fits the 0.25 m wide tunnel); each crank carries a 0.1 m distal arm on a
passive hinge (+-150 deg); the two arms of a leg meet at the wheel axle, where a `connect`
equality (always on, like the source's four) closes the five-bar loop. The wheel (r 0.03,
unlimited hinge about y, at |y| = 0.095 between the arms) hangs on arm a. J = 20 hinges (8 servo + 8 passive + 4 wheel);
the 12 lockable ones are the servos and wheels (the source's 12 joint locks; a passive joint
follows its loop). Servos are torque motors limited to 0.5 N m (the source's force range),
wheels get 0.03 N m; nu = 12. Crank and arm lengths are ours (the source's meshes are missing);
masses add up to the source's 1.495 kg.
Sim: implicitfast, dt 1/1500 (Tab. 4), decimation 50 (control at 30 Hz).
"""

import math

from l2r_warp.robot import Actuator, Body, Geom, Joint, Robot, deg
from l2r_warp.task import Configuration, RewardParams, SimParams, SubTask, TaskSpec, TerminationParams, TrainParams
from l2r_warp.task import ObsParams
from l2r_warp.terrain import Map, Plane, Slope, Stairs, Tunnel

LEGS = {"fl": (1, 1), "fr": (1, -1), "rl": (-1, 1), "rr": (-1, -1)}  # (front +1 / rear -1, left +1 / right -1)
PIVOT_A, PIVOT_B = (0.0415, 0.11), (0.0891, 0.08)  # |x|, |y| of the servo axes (servos 1-4, 5-8)
CRANK, ARM = 0.05, 0.1
AXLE_X = (PIVOT_A[0] + PIVOT_B[0]) / 2  # |x| where the two arms meet below the cranks at zero angles
WHEEL_Y = 0.095
_JOINT = dict(damping=1.5e-4, frictionloss=1.5e-3, armature=1e-4)


def _arm_tip(pivot_x: float) -> tuple[float, float]:
  """(dx, dz) from a crank tip to the axle with every joint at 0 (the loop closed at qpos0)."""
  dx = AXLE_X - pivot_x
  return dx, -math.sqrt(ARM ** 2 - dx ** 2)


def robot() -> Robot:
  legs, acts, connects = [], [], []
  for name, (sx, sy) in LEGS.items():
    chains = {}
    for k, (px, py), rng in (("a", PIVOT_A, (deg(-14.4), deg(180)) if sx > 0 else (deg(-180), deg(14.4))),
                             ("b", PIVOT_B, (deg(-150), deg(150)))):
      dx, dz = _arm_tip(px)
      tip = (sx * dx, 0.0, dz)
      children = []
      if k == "a":
        children = [Body(f"{name}/wheel", pos=(tip[0], sy * (WHEEL_Y - PIVOT_A[1]), tip[2]),
                         joints=[Joint(f"{name}_wheel", (0, 1, 0), None, role="wheel", damping=1e-4, frictionloss=3e-3,
                                       armature=4e-6)],
                         geoms=[Geom("cylinder", size=(0.03, 0.006), euler=(deg(90), 0, 0), mass=0.025,
                                     friction=(1.161, 0.05, 0.01), name=f"{name}/tire")])]
      arm = Body(f"{name}/{k}/arm", pos=(0, 0, -CRANK),
                 joints=[Joint(f"{name}_{k}_passive", (0, 1, 0), (deg(-150), deg(150)), role="passive", lockable=False,
                               **_JOINT)],
                 geoms=[Geom("capsule", size=(0.004,), fromto=(0, 0, 0, *tip), mass=0.015)], children=children)
      chains[k] = Body(f"{name}/{k}/crank", pos=(sx * px, sy * py, 0),
                       joints=[Joint(f"{name}_{k}", (0, 1, 0), rng, **_JOINT)],
                       geoms=[Geom("capsule", size=(0.005,), fromto=(0, 0, 0, 0, 0, -CRANK), mass=0.02)], children=[arm])
      chains[k + "_tip"] = tip
    legs += [chains["a"], chains["b"]]
    connects.append((f"{name}/a/arm", f"{name}/b/arm", chains["a_tip"]))  # the axle, closing the loop
    acts += [Actuator(f"{name}_a", gear=0.5), Actuator(f"{name}_b", gear=0.5), Actuator(f"{name}_wheel", gear=0.03)]
  torso = Body("torso", geoms=[Geom("box", size=(0.11, 0.06, 0.02), mass=1.116)], children=legs)
  return Robot("wheel-leg", torso, acts, density=1100.0, start_height=0.18, contact_solref=(0.004, 1.5),
               connects=connects)


def _cfg(name, spread, wheels_locked):
  """Both servos of every leg locked `spread` rad apart from straight down (crank a towards the
  body's middle, b outwards: the axle rises), or free (None); wheels locked at 0 or driven."""
  locks = {}
  for leg, (sx, _) in LEGS.items():
    if spread is not None:
      locks[f"{leg}_a"], locks[f"{leg}_b"] = sx * spread, -sx * spread
    if wheels_locked:
      locks[f"{leg}_wheel"] = 0.0
  return Configuration(name, locks)


# crawler car for the 0.22 m tunnel: cranks spread 30 deg (the torso lower), wheels driven
CAR = _cfg("low-car", spread=deg(30), wheels_locked=False)
# walker for the stairs: wheels locked, the eight servos free
WALKER = _cfg("walker", spread=None, wheels_locked=True)

TASK = TaskSpec(
  id="wheel-leg",
  robot=robot(),
  map=Map([Plane(0.6), Tunnel(0.97, clearance=0.22, width=0.25), Plane(0.65), Stairs(0.1, 0.05, 7), Plane(0.83),
           Slope(0.63, deg(-26.6))], x_start=-38.518, base_height=-0.2, lead=2.0, x_end=0.0, width=4.0, resolution=0.02),
  subtasks=[SubTask("tunnel", CAR, segment=0), SubTask("stairs", WALKER, segment=3, offset=-0.2),
            SubTask("slope", CAR, segment=5, offset=-0.3)],
  horizon=8.0,
  sim=SimParams(timestep=1 / 1500, integrator="implicitfast", decimation=50, air=None, njmax=128),
  train=TrainParams(learning_rate=3e-4, entropy_coef=0.02, eps_start=0.05, eps_end=0.01),
  reward=RewardParams(heading=0.01, crash_penalty=10.0),
  termination=TerminationParams(max_tilt=deg(90), min_height=-0.5, max_height=15.0, max_lateral=0.25),
  # the state observes y: the episode ends beyond |y| 0.25 (the source's plates beside the path),
  # which a policy cannot keep clear of without seeing y
  obs=ObsParams(spacing=0.05, count=25, behind=0.25, clip=1.0, lateral=True),
)

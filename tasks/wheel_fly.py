"""Wheel-fly: an H-frame whose four arms carry a wheel and a four-blade propeller each
(TASKS.md Sec. 6; the swim task is ours: TASKS has no water).

Robot: H-frame 1 x 0.8 m (capsules r 0.025); at each corner a 2-DoF shoulder (hinges about x
and about z, +-90 deg, unactuated: only a lock moves them) and a 0.2 m arm pointing down; at its
tip, coaxial about y, a wheel (cylinder r 0.25, 0.4 kg, motor gear 100, power limit 1000 W) and,
0.08 m further out, a propeller of four flat blades (span 0.22 from 0.05 off the axis, chord
0.08, pitched 15 deg; motor gear 300). J = 16, nu = 8. Car: shoulders locked at 0, propellers
locked. Drone: shoulders rolled 90 deg about x so the propeller axes point up. Boat: shoulders
turned 90 deg about z so the propellers push along x.

Reward (mount): the paper's up/down term capped 2 m above the terrain ahead, as for fly-walk
(RewardParams.updown_clearance).
"""

import math

from l2r_warp.media import GeomFluid
from l2r_warp.robot import Actuator, Body, Geom, Joint, Robot, axis_angle, compose, deg
from l2r_warp.task import Configuration, RewardParams, SimParams, SubTask, TaskSpec, TerminationParams, TrainParams
from l2r_warp.terrain import Map, Mountain, Plane, Tunnel, WaterPool

CORNERS = {"fl": (0.5, 0.4), "fr": (0.5, -0.4), "rl": (-0.5, 0.4), "rr": (-0.5, -0.4)}
SPIN = {"fl": 1.0, "fr": -1.0, "rl": -1.0, "rr": 1.0}  # sign of the propeller command that lifts
WHEEL_R = 0.25


def _propeller(c: str, side: int) -> Body:
  """Four blades in the plane normal to the axis (y): span radial (box x), thickness along
  the axis (box y), chord tangential (box z), pitched by side * SPIN * 15 deg about the span,
  so a command of sign SPIN pushes the robot toward the arm's outer side when the shoulder is
  rolled 90 deg (both sides: up)."""
  blades = []
  pitch = side * SPIN[c] * deg(15)
  for k in range(4):
    ang = math.pi / 4 + k * math.pi / 2
    r = 0.05 + 0.11
    q = compose(axis_angle((0, 1, 0), -ang), axis_angle((1, 0, 0), pitch))
    blades.append(Geom("box", size=(0.11, 0.004, 0.04), pos=(r * math.cos(ang), 0, r * math.sin(ang)), quat=q,
                       name=f"{c}/blade{k}", fluid=GeomFluid(cd=1.05, cl=1.0, lift_axis=1)))
  return Body(f"{c}/prop", pos=(0, side * 0.08, 0), geoms=blades,
              joints=[Joint(f"{c}_prop", (0, 1, 0), None, role="rotor", armature=0.1)])


def robot(density: float = 1000.0) -> Robot:
  arms = []
  acts = []
  for c, (x, y) in CORNERS.items():
    side = 1 if y > 0 else -1
    wheel = Body(f"{c}/wheel", pos=(0, 0, -0.2), joints=[Joint(f"{c}_wheel", (0, 1, 0), None, role="wheel", armature=0.1)],
                 geoms=[Geom("cylinder", size=(WHEEL_R, 0.03), euler=(deg(90), 0, 0), mass=0.4, friction=(1.2, 0.05, 0.01),
                             name=f"{c}/tire")],
                 children=[_propeller(c, side)])
    arm = Body(f"{c}/arm", pos=(x, y, 0),
               joints=[Joint(f"{c}_sx", (1, 0, 0), (deg(-90), deg(90)), role="passive", armature=0.1, damping=1.0),
                       Joint(f"{c}_sz", (0, 0, 1), (deg(-90), deg(90)), role="passive", armature=0.1, damping=1.0)],
               geoms=[Geom("capsule", size=(0.025,), fromto=(0, 0, 0, 0, 0, -0.2))], children=[wheel])
    arms.append(arm)
    acts += [Actuator(f"{c}_wheel", gear=100.0, power_limit=1000.0), Actuator(f"{c}_prop", gear=300.0)]
  frame = Body("frame", geoms=[
    Geom("capsule", size=(0.025,), fromto=(-0.5, 0.4, 0, 0.5, 0.4, 0)),
    Geom("capsule", size=(0.025,), fromto=(-0.5, -0.4, 0, 0.5, -0.4, 0)),
    Geom("capsule", size=(0.025,), fromto=(0, -0.4, 0, 0, 0.4, 0)),
  ], children=arms)
  return Robot("wheel-fly", frame, acts, density=density, start_height=0.2 + WHEEL_R + 0.02)


def _cfg(name, sx, sz, props=None, side_z=False):
  locks = {}
  for c, (_, y) in CORNERS.items():
    side = 1 if y > 0 else -1
    locks[f"{c}_sx"] = side * sx
    locks[f"{c}_sz"] = side * sz if side_z else sz
    if props is not None:
      locks[f"{c}_prop"] = props
  return Configuration(name, locks)


CAR = _cfg("car", 0.0, 0.0, props=0.0)
DRONE = _cfg("drone", deg(90), 0.0)  # arms swing out to horizontal: propeller axes vertical
BOAT = _cfg("boat", 0.0, deg(-90), side_z=True)  # propeller axes along x, thrust forward

SIM = SimParams(timestep=0.004, integrator="RK4", decimation=10, air=(1.225, 1.5e-5), njmax=256)

MOUNT = TaskSpec(
  id="wheel-fly-mount",
  robot=robot(1000.0),
  map=Map([Tunnel(50.0, 1.4), Plane(15.0), Mountain(200.0, 15.0)], x_start=0.0, lead_segment=Tunnel(20.0, 1.4),
          x_end=700.0),
  subtasks=[SubTask("tunnel", CAR, segment=0), SubTask("mount", DRONE, segment=1, offset=4.0)],
  horizon=12.0,
  sim=SIM,
  train=TrainParams(learning_rate=3e-4, entropy_coef=0.05, eps_start=0.04, eps_end=0.01, stage_opt_start_steps=40_000_000),
  reward=RewardParams(updown=0.8, updown_clearance=2.0, crash_penalty=20.0),
  termination=TerminationParams(min_height=-1.0),
)

SWIM = TaskSpec(
  id="wheel-fly-swim",
  robot=robot(2000.0),
  map=Map([Plane(20.0), WaterPool(60.0, 2.0)], x_start=0.0, x_end=400.0),
  subtasks=[SubTask("plane", CAR, segment=0), SubTask("water", BOAT, segment=1, offset=2.0)],
  horizon=20.0,
  sim=SimParams(timestep=0.004, integrator="RK4", decimation=10, air=None, njmax=160),
  train=TrainParams(learning_rate=3e-4, entropy_coef=0.02, eps_start=0.05, eps_end=0.01),
  reward=RewardParams(crash_penalty=20.0),
  termination=TerminationParams(min_height=-3.0, max_height=10.0),
  notes="Water is ours (TASKS has none): 2 m deep pools of density 1000, viscosity 1e-3 (Tab. 4), "
        "repeating after a 20 m plane; air off as in Tab. 4 (N/A).",
)

"""Wheel-leg: the small real robot (1.5 kg) with eight servos and four wheels (TASKS.md Sec. 5).

Our version, built with the travel direction along +x: a torso box (1.116 kg), four legs at
(+-0.09, +-0.08), each a hip servo and a knee servo (hinges about y; hips [-14.4, 180] deg
front / [-180, 14.4] deg rear as in the source, knees +-150 deg) and a wheel (r 0.03, hinge
about y, unlimited). Servos are torque motors limited to 0.5 N m (the source's force range);
wheels get 0.03 N m. Simplification, to revisit: the source closes each leg into a five-bar
loop with passive arm joints and `connect` constraints (J = 20); here each leg is an open
two-servo chain (J = 12), which keeps the same servo count, wheel count and torque limits.
Sim: implicitfast, dt 1/1500 (Tab. 4), decimation 50 (control at 30 Hz).
"""

from l2r_warp.robot import Actuator, Body, Geom, Joint, Robot, deg
from l2r_warp.task import Configuration, RewardParams, SimParams, SubTask, TaskSpec, TerminationParams, TrainParams
from l2r_warp.task import ObsParams
from l2r_warp.terrain import Map, Plane, Slope, Stairs, Tunnel

LEGS = {"fl": (0.09, 0.08), "fr": (0.09, -0.08), "rl": (-0.09, 0.08), "rr": (-0.09, -0.08)}


def robot() -> Robot:
  legs, acts = [], []
  for name, (x, y) in LEGS.items():
    front = x > 0
    hip_range = (deg(-14.4), deg(180)) if front else (deg(-180), deg(14.4))
    wheel = Body(f"{name}/wheel", pos=(0, 0, -0.07),
                 joints=[Joint(f"{name}_wheel", (0, 1, 0), None, role="wheel", damping=1e-4, frictionloss=3e-3, armature=4e-6)],
                 geoms=[Geom("cylinder", size=(0.03, 0.01), euler=(deg(90), 0, 0), mass=0.03, friction=(1.161, 0.05, 0.01),
                             name=f"{name}/tire")])
    shin = Body(f"{name}/shin", pos=(0, 0, -0.06),
                joints=[Joint(f"{name}_knee", (0, 1, 0), (deg(-150), deg(150)), damping=1.5e-4, frictionloss=1.5e-3, armature=1e-4)],
                geoms=[Geom("capsule", size=(0.006,), fromto=(0, 0, 0, 0, 0, -0.07), mass=0.02)], children=[wheel])
    hip = Body(f"{name}/hip", pos=(x, y, 0),
               joints=[Joint(f"{name}_hip", (0, 1, 0), hip_range, damping=1.5e-4, frictionloss=1.5e-3, armature=1e-4)],
               geoms=[Geom("capsule", size=(0.006,), fromto=(0, 0, 0, 0, 0, -0.06), mass=0.03)], children=[shin])
    legs.append(hip)
    acts += [Actuator(f"{name}_hip", gear=0.5), Actuator(f"{name}_knee", gear=0.5), Actuator(f"{name}_wheel", gear=0.03)]
  torso = Body("torso", geoms=[Geom("box", size=(0.11, 0.06, 0.02), mass=1.116)], children=legs)
  return Robot("wheel-leg", torso, acts, density=1100.0, start_height=0.14, contact_solref=(0.004, 1.5))


def _cfg(name, hip, knee, wheels_locked):
  locks = {}
  for leg, (x, _) in LEGS.items():
    s = 1.0 if x > 0 else -1.0
    if hip is not None:
      locks[f"{leg}_hip"] = s * hip
    if knee is not None:
      locks[f"{leg}_knee"] = -s * knee
    if wheels_locked:
      locks[f"{leg}_wheel"] = 0.0
  return Configuration(name, locks)


# crawler car for the 0.22 m tunnel: legs splayed fore/aft and low, wheels driven
CAR = _cfg("low-car", hip=deg(60), knee=deg(60), wheels_locked=False)
# walker for the stairs: wheels locked, hips and knees free
WALKER = _cfg("walker", hip=None, knee=None, wheels_locked=True)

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
  obs=ObsParams(spacing=0.05, count=25, behind=0.25, clip=1.0),
)

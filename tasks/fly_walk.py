"""Fly-walk: an H-frame with four rotor hubs whose blade chains fold down into legs
(TASKS.md Sec. 1-2).

Reward: the paper's up/down term on the mount, capped 2 m above the terrain ahead (RewardParams.
updown_clearance: the uncapped term pays a drone to climb for ever instead of flying forward), with
the tunnel's gate over the robot's whole length (updown_reach: the walker is paid to walk out until
its rear rotors are clear of the roof, where the drone can take off).

Robot: H-frame of three capsules (2 m, r 0.06; rails along x at y = +-1, crossbar along y),
four posts (0.3 m) at the corners carrying a rotor hub (hinge about z, unlimited). Each hub
carries two blade chains (+-y), three segments each, 0.3 m apart from 0.06 m off the axis; each
segment is a flat box blade (span 0.3, chord 0.15, 0.02 thick) on a hinge about x (+-40 deg:
it folds or flaps), pitched 15 deg about its span. Diagonal hubs spin the same way, neighbours
opposite (counter-rotating pairs): `SPIN[hub]` is the sign of the rotor command that lifts.
J = 28 hinges, 28 motors (gear 300). Density 600; thrust only from the fluid kernel on the blades.
"""

import math

from l2r_warp.media import GeomFluid
from l2r_warp.robot import Actuator, Body, Geom, Joint, Robot, deg
from l2r_warp.task import (Configuration, RewardParams, SimParams, SubTask, TaskSpec, TerminationParams,
                           TerrainCurriculum, TrainParams, ObsParams, WarmStart)
from l2r_warp.terrain import Map, Mountain, Pit, Plane, Tunnel

HUBS = {"h0": (1.0, 1.0), "h1": (-1.0, 1.0), "h2": (-1.0, -1.0), "h3": (1.0, -1.0)}
SPIN = {"h0": 1.0, "h1": -1.0, "h2": 1.0, "h3": -1.0}
PITCH = deg(15)
BLADE = dict(span=0.3, chord=0.15, thick=0.02)


def _chain(hub: str, side: int, spin: float) -> Body:
  child = None
  for k in reversed(range(3)):
    y0 = side * (0.06 if k == 0 else 0.3)
    blade = Geom("box", size=(BLADE["chord"] / 2, BLADE["span"] / 2, BLADE["thick"] / 2),
                 pos=(0, side * BLADE["span"] / 2, 0), euler=(0, side * spin * PITCH, 0),
                 name=f"{hub}/{'p' if side > 0 else 'n'}{k}/blade", fluid=GeomFluid(cd=1.05, cl=1.0, lift_axis=2))
    child = Body(f"{hub}/{'p' if side > 0 else 'n'}{k}", pos=(0, y0, 0), geoms=[blade],
                 joints=[Joint(f"{hub}_{'p' if side > 0 else 'n'}{k}", (1, 0, 0), (deg(-40), deg(40)), armature=1.0)],
                 children=[child] if child else [])
  return child


def robot() -> Robot:
  hubs = []
  for h, (x, y) in HUBS.items():
    hub = Body(f"{h}/hub", pos=(0, 0, 0.3), geoms=[Geom("cylinder", size=(0.08, 0.03))],
               joints=[Joint(f"{h}_hub", (0, 0, 1), None, role="rotor", armature=1.0)],
               children=[_chain(h, 1, SPIN[h]), _chain(h, -1, SPIN[h])])
    hubs.append(Body(f"{h}/post", pos=(x, y, 0), geoms=[Geom("capsule", size=(0.06,), fromto=(0, 0, 0, 0, 0, 0.3))],
                     children=[hub]))
  frame = Body("frame", geoms=[
    Geom("capsule", size=(0.06,), fromto=(-1, -1, 0, 1, -1, 0)),
    Geom("capsule", size=(0.06,), fromto=(-1, 1, 0, 1, 1, 0)),
    Geom("capsule", size=(0.06,), fromto=(0, -1, 0, 0, 1, 0)),
  ], children=hubs)
  rb = Robot("fly-walk", frame, [], density=600.0, start_height=0.1)
  acts = [Actuator(j, gear=300.0) for j in rb.lockable]
  return Robot("fly-walk", frame, acts, density=600.0, start_height=0.1)


def _blades(angles) -> dict:
  out = {}
  for h in HUBS:
    for side in ("p", "n"):
      sgn = 1.0 if side == "p" else -1.0
      for k, a in enumerate(angles):
        out[f"{h}_{side}{k}"] = -sgn * a  # a > 0 folds down on both sides
  return out


# drone: blades flat and rigid, hubs spin
DRONE = Configuration("drone", _blades([0.0, 0.0, 0.0]))
# walker: hubs swing the legs fore and aft, first segments lift them, outer segments folded down
WALKER = Configuration("walker", {k: v for k, v in _blades([0.0, deg(40), deg(40)]).items() if not k.endswith("0")})

SIM = SimParams(timestep=0.004, integrator="RK4", decimation=10, air=(1.225, 1.5e-5), njmax=192)
OBS = ObsParams(spacing=1.0, count=25, behind=5.0, clip=10.0)
# the source environments' episodes: 1,000 control steps of 0.04 s. (20 s, the span of the paper's
# figure frames, asked the walker for 2.5 m/s to get out of the 50 m tunnel before the drone had
# anything to do, so no schedule could beat the tunnel walker alone.)
HORIZON = 40.0
# the mount primitive trains on a mountain whose height grows per world from flat (15 m at scale 1):
# a world's next episode has a higher mountain once its drone gets 30 m from its start (11 m to the
# front face, then 19 m along the top), a lower one when it gets less than 8 m (stopped before the
# face). Without it, 16 M env steps (RESULTS.md, 2026-12-16) learned a tilted climb into a crash:
# a 15 m wall 11 m ahead pays the up term for climbing long before forward flight pays anything.
MOUNT_CURRICULUM = TerrainCurriculum(promote=30.0, demote=8.0, start=0.3, step=0.1)
# the drone's episodes start anywhere in x 50-54 (start_spread 4 m back from its sub-task's start
# at x 54): a hierarchy hands over from the walker where it stops, at the tunnel's exit (x ~50.4,
# RESULTS.md session 15), with the rear rotors still under the roof; a drone that only ever took
# off at x 54 climbed straight into it there. Its headings start within +-0.5 rad (start_yaw): a
# clone of the scripted flight that only saw heading 0 turned round after the walker's hand-over
# (RESULTS.md session 17); the flight's heading hold brings +-0.5 back within 0.02 in 3 s. Its
# rotors' phases start anywhere in +-2 pi (start_joint_spread): the walker hands its hubs over at
# angles like 5.0 and -2.0 rad, and a clone that only took off from phase 0 read the phase as the
# time since take-off (its rotor commands 0.24 off the controller's instead of 0.04, session 18).

# how the expert-configuration primitives start (train/primitive.py and train/pipeline.py with
# --configuration expert; --no-warm-start trains from scratch), as pretrained/fly-walk-mount was
# trained (RESULTS.md, session 22): the walker a DAgger clone of the scripted trot, fine-tuned by
# rsl-rl's adaptive step (90 iterations on 4096 worlds held it); the drone a clone of the scripted
# flight at the full mountain, fine-tuned at a fixed 1e-5 (an adaptive step crashed every world of
# a drone clone within two iterations, session 17; the committed one had one iteration, --small, 16
# worlds)
WALKER_START = WarmStart("examples/fly_walk_scripted.py:trot_feedback", WALKER.name, steps=120, dagger=2,
                         action_std=0.3, lr_schedule="adaptive", learning_rate=None, entropy_coef=0.005)
DRONE_START = WarmStart("examples/fly_walk_scripted.py:flight_policy", DRONE.name, steps=300, dagger=2, noise=0.05,
                        entropy_coef=0.005, curriculum=False)

MOUNT = TaskSpec(
  id="fly-walk-mount",
  robot=robot(),
  map=Map([Tunnel(50.0, 1.4), Plane(15.0), Mountain(60.0, 15.0), Plane(20.0), Tunnel(100.0, 1.4)],
          x_start=0.0, lead_segment=Tunnel(20.0, 1.4), x_end=600.0),
  subtasks=[SubTask("tunnel", WALKER, segment=0, warm_start=WALKER_START),
            SubTask("mount", DRONE, segment=1, offset=4.0, curriculum=MOUNT_CURRICULUM, start_spread=4.0,
                    start_yaw=0.5, start_joint_spread={f"{h}_hub": 2 * math.pi for h in HUBS}, warm_start=DRONE_START),
            SubTask("tunnel-2", WALKER, segment=4, warm_start=WALKER_START)],
  horizon=HORIZON,
  sim=SIM,
  train=TrainParams(learning_rate=3e-4, entropy_coef=0.04, eps_start=0.05, eps_end=0.01),
  # in the tunnel while any of the robot (frame 1 m, blades 0.96 m past it) is under the roof
  reward=RewardParams(updown=0.8, updown_clearance=2.0, updown_reach=2.5, crash_penalty=20.0),
  termination=TerminationParams(min_height=-1.0),
  obs=OBS,
  start_y=0.0,
  # the committed checkpoints (pretrained/fly-walk-mount) learned from the model's pose: the walker
  # starts with its blades flat, and the locks fold them 40 deg down through the floor in the first
  # steps, which stands it up at ~0.48 m. Started folded and clear of the ground instead
  # ("configured"), the committed walker crouches at 0.25 m and does not walk (RESULTS.md, session
  # 34): retrain the primitives before changing this
  start_pose="model",
)

PIT = TaskSpec(
  id="fly-walk-pit",
  robot=robot(),
  map=Map([Tunnel(50.0, 1.4), Plane(9.5), Pit(6.0, 40.0), Plane(44.5), Tunnel(100.0, 1.4)],
          x_start=-50.0, lead_segment=Tunnel(20.0, 1.4), x_end=500.0),
  subtasks=[SubTask("tunnel", WALKER, segment=0), SubTask("pit", DRONE, segment=1, offset=2.0),
            SubTask("tunnel-2", WALKER, segment=4)],
  horizon=HORIZON,
  sim=SIM,
  train=TrainParams(learning_rate=3e-4, entropy_coef=0.05, eps_start=0.04, eps_end=0.01),
  reward=RewardParams(crash_penalty=20.0),
  termination=TerminationParams(min_height=-45.0, max_height=10.0),
  obs=OBS,
)

"""Car-leg: a torso with four sprawled legs ending in wheels (TASKS.md Sec. 3-4).

Robot: torso capsule 1 m along x (r 0.08); legs at x = +-0.5 pointing +-y: hip pitch (about y),
hip roll (about x), thigh 0.4 m, knee (about x), shin 0.4 m, steer (about z; about x for the
narrow-lane variant), wheel spin (about y, unlimited) with a tire (cylinder r 0.2, 0.1 wide,
friction 1.5) at |y| = 0.8. J = 20 hinges, 20 motors (gear 300, power limit 1000 W; 500 W for
narrow). Density 1000, contact solref (0.02, 2), no fluid (Tab. 4: N/A).

Stairs map (our design of TASKS' inconsistent source, whose observed stairs were random but
simulated ones fixed): 100 m of plane, 30 steps (tread 0.5, rise 0.4), a 60 m landing, 28 more
steps; the last flight repeats beyond L_map. Observed and simulated stairs are the same.
"""

import dataclasses

from l2r_warp.robot import Actuator, Body, Geom, Joint, Robot, deg
from l2r_warp.task import (Configuration, ObsParams, SchedulerParams, Servo, SimParams, SubTask, TaskSpec,
                           TerminationParams, TerrainCurriculum, TrainParams, WarmStart)
from l2r_warp.terrain import Map, NarrowLane, Plane, Stairs

TIRE_R = 0.2


def robot(limb_range: float = 45.0, steer_axis=(0.0, 0.0, 1.0), power: float = 1000.0) -> Robot:
  lim = (deg(-limb_range), deg(limb_range))
  legs = []
  acts = []
  for name, hx, side in (("fl", 0.5, 1), ("fr", 0.5, -1), ("rl", -0.5, 1), ("rr", -0.5, -1)):
    tire = Geom("cylinder", size=(TIRE_R, 0.05), euler=(deg(90), 0, 0), friction=(1.5, 0.15, 0.03), mass=3.0, name=f"{name}/tire")
    wheel = Body(f"{name}/wheel", geoms=[tire], joints=[Joint(f"{name}_wheel", (0, 1, 0), None, role="wheel", armature=0.05)])
    steer = Body(f"{name}/steer", pos=(0, side * 0.4, 0), joints=[Joint(f"{name}_steer", steer_axis, lim, armature=0.1)],
                 geoms=[Geom("sphere", size=(0.045,))], children=[wheel])
    shin = Body(f"{name}/shin", pos=(0, side * 0.4, 0), joints=[Joint(f"{name}_knee", (1, 0, 0), lim, armature=0.1)],
                geoms=[Geom("capsule", size=(0.04,), fromto=(0, 0, 0, 0, side * 0.4, 0))], children=[steer])
    hip = Body(f"{name}/hip", pos=(hx, 0, 0),
               joints=[Joint(f"{name}_pitch", (0, 1, 0), lim, armature=0.1), Joint(f"{name}_roll", (1, 0, 0), lim, armature=0.1)],
               geoms=[Geom("capsule", size=(0.04,), fromto=(0, 0, 0, 0, side * 0.4, 0))], children=[shin])
    legs.append(hip)
    for j in ("pitch", "roll", "knee", "steer", "wheel"):
      acts.append(Actuator(f"{name}_{j}", gear=300.0, power_limit=power))
  torso = Body("torso", geoms=[Geom("capsule", size=(0.08,), fromto=(-0.5, 0, 0, 0.5, 0, 0))], children=legs)
  return Robot("car-leg", torso, acts, density=1000.0, start_height=TIRE_R + 0.02, contact_solref=(0.02, 2.0))


def _locks(**angles) -> dict:
  out = {}
  for leg in ("fl", "fr", "rl", "rr"):
    side = 1 if leg.endswith("l") else -1
    for j, a in angles.items():
      out[f"{leg}_{j}"] = a * side if j in ("roll", "knee") else a
  return out


# car: limbs rigid and straight, wheels driven
CAR = Configuration("car", _locks(pitch=0.0, roll=0.0, knee=0.0, steer=0.0))
# stairs: the stair climber keeps its wheels driven and locks only the steering (straight ahead):
# 16 joints (pitch, roll, knee, wheel per leg), so it rolls up to a riser and pushes against it
# while a leg lifts its wheel onto the tread. Earlier walkers locked the wheels too and climbed on
# 12 leg joints with the tires as feet (examples/car_leg_stairs_legged_walker.py; with the roll
# locked at -30 deg as well, examples/car_leg_stairs_roll_locked.py). Side by side on one H200
# (RESULTS.md, 2026-12-16: 600 s each, 4096 worlds, curriculum on), this one got the curriculum to
# 0.32 where the legged walkers fell back to 0.04, and from the stairs' start at full height it
# climbs: median S 0.531 (x = 100.4, one tread up), against 0.519-0.524 for the legged walkers
# and the car's 0.526 (stopped at the first riser)
WALKER = Configuration("stair-climber", _locks(steer=0.0))
# the legged walker of the examples: the wheels locked as well (the tires as feet)
LEGGED_WALKER = Configuration("legged-walker", {**WALKER.locks, **{f"{l}_wheel": 0.0 for l in ("fl", "fr", "rl", "rr")}})
# narrow lane: legs folded up under the torso (roll and knee), wheels driven
FOLDED = Configuration("folded-car", _locks(pitch=0.0, roll=deg(-75), knee=deg(75), steer=0.0))

# the stairs primitive trains on stairs whose rise grows per world from flat (0.4 m at scale 1):
# a world's next episode is steeper once its robot gets 8 m up (12-15 steps from its start),
# flatter when it stays within 3 m of its start
STAIRS_CURRICULUM = TerrainCurriculum(promote=8.0, demote=3.0, start=0.5, step=0.1)

# where the stairs primitive starts: at rest, anywhere from its front tires against the first riser
# (x 99.3) back to 1.8 m before that (x 97.5). The car hands over against the riser: driven at full
# power it reaches x 99.45 at ~16 m/s and flips, and the trained car stops there (S 0.5263). Until
# session 23 the climber started only at x 98 (offset -2), 1.3 m of run-up it never has after the
# car, and the heuristic that switched to it at the riser ended there (RESULTS.md, session 13).
STAIRS_OFFSET, STAIRS_SPREAD = -0.7, 1.8

# the stair climber's actions are servo targets (ours; the car's stay motor commands): leg joints a
# position in their +-45 deg range, wheels a speed up to +-10 rad/s (2 m/s). Stiff leg gains need
# the servo's sub-step rate: the same PD on the motor at the 25-Hz control rate bounces the torso
# even standing (RESULTS.md, session 25). Gains per joint: hip roll carries the torso (kp 1000),
# hip pitch and knee less; kd keeps each one well damped in the air and on the ground.
def climber_servo() -> dict:
  out = {}
  for leg in ("fl", "fr", "rl", "rr"):
    out[f"{leg}_roll"] = Servo(kp=1000.0, kd=50.0, scale=deg(45))
    out[f"{leg}_knee"] = Servo(kp=600.0, kd=30.0, scale=deg(45))
    out[f"{leg}_pitch"] = Servo(kp=600.0, kd=30.0, scale=deg(45))
    out[f"{leg}_wheel"] = Servo(kd=15.0, scale=10.0)
  return out


SIM = SimParams(timestep=0.004, integrator="RK4", decimation=10, air=None, njmax=160)

# the PD transition between configurations (a scheduler's switch; SchedulerParams' defaults are kp
# 300, kd 20). In the car each hip roll carries a quarter of the robot's 54 kg 0.8 m out, 106 N m:
# at kp 300 it sags 0.35 rad, past the 0.1-rad tolerance, so a switch into the car (from the stair
# climber) or into the folded car never converged. At the 4-s limit the locks snapped and the robot
# flipped (RESULTS.md, session 40). kp 1500 leaves 0.07 rad. kd 30 stays clear of the chatter of
# explicit damping at the physics rate (at kp 1000, kd 60 held a roll at +-4.4 rad/s, step to step).
TRANSITION = SchedulerParams(kp=1500.0, kd=30.0)

# how the expert-configuration primitives start (train/primitive.py and train/pipeline.py with
# --configuration expert; --no-warm-start trains from scratch): DAgger clones of the scripted
# controllers in examples/, as pretrained/car-leg-stairs was trained (there on 8 CPU worlds,
# --small, one PPO iteration; RESULTS.md, sessions 24-26). The climber's controller is written for
# the full stairs, so its fine-tuning skips the curriculum.
STAIRS_CAR_START = WarmStart("examples/car_leg_scripted.py:drive_to_riser", CAR.name, steps=400, dagger=4, noise=0.05,
                             entropy_coef=0.005)
CLIMBER_START = WarmStart("examples/car_leg_scripted.py:climb_stairs", WALKER.name, steps=300, dagger=3, noise=0.05,
                          entropy_coef=0.005, curriculum=False)
# the narrow lane's folded car: 500 steps are its 20-s horizon (from starts up to 100 m back, 300
# steps barely reach the lane, so DAgger would label the approach without the lane); 16,000 Adam
# steps a round cut the clone's 99th-percentile error from 0.78 to 0.34 (RESULTS.md, session 38)
LANE_START = WarmStart("examples/car_leg_narrow_scripted.py:drive_centred", FOLDED.name, steps=500, dagger=2,
                       noise=0.05, updates=16000)

STAIRS = TaskSpec(
  id="car-leg-stairs",
  robot=robot(),
  map=Map([Plane(100.0), Stairs(0.5, 0.4, 30), Plane(60.0), Stairs(0.5, 0.4, 28)], x_start=0.0, x_end=260.0),
  subtasks=[SubTask("plane", CAR, segment=0, warm_start=STAIRS_CAR_START),
            SubTask("stairs", WALKER, segment=1, offset=STAIRS_OFFSET, start_spread=STAIRS_SPREAD,
                    curriculum=STAIRS_CURRICULUM, servo=climber_servo(), warm_start=CLIMBER_START)],
  horizon=28.0,
  sim=SIM,
  # a switch costs 25 (1 m of progress), not SchedulerParams' 1 (0.04 m): at 1 the scheduler, warm-
  # started from the rule, drifted to switching into the climber 28 m before the riser, at speed
  # (median S 0.4309 on an H100 with every transition converging; 0.3538 in session 28), while at
  # 25 it held the rule's one switch at the riser (0.5446 against the rule's 0.5465; RESULTS.md,
  # session 41). On the plane the choice costs little S, so a small penalty leaves PPO's entropy
  # bonus to pull the decisions there towards the uniform choice.
  scheduler=dataclasses.replace(TRANSITION, switch_penalty=25.0),
  # the state leaves the wheels' angles out: from the map's start they have turned ~500 rad by the
  # riser, where the primitives' episodes (from 25 m before it, or at it) start them at 0, and raw
  # angles that far out of their training made both clones stand still after the switch
  # (RESULTS.md, session 26)
  obs=ObsParams(joint_angles="omit"),
  train=TrainParams(learning_rate=3e-4, entropy_coef=0.02, eps_start=0.05, eps_end=0.01),
  termination=TerminationParams(max_tilt=1.2 * 3.14159265 / 2, min_height=-1.0, max_height=10.0),
  start_yaw=deg(18),
  notes="Stairs physically built as boxes and observed from the same map (fixes TASKS' mismatch).",
)

NARROW = TaskSpec(
  id="car-leg-narrow",
  robot=robot(limb_range=80.0, steer_axis=(1.0, 0.0, 0.0), power=500.0),
  map=Map([Plane(100.0), NarrowLane(100.0, 1.2, wall_height=2.0)], x_start=-95.0, x_end=800.0),
  # the lane's episodes start anywhere from the map's start to 3 m before the lane (x -95 to 2) and
  # up to 6 m off its centre line: a scheduler may fold anywhere on the plane, the folded car alone
  # drives from the map's start (compare's "primitive 1" row), and the car does not hold the line.
  # A clone trained on starts 3-40 m back drove from the map's start at 12.8 m/s, faster than its
  # teacher ever goes, and drifted 16 m off the line (RESULTS.md, session 37).
  # examples/car_leg_narrow_scripted.py:drive_centred gets in from 30-45 m back and 4-7 m off
  # (tests/test_tasks.py) and 13 of 16 times from these starts; from near the mouth and far off no car gets in
  subtasks=[SubTask("plane", CAR, segment=0), SubTask("lane", FOLDED, segment=1, offset=-3.0, start_spread=97.0,
                                                      start_y=6.0, warm_start=LANE_START)],
  horizon=20.0,
  sim=SIM,
  scheduler=TRANSITION,
  # the wheels' angles stay out of the state, as on the stairs: by the lane (195 m from the map's
  # start) they have turned ~975 rad, where the lane primitive's episodes (3 m before it) start them
  # at 0, and raw angles that far out of training stalled the stairs clones after the switch.
  # `lateral`: the state observes y and the profile the lane's half-width ahead. Without them no
  # policy could find the lane or slow for its mouth (session 35: 92% of the trained folded car's
  # episodes stayed against the wall beside it; examples/car_leg_narrow_scripted.py gets in)
  obs=ObsParams(joint_angles="omit", lateral=True),
  train=TrainParams(learning_rate=4e-4, entropy_coef=0.02, eps_start=0.05, eps_end=0.01),
  # touching the lane's walls does not end an episode (TASKS Sec. 4: the source's collision check
  # is off); leaving the map's 40-m width does: its floor plane runs on without end, and a car
  # that reward pays for x alone drove around the lane's walls (RESULTS.md, session 34)
  termination=TerminationParams(min_height=-1.0, max_height=10.0, contact=False, max_lateral=20.0),
  start_yaw=deg(18),
)

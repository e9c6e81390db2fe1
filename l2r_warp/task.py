"""Task declarations: a robot, a map, sub-tasks, expert configurations and the paper's
parameters (Tab. 4 simulation, Tab. 6 training). Pure data; `l2r_warp.env` builds them."""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

from l2r_warp.cli import LR_SCHEDULES
from l2r_warp.robot import Robot
from l2r_warp.terrain import Map


@dataclasses.dataclass(frozen=True)
class SimParams:
  """Paper Tab. 4. `air`: air density and viscosity, or None for no fluid at all (the
  paper's N/A); water comes from the map's pools, with the map's density and viscosity."""

  timestep: float = 0.004
  integrator: str = "RK4"
  decimation: int = 10
  gravity: float = 9.81
  air: tuple[float, float] | None = (1.225, 1.5e-5)
  njmax: int | None = None
  nconmax: int | None = None


@dataclasses.dataclass(frozen=True)
class TrainParams:
  """Paper Tab. 6 (eps-greedy decays linearly from eps_start to eps_end)."""

  learning_rate: float = 3e-4
  entropy_coef: float = 0.02
  eps_start: float = 0.05
  eps_end: float = 0.01
  stage_opt_start_steps: int = 30_000_000
  action_std: float = 1.0  # (ours) initial std of the control tail's Gaussian; actions are in [-1, 1]


@dataclasses.dataclass(frozen=True)
class RewardParams:
  """r = forward * dx/dt + updown-term - heading * |yaw error| - energy * |work| / dt;
  minus crash_penalty on a terminal (non-timeout) step.

  The up/down term of mountain tasks (TASKS.md Sec. 1): updown * dz/dt, gated on the terrain
  at x and x + lookahead: none in a tunnel or on top (ceiling(x) < threshold above ground,
  or ground(x) > threshold); negated with no forward term if a ceiling lies ahead (descend);
  no forward term while the ground ahead is more than threshold above the robot (climb).

  `updown_clearance` (ours; None = the paper's term): outside the descend case the up term
  rewards the change of min(z, cap) with cap = the highest ground over [x, x + lookahead] plus
  the clearance. The paper's term pays dz/dt in open sky without bound, so its best return is
  to climb for ever (a drone that never flies forward); capped, climbing pays only until the
  robot clears the terrain ahead, and as a potential difference no fall-and-climb cycle pays.

  `updown_reach` (ours; 0 = the paper's gate at x alone): the robot counts as in a tunnel while
  a ceiling lies within this many metres of x (sampled every reach / 4), i.e. while any part of
  it is under a roof. At x alone, a walker leaving a tunnel towards a mountain stops paying for
  forward motion (the climb case) once its centre is out, with its rear still under the roof,
  where a drone cannot take off."""

  forward: float = 1.0
  updown: float = 0.0
  updown_lookahead: float = 25.0
  updown_threshold: float = 5.0
  updown_clearance: float | None = None
  updown_reach: float = 0.0
  heading: float = 0.0
  energy: float = 0.0
  crash_penalty: float = 10.0


@dataclasses.dataclass(frozen=True)
class TerminationParams:
  max_tilt: float = 1.2 * math.pi / 2  # rad between the base's up axis and the world's
  min_height: float = -1.0  # base z - ground(x) below this ends the episode
  max_height: float | None = None  # base z - ground(x) above this ends it (None: no bound)
  contact: bool = True  # touching a ceil/* or wall/* geom ends it
  max_lateral: float | None = None  # |y| above this ends it


@dataclasses.dataclass(frozen=True)
class SchedulerParams:
  """The scheduler (paper Sec. 5): it picks a configuration every `interval` control steps; a
  switch costs `switch_penalty` once and runs the PD transition controller with these gains
  (N m / rad, N m s / rad), tolerances and time limit (physics steps)."""

  interval: int = 25
  switch_penalty: float = 1.0
  kp: float = 300.0
  kd: float = 20.0
  tol_q: float = 0.1
  tol_v: float = 1.0
  max_steps: int = 1000
  lookahead: float = 2.0  # the heuristic scheduler looks this far ahead (m)


@dataclasses.dataclass(frozen=True)
class ObsParams:
  """The terrain profile o_t: ground, ceiling and water surface at `count` points spaced
  `spacing` from x - behind, relative to the base height."""

  spacing: float = 1.0
  count: int = 25
  behind: float = 5.0
  clip: float = 10.0
  # how the state observes a hinge without limits (a wheel, a rotor): "raw", q as is; "sincos", as (sin
  # q, cos q), bounded, so a policy reads its angle mod 2 pi and not how long it has turned. Raw is the
  # default because it measured better: by the same recipe, a sincos drone clone's actions were on
  # average 3-6x further from its teacher's (RESULTS.md, session 19). Checkpoints record theirs
  # (`obs_joint_angles` in infos). "omit" leaves them out: a round wheel's angle carries nothing, and
  # a wheel that has turned for 100 m reads as no wheel in a policy's training does (car-leg-stairs).
  joint_angles: str = "raw"
  # the map's lateral structure is observed: the state ends with the base's y (clipped to +-clip),
  # and the profile gets a fourth row, the free half-width at each point (walls at |y| >= it; the
  # map's half-width where there are none, clipped). A lane 1.2 m wide, or plates beside a path,
  # are invisible to ground, ceiling and surface; a policy that cannot see y can keep its heading
  # but not find the lane again, and one that cannot see the walls cannot slow for the mouth
  # (car-leg-narrow: RESULTS.md, session 35). TASKS' sources observe the full qpos, y included,
  # and x, which places their fixed walls. Checkpoints record theirs (`obs_lateral` in infos).
  lateral: bool = False

  def __post_init__(self):
    if self.joint_angles not in JOINT_ANGLE_MODES:
      raise ValueError(f"obs joint_angles must be one of {list(JOINT_ANGLE_MODES)}, got {self.joint_angles!r}")


JOINT_ANGLE_MODES = ("raw", "sincos", "omit")


def with_joint_angles(task: "TaskSpec", mode: str) -> "TaskSpec":
  """`task` with its state observing the hinges without limits as `mode` (JOINT_ANGLE_MODES)."""
  return task if task.obs.joint_angles == mode else dataclasses.replace(task, obs=dataclasses.replace(task.obs, joint_angles=mode))


def without_start_spreads(task: "TaskSpec", subtask: int, **fields) -> "TaskSpec":
  """`task` with sub-task `subtask`'s episodes all starting at its own start: no start_spread,
  start_yaw, start_y or start_joint_spread (the spreads that training uses); `fields` replace more of that
  sub-task's fields (e.g. x)."""
  subs = list(task.subtasks)
  subs[subtask] = dataclasses.replace(subs[subtask], start_spread=0.0, start_yaw=0.0, start_y=0.0, start_joint_spread={},
                                      **fields)
  return dataclasses.replace(task, subtasks=subs)


@dataclasses.dataclass(frozen=True)
class Configuration:
  """A configuration by joint name: locked joints and their angles; others are free."""

  name: str
  locks: Mapping[str, float]


@dataclasses.dataclass(frozen=True)
class Servo:
  """What a primitive's action in [-1, 1] means for one actuator (ours; the paper's actions are
  motor commands, torque = gear * action). kp > 0: a position servo, torque kp (scale a - q) -
  kd qd (N m per rad, N m s per rad; scale: the target in rad at a = 1); kp = 0 < kd: a velocity
  servo, torque kd (scale a - qd) (scale: rad/s at a = 1). The servo runs at every physics
  sub-step, so it holds stiff gains that a policy's motor commands at the control rate cannot:
  on car-leg-stairs a leg PD on the motor at 25 Hz bounces the torso, the same PD as a servo
  holds it still (RESULTS.md, session 25). Its torque is clipped to the motor's (gear * ctrl
  range) and power-limited like the motor's."""

  kp: float = 0.0
  kd: float = 0.0
  scale: float = 1.0

  def __post_init__(self):
    for name in ("kp", "kd", "scale"):
      v = getattr(self, name)
      if not (isinstance(v, (int, float)) and math.isfinite(v)):
        raise ValueError(f"Servo.{name} must be a finite number, got {v!r}")
    if self.kp < 0 or self.kd < 0:
      raise ValueError(f"Servo gains must be >= 0, got kp={self.kp}, kd={self.kd}")
    if self.kp == 0 and self.kd == 0:
      raise ValueError("a Servo needs kp > 0 (position) or kd > 0 (velocity); leave the joint out for a motor")
    if not self.scale > 0:
      raise ValueError(f"Servo.scale must be > 0, got {self.scale}")


@dataclasses.dataclass(frozen=True)
class TerrainCurriculum:
  """A per-world terrain curriculum for training a sub-task's primitive (ours; the paper has none).

  Each world has a relief scale s in [min_scale, 1]: every floor and wall box of the map sits
  with its top at base + s * (top - base), and the observed profile is scaled the same way, so
  s = 0 is flat ground and s = 1 the task's map. Worlds start at s ~ U(min_scale, start); when a
  world's episode ends, s rises by `step` if the robot got `promote` metres (along x) from its
  start, and falls by `step` if it got less than `demote` (as in legged_gym's terrain levels).
  An episode ends, as a time-out (its value bootstrapped), once the robot gets `promote` metres,
  so levels change every few seconds of simulated time rather than once per horizon; a world at
  full relief (s = 1) runs its episodes to the horizon, so what lies past `promote` is trained too.
  Evaluation and the scheduler always use s = 1."""

  promote: float
  demote: float
  start: float = 0.5
  step: float = 0.1
  min_scale: float = 0.0

  def __post_init__(self):
    if not 0.0 <= self.min_scale <= self.start <= 1.0:
      raise ValueError(f"TerrainCurriculum needs 0 <= min_scale <= start <= 1, got min_scale={self.min_scale}, "
                       f"start={self.start}")
    if not 0.0 < self.step <= 1.0:
      raise ValueError(f"TerrainCurriculum.step must be in (0, 1], got {self.step}")
    if not self.demote < self.promote:
      raise ValueError(f"TerrainCurriculum needs demote < promote, got demote={self.demote}, promote={self.promote}")


def controller_spec(spec: str) -> tuple[str, str]:
  """(PATH, NAME) of a scripted controller given as "PATH.py:NAME" (--init-controller,
  WarmStart.controller, evaluate.py --controller); anything else is a ValueError naming it."""
  path, sep, name = spec.rpartition(":")
  if not (sep and path.endswith(".py") and name):
    raise ValueError(f"a controller is given as PATH.py:NAME, got {spec!r}")
  return path, name


@dataclasses.dataclass(frozen=True)
class WarmStart:
  """How a sub-task's expert-configuration primitive is started (ours; the paper trains from
  scratch): behaviour cloning of a scripted controller with DAgger rounds
  (`l2r_warp.primitive.imitate_controller`), then PPO around the clone. A task declares it so that
  `train/primitive.py --configuration expert` and `train/pipeline.py --configuration expert`
  reproduce the task's primitives without a line of flags; a flag given on the command line
  (`--init-controller`, `--init-steps`, ..., `--action-std`, `--entropy-coef`, `--no-curriculum`)
  overrides the field, and `--no-warm-start` trains from scratch.

  `controller`: "PATH.py:NAME", a callable (env, step) -> actions; a relative PATH is under the
  repository root (examples/...). `configuration`: the name of the expert configuration the
  controller drives; it must be the sub-task's (a task derived with another configuration, say by
  dataclasses.replace, must then declare its own warm start or none). `steps`, `dagger`, `noise`,
  `updates`: the cloning (control steps per world and round, DAgger rounds after the controller's
  own, the executed actions' Gaussian noise std, Adam steps per round). Then PPO: `action_std`,
  the std it explores at around the clone (the task's 1.0 is noise as large as the actions, which
  crashed a lane clone within three iterations: RESULTS.md, session 37); `lr_schedule` and
  `learning_rate` (None: the task's), its step (rsl-rl's adaptive one grows to ~1e-2 within an
  iteration, which undid a drone clone in session 17 and a lane clone in session 38, hence a fixed
  1e-5 unless a recipe says otherwise); `entropy_coef` (None: the task's); `curriculum`: False
  trains on the task's map from the start where the sub-task declares a terrain curriculum (a
  controller written for the full relief)."""

  controller: str
  configuration: str
  steps: int = 200
  dagger: int = 1
  noise: float = 0.2
  updates: int = 2000
  action_std: float = 0.2
  lr_schedule: str = "fixed"
  learning_rate: float | None = 1e-5
  entropy_coef: float | None = None
  curriculum: bool = True

  def __post_init__(self):
    try:
      controller_spec(self.controller)
    except ValueError as e:
      raise ValueError(f"WarmStart.controller: {e}") from None
    for field, v in (("steps", self.steps), ("updates", self.updates)):
      if not (isinstance(v, int) and v > 0):
        raise ValueError(f"WarmStart.{field} must be an integer > 0, got {v!r}")
    if not (isinstance(self.dagger, int) and self.dagger >= 0):
      raise ValueError(f"WarmStart.dagger must be an integer >= 0, got {self.dagger!r}")
    if not self.noise >= 0.0:
      raise ValueError(f"WarmStart.noise must be >= 0 (an action std), got {self.noise!r}")
    if not self.action_std > 0.0:
      raise ValueError(f"WarmStart.action_std must be > 0, got {self.action_std!r}")
    if self.lr_schedule not in LR_SCHEDULES:
      raise ValueError(f"WarmStart.lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
    if self.learning_rate is not None and not self.learning_rate > 0.0:
      raise ValueError(f"WarmStart.learning_rate must be > 0 or None (the task's), got {self.learning_rate!r}")
    if self.entropy_coef is not None and not self.entropy_coef >= 0.0:
      raise ValueError(f"WarmStart.entropy_coef must be >= 0 or None (the task's), got {self.entropy_coef!r}")


@dataclasses.dataclass(frozen=True)
class SubTask:
  """A sub-task starts on its sub-terrain: at `x` (default: where map segment `segment`
  begins, plus `offset`), with the domain expert's configuration for it. `curriculum`: how its
  primitive's training eases the terrain (None: always the task's map). `start_spread`: its
  episodes start at x - U(0, start_spread) instead, spread back over where the robot arrives from
  the sub-terrain before (a hierarchy hands over there, in whatever pose the previous primitive
  stopped in); the heuristic scheduler still switches at x. `start_yaw`: its episodes' headings
  are drawn from U(-start_yaw, start_yaw) rad on top of the task's, for the same reason (a
  previous primitive hands over a little turned). `start_y`: its episodes start at a lateral
  position drawn from U(-start_y, start_y) m on top of the task's (a car that does not hold the
  centre line hands over off it). `start_joint_spread`: joint name -> s (rad);
  those joints' angles start at U(-s, s) (a rotor's phase, say, which the previous configuration
  leaves wherever it was, and which a clone would otherwise read as the time since take-off).
  All four apply to a primitive's episodes only; a hierarchy's episodes start at the map's start
  as before. `servo`: joint name -> Servo, the actuators whose actions this sub-task's primitive
  gives as servo targets (in primitive training and evaluation, and in a hierarchy while this
  primitive drives); the others stay motors. `warm_start`: how its expert-configuration primitive
  starts (WarmStart), or None: from scratch."""

  name: str
  expert: Configuration
  segment: int = 0
  offset: float = 0.0
  x: float | None = None
  curriculum: TerrainCurriculum | None = None
  start_spread: float = 0.0
  start_yaw: float = 0.0
  start_y: float = 0.0
  start_joint_spread: Mapping[str, float] = dataclasses.field(default_factory=dict)
  servo: Mapping[str, Servo] = dataclasses.field(default_factory=dict)
  warm_start: WarmStart | None = None


START_POSES = ("configured", "model")


@dataclasses.dataclass(frozen=True)
class TaskSpec:
  id: str
  robot: Robot
  map: Map
  subtasks: Sequence[SubTask]
  horizon: float  # seconds
  sim: SimParams = SimParams()
  train: TrainParams = TrainParams()
  reward: RewardParams = RewardParams()
  termination: TerminationParams = TerminationParams()
  obs: ObsParams = ObsParams()
  scheduler: SchedulerParams = SchedulerParams()
  start_y: float = 0.0  # start y ~ U(-start_y, start_y)
  start_yaw: float = 0.0  # start yaw ~ U(-start_yaw, start_yaw) (rad)
  # how an episode starts: "configured", in the configuration the world is locked in (each locked
  # joint at its angle, the robot lifted to clear the ground: ReconfigEnv._place); "model", from
  # the model's pose (every joint at qpos0, the base start_height up), where the locks then pull
  # the joints to their angles in the first steps (what every task did until session 34; kept
  # where committed checkpoints learned from it)
  start_pose: str = "configured"
  notes: str = ""

  def __post_init__(self):
    if self.start_pose not in START_POSES:
      raise ValueError(f"task {self.id}: start_pose must be one of {START_POSES}, got {self.start_pose!r}")
    if not self.subtasks:
      raise ValueError(f"task {self.id}: needs at least one sub-task")
    if not self.reward.updown_reach >= 0.0:
      raise ValueError(f"task {self.id}: reward updown_reach must be >= 0 m, got {self.reward.updown_reach}")
    names = set(self.robot.lockable)
    for st in self.subtasks:
      if not st.start_spread >= 0.0:
        raise ValueError(f"task {self.id}: sub-task {st.name} start_spread must be >= 0 m, got {st.start_spread}")
      if not 0.0 <= st.start_yaw <= math.pi:
        raise ValueError(f"task {self.id}: sub-task {st.name} start_yaw must be in [0, pi] rad, got {st.start_yaw}")
      if not st.start_y >= 0.0:
        raise ValueError(f"task {self.id}: sub-task {st.name} start_y must be >= 0 m, got {st.start_y}")
      bad = sorted(set(st.start_joint_spread) - names)
      if bad:
        raise ValueError(f"task {self.id}: sub-task {st.name} start_joint_spread names unknown joints {bad}; "
                         f"lockable joints are {sorted(names)}")
      for j, v in st.start_joint_spread.items():
        if not v >= 0.0:
          raise ValueError(f"task {self.id}: sub-task {st.name} start_joint_spread[{j!r}] must be >= 0 rad, got {v}")
      bad = sorted(set(st.expert.locks) - names)
      if bad:
        raise ValueError(f"task {self.id}: expert configuration {st.expert.name} locks unknown joints {bad}")
      if st.warm_start is not None and st.warm_start.configuration != st.expert.name:
        raise ValueError(f"task {self.id}: sub-task {st.name}'s warm start drives configuration "
                         f"{st.warm_start.configuration!r}, but its expert configuration is {st.expert.name!r}; "
                         f"declare a warm start for {st.expert.name!r} or warm_start=None")

  @property
  def max_episode_length(self) -> int:
    return int(round(self.horizon / (self.sim.timestep * self.sim.decimation)))

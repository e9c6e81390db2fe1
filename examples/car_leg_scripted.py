"""A scripted car for car-leg-stairs: what the car configuration does without learning, and a
controller that a primitive's warm start can clone (--init-controller).

`drive_to_riser`: the car configuration (limbs rigid and straight, the steering locked) with its
four wheels driven. It drives at full power, plans its braking from the first riser it sees in
the terrain profile, creeps the last metre and stops with its front tyres against the riser, at
rest and upright: the state the stair climber starts from (tasks/car_leg.py STAIRS_OFFSET). The
heading is held by skid steering (left against right wheels). It reads only what the policy
observes (the profile, the base's height, orientation and velocities), so a clone can reproduce
it. A trained car instead hits the riser at speed (~16 m/s at full power) and may wheelie and
flip there (RESULTS.md, session 23).

`climb_stairs`: the stair climber, which lifts one wheel at a time onto the next tread. Its
parameters take a number or a per-world tensor, so one batch measures many settings at once:

  python examples/car_leg_scripted.py --seconds 12
  python examples/car_leg_scripted.py --climb --seconds 10 --set spin=4.5,8 --set e0=0.32,0.38 --reps 4
  python train/primitive.py --task car-leg-stairs --subtask 0 --configuration expert \
    --init-controller examples/car_leg_scripted.py:drive_to_riser
"""

import argparse
import inspect
import itertools
import json
import math
import os
import sys

import mujoco
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from l2r_warp.env import ReconfigEnv, make_env, quat_roll_pitch, quat_yaw

TASK = "car-leg-stairs"
LEGS = ("fl", "fr", "rl", "rr")
FRONT_REACH = 0.7  # the front tyres' leading edge ahead of the base: hip x 0.5 + tyre radius 0.2


def riser_distance(env: ReconfigEnv, obs=None, rise: float = 0.2) -> torch.Tensor:
  """A lower bound on the distance (m) from the base to the first ground ahead that is `rise`
  above the ground under it, from the observed profile (the sample before the first high one: the
  riser lies between the two); +inf where none is seen. 0 means within one sample spacing. `obs`:
  env.get_observations(), when the caller has it already."""
  obs = env.get_observations() if obs is None else obs
  offsets = env._obs_offsets
  profile = obs["task"][:, :offsets.numel()]  # ground - base z at the sample points
  height = obs["state"][:, 0]  # base z - ground under it
  high = (profile + height[:, None] > rise) & (offsets[None, :] > 0)
  first = high.float().argmax(1)
  prev = offsets[(first - 1).clamp(min=0)].clamp(min=0.0)
  return torch.where(high.any(1), prev, torch.full_like(prev, math.inf))


def drive_to_riser(env: ReconfigEnv, step: int = 0, v_max: float = 13.5, margin: float = 0.7, creep: float = 0.8,
                   kv: float = 1.0, k_hold: float = 0.015, k_yaw: float = 1.0, k_rate: float = 0.2,
                   max_turn: float = 0.3) -> torch.Tensor:
  """Wheel commands in [-1, 1] (every other actuator 0: locked in the car configuration).

  With the first riser d metres ahead of the base (riser_distance), the speed target is the speed
  from which the wheels still stop within `margin` of the room left before the last sample
  spacing: braking is power-limited (|torque w| <= P per wheel, so the braking force is 4 P / v)
  and stops from v in m v^3 / (12 P), hence v = (12 P margin room / m)^(1/3), plus `creep`; and
  v_max where no riser is seen: the speed that stops within the profile's sight (19 m). A
  proportional loop (kv per m/s of the base's forward speed) tracks it, and skid steering (left
  against right wheels, at most max_turn) holds heading 0. Once the riser is within one spacing
  (the front tyres, 0.7 m ahead of the base, are then at most 0.3 m short of it at a 1-m
  spacing) every wheel is braked on its own speed, u = -k_hold w: a gain that stays stable at the
  0.04-s control step even for a wheel that slips (the speed loop there spins the front tyres
  against the riser and rocks the car)."""
  names = env.sim.lockable
  obs = env.get_observations()
  quat, lin, ang = obs["state"][:, 1:5], obs["state"][:, 5:8], obs["state"][:, 8:11]
  d = riser_distance(env, obs)
  spacing = float(env.task.obs.spacing)
  room = (d - spacing - FRONT_REACH).clamp(min=0.0)
  power = float(env.sim.act_power[mujoco.mj_name2id(env.sim.mjm, mujoco.mjtObj.mjOBJ_ACTUATOR, "fl_wheel")])
  mass = float(env.sim.mjm.body_mass.sum())
  v_target = (creep + torch.pow(12.0 * power * margin * room / mass, 1.0 / 3.0)).clamp(max=v_max)
  turn = (k_yaw * quat_yaw(quat) + k_rate * ang[:, 2]).clamp(-max_turn, max_turn)  # > 0: turn right
  u = (kv * (v_target - lin[:, 0])).clamp(-1.0, 1.0) * (1.0 - turn.abs())
  stop = d <= 0
  act = torch.zeros(env.num_envs, len(names), device=env.sim.torch_device)
  for leg in LEGS:
    side = 1.0 if leg.endswith("l") else -1.0
    j = names.index(f"{leg}_wheel")
    w = env.sim.qvel[:, int(env.sim.lock_dadr[j])]
    act[:, j] = torch.where(stop, -k_hold * w, u + side * turn)
  return act.clamp(-1.0, 1.0)


LEG_SIDE = {"fl": 1.0, "fr": -1.0, "rl": 1.0, "rr": -1.0}
LEG_HIP_X = {"fl": 0.5, "fr": 0.5, "rl": -0.5, "rr": -0.5}
LINK = 0.4  # thigh and shin length
TYRE = 0.2  # tyre radius


def _leg_lift(r: torch.Tensor, knee_ratio=1.0) -> torch.Tensor:
  """Height of the wheel above the hip (the leg's plane, pitch 0) with hip roll r and knee
  knee_ratio r (left-leg sign): the thigh at r, the shin at (1 + knee_ratio) r, which is also the
  tyre's camber (the wheel spins about the shin's axis)."""
  return LINK * (torch.sin(r) + torch.sin((1.0 + knee_ratio) * r))


def _leg_angle(z: torch.Tensor, knee_ratio=1.0, limit: float = math.pi / 4, iters: int = 6) -> torch.Tensor:
  """The r in [-limit, limit] with _leg_lift(r, knee_ratio) = z (clamped to the reachable lift):
  Newton on a function that rises on [-limit, limit] for knee_ratio in [-1, 1], from the
  linearised guess. knee_ratio: a number or a per-world tensor."""
  k1 = torch.as_tensor(1.0 + knee_ratio, dtype=z.dtype, device=z.device)
  top = LINK * (math.sin(limit) + torch.sin(k1 * limit))  # _leg_lift is odd and rises on [-limit, limit]
  z = torch.maximum(torch.minimum(z, top), -top)
  r = z / ((1.0 + k1) * LINK)
  for _ in range(iters):
    r = (r - (_leg_lift(r, knee_ratio) - z) / (LINK * (torch.cos(r) + k1 * torch.cos(k1 * r)))).clamp(-limit, limit)
  return r


def knee_ratio_error(value: float) -> str | None:
  """Why `value` cannot be climb_stairs' knee_ratio, or None if it can."""
  return None if -1.0 <= value <= 1.0 else f"knee_ratio must be in [-1, 1], got {value}"


def climb_stairs(env: ReconfigEnv, step: int = 0, e0: float = 0.38, speed: float = 0.4, spin: float = 4.5,
                 lead: float = 0.15, clear: float = 0.06, reach: float = 0.3, k_pitch: float = 3.0,
                 k_roll: float = 2.0, slope: float = 0.5, over: float = 0.1, knee_ratio: float = 1.0,
                 order=("fl", "fr", "rl", "rr")) -> torch.Tensor:
  """Servo targets in [-1, 1] for the stair climber (tasks/car_leg.py WALKER with its servos:
  legs a position in +-45 deg, wheels a speed in +-10 rad/s), memoryless: it reads the state.

  A wheel whose tyre front is at a riser's face (the ground 0.24 m ahead of its centre is
  higher than under it) climbs it: of those, only the lowest (then the first in `order`). The climbing wheel spins
  at `spin` rad/s against the face (friction 1.5 carries it up) while its leg lifts it toward the
  tread, `lead` m above where it is, to `clear` above the tread's top, and once there reaches
  `reach` m forward onto it. Every other leg holds its wheel `e0` below its hip, along the
  torso's down, corrected for the torso's pitch and roll: the torso pitches nose-up toward
  `slope` times the slope between the front and rear wheels' ground, and rolls level. Their
  wheels roll at `speed`. `knee_ratio` (in [-1, 1]) sets each knee to that multiple of its hip
  roll: at 1 the shin is at twice the thigh's angle, so the stance tyres lean ~39 deg (their
  camber is the shin's angle); 0 is a straight leg; -1 keeps the shin level and the tyre
  upright, at less than half the lift. It uses the simulator's state (wheel and hip positions,
  the map's ground): a teacher for a clone that sees only the observation (train/primitive.py
  --init-controller), labelling the clone's own states (DAgger)."""
  if isinstance(knee_ratio, (int, float)) and (why := knee_ratio_error(knee_ratio)):
    raise ValueError(f"climb_stairs: {why}")
  sim = env.sim
  names = sim.lockable
  if not hasattr(env, "_climb_bodies"):
    env._climb_bodies = (torch.tensor([sim.body_id(f"{l}/wheel") for l in LEGS], device=sim.torch_device),
                         torch.tensor([sim.body_id(f"{l}/hip") for l in LEGS], device=sim.torch_device))
  wb, hb = env._climb_bodies
  W, H = sim.xpos[:, wb], sim.xpos[:, hb]  # [N, 4, 3]
  roll, pitch = quat_roll_pitch(sim.qpos[:, 3:7])  # pitch > 0: nose down
  xw, zw = W[..., 0], W[..., 2]
  g_under = torch.stack([env.ground(xw[:, i] - over) for i in range(4)], 1)  # a riser's tread: once `over` past it
  g_ahead = torch.stack([env.ground(xw[:, i] + TYRE + 0.04) for i in range(4)], 1)
  at_face = g_ahead > g_under + 0.1
  # one wheel climbs at a time: of those at a face, the lowest (the rear pair when it lags two
  # treads behind the front), ties broken by `order`
  rank = torch.tensor([order.index(l) for l in LEGS], device=sim.torch_device, dtype=torch.float32)
  score = torch.where(at_face, g_under + 0.01 * rank, torch.full_like(g_under, math.inf))
  climbing = at_face & (torch.arange(4, device=sim.torch_device) == score.argmin(1, keepdim=True))
  gf, gr = g_under[:, :2].mean(1), g_under[:, 2:].mean(1)
  alpha = slope * torch.atan2(gf - gr, torch.ones_like(gf))  # nose-up wanted
  nose_up = -pitch
  ca, sa = torch.cos(nose_up), torch.sin(nose_up)
  act = torch.zeros(env.num_envs, len(names), device=sim.torch_device)
  for i, l in enumerate(LEGS):
    side, hx = LEG_SIDE[l], LEG_HIP_X[l]
    goal = g_ahead[:, i] + TYRE + clear
    corr = k_pitch * hx * (torch.sin(alpha) - torch.sin(nose_up)) - k_roll * side * 0.8 * torch.sin(roll)
    c = climbing[:, i]
    dz = torch.where(c, torch.minimum(zw[:, i] + lead, goal) - H[:, i, 2], -(e0 + corr))
    dx = torch.where(c & (zw[:, i] > goal - 0.08), torch.zeros_like(dz) + reach, torch.zeros_like(dz))
    xt, zt = dx * ca + dz * sa, -dx * sa + dz * ca  # into the torso's frame
    p = torch.atan(xt / torch.where(zt.abs() > 1e-6, zt, torch.full_like(zt, 1e-6))).clamp(-0.78, 0.78)
    r = _leg_angle(zt / torch.cos(p), knee_ratio)
    scale = math.pi / 4
    act[:, names.index(f"{l}_pitch")] = p / scale
    act[:, names.index(f"{l}_roll")] = side * r / scale
    act[:, names.index(f"{l}_knee")] = side * knee_ratio * r / scale
    act[:, names.index(f"{l}_wheel")] = torch.where(c, torch.zeros_like(dz) + spin, torch.zeros_like(dz) + speed / TYRE) / 10.0
  return act.clamp(-1.0, 1.0)


def climb_stairs_fast(env: ReconfigEnv, step: int = 0) -> torch.Tensor:
  """climb_stairs with the setting that climbed fastest in session 30's sweep on an H100 (RESULTS.md):
  stance 0.36 m, climbing spin 8 rad/s, stance wheels at 0.8 m/s. From the stairs sub-task's
  spread start, 256 worlds, 15 s: median 6.41 m along (0.43 m/s) against the defaults' 4.06 m,
  but a few worlds roll back, and from rest at the riser it tilts the torso past 45 deg in 8 s.
  --init-controller examples/car_leg_scripted.py:climb_stairs_fast"""
  return climb_stairs(env, step, e0=0.36, spin=8.0, speed=0.8)


# climb_stairs' parameters that take a number or a per-world tensor ([N]); measure_climb sweeps them
CLIMB_PARAMS = ("e0", "speed", "spin", "lead", "clear", "reach", "k_pitch", "k_roll", "slope", "over", "knee_ratio")


def climber_env(num_envs: int, device: str = "cpu", offset: float | None = None, **fields) -> ReconfigEnv:
  """car-leg-stairs' stairs sub-task in the stair climber's configuration (its servos), the
  curriculum off (full-height stairs). offset None: the sub-task's own start (at rest within 1.8 m
  of the car's hand-over against the first riser, random heading); a number: every world at rest
  `offset` m from the first riser (x 100; -0.7 is the hand-over), heading 0. `fields` replace
  the sub-task's (e.g. expert=CAR, servo={} for the car there)."""
  import dataclasses

  from tasks import get_task

  task = get_task(TASK)
  subs = list(task.subtasks)
  fixed = {} if offset is None else dict(offset=offset, start_spread=0.0)
  subs[1] = dataclasses.replace(subs[1], curriculum=None, **fixed, **fields)
  task = dataclasses.replace(task, subtasks=subs, **({} if offset is None else dict(start_yaw=0.0)))
  env = make_env(task, num_envs, device=device, subtask=1)
  env.reset()
  env.set_expert_configuration(1)
  return env


def measure_climb(seconds: float, settings: list[dict], reps: int = 1, device: str = "cpu",
                  offset: float | None = None) -> list[dict]:
  """climb_stairs with each of `settings` (dicts of CLIMB_PARAMS; the rest at their defaults) on
  `reps` worlds of one batch, for `seconds` from climber_env's start: per setting the metres
  gone along x in each world, their median and minimum, and how many episodes ended (a crash;
  that world then restarts, so its metres count from the restart's start only up to the end).
  With offset None every world draws its own start, so settings are compared over different
  starts: give each several reps."""
  for s in settings:
    bad = sorted(set(s) - set(CLIMB_PARAMS))
    if bad:
      raise ValueError(f"climb_stairs has no parameter {bad[0]!r}; allowed: {', '.join(CLIMB_PARAMS)}")
    if why := knee_ratio_error(float(s.get("knee_ratio", 1.0))):
      raise ValueError(f"climb_stairs: {why}")
  if reps < 1:
    raise ValueError(f"reps must be >= 1, got {reps}")
  env = climber_env(len(settings) * reps, device, offset)
  dev = env.sim.torch_device
  defaults = {k: v.default for k, v in inspect.signature(climb_stairs).parameters.items()}
  kw = {k: torch.tensor([float(s.get(k, defaults[k])) for s in settings for _ in range(reps)], device=dev)
        for k in sorted({k for s in settings for k in s})}
  x0 = env.sim.qpos[:, 0].clone()
  ended = torch.zeros(env.num_envs, dtype=torch.bool, device=dev)
  for k in range(int(round(seconds / env.dt))):
    _, _, dones, _ = env.step(climb_stairs(env, k, **kw))
    ended |= dones.bool()
  along = (env.sim.qpos[:, 0] - x0).view(len(settings), reps)
  counts = ended.view(len(settings), reps).sum(1)
  return [{"settings": s, "metres": [round(v, 3) for v in along[i].tolist()], "median": round(along[i].quantile(0.5).item(), 3),
           "min": round(along[i].min().item(), 3), "ended": int(counts[i])} for i, s in enumerate(settings)]


def run(seconds: float, num_envs: int = 2, device: str = "cpu", every: float = 1.0, **kw) -> dict:
  """Drives from the car's start (the map's start, random heading) in the car configuration;
  prints the worlds' x, forward speed and heading every `every` s; returns where they end."""
  env = make_env(TASK, num_envs, device=device, subtask=0)
  env.set_expert_configuration(0)
  crashed = torch.zeros(num_envs, dtype=torch.bool, device=env.sim.torch_device)
  n_every = max(1, int(round(every / env.dt)))
  for k in range(int(round(seconds / env.dt))):
    _, _, dones, extras = env.step(drive_to_riser(env, k, **kw))
    crashed |= dones.bool() & ~extras["time_outs"]
    if (k + 1) % n_every == 0:
      q, v = env.sim.qpos, env.sim.qvel
      print(f"t {(k + 1) * env.dt:5.2f}", " | ".join(
        f"x {q[i, 0]:7.2f} vx {v[i, 0]:6.2f} yaw {quat_yaw(q[i:i + 1, 3:7]).item():+.3f}" for i in range(num_envs)))
  q, v = env.sim.qpos, env.sim.qvel
  return {"x": q[:, 0].tolist(), "z": q[:, 2].tolist(), "vx": v[:, 0].tolist(), "crashed": crashed.tolist()}


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--seconds", type=float, default=12.0)
  p.add_argument("--num-envs", type=int, default=2)
  p.add_argument("--device", default="cpu")
  p.add_argument("--climb", action="store_true",
                 help="measure the stair climber instead: metres along per --set setting, one JSON line each")
  p.add_argument("--set", action="append", default=[], metavar="NAME=V1,V2,..",
                 help=f"with --climb: values of a climb_stairs parameter ({', '.join(CLIMB_PARAMS)}); "
                      "every combination of the --set lists is one setting")
  p.add_argument("--reps", type=int, default=1, help="with --climb: worlds per setting")
  p.add_argument("--at-riser", action="store_true",
                 help="with --climb: every world at rest against the first riser, heading 0 (default: the sub-task's spread start)")
  a = p.parse_args(argv)
  if a.seconds <= 0:
    p.error(f"--seconds must be positive, got {a.seconds}")
  if a.num_envs < 1:
    p.error(f"--num-envs must be >= 1, got {a.num_envs}")
  if not a.climb:
    if a.set or a.at_riser or a.reps != 1:
      p.error("--set, --reps and --at-riser go with --climb")
    print(run(a.seconds, a.num_envs, a.device))
    return
  grid = []
  for item in a.set:
    name, _, values = item.partition("=")
    if name not in CLIMB_PARAMS:
      p.error(f"--set {item!r}: climb_stairs has no parameter {name!r}; allowed: {', '.join(CLIMB_PARAMS)}")
    if name in [n for n, _ in grid]:
      p.error(f"--set {item!r}: {name} is set twice; give all its values in one list, as in {name}=4.5,8")
    try:
      grid.append((name, [float(v) for v in values.split(",")]))
    except ValueError:
      p.error(f"--set {item!r}: values must be numbers separated by commas, as in spin=4.5,8")
    for v in grid[-1][1] if name == "knee_ratio" else []:
      if why := knee_ratio_error(v):
        p.error(f"--set {item!r}: {why}")
  if a.reps < 1:
    p.error(f"--reps must be >= 1, got {a.reps}")
  settings = [dict(zip([n for n, _ in grid], combo)) for combo in itertools.product(*[v for _, v in grid])]
  for row in measure_climb(a.seconds, settings, a.reps, a.device, -0.7 if a.at_riser else None):
    print(json.dumps(row), flush=True)


if __name__ == "__main__":
  main()

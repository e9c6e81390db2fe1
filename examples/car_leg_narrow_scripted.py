"""A scripted driver for car-leg-narrow: what its two configurations do without learning, and a
controller that a primitive's warm start can clone (--init-controller).

`drive_centred`: wheel commands for the car and for the folded car (both drive on their four
wheels, the steering locked straight). It holds a forward speed target at full power and steers
by skid (left against right wheels) towards the lane's centre line y = 0: a heading target of
-atan(y / reach), at most max_heading, tracked with a proportional-derivative loop on the yaw,
slowing while the heading is off (skidding wheels hardly turn the car at speed). It
reads only what the policy observes (the base's orientation and velocities, and y, which the
narrow task's state observes: ObsParams.lateral), so a clone can reproduce it.

The folded car is 1.11 m wide (tyres at |y| 0.50, 0.1 m wide) in a lane 1.2 m wide: it fits with
4.6 cm a side, and only within ~4 deg of straight. A car that arrives off the centre line meets
the wall's face beside the mouth and stays there (RESULTS.md, session 35).

  python examples/car_leg_narrow_scripted.py --subtask 1 --seconds 4
  python train/primitive.py --task car-leg-narrow --subtask 1 --configuration expert \\
    --init-controller examples/car_leg_narrow_scripted.py:drive_centred
"""

import argparse
import json
import math
import os
import sys

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from l2r_warp.env import ReconfigEnv, make_env, quat_yaw

TASK = "car-leg-narrow"
LEGS = ("fl", "fr", "rl", "rr")


def drive_centred(env: ReconfigEnv, step: int = 0, v_max: float = 8.0, v_mouth: float = 0.5, k_d: float = 0.3,
                  kv: float = 0.5, k_y: float = 1.0, max_heading: float = 0.6, d_straight: float = 1.5,
                  d_full: float = 8.0, lane_heading: float = 0.02, k_yaw: float = 3.0, k_rate: float = 0.3,
                  max_turn: float = 0.3, v_turn: float = 3.0, err_full: float = 0.3, tau: float = 0.8,
                  v_aligned: float = 7.0, y_tol: float = 0.02, yaw_tol: float = 0.01) -> torch.Tensor:
  """Wheel commands in [-1, 1] (every other actuator 0: locked).

  Speed target: v_max, except while a lane lies ahead (the profile's half-width row below its
  open value within sight, the base not yet in it), where it is v_mouth + k_d d for the lane d
  metres ahead: the car enters slowly enough to steer in, and speeds up once inside. A car
  already on the line (|y| < y_tol, |yaw| < yaw_tol) approaches at v_aligned at least: the map's
  20-s horizon leaves ~7 s for the lane, and the slow approach from 20 m takes about that.
  The target also falls towards v_turn as the heading error grows to err_full: four skidding
  wheels hardly turn the car at speed (from 8 m/s it held its heading for seconds and met the
  wall beside the mouth), and slowly they turn it within a second.
  u = kv (target - v_forward), clipped, scaled down by the turn's share.

  Heading target: -atan(y / reach) (y > 0, left of the line: head right), reach = max(1 / k_y,
  tau v_forward): a fast car aims further along the line, so it does not overshoot it while its
  heading catches up; within a limit: max_heading
  with no lane in sight or one more than d_straight + d_full ahead, shrinking linearly to 0 at
  d_straight (the folded car enters within ~4 deg of straight, so the lateral correction must be
  done before), and lane_heading inside. Turn: k_yaw (yaw - target) + k_rate yaw rate, within
  +-max_turn; > 0 speeds the left wheels up, which turns right."""
  if not env.obs_lateral:
    raise ValueError(f"drive_centred steers by the base's y and the walls ahead, which task {env.task.id!r} does not "
                     "observe (ObsParams.lateral)")
  names = env.sim.lockable
  obs = env.get_observations()
  state = obs["state"]
  quat, lin, ang, y = state[:, 1:5], state[:, 5:8], state[:, 8:11], state[:, -1]
  o, offsets = env.task.obs, env._obs_offsets
  width = obs["task"][:, 3 * o.count:]  # the free half-width at each sample
  walled = width < o.clip - 1e-3  # the open value is the map's half-width, clipped
  ahead = walled & (offsets[None, :] > 0)
  d = torch.where(ahead, offsets[None, :].expand_as(width), torch.full_like(width, math.inf)).amin(1)
  inside = walled[:, int(math.floor(o.behind / o.spacing + 1e-6))]  # at the base's own sample (offset <= 0, last)
  approach = torch.isfinite(d) & ~inside
  target = torch.where(approach, (v_mouth + k_d * d).clamp(max=v_max), torch.full_like(d, v_max))
  share = torch.where(torch.isfinite(d), ((d - d_straight) / d_full).clamp(0.0, 1.0), torch.ones_like(d))
  limit = torch.where(inside, torch.full_like(d, lane_heading), max_heading * share)
  reach = torch.clamp(tau * lin[:, 0].abs(), min=1.0 / k_y)
  heading = torch.clamp(-torch.atan(y / reach), -limit, limit)
  yaw = quat_yaw(quat)
  error = yaw - heading
  aligned = approach & (y.abs() < y_tol) & (yaw.abs() < yaw_tol)
  target = torch.where(aligned, target.clamp(min=v_aligned), target)
  target = torch.minimum(target, v_turn + (v_max - v_turn) * (1.0 - error.abs() / err_full).clamp(0.0, 1.0))
  turn = (k_yaw * error + k_rate * ang[:, 2]).clamp(-max_turn, max_turn)
  u = (kv * (target - lin[:, 0])).clamp(-1.0, 1.0) * (1.0 - turn.abs())
  act = torch.zeros(env.num_envs, len(names), device=env.sim.torch_device)
  for leg in LEGS:
    side = 1.0 if leg.endswith("l") else -1.0
    act[:, names.index(f"{leg}_wheel")] = u + side * turn
  return act.clamp(-1.0, 1.0)


def run(subtask: int, seconds: float, num_envs: int = 8, device: str = "cpu", seed: int = 0, **kw) -> dict:
  """drive_centred from the sub-task's own start (0: the car at the map's start; 1: the folded car
  3-100 m before the lane, up to 6 m off its line), in its expert configuration, for `seconds`:
  where each world is at the end (x, y, yaw), its y where it first came within 2 m of the lane,
  and whether its episode ended (a crash; the world then restarts)."""
  env = make_env(TASK, num_envs, device=device, seed=seed, subtask=subtask)
  env.set_expert_configuration(subtask)
  ended = torch.zeros(num_envs, dtype=torch.bool, device=env.sim.torch_device)
  y_at_mouth = torch.full((num_envs,), math.nan, device=env.sim.torch_device)
  near = env.task.map.segment_starts()[1][0] - 2.0  # 2 m before the lane's mouth
  for k in range(int(round(seconds / env.dt))):
    _, _, dones, extras = env.step(drive_centred(env, k, **kw))
    ended |= dones.bool() & ~extras["time_outs"]
    q = env.sim.qpos
    first = (q[:, 0] > near) & torch.isnan(y_at_mouth)
    y_at_mouth = torch.where(first, q[:, 1], y_at_mouth)
  q = env.sim.qpos
  return {"x": q[:, 0].tolist(), "y": q[:, 1].tolist(), "yaw": quat_yaw(q[:, 3:7]).tolist(),
          "y_near_lane": y_at_mouth.tolist(), "ended": ended.tolist()}


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--subtask", type=int, default=1, choices=[0, 1])
  p.add_argument("--seconds", type=float, default=4.0)
  p.add_argument("--num-envs", type=int, default=8)
  p.add_argument("--device", default="cpu")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="a drive_centred parameter")
  args = p.parse_args(argv)
  kw = {}
  for item in args.set:
    name, _, value = item.partition("=")
    kw[name] = float(value)
  print(json.dumps(run(args.subtask, args.seconds, args.num_envs, args.device, args.seed, **kw)))


if __name__ == "__main__":
  main()

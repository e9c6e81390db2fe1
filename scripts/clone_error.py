#!/usr/bin/env python3
"""How far a primitive's actions are from a scripted controller's, along the primitive's own path:
the DAgger measure of a clone (train/primitive.py --init-controller), from a start you choose.

  python scripts/clone_error.py --task fly-walk-mount --subtask 1 \
      --checkpoint runs/fly-walk-mount/RUN/subtask_1/model_0.pt \
      --controller examples/fly_walk_scripted.py:flight_policy --x 50.28 --worlds 4 --seconds 3 \
      --joint-offset h0_hub=5 h1_hub=-2 h2_hub=3 h3_hub=-4 --json err.json

Every world starts at rest at x (default: the sub-task's start) on the ground there, turned by
--yaw, in the primitive's configuration, with the named joints turned by their offsets from their
rest angles (e.g. the rotor phases a walker hands a drone over with). The primitive then drives
(its deterministic action); at every control step the controller is asked what it would do there
(its `step` counts from 0). The JSON holds, per world, the largest and the mean |action - label|
(both clipped to [-1, 1], as the env applies them)
over the actuators of the joints the configuration leaves free (a locked joint's are masked out)
and over the steps until its episode ended (a crash or the horizon), the largest per
actuator, the step each world ended at (null: it ran the whole --seconds), and where it got to.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def joint_offset(v: str) -> tuple[str, float]:
  name, sep, rad = v.partition("=")
  try:
    if not (sep and name):
      raise ValueError
    return name, float(rad)
  except ValueError:
    raise argparse.ArgumentTypeError(f"a joint offset is NAME=RAD, got {v!r}") from None


def clone_error(task, subtask: int, checkpoint: str, controller: str, x: float | None = None, yaw: float = 0.0,
                offsets: dict[str, float] | None = None, worlds: int = 4, seconds: float = 3.0,
                device: str | None = None) -> dict:
  import torch

  from l2r_warp.env import ReconfigEnv, checkpoint_joint_angles
  from l2r_warp.primitive import load_controller
  from l2r_warp.runner import checkpoint_infos
  from l2r_warp.scheduler import load_primitive
  from l2r_warp.task import with_joint_angles, without_start_spreads

  if not 0 <= subtask < len(task.subtasks):
    raise ValueError(f"subtask must be in [0, {len(task.subtasks)}), got {subtask}")
  offsets = dict(offsets or {})
  bad = sorted(set(offsets) - set(task.robot.lockable))
  if bad:
    raise ValueError(f"joint offsets name unknown joints {bad}; lockable joints are {sorted(task.robot.lockable)}")
  fn = load_controller(controller)
  infos = checkpoint_infos(checkpoint)
  task = without_start_spreads(task, subtask, **({"x": float(x)} if x is not None else {}))  # one start for every world
  task = dataclasses.replace(with_joint_angles(task, checkpoint_joint_angles(infos)), start_y=0.0, start_yaw=0.0)
  env = ReconfigEnv(task, worlds, device=device, subtask=subtask)
  prim = load_primitive(checkpoint, env, subtask)
  sim, dev = env.sim, env.sim.torch_device
  env.set_configuration((prim.mask > 0.5).expand(worlds, -1), prim.angles.expand(worlds, -1))
  qpos, qvel = sim.qpos.clone(), torch.zeros_like(sim.qvel)
  qpos[:, 3], qpos[:, 4:6], qpos[:, 6] = torch.cos(torch.tensor(yaw / 2)), 0.0, torch.sin(torch.tensor(yaw / 2))
  for name, rad in offsets.items():
    qpos[:, int(sim.lock_qadr[sim.lockable.index(name)])] += rad
  sim.reset(qpos=qpos, qvel=qvel, validate=False)
  start = {"x": float(qpos[0, 0]), "z": float(qpos[0, 2]), "yaw": yaw, "joint_offsets": offsets}
  obs = env.get_observations()
  steps = max(1, int(round(seconds / env.dt)))
  # only the actuators of joints free in the configuration: a locked joint's are masked out
  aj = torch.as_tensor(sim.act_lock, device=dev, dtype=torch.long)
  free = torch.where(aj >= 0, prim.mask.to(dev)[aj.clamp(min=0)] <= 0.5, torch.ones_like(aj, dtype=torch.bool))
  alive = torch.ones(worlds, dtype=torch.bool, device=dev)
  ended = [None] * worlds
  err_max = torch.zeros(worlds, device=dev)
  err_sum = torch.zeros(worlds, device=dev)
  per_act = torch.zeros(int(free.sum()), device=dev)
  count = torch.zeros(worlds, device=dev)
  last = sim.qpos[:, :3].clone()
  with torch.inference_mode():
    for k in range(steps):
      label = fn(env, k).clamp(-1.0, 1.0)
      act = prim.control(obs)
      err = (act.clamp(-1.0, 1.0) - label).abs()[:, free] * alive[:, None]  # as the env applies them
      err_max = torch.maximum(err_max, err.amax(1))
      err_sum += err.mean(1)
      per_act = torch.maximum(per_act, err.amax(0))
      count += alive.float()
      last = torch.where(alive[:, None], sim.qpos[:, :3], last)
      obs, _, done, _ = env.step(act)
      for i in torch.nonzero(done.bool() & alive).flatten().tolist():
        ended[i] = k + 1
      alive &= ~done.bool()
      if not bool(alive.any()):
        break
  last = torch.where(alive[:, None], sim.qpos[:, :3], last)
  names = [sim.mjm.actuator(i).name for i in range(sim.nu) if bool(free[i])]
  return {
    "task": task.id, "subtask": subtask, "checkpoint": checkpoint, "controller": controller,
    "joint_angles": env.obs_joint_angles, "worlds": worlds, "seconds": seconds, "control_dt": env.dt, "start": start,
    "max_abs_error": [round(float(v), 5) for v in err_max],
    "mean_abs_error": [round(float(v), 5) for v in err_sum / count.clamp(min=1)],
    "per_actuator_max": {n: round(float(v), 5) for n, v in zip(names, per_act)},
    "ended_at_step": ended,
    "x_end": [round(float(v), 3) for v in last[:, 0]], "z_end": [round(float(v), 3) for v in last[:, 2]],
  }


def main(argv=None) -> int:
  from l2r_warp.cli import positive, positive_float, resolve_task

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--task", default=None)
  p.add_argument("--subtask", type=int, required=True, help="the primitive's sub-task")
  p.add_argument("--checkpoint", required=True, help="the primitive's model_<it>.pt")
  p.add_argument("--controller", required=True, metavar="PATH.py:NAME", help="the scripted controller (env, step)")
  p.add_argument("--x", type=float, default=None, help="start x (default: the sub-task's start)")
  p.add_argument("--yaw", type=float, default=0.0, help="start heading (rad)")
  p.add_argument("--joint-offset", type=joint_offset, nargs="+", default=[], metavar="NAME=RAD",
                 help="start these joints turned by RAD from their rest angles")
  p.add_argument("--worlds", type=positive, default=4)
  p.add_argument("--seconds", type=positive_float, default=3.0)
  p.add_argument("--device", default=None)
  p.add_argument("--json", default=None, help="write the result here (atomic)")
  args = p.parse_args(argv)
  task = resolve_task(p, args)
  if not os.path.isfile(args.checkpoint):
    p.error(f"--checkpoint {args.checkpoint!r} is not a file")
  try:
    res = clone_error(task, args.subtask, args.checkpoint, args.controller, x=args.x, yaw=args.yaw,
                      offsets=dict(args.joint_offset), worlds=args.worlds, seconds=args.seconds, device=args.device)
  except ValueError as e:
    p.error(str(e))
  print(f"[clone_error] max |action - label| per world {res['max_abs_error']}, mean {res['mean_abs_error']}, "
        f"ended at step {res['ended_at_step']}")
  if args.json:
    from l2r_warp.evaluation import write_json

    write_json(res, args.json)
  return 0


if __name__ == "__main__":
  sys.exit(main())

#!/usr/bin/env python3
"""Export trained policies to ONNX (no codebase needed to run them: see l2r_warp/onnx_runner.py).

  python scripts/export_onnx.py --task car-leg-stairs --run runs/car-leg-stairs/RUN              # every primitive
  python scripts/export_onnx.py --task car-leg-stairs --run runs/car-leg-stairs/RUN --subtask 1
  python scripts/export_onnx.py --task car-leg-stairs --run runs/car-leg-stairs/RUN --hierarchy  # + scheduler

Primitives go to RUN/subtask_<i>/onnx/ (mask.onnx, angle.onnx, control.onnx, primitive.json);
the hierarchy to RUN/hierarchy/ (scheduler.onnx, control_<k>.onnx, hierarchy.json).
"""

from __future__ import annotations

import argparse
import glob
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def main(argv=None) -> int:
  from l2r_warp.cli import resolve_task

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--task", default=None)
  p.add_argument("--run", required=True, help="run directory with subtask_<i>/ (and scheduler/)")
  p.add_argument("--subtask", type=int, default=None)
  p.add_argument("--hierarchy", action="store_true", help="also export the scheduler and the primitives' controls")
  p.add_argument("--device", default=None, help="where the 1-world env that reads the configuration runs "
                 "(default: CUDA when available, else cpu)")
  args = p.parse_args(argv)
  task = resolve_task(p, args)
  subdirs = sorted(glob.glob(os.path.join(args.run, "subtask_*")))
  if not subdirs:
    p.error(f"--run {args.run!r} has no subtask_<i>/ directories")
  have = [int(d.rsplit("_", 1)[1]) for d in subdirs]
  if args.subtask is not None and args.subtask not in have:
    p.error(f"--subtask {args.subtask}: {args.run} has no subtask_{args.subtask}/ (it has sub-tasks {have})")
  from l2r_warp.runner import latest_checkpoint

  sdir = os.path.join(args.run, "scheduler")
  sched_ckpt = latest_checkpoint(sdir) if args.hierarchy else None
  if args.hierarchy and sched_ckpt is None:  # before any primitive is exported: nothing half done
    p.error(f"--hierarchy: no scheduler checkpoint in {sdir}")
  from l2r_warp.env import checkpoint_joint_angles, make_env
  from l2r_warp.export import export_hierarchy, export_primitive
  from l2r_warp.runner import WEIGHTS_ONLY, PrimitiveRunner, SchedulerRunner, checkpoint_infos
  from l2r_warp.task import with_joint_angles

  for d in subdirs:
    i = int(d.rsplit("_", 1)[1])
    if args.subtask is not None and i != args.subtask:
      continue
    ckpt = latest_checkpoint(d)
    if ckpt is None:
      p.error(f"no model_*.pt in {d}")
    infos = checkpoint_infos(ckpt)
    env = make_env(with_joint_angles(task, checkpoint_joint_angles(infos)), 1, device=args.device, subtask=i)
    cfg = infos["train_cfg"]
    runner = PrimitiveRunner(env, cfg, log_dir=None, device=env.sim.device)
    try:
      runner.check_fits(ckpt, what="--run")
    except ValueError as err:
      p.error(str(err))
    runner.load(ckpt, load_cfg=WEIGHTS_ONLY)
    export_primitive(runner.alg, env, os.path.join(d, "onnx"), subtask=i)
    print(f"[export] primitive {i} from {ckpt} -> {d}/onnx")
  if args.hierarchy:
    ckpt = sched_ckpt
    info = checkpoint_infos(ckpt)
    from l2r_warp.scheduler import make_scheduler_env

    try:
      senv = make_scheduler_env(task, args.run, 1, args.device, 0, interval=info.get("interval"))
      runner = SchedulerRunner(senv, info["train_cfg"], log_dir=None, device=senv.env.sim.device)
      runner.check_fits(ckpt, what="--hierarchy")
    except (ValueError, FileNotFoundError) as err:
      p.error(str(err))
    runner.load(ckpt, load_cfg=WEIGHTS_ONLY)
    export_hierarchy(senv, runner.get_inference_policy(device=senv.env.sim.device), os.path.join(args.run, "hierarchy"))
    print(f"[export] hierarchy from {ckpt} -> {args.run}/hierarchy")
  return 0


if __name__ == "__main__":
  sys.exit(main())

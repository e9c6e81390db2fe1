#!/usr/bin/env python3
"""The whole method on one task: the K primitives (one after another), then the scheduler,
with logs and checkpoints in one run directory <log-dir>/<task>/<run>/; with --compare, then
the paper's comparison (scripts/compare.py: hierarchy vs heuristic vs each primitive) into
<run>/compare.json and <run>/compare.md.

  python train/pipeline.py --task car-leg-stairs --num-envs 4096 --max-iterations 500 --compare
  python train/pipeline.py --task fly-walk-mount --configuration expert --copy 2=0 --compare

With --configuration expert, a primitive whose sub-task declares a warm start (SubTask.warm_start in
the task file) starts from its clone of a scripted controller; --no-warm-start trains it from scratch.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main(argv=None) -> int:
  from l2r_warp.cli import (add_common, copy_primitive, non_negative_float, parse_copies, positive, positive_float,
                            refuse_earlier_checkpoints, resolve_task)

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  add_common(p)
  p.add_argument("--scheduler-iterations", type=positive, default=None, help="default: --max-iterations")
  p.add_argument("--scheduler-max-seconds", type=positive_float, default=None,
                 help="time budget of the scheduler's training (default: --max-seconds, which bounds each primitive)")
  p.add_argument("--interval", type=positive, default=None)
  import primitive as prim_cli
  import scheduler as sched_cli

  prim_cli.add_warm_start_args(p)  # with --configuration expert, over each sub-task's declared warm start

  sched_cli.add_init_args(p, prefix="scheduler-")
  sched_cli.add_ppo_args(p, prefix="scheduler-")
  p.add_argument("--switch-penalty", type=float, default=None)
  p.add_argument("--no-eps-greedy", action="store_true")
  p.add_argument("--no-stage-opt", action="store_true")
  p.add_argument("--stage-opt-start-steps", type=positive, default=None, help="see train/primitive.py")
  p.add_argument("--configuration", choices=["learned", "expert"], default="learned",
                 help="expert: primitives in the domain experts' configurations (an ablation of the design tails)")
  p.add_argument("--no-curriculum", action="store_true", help="see train/primitive.py")
  p.add_argument("--action-std", type=positive_float, default=None, help="primitives: see train/primitive.py")
  p.add_argument("--entropy-coef", type=non_negative_float, default=None, help="primitives: see train/primitive.py")
  p.add_argument("--small", action="store_true")
  p.add_argument("--copy", nargs="+", default=[], metavar="DST=SRC",
                 help="sub-task DST is not trained: once the primitives are done, SRC's is copied in its place "
                      "(its run.json says copied_from), e.g. 2=0 for fly-walk-mount's two tunnels")
  p.add_argument("--compare", action="store_true", help="evaluate hierarchy, heuristic and each primitive at the end")
  p.add_argument("--eval-episodes", type=positive, default=64, help="with --compare: worlds (episodes) per seed")
  p.add_argument("--eval-seeds", type=int, nargs="+", default=[0, 1, 2], help="with --compare")
  p.add_argument("--eval-seconds", type=float, default=None, help="with --compare: horizon (default: the task's)")
  args = p.parse_args(argv)
  task = resolve_task(p, args)
  args.resume = False
  sched_cli.check_init_args(p, args, prefix="scheduler-")
  try:
    copies = parse_copies(args.copy, len(task.subtasks), task.id)
  except ValueError as err:
    p.error(str(err))
  run_dir = os.path.join(args.log_dir, task.id, args.run_name or time.strftime("%Y%m%d-%H%M%S"))
  trained = [i for i in range(len(task.subtasks)) if i not in copies]
  prim_cli.check_init_flags(p, args, task, trained)
  # before anything trains: the scheduler's directory too (a copy's destination is replaced anyway)
  refuse_earlier_checkpoints(p, [os.path.join(run_dir, d) for d in [*(f"subtask_{i}" for i in trained), "scheduler"]])
  prim_cli.train_all(args, task, run_dir, trained)
  if copies:  # under torchrun one rank copies, and the others wait for it before the scheduler loads them
    if int(os.getenv("RANK", "0")) == 0:
      for dst, src in sorted(copies.items()):
        copy_primitive(run_dir, dst, src, f"subtask_{src} (--copy)")
        print(f"[pipeline] {task.id} sub-task {dst}: not trained, a copy of sub-task {src} (--copy)")
    import torch

    if torch.distributed.is_available() and torch.distributed.is_initialized():
      torch.distributed.barrier()
  args.max_iterations = args.scheduler_iterations or args.max_iterations
  args.max_seconds = args.scheduler_max_seconds or args.max_seconds
  sched_cli.train_scheduler(args, task, run_dir, os.path.join(run_dir, "scheduler"))
  print(f"[pipeline] {task.id}: primitives and scheduler in {run_dir}")
  if args.compare and int(os.getenv("RANK", "0")) == 0:
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "scripts"))
    import compare

    cmp = ["--task", args.task, "--policy", run_dir, "--episodes", str(args.eval_episodes), "--seeds",
           *map(str, args.eval_seeds), "--json", os.path.join(run_dir, "compare.json"),
           "--markdown", os.path.join(run_dir, "compare.md")]
    if args.device:
      cmp += ["--device", args.device]
    if args.interval:
      cmp += ["--interval", str(args.interval)]
    if args.eval_seconds is not None:
      cmp += ["--seconds", str(args.eval_seconds)]
    return compare.main(cmp)
  return 0


if __name__ == "__main__":
  sys.exit(main())

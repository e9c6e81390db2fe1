#!/usr/bin/env python3
"""Train the scheduler over a task's K frozen primitives.

  python train/scheduler.py --task car-leg-stairs --primitives runs/car-leg-stairs/RUN --num-envs 4096

--primitives is a run directory holding subtask_<i>/model_*.pt (from train/primitive.py
--all-subtasks). Writes <primitives>/scheduler/ (or <log-dir>/<task>/<run>/scheduler with
--run-name): tensorboard logs and model_<it>.pt checkpoints.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def build_parser() -> argparse.ArgumentParser:
  from l2r_warp.cli import add_common, positive

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  add_common(p, max_iterations=300)
  p.add_argument("--primitives", required=True, help="run directory with subtask_<i>/ primitives")
  p.add_argument("--interval", type=positive, default=None, help="M: control steps per decision (default: task's)")
  p.add_argument("--switch-penalty", type=float, default=None)
  p.add_argument("--small", action="store_true", help="small networks (256 x 256) for CPU smoke runs")
  p.add_argument("--resume", action="store_true")
  add_init_args(p)
  add_ppo_args(p)
  return p


def add_ppo_args(p: argparse.ArgumentParser, prefix: str = "") -> None:
  """The scheduler's PPO step and entropy bonus; `prefix` "scheduler-" for train/pipeline.py (same dests)."""
  from l2r_warp.cli import LR_SCHEDULES, non_negative_float, positive_float

  p.add_argument(f"--{prefix}learning-rate", dest="sched_learning_rate", type=positive_float, default=None,
                 metavar="LR",
                 help="the scheduler's PPO learning rate (default 3e-4); with --resume it replaces the "
                      "checkpoint's")
  p.add_argument(f"--{prefix}lr-schedule", dest="sched_lr_schedule", choices=LR_SCHEDULES, default=None,
                 help="rsl-rl's adaptive schedule (the default: the step shrinks 1.5x per minibatch while the KL "
                      "is above 2 x 0.01, grows while it is below 0.005, within [1e-5, 1e-2]) or fixed")
  p.add_argument(f"--{prefix}entropy-coef", dest="sched_entropy_coef", type=non_negative_float, default=None,
                 metavar="COEF",
                 help="the scheduler's PPO entropy coefficient (default 0.01)")


def add_init_args(p: argparse.ArgumentParser, prefix: str = "") -> None:
  """The scheduler's first policy; `prefix` "scheduler-" for train/pipeline.py (same dests)."""
  from l2r_warp.cli import positive, positive_float, unit_float

  p.add_argument(f"--{prefix}init", dest="init", choices=["uniform", "heuristic"], default=None,
                 help="the scheduler's first policy: heuristic (the default, not in the paper: behaviour "
                      "cloning of the heuristic scheduler's choices and a critic fitted to its returns, before "
                      "PPO) or uniform (the paper's: every choice equally likely); with --resume, the default "
                      "is the checkpoint's policy")
  p.add_argument(f"--{prefix}init-decisions", dest="init_decisions", type=positive, default=None,
                 help="with --init heuristic: decisions (per world) of the heuristic to learn from "
                      "(default: one episode)")
  p.add_argument(f"--{prefix}init-lookahead", dest="init_lookahead", type=positive_float, default=None,
                 help="with --init heuristic: the lookahead (m) of the heuristic it learns from (default: the task's)")
  p.add_argument(f"--{prefix}init-explore", dest="init_explore", type=unit_float, default=None, metavar="EPS",
                 help="with --init heuristic: the heuristic's rollouts take a random configuration with this "
                      "probability per decision, and every state they reach is labelled with the rule's choice "
                      "(default 0: the rule alone)")


def ppo_overrides(args) -> dict:
  """The PPO settings given on the command line, as scheduler_train_cfg's keyword arguments."""
  return {k: v for k, v in (("learning_rate", getattr(args, "sched_learning_rate", None)),
                            ("schedule", getattr(args, "sched_lr_schedule", None)),
                            ("entropy_coef", getattr(args, "sched_entropy_coef", None))) if v is not None}


def check_init_args(p: argparse.ArgumentParser, args, prefix: str = "") -> None:
  """Checks the init flags and resolves --init's default: heuristic for a new scheduler (both GPU runs
  that compared them: RESULTS.md sessions 13 and 22), none with --resume (it continues a checkpoint)."""
  if args.init is None:
    args.init = "uniform" if getattr(args, "resume", False) else "heuristic"
  elif args.init == "heuristic" and getattr(args, "resume", False):
    p.error(f"--{prefix}init heuristic starts a new scheduler and --resume continues one: pass one of them")
  for flag, value in (("init-decisions", args.init_decisions), ("init-lookahead", args.init_lookahead),
                      ("init-explore", args.init_explore)):
    if value is not None and args.init != "heuristic":
      p.error(f"--{prefix}{flag} {value} needs --{prefix}init heuristic (got {args.init})")


class BadPrimitives(ValueError):
  """--primitives names a run whose primitives this task cannot load (none there, another task's,
  another observation layout); main() turns it into argparse's exit status 2."""


def train_scheduler(args, task, primitives_dir: str, out_dir: str) -> str:
  import torch

  from l2r_warp.runner import SchedulerRunner, check_ranks_agree, rank_layout, set_learning_rate
  from l2r_warp.scheduler import imitate_heuristic, make_scheduler_env, scheduler_train_cfg

  _, rank, device, num_envs = rank_layout(args.num_envs, args.device)  # torchrun: num_envs / G per rank
  torch.manual_seed(args.seed)
  # per rank: its worlds and the warm start's exploration draws differ (rank 0 keeps --seed, which
  # learn() broadcasts)
  rank_seed = args.seed + 7919 * rank
  try:
    senv = make_scheduler_env(task, primitives_dir, num_envs, device, rank_seed, args.interval, args.switch_penalty)
  except (ValueError, FileNotFoundError) as e:  # the checks of the primitives it loads (as evaluate.py's)
    raise BadPrimitives(f"--primitives {primitives_dir!r}: {e}") from None
  ppo = ppo_overrides(args)
  cfg = scheduler_train_cfg(senv.K, num_steps_per_env=args.num_steps_per_env, save_interval=args.save_interval,
                            hidden=(256, 256) if args.small else (1024, 1024), **ppo)
  os.makedirs(out_dir, exist_ok=True)
  runner = SchedulerRunner(senv, cfg, log_dir=out_dir, device=senv.env.sim.device)  # rsl-rl: rank 0 writes
  if args.resume:
    try:
      print(f"resuming from {runner.resume(out_dir)}")
    except (ValueError, FileNotFoundError) as e:
      raise SystemExit(str(e)) from None
    if "learning_rate" in ppo:  # rsl-rl restores the saved optimizer's own step
      set_learning_rate(runner.alg, ppo["learning_rate"])
  if getattr(args, "init", "uniform") == "heuristic":
    decisions = args.init_decisions or senv.max_episode_length
    t = time.time()
    fit = imitate_heuristic(runner.alg, senv, decisions, seed=rank_seed, lookahead=args.init_lookahead,
                            explore=args.init_explore or 0.0)
    fit.update(decisions=decisions, seconds=round(time.time() - t, 1))
    print(f"[scheduler] warm start from the heuristic: {fit['samples']} decisions in {fit['seconds']} s, "
          f"accuracy {fit['accuracy']:.3f} (per choice {fit['accuracy_per_choice']}), p of its choice "
          f"{fit['p_heuristic_choice']:.3f}, critic RMSE {fit.get('value_rmse', float('nan')):.3g} "
          f"(targets' std {fit.get('value_target_std', float('nan')):.3g})")
    if rank == 0:
      from l2r_warp.evaluation import write_json

      write_json(fit, os.path.join(out_dir, "warm_start.json"))
  runner.time_budget_s = getattr(args, "max_seconds", None)
  t0, it0 = time.time(), runner.current_learning_iteration
  runner.learn(args.max_iterations)
  check_ranks_agree(runner, "scheduler")
  if rank != 0:
    return out_dir
  its = runner.current_learning_iteration - it0 + 1
  print(f"[scheduler] {task.id}: {its} iterations in {time.time() - t0:.1f} s over {senv.K} primitives; "
        f"S of last episodes {senv.env.last_episode_S.mean().item():.3f}; checkpoints in {out_dir}")
  return out_dir


def main(argv=None) -> int:
  parser = build_parser()
  args = parser.parse_args(argv)
  from l2r_warp.cli import refuse_earlier_checkpoints, require_checkpoints, resolve_task

  task = resolve_task(parser, args)
  check_init_args(parser, args)
  if not os.path.isdir(args.primitives):
    parser.error(f"--primitives {args.primitives!r} is not a directory")
  out = os.path.join(args.log_dir, task.id, args.run_name, "scheduler") if args.run_name else os.path.join(
    args.primitives, "scheduler")
  if not args.resume:
    refuse_earlier_checkpoints(parser, [out])
  else:
    require_checkpoints(parser, [out], "--log-dir/<task>/--run-name/scheduler" if args.run_name
                        else "--primitives/scheduler, without --run-name")
  try:
    train_scheduler(args, task, args.primitives, out)
  except BadPrimitives as e:
    parser.error(str(e))
  return 0


if __name__ == "__main__":
  sys.exit(main())

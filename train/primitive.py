#!/usr/bin/env python3
"""Train the multi-tail primitive of one sub-task (or all K of a task, one after another).

  python train/primitive.py --task car-leg-stairs --subtask 0 --num-envs 4096 --max-iterations 500

Writes <log-dir>/<task>/<run>/subtask_<i>/: tensorboard logs, model_<it>.pt checkpoints and
onnx/ (mask.onnx, angle.onnx, control.onnx, primitive.json) at the end.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def build_parser() -> argparse.ArgumentParser:
  from l2r_warp.cli import LR_SCHEDULES, add_common, non_negative_float, positive, positive_float
  from l2r_warp.task import JOINT_ANGLE_MODES

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  add_common(p, iterations_help="PPO iterations (default 500); 0 with --init-controller: the warm start alone, "
                                 "saved as model_0.pt (the clone before any PPO update, e.g. to evaluate it)")
  g = p.add_mutually_exclusive_group()
  g.add_argument("--subtask", type=int, default=None, help="sub-task index (default 0)")
  g.add_argument("--all-subtasks", action="store_true", help="train the K primitives of the task")
  p.add_argument("--gpus", type=int, nargs="+", default=None,
                 help="with --all-subtasks: train the K primitives in parallel, one process per GPU (round robin)")
  p.add_argument("--no-eps-greedy", action="store_true", help="ablation: no epsilon-greedy design exploration")
  p.add_argument("--no-stage-opt", action="store_true", help="ablation: train the angle tail from the start")
  p.add_argument("--stage-opt-start-steps", type=positive, default=None,
                 help="env steps (all worlds) before the angle tail trains (default: the task's, Tab. 6: 30 M or "
                      "40 M; a run shorter than that never trains its angles)")
  p.add_argument("--configuration", choices=["learned", "expert"], default="learned",
                 help="expert: every episode in the sub-task's domain-expert configuration, only the control "
                      "tail trains (the paper's manually-designed baseline); default: the design tails learn it")
  p.add_argument("--no-curriculum", action="store_true",
                 help="train on the task's map from the start, also where the sub-task declares a terrain curriculum")
  p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint of --run-name")
  p.add_argument("--action-std", type=positive_float, default=None,
                 help="the control tail's initial action std (default: the task's, 1.0, or 0.2 with "
                      "--init-controller; actions are in [-1, 1]); with --resume, the resumed policy's std is reset "
                      "to it")
  p.add_argument("--entropy-coef", type=non_negative_float, default=None,
                 help="PPO's entropy coefficient (default: the task's, Tab. 6)")
  p.add_argument("--learning-rate", type=positive_float, default=None,
                 help="PPO's learning rate (default: the task's, 3e-4, or 1e-5 with --init-controller); design "
                      "tails keep the task's")
  p.add_argument("--lr-schedule", choices=LR_SCHEDULES, default=None,
                 help="rsl-rl's adaptive schedule grows the step 1.5x per minibatch while the KL is small (up to "
                      "1e-2); fixed keeps --learning-rate (default: adaptive, or fixed at 1e-5 with --init-controller, "
                      "which fine-tunes a clone gently)")
  p.add_argument("--init-controller", default=None, metavar="PATH.py:NAME",
                 help="with --configuration expert: start the control tail from behaviour cloning of a scripted "
                      "state-feedback controller NAME(env, step) -> actions (e.g. "
                      "examples/fly_walk_scripted.py:flight_policy) with DAgger rounds, and its critic from the "
                      "clone's returns (not in the paper)")
  p.add_argument("--init-steps", type=positive, default=None,
                 help="with --init-controller: control steps per world and round (default 200)")
  p.add_argument("--init-dagger", type=int, default=None, metavar="ROUNDS",
                 help="with --init-controller: DAgger rounds after the controller's own (default 1; 0: plain cloning)")
  p.add_argument("--init-updates", type=positive, default=None, metavar="STEPS",
                 help="with --init-controller: Adam steps of the behaviour cloning after each round, on minibatches "
                      "of 4096 of all rounds' samples (default 2000)")
  p.add_argument("--init-noise", type=non_negative_float, default=None, metavar="STD",
                 help="with --init-controller: std of the Gaussian noise (action units) added to the actions every "
                      "round executes (default 0.2; DART-style, so the labels cover the states next to the path)")
  p.add_argument("--joint-angles", choices=JOINT_ANGLE_MODES, default=None,
                 help="how the state observes hinges without limits (wheels, rotors): raw, q; sincos, (sin q, cos q); "
                      "omit, not at all "
                      "(bounded; a hierarchy needs all its primitives in one layout); default: the task's "
                      "(ObsParams.joint_angles, raw), with --resume the checkpoint's")
  p.add_argument("--small", action="store_true", help="small networks (256 x 256) for CPU smoke runs")
  return p


# a warm-started primitive's action std unless --action-std is given: the task's (1.0) is noise as
# large as the actions, which PPO turned into crashes within three iterations of a lane clone
# (RESULTS.md, session 37); the stairs climber's and the flight's clones fine-tune at 0.2-0.3
WARM_START_ACTION_STD = 0.2
# and its PPO step unless --lr-schedule / --learning-rate are given: rsl-rl's adaptive schedule grows
# Adam's step to ~1e-2 within one iteration, which undid a drone clone (session 17) and a lane clone
# (session 38: from one clone, 6 of 8 episodes got into the lane after a fixed-step iteration, none
# after an adaptive one)
WARM_START_LR_SCHEDULE, WARM_START_LEARNING_RATE = "fixed", 1e-5


def check_init_flags(p: argparse.ArgumentParser, args) -> None:
  """--init-controller starts a new expert-configuration primitive: not with --resume or a learned design."""
  if args.init_controller is None:
    for flag, v in (("--init-steps", args.init_steps), ("--init-dagger", args.init_dagger),
                    ("--init-updates", args.init_updates), ("--init-noise", args.init_noise)):
      if v is not None:
        p.error(f"{flag} {v} needs --init-controller")
    if args.max_iterations == 0:
      p.error("--max-iterations 0 (the warm start alone) needs --init-controller; without it, give a positive "
              "integer")
    return
  if args.init_dagger is not None and args.init_dagger < 0:
    p.error(f"--init-dagger must be >= 0, got {args.init_dagger}")
  if args.configuration != "expert":
    p.error(f"--init-controller needs --configuration expert (the controller drives a fixed configuration), "
            f"got --configuration {args.configuration}")
  if args.resume:
    p.error("--init-controller starts a new primitive and --resume continues one: pass one of them")
  if args.all_subtasks:
    p.error("--init-controller drives one sub-task's configuration: pass --subtask, not --all-subtasks")
  if int(os.environ.get("WORLD_SIZE", "1")) > 1:
    p.error("--init-controller runs in one process (each torchrun rank would fit its own): not with torchrun")
  from l2r_warp.primitive import load_controller

  try:
    load_controller(args.init_controller)
  except ValueError as e:
    p.error(f"--init-controller: {e}")


def train_one(args, task, subtask: int, run_dir: str):
  import torch

  from l2r_warp.env import checkpoint_joint_angles, make_env
  from l2r_warp.export import export_primitive
  from l2r_warp.primitive import design_summary
  from l2r_warp.runner import (PrimitiveRunner, check_ranks_agree, checkpoint_infos, latest_checkpoint,
                               primitive_train_cfg, rank_layout, set_learning_rate)
  from l2r_warp.task import with_joint_angles

  _, rank, device, num_envs = rank_layout(args.num_envs, args.device)  # torchrun: num_envs / G per rank
  torch.manual_seed(args.seed + subtask)
  out = os.path.join(run_dir, f"subtask_{subtask}")
  mode = getattr(args, "joint_angles", None)
  last = latest_checkpoint(out) if args.resume and os.path.isdir(out) else None
  if last is not None:  # the checkpoint's observation layout, also one written before ObsParams.joint_angles
    resumed = checkpoint_joint_angles(checkpoint_infos(last))
    if mode is not None and mode != resumed:
      raise SystemExit(f"--resume: {last} observes the hinges without limits as {resumed!r}, not --joint-angles {mode}")
    mode = resumed
  if mode is not None:
    task = with_joint_angles(task, mode)
  env = make_env(task, num_envs, device=device, seed=args.seed + 1000 * subtask + 7919 * rank, subtask=subtask,
                 curriculum=not getattr(args, "no_curriculum", False))
  hidden = dict(control_hidden=(256, 256), design_hidden=(128, 128)) if args.small else {}
  action_std = getattr(args, "action_std", None)
  if action_std is None and getattr(args, "init_controller", None):
    action_std = WARM_START_ACTION_STD
    print(f"[primitive] PPO explores around the clone at action std {action_std} (--action-std sets another; "
          f"at the task's {task.train.action_std} PPO undid a lane clone: RESULTS.md, session 37)")
  learning_rate, lr_schedule = getattr(args, "learning_rate", None), getattr(args, "lr_schedule", None)
  if getattr(args, "init_controller", None) and lr_schedule is None:
    lr_schedule = WARM_START_LR_SCHEDULE
    learning_rate = WARM_START_LEARNING_RATE if learning_rate is None else learning_rate
    print(f"[primitive] PPO fine-tunes the clone at a {lr_schedule} step of {learning_rate:g} (--lr-schedule adaptive "
          f"or --learning-rate set others; rsl-rl's adaptive step undid a lane clone in one iteration: RESULTS.md, "
          f"session 38)")
  cfg = primitive_train_cfg(task, eps_greedy=not args.no_eps_greedy, stage_opt=not args.no_stage_opt,
                            num_steps_per_env=args.num_steps_per_env, save_interval=args.save_interval,
                            action_std=action_std, entropy_coef=getattr(args, "entropy_coef", None),
                            learning_rate=learning_rate, lr_schedule=lr_schedule or "adaptive", **hidden)
  if getattr(args, "stage_opt_start_steps", None):
    cfg["algorithm"]["stage_opt_start_steps"] = args.stage_opt_start_steps
  os.makedirs(out, exist_ok=True)
  runner = PrimitiveRunner(env, cfg, log_dir=out, device=env.sim.device)
  expert = getattr(args, "configuration", "learned") == "expert"
  if expert:
    runner.alg.set_fixed_design(*env.configuration_tensors(task.subtasks[subtask].expert))
  if args.resume:
    try:
      print(f"resuming from {runner.resume(out)}")
    except (ValueError, FileNotFoundError) as e:
      raise SystemExit(str(e)) from None
    if (runner.alg.fixed_design is not None) != expert:
      raise SystemExit(f"--resume: the checkpoint in {out} was trained with --configuration "
                       f"{'expert' if runner.alg.fixed_design is not None else 'learned'}, not {args.configuration}")
    if getattr(args, "action_std", None) is not None:
      from l2r_warp.primitive import set_action_std

      print(f"action std reset from {set_action_std(runner.alg.get_policy(), args.action_std):.3f} (mean) to "
            f"{args.action_std}")
  if getattr(args, "learning_rate", None) is not None:  # also over a resumed optimizer's step
    set_learning_rate(runner.alg, args.learning_rate)
  if getattr(args, "init_controller", None):
    from l2r_warp.evaluation import write_json
    from l2r_warp.primitive import imitate_controller, load_controller

    t_fit = time.time()
    fit = imitate_controller(runner.alg, env, load_controller(args.init_controller), args.init_steps or 200,
                             dagger=1 if args.init_dagger is None else args.init_dagger, seed=args.seed,
                             **({} if args.init_noise is None else {"noise": args.init_noise}),
                             **({} if args.init_updates is None else {"updates": args.init_updates}))
    # what PPO then starts from: these defaults depend on --init-controller (WARM_START_*), which
    # also set action_std above
    ppo = {"action_std": action_std, "lr_schedule": runner.alg.schedule, "learning_rate": runner.alg.learning_rate}
    fit.update(controller=args.init_controller, seconds=round(time.time() - t_fit, 1), ppo=ppo)
    print(f"[primitive] warm start from {args.init_controller}: {fit['samples']} samples in {fit['seconds']} s, "
          f"action RMSE {fit['action_rmse']:.3f} (per sample: median {fit['action_error_median']:.3f}, 99th "
          f"percentile {fit['action_error_p99']:.3f}; actions' RMS {fit['action_rms']:.3f}), critic RMSE "
          f"{fit.get('value_rmse', float('nan')):.2f} (targets' std {fit.get('value_target_std', float('nan')):.2f}); "
          f"return per world: controller {fit['controller_return_per_world']:.1f}, clone "
          f"{[round(r, 1) for r in fit['clone_return_per_world']]}")
    if rank == 0:
      write_json(fit, os.path.join(out, "warm_start.json"))  # imitate_controller leaves the worlds reset
  runner.time_budget_s = getattr(args, "max_seconds", None)
  t0, steps0 = time.time(), runner.alg.env_steps
  runner.learn(args.max_iterations)
  wall = max(time.time() - t0, 1e-6)  # --max-iterations 0: the warm start alone, saved as model_0.pt
  check_ranks_agree(runner, "primitive")
  if rank != 0:
    return out
  export_primitive(runner.alg, env, os.path.join(out, "onnx"), subtask=subtask)
  design = design_summary(runner.alg, env.get_observations()["task"][:1], env.sim.lockable)
  steps = runner.alg.env_steps - steps0  # this rank's worlds (all of them without torchrun)
  print(f"[primitive] {task.id} sub-task {subtask} ({task.subtasks[subtask].name}): {steps} env steps in {wall:.1f} s "
        f"({steps / wall:.0f} env-steps/s with learning); S of last episodes {env.last_episode_S.mean().item():.3f}; "
        f"locked {design['locked_deg']} (deg), free {design['free']}; exported {out}/onnx")
  return out


def main(argv=None) -> int:
  parser = build_parser()
  args = parser.parse_args(argv)
  from l2r_warp.cli import refuse_earlier_checkpoints, resolve_task

  task = resolve_task(parser, args)
  K = len(task.subtasks)
  if args.subtask is not None and not 0 <= args.subtask < K:
    parser.error(f"--subtask must be in [0, {K}) for {task.id} (its sub-tasks: {[s.name for s in task.subtasks]})")
  if args.resume and args.run_name is None:
    parser.error("--resume needs --run-name (the run to continue)")
  if args.gpus is not None and not args.all_subtasks:
    parser.error("--gpus goes with --all-subtasks")
  check_init_flags(parser, args)
  run_name = args.run_name or time.strftime("%Y%m%d-%H%M%S")
  run_dir = os.path.join(args.log_dir, task.id, run_name)
  subtasks = range(K) if args.all_subtasks else [args.subtask or 0]
  if not args.resume:
    refuse_earlier_checkpoints(parser, [os.path.join(run_dir, f"subtask_{i}") for i in subtasks])
  if args.gpus:
    return train_parallel(args, task, run_name, argv if argv is not None else sys.argv[1:])
  train_all(args, task, run_dir, subtasks)
  return 0


def train_parallel(args, task, run_name: str, argv) -> int:
  """One process per sub-task, sub-task i on GPU gpus[i % len(gpus)], at most one per GPU at a time."""
  import subprocess

  base = [a for a in argv if a not in ("--all-subtasks",)]
  if "--gpus" in base:  # drop --gpus and its values
    i = base.index("--gpus")
    j = i + 1
    while j < len(base) and not base[j].startswith("--"):
      j += 1
    base = base[:i] + base[j:]
  base += ["--run-name", run_name] if "--run-name" not in base else []
  pending = list(range(len(task.subtasks)))
  running: dict[int, subprocess.Popen] = {}
  failed = []
  while pending or running:
    for gpu in args.gpus:
      if gpu not in running and pending:
        sub = pending.pop(0)
        cmd = [sys.executable, os.path.abspath(__file__), *base, "--subtask", str(sub), "--device", f"cuda:{gpu}"]
        print(f"[primitive] sub-task {sub} on cuda:{gpu}")
        running[gpu] = subprocess.Popen(cmd)
    for gpu, proc in list(running.items()):
      if proc.poll() is not None:
        if proc.returncode:
          failed.append(gpu)
        del running[gpu]
    time.sleep(1.0)
  return 1 if failed else 0


def train_all(args, task, run_dir: str, subtasks) -> list[str]:
  return [train_one(args, task, i, run_dir) for i in subtasks]


if __name__ == "__main__":
  sys.exit(main())

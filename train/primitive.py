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


def add_warm_start_args(p: argparse.ArgumentParser) -> None:
  """--no-warm-start and the --init-* fields over a warm start's (train/primitive.py, train/pipeline.py)."""
  from l2r_warp.cli import non_negative_float, positive

  p.add_argument("--no-warm-start", action="store_true",
                 help="train from scratch where the task declares a warm start (with --configuration expert)")
  p.add_argument("--init-steps", type=positive, default=None,
                 help="with a warm start: control steps per world and round (default: the task's, or 200)")
  p.add_argument("--init-dagger", type=int, default=None, metavar="ROUNDS",
                 help="with a warm start: DAgger rounds after the controller's own (default: the task's, or 1; 0: "
                      "plain cloning)")
  p.add_argument("--init-updates", type=positive, default=None, metavar="STEPS",
                 help="with a warm start: Adam steps of the behaviour cloning after each round, on minibatches "
                      "of 4096 of all rounds' samples (default: the task's, or 2000)")
  p.add_argument("--init-noise", type=non_negative_float, default=None, metavar="STD",
                 help="with a warm start: std of the Gaussian noise (action units) added to the actions every "
                      "round executes (default: the task's, or 0.2; DART-style, so the labels cover the states next "
                      "to the path)")


def build_parser() -> argparse.ArgumentParser:
  from l2r_warp.cli import LR_SCHEDULES, add_common, non_negative_float, positive, positive_float
  from l2r_warp.task import JOINT_ANGLE_MODES

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  add_common(p, iterations_help="PPO iterations (default 500); 0 with a warm start: the warm start alone, "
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
                 help="train on the task's map from the start, also where the sub-task declares a terrain curriculum "
                      "(a warm start may say so too)")
  p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint of --run-name")
  p.add_argument("--action-std", type=positive_float, default=None,
                 help="the control tail's initial action std (default: the task's, 1.0, or the warm start's, "
                      "0.2 unless it says otherwise; actions are in [-1, 1]); with --resume, the resumed policy's std is reset "
                      "to it")
  p.add_argument("--entropy-coef", type=non_negative_float, default=None,
                 help="PPO's entropy coefficient (default: the warm start's, else the task's, Tab. 6; with --resume "
                      "the checkpoint's)")
  p.add_argument("--learning-rate", type=positive_float, default=None,
                 help="PPO's learning rate (default: the task's, 3e-4, or the warm start's, 1e-5 unless it says "
                      "otherwise); design "
                      "tails keep the task's")
  p.add_argument("--lr-schedule", choices=LR_SCHEDULES, default=None,
                 help="rsl-rl's adaptive schedule grows the step 1.5x per minibatch while the KL is small (up to "
                      "1e-2); fixed keeps --learning-rate (default: adaptive, or the warm start's, fixed at 1e-5 unless it "
                      "says otherwise, which fine-tunes a clone gently; with --resume the checkpoint's, with its step)")
  p.add_argument("--init-controller", default=None, metavar="PATH.py:NAME",
                 help="with --configuration expert: start the control tail from behaviour cloning of a scripted "
                      "state-feedback controller NAME(env, step) -> actions (e.g. "
                      "examples/fly_walk_scripted.py:flight_policy) with DAgger rounds, and its critic from the "
                      "clone's returns (not in the paper); default: the warm start the task declares for the "
                      "sub-task (SubTask.warm_start), if any")
  add_warm_start_args(p)
  p.add_argument("--joint-angles", choices=JOINT_ANGLE_MODES, default=None,
                 help="how the state observes hinges without limits (wheels, rotors): raw, q; sincos, (sin q, cos q); "
                      "omit, not at all "
                      "(bounded; a hierarchy needs all its primitives in one layout); default: the task's "
                      "(ObsParams.joint_angles, raw), with --resume the checkpoint's")
  p.add_argument("--small", action="store_true", help="small networks (256 x 256) for CPU smoke runs")
  return p


ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
INIT_FLAGS = (("steps", "init_steps", "--init-steps"), ("dagger", "init_dagger", "--init-dagger"),
              ("noise", "init_noise", "--init-noise"), ("updates", "init_updates", "--init-updates"))


def warm_start_for(args, task, subtask: int):
  """(WarmStart, source) for sub-task `subtask`'s primitive in this run, or (None, None): from
  --init-controller if given, else the sub-task's declared one (SubTask.warm_start, source "task"),
  with the --init-* flags over its fields; none with --no-warm-start, a learned design or --resume
  (a resumed primitive continues as it was trained: train_one takes its checkpoint's PPO step and entropy)."""
  import dataclasses

  from l2r_warp.task import WarmStart

  if (getattr(args, "no_warm_start", False) or getattr(args, "configuration", "learned") != "expert"
      or getattr(args, "resume", False)):
    return None, None
  st = task.subtasks[subtask]
  controller = getattr(args, "init_controller", None)
  if controller is not None:
    ws, source = WarmStart(controller, st.expert.name), "--init-controller"
  elif st.warm_start is not None:
    ws, source = st.warm_start, "task"
  else:
    return None, None
  over = {field: getattr(args, a) for field, a, _ in INIT_FLAGS if getattr(args, a, None) is not None}
  return dataclasses.replace(ws, **over), source


def controller_of(ws, source: str):
  """The warm start's controller: --init-controller's path is the caller's, a task's is under the repository root."""
  from l2r_warp.primitive import load_controller
  from l2r_warp.task import controller_spec

  path, name = controller_spec(ws.controller)
  if source == "task" and not os.path.isabs(path):
    path = os.path.normpath(os.path.join(ROOT, path))
  return load_controller(f"{path}:{name}")


def check_init_flags(p: argparse.ArgumentParser, args, task, subtasks) -> None:
  """--init-controller starts a new expert-configuration primitive: not with --resume or a learned
  design; the --init-* flags and --max-iterations 0 need a warm start (the flag's or the task's) for
  the sub-tasks trained; every warm start's controller must load."""
  controller = getattr(args, "init_controller", None)
  if getattr(args, "no_warm_start", False) and controller is not None:
    p.error("--no-warm-start trains from scratch and --init-controller warm-starts: pass one of them")
  if getattr(args, "init_dagger", None) is not None and args.init_dagger < 0:
    p.error(f"--init-dagger must be >= 0, got {args.init_dagger}")
  if controller is not None:
    if args.configuration != "expert":
      p.error(f"--init-controller needs --configuration expert (the controller drives a fixed configuration), "
              f"got --configuration {args.configuration}")
    if args.resume:
      p.error("--init-controller starts a new primitive and --resume continues one: pass one of them")
    if getattr(args, "all_subtasks", False):
      p.error("--init-controller drives one sub-task's configuration: pass --subtask, not --all-subtasks")
    from l2r_warp.primitive import load_controller

    try:
      load_controller(controller)
    except ValueError as e:
      p.error(f"--init-controller: {e}")
  starts = {i: warm_start_for(args, task, i) for i in subtasks}
  if not any(ws for ws, _ in starts.values()):
    declared = "a warm start the task declares for the sub-task (with --configuration expert, not --resume)"
    if not hasattr(args, "init_controller"):  # train/pipeline.py: the task's warm starts only
      why = declared
    elif getattr(args, "configuration", "learned") == "expert" and not getattr(args, "resume", False):
      why = "--init-controller"
    else:
      why = f"--init-controller, or {declared}"
    for _, a, flag in INIT_FLAGS:
      if getattr(args, a, None) is not None:
        p.error(f"{flag} {getattr(args, a)} needs {why}")
    if args.max_iterations == 0:
      p.error(f"--max-iterations 0 (the warm start alone) needs {why}; without it, give a positive integer")
    return
  if args.max_iterations == 0:
    bare = [f"{i} ({task.subtasks[i].name})" for i, (ws, _) in starts.items() if ws is None]
    if bare:
      p.error(f"--max-iterations 0 (the warm start alone) needs a warm start for every sub-task trained; "
              f"{task.id} declares none for sub-task {', '.join(bare)}")
  if int(os.environ.get("WORLD_SIZE", "1")) > 1:
    p.error("a warm start runs in one process (each torchrun rank would fit its own): not with torchrun"
            + ("" if controller else f"; {task.id}'s sub-tasks declare one, so pass --no-warm-start to train them "
                                      "from scratch"))
  for i, (ws, source) in starts.items():
    if source == "task":
      try:
        controller_of(ws, source)
      except ValueError as e:
        p.error(f"{task.id} sub-task {i} ({task.subtasks[i].name}) declares a warm start whose controller does "
                f"not load: {e}")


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
  infos = checkpoint_infos(last) if last is not None else {}
  if last is not None:  # the checkpoint's observation layout, also one written before ObsParams.joint_angles
    resumed = checkpoint_joint_angles(infos)
    if mode is not None and mode != resumed:
      raise SystemExit(f"--resume: {last} observes the hinges without limits as {resumed!r}, not --joint-angles {mode}")
    mode = resumed
  if mode is not None:
    task = with_joint_angles(task, mode)
  ws, source = warm_start_for(args, task, subtask)
  st = task.subtasks[subtask]
  if rank == 0 and ws is not None and source == "task":
    print(f"[primitive] sub-task {subtask} ({st.name}) starts from the warm start its task declares: a clone of "
          f"{ws.controller} ({ws.steps} steps, {ws.dagger} DAgger rounds, noise {ws.noise:g}, {ws.updates} updates; "
          f"--no-warm-start trains from scratch, --init-* flags override)")
  elif rank == 0 and st.warm_start is not None and getattr(args, "configuration", "learned") != "expert":
    print(f"[primitive] sub-task {subtask} ({st.name}) has a declared warm start ({st.warm_start.controller}) for its "
          f"expert configuration; with --configuration learned it trains from scratch")
  curriculum = not getattr(args, "no_curriculum", False) and (ws is None or ws.curriculum)
  env = make_env(task, num_envs, device=device, seed=args.seed + 1000 * subtask + 7919 * rank, subtask=subtask,
                 curriculum=curriculum)
  hidden = dict(control_hidden=(256, 256), design_hidden=(128, 128)) if args.small else {}
  action_std, entropy_coef = getattr(args, "action_std", None), getattr(args, "entropy_coef", None)
  learning_rate, lr_schedule = getattr(args, "learning_rate", None), getattr(args, "lr_schedule", None)
  if ws is not None:  # what the command line leaves open, the warm start sets
    if action_std is None:
      action_std = ws.action_std
      print(f"[primitive] PPO explores around the clone at action std {action_std} (--action-std sets another; "
            f"at the task's {task.train.action_std} PPO undid a lane clone: RESULTS.md, session 37)")
    if lr_schedule is None:
      lr_schedule = ws.lr_schedule
      learning_rate = ws.learning_rate if learning_rate is None else learning_rate
      step = task.train.learning_rate if learning_rate is None else learning_rate
      print(f"[primitive] PPO fine-tunes the clone at a {lr_schedule} step of {step:g} (--lr-schedule and "
            f"--learning-rate set others; rsl-rl's adaptive step undid a lane clone in one iteration: RESULTS.md, "
            f"session 38)")
    entropy_coef = ws.entropy_coef if entropy_coef is None else entropy_coef
  if last is not None:  # a resumed primitive keeps the PPO step and entropy it was trained with, unless flags say
    trained = (infos.get("train_cfg") or {}).get("algorithm") or {}
    if lr_schedule is None and trained.get("schedule") is not None:
      lr_schedule = trained["schedule"]
      learning_rate = trained.get("learning_rate") if learning_rate is None else learning_rate
    entropy_coef = trained.get("entropy_coef") if entropy_coef is None else entropy_coef
    print(f"[primitive] --resume: PPO goes on at a {lr_schedule or 'adaptive'} step of "
          f"{task.train.learning_rate if learning_rate is None else learning_rate:g} and entropy coefficient "
          f"{task.train.entropy_coef if entropy_coef is None else entropy_coef:g}, as {os.path.basename(last)} was "
          f"trained (--lr-schedule, --learning-rate and --entropy-coef set others)")
  cfg = primitive_train_cfg(task, eps_greedy=not args.no_eps_greedy, stage_opt=not args.no_stage_opt,
                            num_steps_per_env=args.num_steps_per_env, save_interval=args.save_interval,
                            action_std=action_std, entropy_coef=entropy_coef,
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
  if ws is not None:
    import dataclasses

    from l2r_warp.evaluation import write_json
    from l2r_warp.primitive import imitate_controller

    t_fit = time.time()
    fit = imitate_controller(runner.alg, env, controller_of(ws, source), ws.steps, dagger=ws.dagger, seed=args.seed,
                             noise=ws.noise, updates=ws.updates)
    # what PPO then starts from: the warm start's settings where the command line gives none
    ppo = {"action_std": action_std, "lr_schedule": runner.alg.schedule, "learning_rate": runner.alg.learning_rate,
           "entropy_coef": runner.alg.entropy_coef, "curriculum": curriculum}
    fit.update(controller=ws.controller, source=source, recipe=dataclasses.asdict(ws),
               seconds=round(time.time() - t_fit, 1), ppo=ppo)
    print(f"[primitive] warm start from {ws.controller}: {fit['samples']} samples in {fit['seconds']} s, "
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
  from l2r_warp.cli import check_cuda_index, refuse_earlier_checkpoints, require_checkpoints, resolve_task

  task = resolve_task(parser, args)
  K = len(task.subtasks)
  if args.subtask is not None and not 0 <= args.subtask < K:
    parser.error(f"--subtask must be in [0, {K}) for {task.id} (its sub-tasks: {[s.name for s in task.subtasks]})")
  if args.resume and args.run_name is None:
    parser.error("--resume needs --run-name (the run to continue)")
  if args.gpus is not None and not args.all_subtasks:
    parser.error("--gpus goes with --all-subtasks")
  for gpu in args.gpus or ():
    check_cuda_index(parser, f"--gpus {gpu}", gpu, "; leave --gpus out to train the primitives one after another")
  subtasks = range(K) if args.all_subtasks else [args.subtask or 0]
  check_init_flags(parser, args, task, subtasks)
  run_name = args.run_name or time.strftime("%Y%m%d-%H%M%S")
  run_dir = os.path.join(args.log_dir, task.id, run_name)
  if not args.resume:
    refuse_earlier_checkpoints(parser, [os.path.join(run_dir, f"subtask_{i}") for i in subtasks])
  else:
    require_checkpoints(parser, [os.path.join(run_dir, f"subtask_{i}") for i in subtasks],
                        "--log-dir/<task>/--run-name/subtask_<i>")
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

#!/usr/bin/env python3
"""Evaluate a policy over a task's full horizon from the map's start; S per episode as JSON.

  python scripts/evaluate.py --task car-leg-stairs --policy runs/car-leg-stairs/RUN --json eval.json
  python scripts/evaluate.py ... --mode primitive --subtask 1     # one primitive, no switching
  python scripts/evaluate.py ... --mode heuristic                  # the rule-based scheduler

--policy is a pipeline run directory (subtask_<i>/ primitives, scheduler/ for the hierarchy).
Each seed rolls out --episodes worlds for one episode; S = (x - x_map_start) / L_map at the
episode's end (crash or horizon). The JSON holds S per episode, per-seed medians, their median
and standard deviation across seeds, and the switches made and where (x). --video FILE.mp4 renders world 0's episode of the first
seed with a tracking camera (the file appears only once the episode is written).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "train"))
if "--video" in sys.argv:  # headless rendering; must be chosen before mujoco is imported
  os.environ.setdefault("MUJOCO_GL", "osmesa")
  if os.environ["MUJOCO_GL"] == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def main(argv=None) -> int:
  from l2r_warp.cli import positive, resolve_task

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--task", default=None)
  p.add_argument("--policy", required=True, help="pipeline run directory")
  p.add_argument("--mode", choices=["hierarchy", "primitive", "heuristic"], default="hierarchy")
  p.add_argument("--subtask", type=int, default=0, help="with --mode primitive")
  p.add_argument("--episodes", type=positive, default=64)
  p.add_argument("--seeds", type=int, nargs="+", default=[0])
  p.add_argument("--device", default=None)
  p.add_argument("--interval", type=positive, default=None)
  p.add_argument("--seconds", type=float, default=None, help="horizon to evaluate (default: the task's)")
  p.add_argument("--json", required=True)
  p.add_argument("--video", default=None, help="also render world 0's episode of the first seed to this .mp4 "
                 "(headless: OSMesa or EGL; needs the [render] extra)")
  p.add_argument("--fps", type=positive, default=25)
  args = p.parse_args(argv)
  task = resolve_task(p, args)
  if not os.path.isdir(args.policy):
    p.error(f"--policy {args.policy!r} is not a directory")
  sched_dir = os.path.join(args.policy, "scheduler")
  if args.mode == "hierarchy" and not os.path.isdir(sched_dir):
    p.error(f"--mode hierarchy needs {sched_dir} (train it with train/scheduler.py)")

  import torch

  from l2r_warp.runner import SchedulerRunner, latest_checkpoint
  from l2r_warp.scheduler import HeuristicScheduler
  from scheduler import make_scheduler_env

  results = {"task": task.id, "mode": args.mode, "policy": args.policy, "L_map": None, "seeds": {}}
  for seed in args.seeds:
    senv = make_scheduler_env(task, args.policy, args.episodes, args.device, seed, args.interval)
    if args.mode == "primitive":
      ks = [k for k, pr in enumerate(senv.primitives) if pr.subtask == args.subtask]
      if not ks:
        p.error(f"--subtask {args.subtask}: no such primitive in {args.policy}")
      senv.initial = ks[0]
      senv.current.fill_(ks[0])
      senv.env.set_configuration(senv.masks[senv.current] > 0.5, senv.angles[senv.current])
      act = lambda obs, k=ks[0]: torch.full((senv.num_envs, 1), float(k), device=senv.env.sim.torch_device)  # noqa: E731
    elif args.mode == "heuristic":
      act = HeuristicScheduler(senv)
    else:
      ckpt = latest_checkpoint(sched_dir)
      cfg = torch.load(ckpt, map_location="cpu", weights_only=False)["infos"]["train_cfg"]
      runner = SchedulerRunner(senv, cfg, log_dir=None, device=senv.env.sim.device)
      runner.load(ckpt)
      policy = runner.get_inference_policy(device=senv.env.sim.device)
      act = lambda obs: policy(obs)  # noqa: E731
    e = senv.env
    results["L_map"] = e.L_map
    N = senv.num_envs
    finished = torch.zeros(N, dtype=torch.bool)
    S = torch.zeros(N)
    switches = [[] for _ in range(N)]
    obs = senv.get_observations()
    rec = None
    if args.video and seed == args.seeds[0]:
      from l2r_warp.viz import Recorder, robot_span

      every = max(1, int(round(1.0 / (args.fps * e.dt))))
      rec = Recorder(e.sim.mjm, args.video, 1.0 / (e.dt * every), distance=3 * robot_span(e.sim.xpos[0].cpu().numpy()))
      count = [0]

      def observe(dones, rec=rec, every=every, count=count):
        if finished[0] or count[0] < 0:
          return
        if count[0] % every == 0:
          rec.add(e.sim.qpos[0].cpu().numpy(), e.sim.qvel[0].cpu().numpy())
        count[0] = -1 if bool(dones[0]) else count[0] + 1  # world 0's episode is over: stop

      senv.observer = observe
    macro = senv.max_episode_length
    if args.seconds is not None:
      if args.seconds <= 0:
        p.error(f"--seconds must be > 0, got {args.seconds}")
      macro = max(1, min(macro, int(round(args.seconds / (e.dt * senv.interval)))))
    results["horizon_s"] = macro * senv.interval * e.dt
    with torch.inference_mode():
      for _ in range(macro):
        x_before = e.sim.qpos[:, 0].cpu()
        choice = act(obs)
        obs, _, dones, extras = senv.step(choice)
        for i in torch.nonzero(senv.last_switched.cpu() & ~finished).flatten().tolist():
          switches[i].append(round(float(x_before[i]), 3))
        d = dones.bool().cpu() & ~finished
        S = torch.where(d, e.last_episode_S.cpu(), S)
        finished |= d
        if bool(finished.all()):
          break
    S = torch.where(finished, S, ((e.sim.qpos[:, 0].cpu() - e.x_map_start) / e.L_map))
    if rec is not None:
      senv.observer = None
      rec.close()
      results["video"] = args.video
      print(f"[evaluate] wrote {args.video}: {rec.frames} frames of world 0")
    s_list = [round(float(v), 4) for v in S]
    results["seeds"][str(seed)] = {"S": s_list, "median_S": statistics.median(s_list),
                                   "switches": [len(s) for s in switches], "switch_x": switches}
  medians = [v["median_S"] for v in results["seeds"].values()]
  results["median_S"] = statistics.median(medians)
  results["std_S_across_seeds"] = statistics.pstdev(medians) if len(medians) > 1 else 0.0
  tmp = args.json + ".tmp"
  os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
  with open(tmp, "w") as f:
    json.dump(results, f, indent=1)
  os.replace(tmp, args.json)
  print(f"[evaluate] {task.id} {args.mode}: median S {results['median_S']:.3f} "
        f"(std across seeds {results['std_S_across_seeds']:.3f}) -> {args.json}")
  return 0


if __name__ == "__main__":
  sys.exit(main())

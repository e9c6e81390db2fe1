#!/usr/bin/env python3
"""Evaluate a policy over a task's full horizon from the map's start; S per episode as JSON.

  python scripts/evaluate.py --task car-leg-stairs --policy runs/car-leg-stairs/RUN --json eval.json
  python scripts/evaluate.py ... --mode primitive --subtask 1     # one primitive, no switching
  python scripts/evaluate.py ... --mode primitive --subtask 1 --start-subtask 1   # ... from its sub-task's start
  python scripts/evaluate.py ... --mode heuristic                  # the rule-based scheduler
  python scripts/evaluate.py ... --scheduler-checkpoint 15         # the scheduler's model_15.pt, not its latest
  python scripts/evaluate.py ... --mode primitive --subtask 1 --primitive-checkpoint 1=0   # its model_0.pt, not its latest
  python scripts/evaluate.py ... --mode heuristic --controller 1=examples/fly_walk_scripted.py:flight_policy
                                   # a scripted controller in place of sub-task 1's primitive
  python scripts/compare.py --task car-leg-stairs --policy RUN     # all of them, as a table

--policy is a pipeline run directory (subtask_<i>/ primitives, scheduler/ for the hierarchy).
Each seed rolls out --episodes worlds for one episode; S = (x - x_map_start) / L_map at the
episode's end (crash or horizon). The JSON holds S per episode, per-seed medians, their median
and standard deviation across seeds, the mean S (per seed and over every episode), and the
switches made and where (x). --video FILE.mp4
renders world 0's episode of the first seed with a tracking camera; --video FILE.usd records
it as a USD stage instead (Newton's USD writer; open it in usdview, Omniverse or Blender).

It warns when a transition timed out, and when every episode ended at the same S: a task that
starts every world alike (fly-walk-mount) rolls out one episode N times on the CPU, whose
rollouts are deterministic. For distinct CPU episodes spread the start with a task file, as
docs/evaluations/fly-walk-mount/2026-12-24-cpu-s41/fwm_yaw.py does (start_yaw 0.03).
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
_video = [a.split("=", 1)[1] if "=" in a else (sys.argv[i + 1:] or [""])[0]
          for i, a in enumerate(sys.argv) if a == "--video" or a.startswith("--video=")]
from l2r_warp.usd import is_usd  # noqa: E402  (os and numpy only: mujoco is not imported yet)

if _video and not is_usd(_video[-1]):  # a USD stage needs no OpenGL
  # headless rendering; must be chosen before mujoco is imported
  os.environ.setdefault("MUJOCO_GL", "osmesa")
  if os.environ["MUJOCO_GL"] == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def add_rollout_args(p: argparse.ArgumentParser, policy_required: bool = True) -> None:
  from l2r_warp.cli import positive

  p.add_argument("--task", default=None)
  p.add_argument("--policy", required=policy_required, help="pipeline run directory")
  p.add_argument("--episodes", type=positive, default=64)
  p.add_argument("--seeds", type=int, nargs="+", default=[0])
  p.add_argument("--device", default=None)
  p.add_argument("--interval", type=positive, default=None)
  p.add_argument("--seconds", type=float, default=None, help="horizon to evaluate (default: the task's)")


def subtask_entries(p: argparse.ArgumentParser, entries, flag: str, form: str, ok, value=str) -> dict:
  """{SUBTASK: value(VALUE)} from a repeatable flag's SUBTASK=VALUE entries; p.error names an entry
  that is not `form` (no "=", or `ok(SUBTASK stripped, VALUE)` false) and a sub-task given twice."""
  out = {}
  for c in entries:
    k, sep, v = c.partition("=")
    if not (sep and ok(k.strip(), v)):
      p.error(f"{flag} is given as {form}, got {c!r}")
    if int(k) in out:
      p.error(f"{flag}: subtask {int(k)} is given twice")
    out[int(k)] = value(v)
  return out


def main(argv=None) -> int:
  from l2r_warp.cli import non_negative_int, positive, resolve_task
  from l2r_warp.evaluation import MODES, EvaluationError, evaluate, evaluation_warnings, write_json

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  add_rollout_args(p)
  p.add_argument("--mode", choices=MODES, default="hierarchy")
  p.add_argument("--subtask", type=int, default=0, help="with --mode primitive")
  p.add_argument("--start-subtask", type=int, default=None,
                 help="start where this sub-task starts, in its primitive's configuration (default: the map's start), "
                      "e.g. --mode primitive --subtask 1 --start-subtask 1: a primitive on its own sub-terrain")
  p.add_argument("--lookahead", type=float, default=None,
                 help="with --mode heuristic: how far ahead (m) it looks for the next sub-terrain (default: the task's)")
  p.add_argument("--scheduler-checkpoint", type=non_negative_int, default=None, metavar="IT",
                 help="with --mode hierarchy: load the scheduler's model_IT.pt instead of its latest checkpoint")
  p.add_argument("--primitive-checkpoint", action="append", default=[], metavar="SUBTASK=IT",
                 help="with --mode primitive or heuristic: that sub-task's model_IT.pt instead of its latest, e.g. 1=0 "
                      "for a warm-started clone after PPO's first iteration (repeatable)")
  p.add_argument("--controller", action="append", default=[], metavar="SUBTASK=PATH.py:NAME",
                 help="a scripted controller (env, step) -> actions in [-1, 1] in place of that sub-task's primitive, "
                      "in its expert configuration (modes primitive and heuristic; repeatable)")
  p.add_argument("--json", required=True)
  p.add_argument("--video", default=None, help="also record world 0's episode of the first seed: FILE.mp4 rendered "
                 "(headless: OSMesa or EGL; needs the [render] extra), or FILE.usd/.usda/.usdc, a USD stage of "
                 "every geom's pose at each frame (no OpenGL; needs the [usd] extra)")
  p.add_argument("--fps", type=positive, default=25)
  args = p.parse_args(argv)
  task = resolve_task(p, args)
  controllers = subtask_entries(p, args.controller, "--controller", "SUBTASK=PATH.py:NAME",
                                lambda k, v: k.lstrip("-").isdigit() and bool(v))
  checkpoints = subtask_entries(p, args.primitive_checkpoint, "--primitive-checkpoint", "SUBTASK=IT (integers >= 0)",
                                lambda k, v: k.isdigit() and v.strip().isdigit(), int)
  try:
    results = evaluate(task, args.policy, args.mode, args.subtask, args.episodes, args.seeds, args.device, args.interval,
                       args.seconds, args.video, args.fps, start_subtask=args.start_subtask, lookahead=args.lookahead,
                       controllers=controllers, scheduler_checkpoint=args.scheduler_checkpoint,
                       primitive_checkpoints=checkpoints)
  except EvaluationError as err:
    p.error(str(err))
  write_json(results, args.json)
  if args.video:
    print(f"[evaluate] wrote {args.video}: {results['video_frames']} frames of world 0")
  print(f"[evaluate] {task.id} {args.mode}: median S {results['median_S']:.3f} "
        f"(std across seeds {results['std_S_across_seeds']:.3f}) -> {args.json}")
  for warning in evaluation_warnings(results):
    print(f"[evaluate] {warning}", file=sys.stderr)
  return 0


if __name__ == "__main__":
  sys.exit(main())

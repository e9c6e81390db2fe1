#!/usr/bin/env python3
"""The paper's comparison on one run: the learned hierarchy against the heuristic scheduler
and each single primitive, over the task's full horizon from the map's start.

  python scripts/compare.py --task car-leg-stairs --policy runs/car-leg-stairs/RUN \\
      --episodes 64 --seeds 0 1 2 --json compare.json --markdown compare.md

Writes all evaluations as one JSON ({"runs": {name: evaluate.py's JSON}, "best_primitive",
"hierarchy_beats" (by the median over seeds), "hierarchy_beats_every_seed" (higher at each
seed), "hierarchy_beats_by_mean" (by the mean S over every episode), "training": each
component's run.json (command, card, iterations, env steps, wall-clock)}) and a markdown table
(median S over seeds, its std across seeds, the mean S, mean switches per episode), printed and,
with --markdown, written to a file. Without a scheduler
checkpoint the hierarchy row is left out. --lookaheads 5 adds the heuristic looking 5 m ahead (a
rule keyed to where the previous primitive stops, e.g. fly-walk-mount's walker at the tunnel's
exit, 3.6 m short of the drone's sub-task, which the task's 2-m rule never reaches).
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def training_info(policy_dir: str, subtasks) -> dict:
  """run.json of each trained component (the runner writes it at every checkpoint): command,
  card, iterations, env steps, wall-clock; `copied_from` (written by hand) says that a sub-task's
  checkpoint is another one's, e.g. a walker that walks both tunnels."""
  import json

  out = {}
  for name, sub in [*((f"primitive {i}", f"subtask_{i}") for i in subtasks), ("scheduler", "scheduler")]:
    path = os.path.join(policy_dir, sub, "run.json")
    if os.path.exists(path):
      with open(path) as f:
        out[name] = json.load(f)
  return out


def training_table(training: dict) -> str:
  if not training:
    return ""
  lines = ["", "| trained | card | worlds | iterations | env steps | wall-clock (s) |", "|---|---|---:|---:|---:|---:|"]
  for name, r in training.items():
    lines.append(f"| {name} | {r['device']} | {r['num_envs']} | {r['iterations']} | {r['env_steps']:,} | {r['wall_clock_s']:.0f} |")
  by_command: dict[str, list] = {}
  for name, r in training.items():
    by_command.setdefault(r["command"], []).append(name)
  lines += ["", "Commands:", ""] + [f"- {', '.join(names)}: `{cmd}`" for cmd, names in by_command.items()]
  for name, r in training.items():  # a run continued with --resume: what it continued, first to last
    if r.get("prior_commands"):
      lines.append(f"- {name} continued (`--resume`) the runs of " + ", then ".join(f"`{c}`" for c in r["prior_commands"]))
  for name, r in training.items():  # a checkpoint put in another sub-task's place (run.json's copied_from)
    if r.get("copied_from"):
      lines.append(f"- {name} is a copy of {r['copied_from']}")
  return "\n".join(lines) + "\n"


def table(task_id: str, runs: dict, summary: dict) -> str:
  lines = [f"| {task_id} | median S | std across seeds | mean S | switches / episode | evaluation (s) |",
           "|---|---:|---:|---:|---:|---:|"]
  for name, r in runs.items():
    mean = f"{r['mean_S']:.4f}" if "mean_S" in r else "-"  # evaluations from before session 32 have none
    lines.append(f"| {name} | {r['median_S']:.4f} | {r['std_S_across_seeds']:.4f} | {mean} | {r['mean_switches']:.2f} | "
                 f"{r.get('wall_clock_s', float('nan')):.0f} |")
  if summary.get("hierarchy_beats") is not None:
    lines.append("")
    b, e = summary["hierarchy_beats"], summary["hierarchy_beats_every_seed"]
    lines.append(f"Best single primitive: {summary['best_primitive']}. Hierarchy beats it: {b['best_primitive']} "
                 f"(at every seed: {e['best_primitive']}); beats the heuristic: {b['heuristic']} (at every seed: "
                 f"{e['heuristic']}).")
    m = summary.get("hierarchy_beats_by_mean")
    if m is not None:
      lines.append(f"By the mean S over every episode: beats the best primitive {m['best_primitive']}, "
                   f"the heuristic {m['heuristic']}.")
  return "\n".join(lines) + "\n"


def main(argv=None) -> int:
  from evaluate import add_rollout_args

  from l2r_warp.cli import resolve_task
  from l2r_warp.evaluation import EvaluationError, evaluate, write_json
  from l2r_warp.runner import latest_checkpoint

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  add_rollout_args(p)
  p.add_argument("--json", required=True)
  p.add_argument("--markdown", default=None)
  p.add_argument("--lookaheads", type=float, nargs="+", default=[],
                 help="also the heuristic at these lookaheads (m), as rows 'heuristic (L m)'; the hierarchy then "
                      "beats the heuristic only if it beats every heuristic row")
  args = p.parse_args(argv)
  task = resolve_task(p, args)
  if not os.path.isdir(args.policy):
    p.error(f"--policy {args.policy!r} is not a directory")
  subtasks = [i for i in range(len(task.subtasks)) if latest_checkpoint(os.path.join(args.policy, f"subtask_{i}"))]
  if not subtasks:
    p.error(f"--policy {args.policy!r} holds no subtask_<i>/model_*.pt primitives")
  kw = dict(episodes=args.episodes, seeds=args.seeds, device=args.device, interval=args.interval, seconds=args.seconds)
  runs = {}
  try:
    if latest_checkpoint(os.path.join(args.policy, "scheduler")):
      runs["hierarchy"] = evaluate(task, args.policy, "hierarchy", **kw)
    runs["heuristic"] = evaluate(task, args.policy, "heuristic", **kw)
    for la in args.lookaheads:
      runs[f"heuristic ({la:g} m)"] = evaluate(task, args.policy, "heuristic", lookahead=la, **kw)
    for i in subtasks:
      runs[f"primitive {i} ({task.subtasks[i].name})"] = evaluate(task, args.policy, "primitive", subtask=i, **kw)
  except EvaluationError as err:
    p.error(str(err))
  prims = {k: v for k, v in runs.items() if k.startswith("primitive")}
  best = max(prims, key=lambda k: prims[k]["median_S"])
  summary = {"best_primitive": best, "hierarchy_beats": None}
  if "hierarchy" in runs:
    h = runs["hierarchy"]["median_S"]
    rules = [k for k in runs if k.startswith("heuristic")]  # the task's lookahead and any --lookaheads
    summary["hierarchy_beats"] = {"best_primitive": h > prims[best]["median_S"],
                                  "heuristic": all(h > runs[k]["median_S"] for k in rules)}
    # the stricter reading: higher at every seed (same seed = same start states for both policies)
    hs = runs["hierarchy"]["seeds"]
    higher = lambda other: all(hs[k]["median_S"] > runs[other]["seeds"][k]["median_S"] for k in hs)  # noqa: E731
    summary["hierarchy_beats_every_seed"] = {"best_primitive": higher(best), "heuristic": all(higher(k) for k in rules)}
    # the mean sees a minority of episodes that the median does not (a rule that never fires in some)
    hm = runs["hierarchy"]["mean_S"]
    summary["hierarchy_beats_by_mean"] = {"best_primitive": hm > prims[best]["mean_S"],
                                          "heuristic": all(hm > runs[k]["mean_S"] for k in rules)}
  training = training_info(args.policy, subtasks)
  write_json({"task": task.id, "policy": args.policy, "runs": runs, **summary, "training": training}, args.json)
  md = table(task.id, runs, summary) + training_table(training)
  if args.markdown:
    tmp = f"{args.markdown}.tmp-{os.getpid()}"
    with open(tmp, "w") as f:
      f.write(md)
    os.replace(tmp, args.markdown)
  print(md)
  return 0


if __name__ == "__main__":
  sys.exit(main())

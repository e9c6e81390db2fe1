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

The spread of S across episodes is often as large as the gap between two policies, so the JSON
also has "hierarchy_minus" (for the best primitive and each heuristic row: the difference of the
medians and of the means over every episode, each with a 95% bootstrap interval; where both rows
cover the same starts, i.e. the same seeds with as many episodes each, also the mean's interval over
episodes paired by start) and "hierarchy_beats_at_95" (that interval above 0), printed under the
table. Pairing narrows the interval where a start gives both policies alike episodes (the CPU's
deterministic rollouts); on a GPU they were found uncorrelated and both intervals agree.

Saved evaluations (e.g. run in parallel on a GPU machine, on disjoint seeds) compare without
rolling anything out; the files of one name are pooled over their seeds:

  python scripts/compare.py --evaluations hierarchy=h_a.json,h_b.json heuristic=r_a.json,r_b.json \
      --json compare.json [--policy RUN]     # --policy only adds the training table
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
  from l2r_warp.evaluation import evaluation_warnings, format_lead

  lines = [f"| {task_id} | median S | std across seeds | mean S | switches / episode | timed-out transitions | "
           "evaluation (s) |", "|---|---:|---:|---:|---:|---:|---:|"]
  warnings = []
  for name, r in runs.items():
    mean = f"{r['mean_S']:.4f}" if "mean_S" in r else "-"  # evaluations from before session 32 have none
    # of the transitions that ended; "-" for evaluations from before session 41, which did not record them
    timed_out = f"{r['transition_timeouts']} of {r['transitions']}" if "transitions" in r else "-"
    lines.append(f"| {name} | {r['median_S']:.4f} | {r['std_S_across_seeds']:.4f} | {mean} | {r['mean_switches']:.2f} | "
                 f"{timed_out} | {r.get('wall_clock_s', float('nan')):.0f} |")
    warnings += [f"{name}: {w}" for w in evaluation_warnings(r)]
  if warnings:
    lines += [""] + warnings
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
    for other, d in summary.get("hierarchy_minus", {}).items():
      lines.append(f"Hierarchy minus {other}, {format_lead(d)}.")
    s = summary.get("hierarchy_beats_at_95")
    if s is not None:
      lines.append(f"Beats at 95% (interval above 0), by the median / the mean / the paired mean: the best primitive "
                   f"{s['best_primitive']['median']} / {s['best_primitive']['mean']} / "
                   f"{s['best_primitive'].get('paired')}, the heuristic {s['heuristic']['median']} / "
                   f"{s['heuristic']['mean']} / {s['heuristic'].get('paired')}.")
  return "\n".join(lines) + "\n"


def verdicts(runs: dict) -> dict:
  """The hierarchy against the best single primitive and the heuristic (every heuristic row): by
  the median over seeds, at every seed, by the mean S, and by 95% bootstrap intervals of the
  differences (median and mean over every episode). A side with no row gets None."""
  from l2r_warp.evaluation import lead

  prims = {k: v for k, v in runs.items() if k.startswith("primitive")}
  rules = [k for k in runs if k.startswith("heuristic")]  # the task's lookahead and any --lookaheads
  best = max(prims, key=lambda k: prims[k]["median_S"]) if prims else None
  summary = {"best_primitive": best, "hierarchy_beats": None}
  if "hierarchy" not in runs:
    return summary
  hr = runs["hierarchy"]
  hs = hr["seeds"]
  others = {"best_primitive": [best] if best else [], "heuristic": rules}
  # the stricter reading: higher at every seed (same seed = same start states for both policies)
  higher = lambda other: all(hs[k]["median_S"] > runs[other]["seeds"][k]["median_S"] for k in hs)  # noqa: E731
  # (an interval needs 2 episodes a side: with fewer, e.g. --episodes 1 on one seed, none is given)
  minus = {o: lead(hr, runs[o]) for o in [*others["best_primitive"], *rules]}
  minus = {o: d for o, d in minus.items() if d is not None}
  side = lambda test: {k: (all(test(o) for o in v) if v else None) for k, v in others.items()}  # noqa: E731
  summary["hierarchy_beats"] = side(lambda o: hr["median_S"] > runs[o]["median_S"])
  summary["hierarchy_beats_every_seed"] = side(higher)
  # the mean sees a minority of episodes that the median does not (a rule that never fires in some)
  summary["hierarchy_beats_by_mean"] = side(lambda o: hr["mean_S"] > runs[o]["mean_S"])
  # the spread of S across episodes is as large as the effect: does the 95% interval clear 0?
  summary["hierarchy_minus"] = minus

  def above_0(names, stat):  # None where a side has no row, or a row has no interval
    if not names or any(o not in minus or stat not in minus[o] for o in names):
      return None
    return all(minus[o][stat]["low"] > 0 for o in names)

  # "paired": the mean's interval over episodes paired by start, where both rows cover the same ones
  summary["hierarchy_beats_at_95"] = {k: {stat: above_0(v, stat) for stat in ("median", "mean", "paired")}
                                      for k, v in others.items()}
  return summary


def load_evaluations(p: argparse.ArgumentParser, specs: list[str]) -> dict:
  """--evaluations NAME=FILE[,FILE...]: saved evaluate.py JSONs, several files of one name pooled
  over their (disjoint) seeds. A name says what the row is: 'hierarchy', 'heuristic...' or
  'primitive...', and must match the files' mode."""
  import json

  from l2r_warp.evaluation import EvaluationError, pool

  runs = {}
  for spec in specs:
    name, sep, files = spec.partition("=")
    if not sep or not name or not files:
      p.error(f"--evaluations {spec!r}: expected NAME=FILE[,FILE...]")
    mode = next((m for m in ("hierarchy", "heuristic", "primitive") if name == m or name.startswith(m + " ")), None)
    if mode is None:
      p.error(f"--evaluations {spec!r}: the name must be 'hierarchy', or start with 'heuristic' or 'primitive' "
              "(e.g. 'heuristic (5 m)', 'primitive 0 (plane)')")
    if name in runs:
      p.error(f"--evaluations: the name {name!r} is given twice")
    evs, paths = [], files.split(",")
    for f in paths:
      try:
        with open(f) as fh:
          evs.append(json.load(fh))
      except (OSError, ValueError) as err:
        p.error(f"--evaluations {name}: cannot read {f!r}: {err}")
      if evs[-1].get("mode") != mode:
        p.error(f"--evaluations {name}: {f!r} is a {evs[-1].get('mode')!r} evaluation, the name says {mode!r}")
    try:
      runs[name] = pool(evs, paths)
    except EvaluationError as err:
      p.error(f"--evaluations {name}: {err}")
  first = next(iter(runs))
  for name, r in runs.items():
    for k in ("task", "horizon_s"):
      if r.get(k) != runs[first].get(k):
        p.error(f"--evaluations: {name} has {k} {r.get(k)!r}, {first} has {runs[first].get(k)!r}")
    if sorted(r["seeds"]) != sorted(runs[first]["seeds"]):
      seeds = lambda run: sorted(int(k) for k in run["seeds"])  # noqa: E731
      p.error(f"--evaluations: {name} has seeds {seeds(r)}, {first} has {seeds(runs[first])}: "
              "rows are compared seed by seed")
  return runs


def main(argv=None) -> int:
  from evaluate import add_rollout_args

  from l2r_warp.cli import resolve_task
  from l2r_warp.evaluation import EvaluationError, evaluate, write_json
  from l2r_warp.runner import latest_checkpoint

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  add_rollout_args(p, policy_required=False)
  p.add_argument("--json", required=True)
  p.add_argument("--markdown", default=None)
  p.add_argument("--lookaheads", type=float, nargs="+", default=[],
                 help="also the heuristic at these lookaheads (m), as rows 'heuristic (L m)'; the hierarchy then "
                      "beats the heuristic only if it beats every heuristic row")
  p.add_argument("--evaluations", nargs="+", default=None, metavar="NAME=FILE[,FILE...]",
                 help="compare saved evaluate.py JSONs instead of rolling out (files of one name pooled over their "
                      "seeds); --policy then only adds its training table")
  args = p.parse_args(argv)
  if args.evaluations is not None:
    for flag in ("episodes", "seeds", "device", "interval", "seconds", "lookaheads"):
      if getattr(args, flag) != p.get_default(flag):
        p.error(f"--{flag} has no effect with --evaluations (saved evaluations are compared as they are)")
    runs = load_evaluations(p, args.evaluations)
    task_id = next(iter(runs.values()))["task"]
    if args.task is None:  # a task file's evaluations name its id, which only --task PATH.py resolves
      from tasks import list_tasks

      if task_id not in list_tasks():
        p.error(f"--evaluations are of task {task_id!r}, which is not registered (registered: {', '.join(list_tasks())}): "
                "give the task file they were run with, --task PATH.py[:NAME]")
      args.task = task_id
  if args.policy is None and args.evaluations is None:
    p.error("--policy is required (or --evaluations)")
  task = resolve_task(p, args)
  if args.evaluations is not None and task.id != task_id:
    p.error(f"--task {args.task!r} is {task.id!r}, but the evaluations are of {task_id!r}")
  if args.policy is not None and not os.path.isdir(args.policy):
    p.error(f"--policy {args.policy!r} is not a directory")
  subtasks = [i for i in range(len(task.subtasks)) if args.policy and latest_checkpoint(os.path.join(args.policy, f"subtask_{i}"))]
  if args.evaluations is None:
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
  summary = verdicts(runs)
  training = training_info(args.policy, subtasks) if args.policy else {}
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

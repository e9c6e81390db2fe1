#!/usr/bin/env python3
"""Several scheduler trainings over the same frozen primitives, side by side on one machine, each
checkpoint judged on selection seeds and the chosen one reported on other seeds, beside the
heuristic on the same card.

  python scripts/sweep_scheduler.py --task fly-walk-mount --primitives pretrained/fly-walk-mount \\
      --out /tmp/sweep --num-envs 2048 --max-seconds 360 --save-interval 5 \\
      --variant adaptive= \\
      --variant fixed3e-5="--lr-schedule fixed --learning-rate 3e-5" \\
      --variant fixed3e-5-ent0.03="--lr-schedule fixed --learning-rate 3e-5 --entropy-coef 0.03" \\
      --select-seeds 3 4 --report-seeds 0 1 2 --episodes 64

Why: a scheduler's PPO can leave its warm start for the worse and collapse onto one choice
(RESULTS.md, session 32: fly-walk-mount at 4096 worlds, 0.454 at iteration 0 to 0.215 at 15), so
the last checkpoint is not the one to keep, and choosing the best one on the seeds it is then
reported on would flatter it. Here every checkpoint of every variant (model_<it>.pt, one per
--save-interval) is evaluated as a hierarchy on --select-seeds; each variant's best by the
median there is then evaluated on --report-seeds, as is its last checkpoint and the heuristic;
the chosen one's lead over the heuristic is given with 95% bootstrap intervals (median and mean
over every episode). Session 33 found 3 seeds x 64 episodes too few to tell such policies apart:
report on more seeds, or evaluate the winner again on fresh ones (compare.py --evaluations).

Each variant NAME="FLAGS" is a train/scheduler.py run with the sweep's flags (--num-envs,
--max-seconds, --max-iterations, --save-interval, --num-steps-per-env, --seed, --device,
--small) followed by its own FLAGS (which may override them), in OUT/NAME/ (the primitives'
subtask_<i>/ copied in, the scheduler in OUT/NAME/scheduler/). Trainings run at once;
evaluations --parallel at a time. Writes OUT/sweep.json (every evaluation, the choices, and each
variant's per-iteration training scalars: learning rate, entropy, S of the last episodes,
switches) and OUT/sweep.md, and the overall best (by the selection seeds) as a compact scheduler
in OUT/best/scheduler/, which `cp -r OUT/best/scheduler RUN/` puts beside RUN's primitives.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import statistics
import subprocess
import sys
import time

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, ROOT)

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*$")
# the sweep owns these: a variant that set them would train elsewhere or on other primitives
RESERVED = ("--task", "--primitives", "--log-dir", "--run-name", "--resume")
SCALARS = {"learning_rate": "Loss/learning_rate", "entropy": "Loss/entropy", "S_last_episode": "/S_last_episode",
           "switches": "/switches", "mean_reward": "Train/mean_reward"}


def parse_variant(text: str) -> tuple[str, list[str]]:
  """NAME=FLAGS -> (NAME, [flags]); ValueError naming what is wrong."""
  name, sep, flags = text.partition("=")
  if not sep:
    raise ValueError(f"--variant is given as NAME=FLAGS (FLAGS may be empty: NAME=), got {text!r}")
  if not NAME.match(name):
    raise ValueError(f"--variant name must be letters, digits and _.+- (not starting with one of _.+-), got {name!r}")
  try:
    argv = shlex.split(flags)
  except ValueError as err:
    raise ValueError(f"--variant {name}: its flags {flags!r} do not parse: {err}") from None
  for a in argv:
    if a.split("=", 1)[0] in RESERVED:
      raise ValueError(f"--variant {name}: {a.split('=', 1)[0]} is set by the sweep itself (reserved: "
                       f"{', '.join(RESERVED)})")
  return name, argv


def build_parser() -> argparse.ArgumentParser:
  from l2r_warp.cli import positive, positive_float

  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--task", default=None, help="task id or task file (default: the registry's default task)")
  p.add_argument("--primitives", required=True, help="run directory with the subtask_<i>/ primitives")
  p.add_argument("--out", required=True, help="the sweep's directory (must not hold a sweep already)")
  p.add_argument("--variant", action="append", default=[], metavar="NAME=FLAGS",
                 help="a scheduler training: train/scheduler.py flags after the sweep's (repeatable, at least one)")
  p.add_argument("--num-envs", type=positive, default=2048, help="worlds of each training")
  p.add_argument("--max-seconds", type=positive_float, default=None, help="each training's time budget")
  p.add_argument("--max-iterations", type=positive, default=100000)
  p.add_argument("--save-interval", type=positive, default=5, help="a checkpoint (evaluated) every this many iterations")
  p.add_argument("--num-steps-per-env", type=positive, default=8)
  p.add_argument("--seed", type=int, default=0, help="each training's seed")
  p.add_argument("--small", action="store_true", help="small networks (CPU smoke runs)")
  p.add_argument("--select-seeds", type=int, nargs="+", required=True, help="seeds on which checkpoints are chosen")
  p.add_argument("--report-seeds", type=int, nargs="+", required=True,
                 help="seeds of the reported evaluations (disjoint from --select-seeds)")
  p.add_argument("--episodes", type=positive, default=64, help="episodes per seed of every evaluation")
  p.add_argument("--eval-seconds", type=positive_float, default=None, help="evaluation horizon (default: the task's)")
  p.add_argument("--parallel", type=positive, default=None, help="evaluations at a time (default: one per variant)")
  p.add_argument("--device", default=None)
  return p


def check_args(p: argparse.ArgumentParser, args) -> list[tuple[str, list[str]]]:
  from l2r_warp.cli import repeated, resolve_task

  resolve_task(p, args)
  if not args.variant:
    p.error("give at least one --variant NAME=FLAGS (e.g. --variant default=)")
  variants = []
  for v in args.variant:
    try:
      variants.append(parse_variant(v))
    except ValueError as err:
      p.error(str(err))
  names = [n for n, _ in variants]
  twice = repeated(names)
  if twice:
    p.error(f"--variant names must differ, got {', '.join(twice)} more than once")
  if "best" in names:
    p.error("--variant name 'best' is taken: OUT/best/ holds the chosen scheduler")
  for flag, seeds in (("--select-seeds", args.select_seeds), ("--report-seeds", args.report_seeds)):
    again = repeated(seeds)
    if again:  # evaluate.py would refuse them only after the trainings
      p.error(f"{flag} must be distinct, got {seeds} ({again} given twice)")
  both = sorted(set(args.select_seeds) & set(args.report_seeds))
  if both:
    p.error(f"--select-seeds and --report-seeds must be disjoint (a checkpoint chosen on the seeds it is reported "
            f"on is flattered), both hold {both}")
  if not os.path.isdir(args.primitives) or not any(d.startswith("subtask_") for d in os.listdir(args.primitives)):
    p.error(f"--primitives {args.primitives!r} is not a run directory with subtask_<i>/ primitives")
  if os.path.exists(os.path.join(args.out, "sweep.json")) or any(os.path.exists(os.path.join(args.out, n))
                                                                 for n in names):
    p.error(f"--out {args.out!r} already holds a sweep (or a variant's directory): remove it or choose another")
  # each variant's flags must parse as train/scheduler.py's, before anything trains
  train_parser = _train_parser()
  for name, flags in variants:
    try:
      train_parser.parse_args(["--primitives", args.primitives, *base_train_flags(args), *flags])
    except SystemExit:
      p.error(f"--variant {name}: train/scheduler.py refuses its flags {shlex.join(flags)!r} (its message is above)")
  return variants


def _train_parser():
  import importlib.util

  spec = importlib.util.spec_from_file_location("_train_scheduler", os.path.join(ROOT, "train", "scheduler.py"))
  mod = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(mod)
  return mod.build_parser()


def base_train_flags(args) -> list[str]:
  out = ["--task", args.task, "--num-envs", str(args.num_envs), "--max-iterations", str(args.max_iterations),
         "--save-interval", str(args.save_interval), "--num-steps-per-env", str(args.num_steps_per_env),
         "--seed", str(args.seed)]
  if args.max_seconds is not None:
    out += ["--max-seconds", str(args.max_seconds)]
  if args.device:
    out += ["--device", args.device]
  if args.small:
    out.append("--small")
  return out


def run_all(jobs: list[tuple[list[str], str]], parallel: int) -> list[int]:
  """Runs (argv, log path) jobs, `parallel` at a time; their return codes in order."""
  rcs: list[int | None] = [None] * len(jobs)
  running: dict[int, tuple[subprocess.Popen, object]] = {}
  nxt = 0
  while nxt < len(jobs) or running:
    while nxt < len(jobs) and len(running) < parallel:
      argv, log = jobs[nxt]
      f = open(log, "w")
      running[nxt] = (subprocess.Popen(argv, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT), f)
      nxt += 1
    time.sleep(0.5)
    for i, (proc, f) in list(running.items()):
      if proc.poll() is not None:
        f.close()
        rcs[i] = proc.returncode
        del running[i]
  return rcs


def training_scalars(sched_dir: str) -> dict:
  """Per-iteration scalars of a training's tensorboard log (empty without tensorboard)."""
  try:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
  except ImportError:
    return {}
  ev = EventAccumulator(sched_dir, size_guidance={"scalars": 0})
  ev.Reload()
  tags = set(ev.Tags().get("scalars", []))
  return {k: [round(s.value, 6) for s in ev.Scalars(t)] for k, t in SCALARS.items() if t in tags}


def choose_checkpoint(select: dict) -> int:
  """The iteration with the highest median S on the selection seeds ({"<it>": {"median_S": ...}});
  a tie goes to the later checkpoint."""
  if not select:
    raise ValueError("no checkpoint was evaluated on the selection seeds")
  return max((int(it) for it in select), key=lambda it: (select[str(it)]["median_S"], it))


def beats(result: dict, heuristic: dict) -> tuple[bool, bool]:
  """(higher median S than the heuristic's, higher at every seed), as scripts/compare.py judges."""
  hs = heuristic["per_seed"]
  if set(result["per_seed"]) != set(hs):
    raise ValueError(f"seeds differ: {sorted(result['per_seed'])} against the heuristic's {sorted(hs)}")
  return result["median_S"] > heuristic["median_S"], all(result["per_seed"][k] > hs[k] for k in hs)


def load(path: str) -> dict | None:
  if not os.path.exists(path):
    return None
  with open(path) as f:
    return json.load(f)


def brief(result: dict) -> dict:
  """What the summary keeps of one evaluate.py JSON: its median S, per-seed medians, mean S,
  switches per episode and card."""
  return {"median_S": result["median_S"], "per_seed": {k: v["median_S"] for k, v in result["seeds"].items()},
          "mean_S": result.get("mean_S"), "mean_switches": result["mean_switches"], "device": result.get("device")}


def main(argv=None) -> int:
  p = build_parser()
  args = p.parse_args(argv)
  variants = check_args(p, args)
  from l2r_warp.cli import checkpoint_iterations
  from l2r_warp.evaluation import lead, write_json
  from l2r_warp.runner import compact_checkpoint

  t0 = time.monotonic()
  os.makedirs(args.out, exist_ok=True)
  py = sys.executable
  eval_base = ["--task", args.task, "--episodes", str(args.episodes)]
  if args.device:
    eval_base += ["--device", args.device]
  if args.eval_seconds is not None:
    eval_base += ["--seconds", str(args.eval_seconds)]

  # 1. the trainings, all at once, each over its own copy of the primitives
  jobs = []
  for name, flags in variants:
    vdir = os.path.join(args.out, name)
    os.makedirs(vdir)
    for d in sorted(os.listdir(args.primitives)):
      if d.startswith("subtask_"):
        shutil.copytree(os.path.join(args.primitives, d), os.path.join(vdir, d))
    jobs.append(([py, "train/scheduler.py", "--primitives", vdir, *base_train_flags(args), *flags],
                 os.path.join(vdir, "train.log")))
  print(f"[sweep] training {len(jobs)} schedulers: {', '.join(n for n, _ in variants)}", flush=True)
  train_rc = run_all(jobs, len(jobs))
  summary = {"task": args.task, "primitives": args.primitives, "command": shlex.join([py, *sys.argv]),
             "select_seeds": args.select_seeds, "report_seeds": args.report_seeds, "episodes": args.episodes,
             "variants": {}}

  # 2. every checkpoint of every variant on the selection seeds
  parallel = args.parallel or len(variants)
  jobs, where = [], []
  for (name, flags), rc in zip(variants, train_rc):
    vdir = os.path.join(args.out, name)
    its = checkpoint_iterations(os.path.join(vdir, "scheduler"))
    summary["variants"][name] = {"flags": flags, "train_rc": rc, "iterations": its,
                                 "scalars": training_scalars(os.path.join(vdir, "scheduler"))}
    for it in its:
      out = os.path.join(vdir, f"select_model_{it}.json")
      jobs.append(([py, "scripts/evaluate.py", *eval_base, "--policy", vdir, "--mode", "hierarchy",
                    "--scheduler-checkpoint", str(it), "--seeds", *map(str, args.select_seeds), "--json", out],
                   out[:-5] + ".log"))
      where.append((name, it, out))
  print(f"[sweep] {len(jobs)} checkpoints on the selection seeds {args.select_seeds}", flush=True)
  run_all(jobs, parallel)
  for name, it, out in where:
    r = load(out)
    if r is not None:
      summary["variants"][name].setdefault("select", {})[str(it)] = brief(r)

  # 3. each variant's chosen and last checkpoints, and the heuristic, on the report seeds
  jobs, where = [], []
  report_seeds = [str(s) for s in args.report_seeds]
  for name, v in summary["variants"].items():
    sel = v.get("select", {})
    if not sel:
      continue
    chosen = str(choose_checkpoint(sel))
    v["chosen"] = int(chosen)
    for label, it in (("chosen", chosen), ("last", str(v["iterations"][-1]))):
      if label == "last" and it == chosen:
        continue
      out = os.path.join(args.out, name, f"report_model_{it}.json")
      jobs.append(([py, "scripts/evaluate.py", *eval_base, "--policy", os.path.join(args.out, name), "--mode",
                    "hierarchy", "--scheduler-checkpoint", it, "--seeds", *report_seeds, "--json", out],
                   out[:-5] + ".log"))
      where.append((name, label, out))
  first = os.path.join(args.out, variants[0][0])
  heur = os.path.join(args.out, "report_heuristic.json")
  jobs.append(([py, "scripts/evaluate.py", *eval_base, "--policy", first, "--mode", "heuristic", "--seeds",
                *report_seeds, "--json", heur], heur[:-5] + ".log"))
  print(f"[sweep] {len(jobs)} evaluations on the report seeds {args.report_seeds}", flush=True)
  run_all(jobs, parallel)
  h = load(heur)
  summary["heuristic"] = None if h is None else brief(h)
  for name, label, out in where:
    r = load(out)
    if r is not None:
      summary["variants"][name][f"report_{label}"] = brief(r)
      if label == "chosen" and h is not None:  # the chosen one's lead over the rule, with 95% intervals
        summary["variants"][name]["chosen_minus_heuristic"] = lead(r, h)
  for v in summary["variants"].values():
    if "report_chosen" in v and "report_last" not in v and "chosen" in v:
      v["report_last"] = v["report_chosen"]  # the last checkpoint was the chosen one
    if v.get("report_chosen") is not None and h is not None:
      v["beats_heuristic"], v["beats_heuristic_every_seed"] = beats(v["report_chosen"], summary["heuristic"])

  # 4. the overall best by the selection seeds, compact, ready to sit beside the primitives
  ranked = [(v["select"][str(v["chosen"])]["median_S"], n) for n, v in summary["variants"].items() if "chosen" in v]
  if ranked:
    _, best = max(ranked, key=lambda t: t[0])  # a tie: the variant given first
    v = summary["variants"][best]
    src_dir = os.path.join(args.out, best, "scheduler")
    dst_dir = os.path.join(args.out, "best", "scheduler")
    compact_checkpoint(os.path.join(src_dir, f"model_{v['chosen']}.pt"), os.path.join(dst_dir, f"model_{v['chosen']}.pt"),
                       copy_compact=True)
    for extra in ("run.json", "warm_start.json"):
      if os.path.exists(os.path.join(src_dir, extra)):
        shutil.copyfile(os.path.join(src_dir, extra), os.path.join(dst_dir, extra))
    summary["best"] = {"variant": best, "iteration": v["chosen"]}
  summary["wall_clock_s"] = round(time.monotonic() - t0, 1)
  write_json(summary, os.path.join(args.out, "sweep.json"))
  md = markdown(summary)
  tmp = os.path.join(args.out, f"sweep.md.tmp-{os.getpid()}")
  with open(tmp, "w") as f:
    f.write(md)
  os.replace(tmp, os.path.join(args.out, "sweep.md"))
  print(md, flush=True)
  failed = [n for n, v in summary["variants"].items() if v["train_rc"] != 0 or "report_chosen" not in v]
  if failed or h is None:
    print(f"[sweep] incomplete: {', '.join(failed) or 'the heuristic'} (see the logs under {args.out})", flush=True)
    return 1
  return 0


def markdown(s: dict) -> str:
  from l2r_warp.evaluation import format_lead

  def fmt(r):
    if r is None:
      return "-"
    mean = "" if r.get("mean_S") is None else f"; mean {r['mean_S']:.4f}"
    return f"{r['median_S']:.4f} ({', '.join(f'{x:.4f}' for x in r['per_seed'].values())}){mean}"

  lines = [f"Scheduler sweep on {s['task']} over {s['primitives']}: checkpoints chosen on seeds {s['select_seeds']}, "
           f"reported on seeds {s['report_seeds']} ({s['episodes']} episodes a seed; median S (per seed); mean S over every episode).", "",
           "| variant | flags | selection median S by iteration | chosen | chosen, report seeds | last, report seeds "
           "| beats the heuristic (every seed) |", "|---|---|---|---:|---|---|---|"]
  for name, v in s["variants"].items():
    sel = ", ".join(f"{it}: {r['median_S']:.4f}" for it, r in v.get("select", {}).items())
    beats = "-" if "beats_heuristic" not in v else f"{v['beats_heuristic']} ({v['beats_heuristic_every_seed']})"
    lines.append(f"| {name} | `{shlex.join(v['flags'])}` | {sel or '-'} | {v.get('chosen', '-')} | "
                 f"{fmt(v.get('report_chosen'))} | {fmt(v.get('report_last'))} | {beats} |")
  lines += ["", f"Heuristic, report seeds: {fmt(s.get('heuristic'))}."]
  for name, v in s["variants"].items():
    d = v.get("chosen_minus_heuristic")
    if d:
      lines.append(f"{name}, chosen minus heuristic, {format_lead(d)}.")
  if s.get("best"):
    lines.append(f"Best by the selection seeds: {s['best']['variant']} at iteration {s['best']['iteration']} "
                 f"(compact in best/scheduler/).")
  return "\n".join(lines) + "\n"


if __name__ == "__main__":
  sys.exit(main())

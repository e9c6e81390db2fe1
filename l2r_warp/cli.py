"""Shared command-line flags of the train/ and scripts/ entry points, and their validation
(bad input: a clear message and exit code 2, via argparse)."""

from __future__ import annotations

import argparse
import glob
import os
import re


def checkpoint_iterations(run_dir: str) -> list[int]:
  """The <it> of every model_<it>.pt in the run directory, ascending."""
  found = (re.match(r"model_(\d+)\.pt$", os.path.basename(p)) for p in glob.glob(os.path.join(run_dir, "model_*.pt")))
  return sorted(int(m.group(1)) for m in found if m)


def latest_checkpoint(run_dir: str) -> str | None:
  """The run directory's model_<it>.pt with the highest <it> (None if it has none): the checkpoint
  that evaluation, export, the scheduler and --resume load."""
  its = checkpoint_iterations(run_dir)
  return os.path.join(run_dir, f"model_{its[-1]}.pt") if its else None


def refuse_earlier_checkpoints(p: argparse.ArgumentParser, dirs) -> None:
  """parser.error if one of `dirs`, where a new training (not --resume) is about to write, already
  holds an earlier training's checkpoints: the highest model_<it>.pt is the one everything loads,
  and an earlier run's model_100.pt would win over the new run's model_50.pt."""
  for d in dirs:
    last = latest_checkpoint(d)
    if last is not None:
      p.error(f"{d} already holds {os.path.basename(last)} of an earlier training; a new training there would leave "
              "that the latest checkpoint, which evaluation, export and the scheduler load. Pass --resume to continue "
              "it, another --run-name, or remove the directory")


def _int_at_least(v: str, lo: int, what: str) -> int:
  try:
    iv = int(v)
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be {what}, got {v!r}") from None
  if iv < lo:
    raise argparse.ArgumentTypeError(f"must be {what}, got {v}")
  return iv


def positive(v: str) -> int:
  return _int_at_least(v, 1, "a positive integer")


def non_negative_int(v: str) -> int:
  return _int_at_least(v, 0, "an integer >= 0")


def positive_float(v: str) -> float:
  try:
    fv = float(v)
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be a positive number, got {v!r}") from None
  if not fv > 0 or fv == float("inf"):
    raise argparse.ArgumentTypeError(f"must be a positive finite number, got {v}")
  return fv


# rsl-rl PPO's learning-rate schedules: "adaptive" (the step follows a KL target) or "fixed"
LR_SCHEDULES = ("adaptive", "fixed")


def unit_float(v: str) -> float:
  """A probability: a number in [0, 1]."""
  try:
    fv = float(v)
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be a number in [0, 1], got {v!r}") from None
  if not 0 <= fv <= 1:
    raise argparse.ArgumentTypeError(f"must be a number in [0, 1], got {v}")
  return fv


def non_negative_float(v: str) -> float:
  try:
    fv = float(v)
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be a number >= 0, got {v!r}") from None
  if not 0 <= fv < float("inf"):
    raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {v}")
  return fv


def add_common(p: argparse.ArgumentParser, num_envs: int = 4096, max_iterations: int = 500,
               iterations_help: str | None = None):
  """The flags every training takes. `iterations_help`: --max-iterations also takes 0, which the
  caller gives a meaning to (train/primitive.py: the warm start alone), described by this text."""
  p.add_argument("--task", default=None, help="task id, or a task file PATH.py[:NAME] (default: the registry's "
                 "default task)")
  p.add_argument("--num-envs", type=positive, default=num_envs)
  p.add_argument("--device", default=None, help="default: cuda:0 when available, else cpu")
  p.add_argument("--max-iterations", type=positive if iterations_help is None else non_negative_int,
                 default=max_iterations, help=iterations_help)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--log-dir", default="runs")
  p.add_argument("--run-name", default=None, help="default: a timestamp")
  p.add_argument("--num-steps-per-env", type=positive, default=24)
  p.add_argument("--save-interval", type=positive, default=50)
  p.add_argument("--max-seconds", type=positive_float, default=None,
                 help="stop a training after the first iteration that ends this many seconds after it began "
                      "(a final checkpoint and the export as usual; the eps-greedy schedule still spans "
                      "--max-iterations)")


def repeated(items) -> list:
  """The items that occur more than once, sorted (for 'given twice' messages)."""
  items = list(items)
  return sorted({x for x in items if items.count(x) > 1})


def require_checkpoints(p: argparse.ArgumentParser, dirs, where: str) -> None:
  """parser.error unless each of `dirs`, which --resume continues, holds a model_<it>.pt: before
  any env is built. `where` says how the flags made the directory."""
  for d in dirs:
    if latest_checkpoint(d) is None:
      p.error(f"--resume: no model_*.pt checkpoint in {d} ({where}); leave --resume out to start a new run")


def resolve_task(p: argparse.ArgumentParser, args):
  """Validates --task and --device; returns the TaskSpec."""
  from tasks import DEFAULT_TASK, get_task

  ref = args.task or DEFAULT_TASK
  try:
    task = get_task(ref)
  except ValueError as err:
    p.error(str(err))
  check_device(p, getattr(args, "device", None))  # a CLI without --device (render) has none to check
  args.task = ref  # as given: subprocesses (--gpus) resolve it again
  return task


def check_device(p: argparse.ArgumentParser, device: str | None) -> None:
  """parser.error unless --device is None (the default), cpu, or cuda[:N] of a device this machine has."""
  if device is None or device == "cpu":
    return
  m = re.fullmatch(r"cuda(?::([0-9]+))?", device)
  if not m:
    p.error(f"--device must be cpu or cuda[:N], got {device!r}")
  check_cuda_index(p, f"--device {device}", int(m[1] or 0),
                   "; pass --device cpu (or leave --device out: cuda:0 when there is one, else cpu)")


def check_cuda_index(p: argparse.ArgumentParser, what: str, index: int, hint: str = "") -> None:
  """parser.error unless CUDA device `index` exists here, as torch counts them (the learner's
  tensors live there, so a CPU-only torch on a GPU machine cannot train on it either). Without it
  Warp fails deep in the first launch with 'Invalid device identifier'."""
  import torch

  if index < 0:
    p.error(f"{what}: a CUDA device index must be >= 0")
  n = torch.cuda.device_count() if torch.cuda.is_available() else 0
  if n == 0:
    p.error(f"{what}: this machine has no CUDA device that torch {torch.__version__} can use{hint}")
  if index >= n:
    p.error(f"{what}: this machine has {n} CUDA device{'s' if n > 1 else ''}, cuda:0 to cuda:{n - 1}")


def parse_copies(entries, n_subtasks: int, task_id: str, what: str = "--copy") -> dict[int, int]:
  """Sub-task copies given as "DST=SRC" (train/pipeline.py --copy, reproduce.sh PRIM_COPY):
  sub-task DST is not trained, SRC's trained primitive stands in for it. Returns {DST: SRC};
  raises ValueError naming the bad entry: not DST=SRC, a copy onto itself, a destination named
  twice, a copy of a copy, an index outside the task's sub-tasks."""
  import re

  copies: dict[int, int] = {}
  for e in entries:
    m = re.fullmatch(r"([0-9]+)=([0-9]+)", e)
    if not m:
      raise ValueError(f"{what} entries must be DST=SRC sub-task indices, got '{e}'")
    dst, src = int(m[1]), int(m[2])
    if dst == src:
      raise ValueError(f"{what} '{e}' copies sub-task {dst} onto itself")
    if dst in copies:
      raise ValueError(f"{what} names sub-task {dst} twice as a destination")
    copies[dst] = src
  for src in copies.values():
    if src in copies:
      raise ValueError(f"{what}: sub-task {src} is copied from, so it cannot be a copy itself")
  for dst, src in copies.items():
    for j in (dst, src):
      if j >= n_subtasks:
        raise ValueError(f"{what}: {task_id} has sub-tasks 0..{n_subtasks - 1}, so '{j}' is none of them")
  return copies


def copy_primitive(run_dir: str, dst: int, src: int, note: str) -> str:
  """Puts a copy of <run_dir>/subtask_SRC/ in place of subtask_DST/ (replaced if there) and marks
  its run.json `copied_from: note`. The copy is filled beside it and renamed into place
  (export._atomic_dir), so an interrupted copy leaves no half-written sub-task. Returns the
  destination."""
  import json
  import shutil

  from l2r_warp.export import _atomic_dir

  src_dir, dst_dir = (os.path.join(run_dir, f"subtask_{i}") for i in (src, dst))
  if not os.path.isdir(src_dir):
    raise FileNotFoundError(f"sub-task {src} cannot be copied to {dst}: {src_dir} does not exist")
  run = None
  if os.path.exists(os.path.join(src_dir, "run.json")):
    with open(os.path.join(src_dir, "run.json")) as f:
      run = {**json.load(f), "copied_from": note}
  with _atomic_dir(dst_dir, run, "run.json", prefix=f".subtask_{dst}-") as tmp:
    shutil.copytree(src_dir, tmp, dirs_exist_ok=True)
  return dst_dir

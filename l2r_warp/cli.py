"""Shared command-line flags of the train/ and scripts/ entry points, and their validation
(bad input: a clear message and exit code 2, via argparse)."""

from __future__ import annotations

import argparse


def positive(v: str) -> int:
  try:
    iv = int(v)
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be a positive integer, got {v!r}") from None
  if iv < 1:
    raise argparse.ArgumentTypeError(f"must be a positive integer, got {v}")
  return iv


def positive_float(v: str) -> float:
  try:
    fv = float(v)
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be a positive number, got {v!r}") from None
  if not fv > 0 or fv == float("inf"):
    raise argparse.ArgumentTypeError(f"must be a positive finite number, got {v}")
  return fv


def non_negative_float(v: str) -> float:
  try:
    fv = float(v)
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be a number >= 0, got {v!r}") from None
  if not 0 <= fv < float("inf"):
    raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {v}")
  return fv


def add_common(p: argparse.ArgumentParser, num_envs: int = 4096, max_iterations: int = 500):
  p.add_argument("--task", default=None, help="task id, or a task file PATH.py[:NAME] (default: the registry's "
                 "default task)")
  p.add_argument("--num-envs", type=positive, default=num_envs)
  p.add_argument("--device", default=None, help="default: cuda:0 when available, else cpu")
  p.add_argument("--max-iterations", type=positive, default=max_iterations)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--log-dir", default="runs")
  p.add_argument("--run-name", default=None, help="default: a timestamp")
  p.add_argument("--num-steps-per-env", type=positive, default=24)
  p.add_argument("--save-interval", type=positive, default=50)
  p.add_argument("--max-seconds", type=positive_float, default=None,
                 help="stop a training after the first iteration that ends this many seconds after it began "
                      "(a final checkpoint and the export as usual; the eps-greedy schedule still spans "
                      "--max-iterations)")


def resolve_task(p: argparse.ArgumentParser, args):
  """Validates --task and --device; returns the TaskSpec."""
  from tasks import DEFAULT_TASK, get_task

  ref = args.task or DEFAULT_TASK
  try:
    task = get_task(ref)
  except ValueError as err:
    p.error(str(err))
  device = getattr(args, "device", None)  # a CLI without --device (render) has none to check
  if device is not None and not (device == "cpu" or device.startswith("cuda")):
    p.error(f"--device must be cpu or cuda[:N], got {device!r}")
  args.task = ref  # as given: subprocesses (--gpus) resolve it again
  return task

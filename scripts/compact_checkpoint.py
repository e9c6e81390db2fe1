#!/usr/bin/env python3
"""Copy a run directory's latest checkpoints as compact ones (no optimizer state, float16
weight matrices: ~13 MB for a Tab. 5 primitive instead of ~80 MB), with their run.json,
design.jsonl and warm_start.json (a warm start's fit), so a run can be carried off a GPU machine
that may be taken back and continued elsewhere.

  python scripts/compact_checkpoint.py runs/car-leg-stairs/RUN carry/car-leg-stairs/RUN

Every directory under RUN holding model_<it>.pt (subtask_<i>/, scheduler/) gets its latest
checkpoint written to the same place under OUT. OUT is then a run directory like RUN:
train/scheduler.py --primitives OUT, scripts/evaluate.py --policy OUT, scripts/export_onnx.py
--run OUT, and train/primitive.py --resume (fresh optimizers) all take it. A latest checkpoint
that is compact already (a sub-task kept from an earlier carried run) is copied as it is.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def compact_run(run: str, out: str) -> list[str]:
  from l2r_warp.runner import compact_checkpoint, latest_checkpoint

  if os.path.abspath(run) == os.path.abspath(out):
    raise ValueError(f"OUT must differ from RUN ({run!r}): the compact copies would replace the originals")
  written = []
  for d, _, _ in sorted(os.walk(run)):
    ckpt = latest_checkpoint(d)
    if ckpt is None:
      continue
    dst_dir = os.path.join(out, os.path.relpath(d, run))
    written.append(compact_checkpoint(ckpt, os.path.join(dst_dir, os.path.basename(ckpt)), copy_compact=True))
    for extra in ("run.json", "design.jsonl", "warm_start.json"):
      if os.path.exists(os.path.join(d, extra)):
        shutil.copyfile(os.path.join(d, extra), os.path.join(dst_dir, extra))
  return written


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("run", help="run directory (holds subtask_<i>/ and scheduler/ with model_<it>.pt)")
  p.add_argument("out", help="where the compact run directory goes")
  args = p.parse_args(argv)
  if not os.path.isdir(args.run):
    p.error(f"RUN {args.run!r} is not a directory")
  try:
    written = compact_run(args.run, args.out)
  except ValueError as e:
    p.error(str(e))
  if not written:
    p.error(f"RUN {args.run!r} holds no model_<it>.pt checkpoint")
  for w in written:
    print(f"{w}: {os.path.getsize(w) / 2**20:.1f} MiB")
  return 0


if __name__ == "__main__":
  sys.exit(main())

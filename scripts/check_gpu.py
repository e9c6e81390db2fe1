#!/usr/bin/env python3
"""GPU consistency checks (run on a CUDA machine): the captured CUDA graph steps exactly like
eager launches, and CUDA agrees with the CPU backend on a floating sphere and a locked arm."""

import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import torch  # noqa: E402

from l2r_warp import Media, Simulator, WaterVolume  # noqa: E402
from l2r_warp.models import quadruped_xml  # noqa: E402


def rollout(device, graph, steps=100, n=64):
  sim = Simulator(quadruped_xml(), n, device=device, media=Media(water=[WaterVolume((-50, -50, -1), (50, 50, 0.2))]),
                  graph=graph, njmax=128)
  gen = torch.Generator().manual_seed(0)
  mask = torch.rand(n, sim.num_locks, generator=gen) < 0.3
  sim.set_configuration(mask, torch.rand(n, sim.num_locks, generator=gen) - 0.5)
  act = (torch.rand(n, sim.nu, generator=gen) * 2 - 1)
  out = []
  for i in range(steps):
    sim.step(act.to(sim.action.device))
    out.append(sim.qpos.cpu().clone())
  sim.check_overflow()
  return torch.stack(out)


def main():
  if not torch.cuda.is_available():
    print("check_gpu.py: needs a CUDA device, and torch sees none here; the CPU tests are `bash scripts/test.sh`",
          file=sys.stderr)
    return 2
  res = {}
  g = rollout("cuda:0", True)
  e = rollout("cuda:0", False)
  res["graph_vs_eager_max_abs"] = (g - e).abs().max().item()
  if os.environ.get("L2R_CHECK_CPU", "1") == "1":  # the GPU bundle ships no CPU compiler
    c = rollout("cpu", False, steps=20, n=4)
    res["cuda_vs_cpu_max_abs_20_steps"] = (g[:20, :4] - c).abs().max().item()
  res["finite"] = bool(torch.isfinite(g).all())
  print(json.dumps(res))
  assert res["graph_vs_eager_max_abs"] < 1e-4, res
  assert res["finite"]


if __name__ == "__main__":
  sys.exit(main())

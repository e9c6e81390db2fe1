#!/usr/bin/env python3
"""Fill a Warp kernel cache with CUDA binaries for one GPU architecture on a machine without a
GPU (Warp's NVRTC compiles without a driver): runs a Python script of this repository on the CPU
and compiles, for --arch, every Warp module variant the script launches, as a CUDA launch would
ask for it (block_dim 256 unless the launch names one). A GPU machine of that architecture whose
WARP_CACHE_PATH holds the result loads those modules instead of compiling them: the ~2 minutes of
MJWarp's first CUDA step, each time a fresh machine starts.

  python scripts/precompile_cuda.py --arch 90 --cache /tmp/cuda_cache -- \\
      train/primitive.py --task car-leg-stairs --subtask 1 --device cpu --num-envs 2 --max-iterations 1 --small
  tar -cJf wcache.tar.xz -C /tmp/cuda_cache .   # on the GPU: tar -xJf wcache.tar.xz -C $WARP_CACHE_PATH

Run it once per entry point whose kernels the GPU run needs (the primitives, the scheduler, the
evaluation); modules already in --cache are skipped. A module that fails to compile here (MJWarp's
libmathdx tile kernels need the GPU's LTO step) or that the CPU path never launches
(a CUDA-only code path, such as a graph's conditional loop) is not covered and still compiles on
the GPU. The versions of warp-lang and mujoco-warp must be the GPU machine's.
"""

from __future__ import annotations

import argparse
import os
import runpy
import sys
import threading
import time

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def install_hook(arch: int, out_dir: str) -> dict:
  """Patch Warp so that every module variant loaded on the CPU is also compiled for sm_<arch>
  into out_dir/<module id>/. Returns counters {'compiled', 'cached', 'failed' (module ids and why),
  'seconds'}; a module that fails to compile for the GPU is reported, not fatal (the GPU compiles it)."""
  import warp as wp
  from warp._src import context as ctx

  stats = {"compiled": 0, "cached": 0, "failed": [], "seconds": 0.0}
  state = threading.local()
  done: set = set()
  resolve, load = ctx._resolve_launch_block_dim, ctx.Module.load

  def resolve_hook(device, block_dim):
    forced = getattr(state, "tiled_block_dim", None)
    if forced is not None:  # inside launch_tiled, which resolves its block_dim (to 1 on the CPU) before launch()
      state.cuda_block_dim = forced
    elif not isinstance(block_dim, ctx._ResolvedBlockDim):  # what a CUDA launch would use (Warp's default: 256)
      state.cuda_block_dim = int(block_dim) if block_dim is not None and int(block_dim) > 0 else 256
    return resolve(device, block_dim)

  launch_tiled = wp.launch_tiled

  def launch_tiled_hook(*args, **kwargs):
    state.tiled_block_dim = int(kwargs["block_dim"]) if kwargs.get("block_dim") else None
    try:
      return launch_tiled(*args, **kwargs)
    finally:
      state.tiled_block_dim = None

  def load_hook(self, device, block_dim=None, *args, **kwargs):
    exe = load(self, device, block_dim, *args, **kwargs)
    bd = getattr(state, "cuda_block_dim", None) or self.options["block_dim"]
    state.cuda_block_dim = None
    ident = self.get_module_identifier(bd)
    if ident not in done:
      done.add(ident)
      t0 = time.monotonic()
      try:
        built = self._compile(None, os.path.join(out_dir, ident), output_arch=arch, use_ptx=False,
                              options=self.resolve_options(wp.config, block_dim=bd))
        stats["compiled" if built else "cached"] += 1
      except Exception as err:  # e.g. libmathdx's LTO tile kernels: left to the GPU to compile
        stats["failed"].append(f"{ident} ({str(err).strip().splitlines()[-1][:120]})")
      stats["seconds"] += time.monotonic() - t0
    return exe

  ctx._resolve_launch_block_dim = resolve_hook
  wp.launch_tiled = ctx.launch_tiled = launch_tiled_hook
  ctx.Module.load = load_hook
  return stats


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--arch", type=int, required=True, help="CUDA compute capability x 10, e.g. 90 (H100, H200)")
  p.add_argument("--cache", required=True, help="kernel cache directory to fill: the GPU machine's WARP_CACHE_PATH "
                 "(the binaries go to its <warp version>/ subdirectory, where Warp looks)")
  p.add_argument("script", help="a Python script (path) run on the CPU, e.g. train/primitive.py")
  p.add_argument("args", nargs=argparse.REMAINDER, help="its arguments (include --device cpu)")
  a = p.parse_args(argv)
  if a.arch < 50 or a.arch > 150:
    p.error(f"--arch {a.arch}: give the compute capability times 10, e.g. 80, 86, 89, 90 or 100")
  if not os.path.isfile(a.script):
    p.error(f"script {a.script!r} is not a file")
  args = a.args[1:] if a.args[:1] == ["--"] else a.args
  import warp as wp

  # Warp reads a WARP_CACHE_PATH through a subdirectory named for its version
  out = os.path.join(os.path.abspath(a.cache), wp.config.version)
  os.makedirs(out, exist_ok=True)
  stats = install_hook(a.arch, out)
  sys.argv = [a.script, *args]
  sys.path.insert(0, os.path.dirname(os.path.abspath(a.script)))
  sys.path.insert(0, os.path.abspath(ROOT))
  code = 0
  try:
    runpy.run_path(a.script, run_name="__main__")
  except SystemExit as e:
    code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
  for f in stats["failed"]:
    print(f"[precompile_cuda] not compiled for sm_{a.arch}: {f}")
  print(f"[precompile_cuda] sm_{a.arch}: {stats['compiled']} modules compiled, {stats['cached']} already in "
        f"{out}, {len(stats['failed'])} failed ({stats['seconds']:.0f} s of NVRTC); the script exited with {code}")
  return code


if __name__ == "__main__":
  sys.exit(main())

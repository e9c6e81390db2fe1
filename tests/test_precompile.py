"""scripts/precompile_cuda.py fills a Warp kernel cache with CUDA binaries on a machine without a
GPU: every module variant a CPU run launches is compiled for the named architecture, under the
module identity a CUDA launch computes (block_dim 256 by default, or the launch's own), which is
where a GPU machine's Warp looks before it compiles (launch_tiled's block_dim included, which
the CPU itself runs as 1)."""

import os
import subprocess
import sys

ROOT = os.path.join(os.path.dirname(__file__), "..")
SCRIPT = os.path.join(ROOT, "scripts", "precompile_cuda.py")

TOY = '''
import sys
import warp as wp
wp.config.quiet = True

@wp.kernel
def double(a: wp.array(dtype=float)):
  i = wp.tid()
  a[i] = a[i] * 2.0

@wp.kernel
def bump(a: wp.array(dtype=float)):
  i, lane = wp.tid()
  if lane == 0:
    a[i] = a[i] + 1.0

a = wp.ones(8, dtype=float, device="cpu")
wp.launch(double, dim=8, inputs=[a], device="cpu")  # CUDA: block_dim 256
wp.launch_tiled(bump, dim=[8], inputs=[a], device="cpu", block_dim=64)  # CUDA: 64 (the CPU runs it with 1)
assert a.numpy()[0] == 3.0
if len(sys.argv) > 1:  # print the identities a CUDA load would look up
  m = double.module
  print("IDS", m.get_module_identifier(256), m.get_module_identifier(64))
'''


def test_precompile_cuda_writes_the_ids_a_cuda_launch_looks_up(tmp_path):
  toy = tmp_path / "toy.py"
  toy.write_text(TOY)
  env = dict(os.environ, WARP_CACHE_PATH=str(tmp_path / "cpu_cache"))
  res = subprocess.run([sys.executable, SCRIPT, "--arch", "90", "--cache", str(tmp_path / "cuda"), str(toy)],
                       capture_output=True, text=True, env=env, timeout=600)
  assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
  assert "sm_90: 2 modules compiled, 0 already in" in res.stdout and "0 failed" in res.stdout, res.stdout
  ids = subprocess.run([sys.executable, str(toy), "ids"], capture_output=True, text=True, env=env, timeout=600)
  want = ids.stdout.split("IDS", 1)[1].split()
  # where Warp itself looks when the GPU machine's WARP_CACHE_PATH is --cache
  look = subprocess.run([sys.executable, "-c", "import warp as wp; wp.init(); print('DIR', wp.config.kernel_cache_dir)"],
                        capture_output=True, text=True, env=dict(os.environ, WARP_CACHE_PATH=str(tmp_path / "cuda")),
                        timeout=600)
  cache = look.stdout.split("DIR", 1)[1].strip()
  assert os.path.realpath(cache) != os.path.realpath(tmp_path / "cuda")  # Warp adds its version, which a flat cache misses
  assert sorted(os.listdir(cache)) == sorted(want)
  for ident in want:
    assert os.path.isfile(os.path.join(cache, ident, f"{ident}.sm90.cubin"))
    assert os.path.isfile(os.path.join(cache, ident, f"{ident}.meta"))
  again = subprocess.run([sys.executable, SCRIPT, "--arch", "90", "--cache", str(tmp_path / "cuda"), str(toy)],
                         capture_output=True, text=True, env=env, timeout=600)
  assert "sm_90: 0 modules compiled, 2 already in" in again.stdout, again.stdout


def test_precompile_cuda_rejects_bad_input(tmp_path):
  for args, msg in [(["--arch", "9", "--cache", str(tmp_path), SCRIPT], "--arch 9: give the compute capability times 10"),
                    (["--arch", "90", "--cache", str(tmp_path), "nope.py"], "script 'nope.py' is not a file")]:
    res = subprocess.run([sys.executable, SCRIPT, *args], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and msg in res.stderr, res.stderr

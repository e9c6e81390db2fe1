"""Data-parallel training with torchrun: two CPU processes (gloo) each simulate half the
worlds with their own seeds; after the updates both ranks hold identical parameters (rsl-rl
all-reduces the control tail's gradients, MultiTailPPO the design tails')."""

import os
import socket
import subprocess
import sys

ROOT = os.path.join(os.path.dirname(__file__), "..")


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def test_two_gloo_ranks_hold_identical_parameters(tmp_path):
  cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-addr", "127.0.0.1",
         "--master-port", str(_free_port()), os.path.join(ROOT, "train", "primitive.py"), "--task", "car-leg-narrow",
         "--num-envs", "8", "--max-iterations", "2", "--device", "cpu", "--small", "--log-dir", str(tmp_path),
         "--run-name", "d"]
  res = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=ROOT), timeout=900)
  out = res.stdout + res.stderr
  assert res.returncode == 0, out[-3000:]
  assert "rank 0: parameters identical on 2 ranks" in out and "rank 1: parameters identical on 2 ranks" in out
  # logs and checkpoints on rank 0 only: one checkpoint, one export
  run = tmp_path / "car-leg-narrow" / "d" / "subtask_0"
  assert (run / "model_1.pt").exists() and (run / "onnx" / "control.onnx").exists()

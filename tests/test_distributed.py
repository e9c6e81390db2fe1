"""Data-parallel training with torchrun: two CPU processes (gloo) each simulate half the
worlds with their own seeds; after the updates both ranks hold identical parameters (rsl-rl
all-reduces the control tail's and the scheduler's gradients, MultiTailPPO the design tails')."""

import os
import socket
import subprocess
import sys

ROOT = os.path.join(os.path.dirname(__file__), "..")


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def _torchrun(script: str, *args: str) -> str:
  cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-addr", "127.0.0.1",
         "--master-port", str(_free_port()), os.path.join(ROOT, "train", script), *args]
  res = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=ROOT), timeout=900)
  out = res.stdout + res.stderr
  assert res.returncode == 0, out[-3000:]
  return out


def test_two_gloo_ranks_hold_identical_parameters(tmp_path):
  common = ["--task", "car-leg-narrow", "--num-envs", "8", "--max-iterations", "2", "--device", "cpu", "--small"]
  out = _torchrun("primitive.py", *common, "--all-subtasks", "--num-steps-per-env", "4", "--log-dir", str(tmp_path),
                  "--run-name", "d")
  assert out.count("[primitive] rank 0: parameters identical on 2 ranks") == 2, out[-3000:]  # one per sub-task
  assert out.count("[primitive] rank 1: parameters identical on 2 ranks") == 2, out[-3000:]
  # logs and checkpoints on rank 0 only: one checkpoint, one export per sub-task
  run = tmp_path / "car-leg-narrow" / "d"
  for sub in (0, 1):
    assert (run / f"subtask_{sub}" / "model_1.pt").exists() and (run / f"subtask_{sub}" / "onnx" / "control.onnx").exists()
  assert out.count("[primitive] car-leg-narrow sub-task") == 2  # rank 0's summary only
  # the whole pipeline under torchrun, with sub-task 1 a copy of sub-task 0 (--copy): rank 0
  # copies it once, and both ranks then train the scheduler over the two primitives
  # the scheduler's default start is the heuristic's warm start (each rank fits its own worlds'
  # decisions; learn() then broadcasts rank 0's parameters)
  out = _torchrun("pipeline.py", *common, "--copy", "1=0", "--interval", "3", "--num-steps-per-env", "2",
                  "--scheduler-init-decisions", "2",
                  "--log-dir", str(tmp_path), "--run-name", "p")
  run = tmp_path / "car-leg-narrow" / "p"
  assert out.count("[primitive] car-leg-narrow sub-task") == 1 and out.count("a copy of sub-task 0 (--copy)") == 1, out[-3000:]
  assert (run / "subtask_1" / "model_1.pt").read_bytes() == (run / "subtask_0" / "model_1.pt").read_bytes()
  assert "[scheduler] rank 0: parameters identical on 2 ranks" in out and "[scheduler] rank 1: parameters identical" in out
  assert (run / "scheduler" / "model_1.pt").exists() and (run / "scheduler" / "warm_start.json").exists()
  assert out.count("[scheduler] warm start from the heuristic") == 2, out[-3000:]  # one per rank
  assert out.count("[scheduler] car-leg-narrow:") == 1

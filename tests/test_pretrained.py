"""The checkpoints under pretrained/ (RESULTS.md, session 22) load with the repository's own tools
and behave as their README says: each primitive is its sub-task's expert configuration, and the
hierarchy keeps the walker in the tunnel and walks."""

import os

import torch

from l2r_warp.evaluation import evaluate
from l2r_warp.runner import latest_checkpoint
from tasks import get_task

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "pretrained", "fly-walk-mount")


def test_pretrained_fly_walk_mount_primitives_are_the_expert_configurations():
  task = get_task("fly-walk-mount")
  names = task.robot.lockable
  for k, st in enumerate(task.subtasks):
    ckpt = torch.load(latest_checkpoint(os.path.join(ROOT, f"subtask_{k}")), map_location="cpu", weights_only=False)
    fixed = ckpt["fixed_design"]
    locked = [n for n, m in zip(names, fixed["mask"]) if m > 0.5]
    assert sorted(locked) == sorted(st.expert.locks), f"sub-task {k} ({st.name})"
    for n, a in zip(names, fixed["angles"]):
      if n in st.expert.locks:
        assert abs(a - st.expert.locks[n]) < 1e-6, (k, n, a)
  sched = torch.load(latest_checkpoint(os.path.join(ROOT, "scheduler")), map_location="cpu", weights_only=False)
  assert sched["compact"] and "optimizer_state_dict" not in sched


def test_pretrained_fly_walk_mount_hierarchy_walks_the_tunnel():
  # 3 s from the map's start (x 0, in the tunnel): the scheduler keeps the walker (index 0) and
  # the walker runs. It measured x 11.0 m (S 0.0449 of the 245-m map) at 3 s on the CPU; the
  # scripted trot it was cloned from does 2.0 m/s from rest, ~6 m by then, so x > 7.35 m (S > 0.03)
  # needs what PPO added. A policy that stands or falls stays near x 0, and a switch to the drone
  # under the 1.4-m roof crashes.
  r = evaluate("fly-walk-mount", ROOT, mode="hierarchy", episodes=2, seeds=[0], device="cpu", seconds=3.0)
  print(r["seeds"]["0"])
  assert r["horizon_s"] == 3.0
  assert r["seeds"]["0"]["switches"] == [0, 0]
  assert min(r["seeds"]["0"]["S"]) > 0.03, r["seeds"]["0"]["S"]

"""The checkpoints under pretrained/ (RESULTS.md, session 22) load with the repository's own tools
and behave as their README says: each primitive is its sub-task's expert configuration, the
hierarchy keeps the walker in the tunnel and walks, and its ONNX export matches torch."""

import os

import numpy as np
import torch

from l2r_warp.export import ControlHead, export_hierarchy
from l2r_warp.onnx_runner import OnnxHierarchy
from l2r_warp.runner import WEIGHTS_ONLY, SchedulerRunner, checkpoint_infos, latest_checkpoint
from l2r_warp.scheduler import make_scheduler_env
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


def test_pretrained_fly_walk_mount_hierarchy_walks_the_tunnel_and_exports(tmp_path):
  """3 s (3 decisions) from the map's start (x 0, in the tunnel): the scheduler keeps the walker
  (configuration 0) and the walker runs. It measured x 11.0 m at 3 s on the CPU (S 0.0449 with
  scripts/evaluate.py); the scripted trot it was cloned from does 2.0 m/s from rest, at most 6 m
  by then, so x > 7.35 m (S > 0.03 of the 245-m map) needs what PPO added. A policy that stands
  or falls stays near x 0; a switch to the drone under the 1.4-m roof crashes. Then the
  hierarchy's ONNX export (the Tab. 5 networks) gives torch's choice and each control tail's
  action where the rollout ended."""
  ckpt = latest_checkpoint(os.path.join(ROOT, "scheduler"))
  senv = make_scheduler_env("fly-walk-mount", ROOT, 2, device="cpu")
  runner = SchedulerRunner(senv, checkpoint_infos(ckpt)["train_cfg"], log_dir=None, device="cpu")
  runner.load(ckpt, load_cfg=WEIGHTS_ONLY)
  policy = runner.get_inference_policy(device="cpu")
  obs, _ = senv.reset_seeded([0], 2)
  e = senv.env
  with torch.inference_mode():
    for _ in range(3):
      obs, _, dones, _ = senv.step(policy(obs))
      assert not dones.any()
  x = (e.sim.qpos[:, 0] - e.x_map_start).clone()
  assert senv.switches.tolist() == [0, 0] and senv.current.tolist() == [0, 0]
  assert bool((x > 0.03 * e.L_map).all()), x

  export_hierarchy(senv, policy, str(tmp_path / "hier"))
  h = OnnxHierarchy(str(tmp_path / "hier"))
  gobs = senv.get_observations()
  with torch.no_grad():
    assert np.array_equal(h.choose(gobs["policy"].numpy()), policy(gobs).view(-1).long().numpy())
    env_obs = e.get_observations()
    np_obs = {k: v.numpy() for k, v in env_obs.items()}
    for k, prim in enumerate(senv.primitives):
      ref = ControlHead(prim.actor)(env_obs["state"], env_obs["task"], env_obs["design"]).numpy()
      np.testing.assert_allclose(h.control(np.array([k, k]), np_obs), ref, rtol=1e-5, atol=1e-4)  # locked joints' outputs reach ~200 (masked)

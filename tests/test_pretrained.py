"""The checkpoints under pretrained/ (RESULTS.md, sessions 22 and 25) load with the repository's own
tools and behave as their README says: each primitive is its sub-task's expert configuration, the
fly-walk-mount hierarchy keeps the walker in the tunnel and walks, its ONNX export matches torch,
the car-leg-stairs car drives to the first riser and stays there, and its stair climber climbs."""

import math
import os

import numpy as np
import torch

from l2r_warp.export import ControlHead, export_hierarchy
from l2r_warp.onnx_runner import OnnxHierarchy
from l2r_warp.runner import WEIGHTS_ONLY, SchedulerRunner, checkpoint_infos, latest_checkpoint
from l2r_warp.scheduler import load_primitive, make_scheduler_env
from tasks import get_task
from tests.conftest import car_before_first_riser, climber_before_first_riser

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "pretrained", "fly-walk-mount")
CAR_LEG = os.path.join(os.path.dirname(ROOT), "car-leg-stairs")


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


def test_pretrained_car_leg_stairs_car_drives_to_the_first_riser_and_stays_there():
  """pretrained/car-leg-stairs/subtask_0, the DAgger clone of examples/car_leg_scripted.py's car,
  in the car configuration, from rest 25 m before the first riser (x 100), heading 0, for 8 s.
  Measured on the CPU: it brakes in to x 99.3 by 4.0 s, then presses against the riser and stays
  between x 99.32 and 99.85 (the session-24 clone, of two DAgger rounds instead of four, was
  kicked back as far as x 98.1). The scripted car it copies creeps in and stays at x 99.30. So: it
  gets there (x >= 99.0) within 4.5 s, never crashes, and stays at the riser, x in [97.5, 100.3]
  from 4.5 s on (the climber starts in [97.5, 99.3]). A car at full power hits the riser at
  ~16 m/s and flips; one that does not drive stays at x 75."""
  from tasks.car_leg import CAR

  ckpt = latest_checkpoint(os.path.join(CAR_LEG, "subtask_0"))
  fixed = torch.load(ckpt, map_location="cpu", weights_only=False)["fixed_design"]
  task = get_task("car-leg-stairs")
  locked = {n: a for n, m, a in zip(task.robot.lockable, fixed["mask"], fixed["angles"]) if m > 0.5}
  assert sorted(locked) == sorted(CAR.locks) and all(abs(a - CAR.locks[n]) < 1e-6 for n, a in locked.items())

  x_riser = task.map.segment_starts()[1][0]
  env = car_before_first_riser(-25.0)  # in the CAR configuration, the one the checkpoint holds (above)
  car = load_primitive(ckpt, env, 0)
  arrived = None
  for i in range(int(8.0 / env.dt)):
    _, _, dones, _ = env.step(car.control(env.get_observations()))
    assert not dones[0], f"the episode ended at step {i}"
    x = env.sim.qpos[0, 0].item()
    if arrived is None and x >= x_riser - 1.0:
      arrived = i
    if (i + 1) * env.dt >= 4.5:
      assert x_riser - 2.5 <= x <= x_riser + 0.3, (i, x)
  assert arrived is not None and (arrived + 1) * env.dt <= 4.5, arrived


def test_pretrained_car_leg_stairs_climber_climbs_from_the_cars_hand_over():
  """pretrained/car-leg-stairs/subtask_1, the DAgger clone of examples/car_leg_scripted.py's
  stair climber (servo actions), from rest with its front tyres against the first riser (x 99.3,
  where the car stops), heading 0. Measured on the CPU: in 8 s it goes 1.73 m along and 1.33 m up
  (its teacher: 2.0 and 1.44), upright. So: at least 1.0 m along and 0.8 m up (two treads of 0.4)
  in 8 s, tilted less than 45 deg, never crashing. Standing still it would gain nothing; the
  session-13 climber (motor commands) got one tread or two in an episode."""
  from tasks.car_leg import WALKER

  ckpt = latest_checkpoint(os.path.join(CAR_LEG, "subtask_1"))
  fixed = torch.load(ckpt, map_location="cpu", weights_only=False)["fixed_design"]
  task = get_task("car-leg-stairs")
  locked = {n: a for n, m, a in zip(task.robot.lockable, fixed["mask"], fixed["angles"]) if m > 0.5}
  assert sorted(locked) == sorted(WALKER.locks)
  env = climber_before_first_riser(-0.7)
  climber = load_primitive(ckpt, env, 1)
  x0, z0 = env.sim.qpos[0, 0].item(), env.sim.qpos[0, 2].item()
  for i in range(int(8.0 / env.dt)):
    _, _, dones, _ = env.step(climber.control(env.get_observations()))
    assert not dones[0], f"the episode ended at step {i}"
  q = env.sim.qpos[0]
  assert q[0].item() - x0 > 1.0 and q[2].item() - z0 > 0.8, (q[0].item() - x0, q[2].item() - z0)
  assert (1 - 2 * (q[4] ** 2 + q[5] ** 2)).item() > math.cos(math.radians(45))

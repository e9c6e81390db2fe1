"""The checkpoints under pretrained/ (RESULTS.md, sessions 22, 26 and 39) load with the repository's own
tools and behave as their README says: each primitive is its sub-task's expert configuration, the
fly-walk-mount hierarchy keeps the walker in the tunnel and walks, its ONNX export matches torch,
the car-leg-stairs car drives to the first riser and stays there, and its stair climber climbs
after the car hands over, and the car-leg-narrow lane primitive gets into the lane from the map's start."""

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
  Measured on the CPU: it is at x 99 by 2.9 s and stays between x 98.93 and 99.27 from 4.0 s on
  (the session-25 clone, which observed the wheels' angles, stayed between 99.32 and 99.85; the
  session-24 one, of two DAgger rounds instead of four, was kicked back as far as x 98.1). The
  scripted car it copies creeps in and stays at x 99.30. So: it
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
  """pretrained/car-leg-stairs: the car, then the stair climber, switched by the task's heuristic
  rule (the climber once x + 2 m reaches its sub-task's start, x 99.3) through SchedulerEnv's
  transition, at one decision per second. The car starts at rest 25 m before the first riser
  (x 100) with its wheels turned 80 times (~500 rad, as they have by the riser from the map's
  start; a round wheel's angle changes nothing physical). Measured on the CPU: the car hands over at
  x 99.23, and 8 s later the climber is 2.18 m past x 99.3 and 1.43 m up, upright (from the map's
  start, the task's heuristic over the same two switches at x 99.08, and 10 s later they are 2.5 m
  past it, 1.7 m up).
  So: one switch, at x in [97.3, 99.6]; 8 s after it at least 1.0 m past x 99.3 and 0.8 m (two
  treads of 0.4) above the base's height at the switch, tilted less than 45 deg, never crashing.
  The session-25 clones (wheel angles in the state; the design observation showing the free
  wheels' ~500 rad after a transition) stood still at the riser after this switch."""
  from l2r_warp.scheduler import SchedulerEnv
  from tasks.car_leg import CAR, WALKER

  task = get_task("car-leg-stairs")
  ckpts = [latest_checkpoint(os.path.join(CAR_LEG, f"subtask_{k}")) for k in (0, 1)]
  for ckpt, expert in zip(ckpts, (CAR, WALKER)):
    fixed = torch.load(ckpt, map_location="cpu", weights_only=False)["fixed_design"]
    locked = {n: a for n, m, a in zip(task.robot.lockable, fixed["mask"], fixed["angles"]) if m > 0.5}
    assert sorted(locked) == sorted(expert.locks) and all(abs(a - expert.locks[n]) < 1e-6 for n, a in locked.items())
  env = climber_before_first_riser(-25.0)  # the climber's servos for sub-task 1; the car's are motors
  senv = SchedulerEnv(env, [load_primitive(ckpts[0], env, 0), load_primitive(ckpts[1], env, 1)], initial=0)
  mjm = env.sim.mjm
  wheels = [int(mjm.jnt_qposadr[j]) for j in range(1, mjm.njnt) if not mjm.jnt_limited[j]]
  q = env.sim.qpos.clone()
  q[:, wheels] += 80 * 2 * math.pi
  env.sim.reset(qpos=q, qvel=torch.zeros_like(env.sim.qvel))
  senv._begin()
  x_start = task.map.segment_starts()[1][0] + task.subtasks[1].offset  # 99.3
  switches, after = [], None
  for t in range(16):
    x = env.sim.qpos[0, 0]
    _, _, dones, _ = senv.step(((x + task.scheduler.lookahead >= x_start).float()).view(1, 1))
    assert not dones[0], f"the episode ended at decision {t}"
    if bool(senv.last_switched[0]):
      switches.append(float(senv.last_switch_x[0]))
      z_switch, after = env.sim.qpos[0, 2].item(), t
    if after is not None and t - after == 8:
      break
  assert len(switches) == 1 and x_start - 2.0 <= switches[0] <= x_start + 0.3, switches
  q = env.sim.qpos[0]
  assert after is not None and t - after == 8, (after, t)
  assert q[0].item() - x_start > 1.0 and q[2].item() - z_switch > 0.8, (q[0].item() - x_start, q[2].item() - z_switch)
  assert (1 - 2 * (q[4] ** 2 + q[5] ** 2)).item() > math.cos(math.radians(45))


def test_pretrained_car_leg_narrow_lane_primitive_gets_into_the_lane_from_the_maps_start():
  """pretrained/car-leg-narrow/subtask_1 (RESULTS.md, session 39): the folded car trained by the
  task's declared warm start (tasks/car_leg.py LANE_START, a DAgger clone of
  examples/car_leg_narrow_scripted.py:drive_centred) and 20 PPO iterations at a fixed 1e-5 step.
  From the map's start (95 m before the lane, random heading within 18 deg), over the task's 20-s
  horizon, every policy that stops at the lane's mouth scores S <= 0.4975 (the car, the heuristic,
  the session-38 hierarchy; RESULTS.md, session 38), and its teacher 0.660. Measured on the CPU (8
  worlds, seed 0): 7 of 8 get in, median S 0.691 (on the H100, 192 episodes: 145 in, 0.6905). So:
  its expert configuration, at least 6 of 8 episodes above S 0.55, and a median above 0.6."""
  from l2r_warp.evaluation import evaluate
  from tasks.car_leg import FOLDED

  task = get_task("car-leg-narrow")
  run = os.path.join(os.path.dirname(ROOT), "car-leg-narrow")
  fixed = torch.load(latest_checkpoint(os.path.join(run, "subtask_1")), map_location="cpu", weights_only=False)["fixed_design"]
  locked = {n: a for n, m, a in zip(task.robot.lockable, fixed["mask"], fixed["angles"]) if m > 0.5}
  assert sorted(locked) == sorted(FOLDED.locks) and all(abs(a - FOLDED.locks[n]) < 1e-6 for n, a in locked.items())
  res = evaluate(task, run, "primitive", subtask=1, episodes=8, seeds=(0,), device="cpu")
  S = res["seeds"]["0"]["S"]
  assert sum(s > 0.55 for s in S) >= 6 and res["median_S"] > 0.6, sorted(S)

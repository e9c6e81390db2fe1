"""The scheduler: categorical distribution, switching penalty and transition, the decision
interval, and a tiny end-to-end pipeline through train/pipeline.py and scripts/evaluate.py."""

import ctypes.util
import glob
import json
import os
import subprocess
import sys

import pytest
import torch
from tensordict import TensorDict

from l2r_warp import make_env
from l2r_warp.primitive import ControlActor
from l2r_warp.scheduler import CategoricalDistribution, HeuristicScheduler, Primitive, SchedulerEnv

ROOT = os.path.join(os.path.dirname(__file__), "..")


def test_categorical_distribution_matches_torch():
  d = CategoricalDistribution(1, num_choices=4)
  logits = torch.randn(5, 4)
  d.update(logits)
  ref = torch.distributions.Categorical(logits=logits)
  a = d.sample()
  assert a.shape == (5, 1) and a.dtype == torch.float32
  assert torch.allclose(d.log_prob(a), ref.log_prob(a.squeeze(-1).long()))
  assert torch.allclose(d.entropy, ref.entropy())
  assert torch.equal(d.deterministic_output(logits), logits.argmax(-1, keepdim=True).float())
  other = torch.randn(5, 4)
  kl = d.kl_divergence((logits,), (other,))
  assert torch.allclose(kl, torch.distributions.kl_divergence(ref, torch.distributions.Categorical(logits=other)))
  assert (d.kl_divergence((logits,), (logits,)).abs() < 1e-6).all()
  with pytest.raises(ValueError, match="output_dim must be 1"):
    CategoricalDistribution(3, num_choices=4)


def _sched(interval=3, penalty=1000.0, configs=None, task="car-leg-narrow"):
  """A scheduler over two untrained primitives of car-leg-narrow (or `task`, a variant of it): its
  sub-tasks' expert configurations (the car, the folded car), or `configs`, two Configurations."""
  env = make_env(task, 2, device="cpu")
  obs = env.get_observations()
  sim = env.sim
  prims = []
  for k in range(2):
    torch.manual_seed(k)
    actor = ControlActor(obs, {"actor": ["state", "task", "design"]}, "actor", env.num_actions,
                         act_joint=sim.act_lock.tolist(), num_locks=sim.num_locks, hidden_dims=[16],
                         distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0})
    mask, angles = env.configuration_tensors(configs[k] if configs else env.task.subtasks[k].expert)
    prims.append(Primitive(actor, mask.float(), angles, k, f"fake{k}"))
  return SchedulerEnv(env, prims, interval=interval, switch_penalty=penalty)


def test_switch_costs_the_penalty_once_and_runs_the_transition():
  s = _sched()
  e = s.env
  J = e.sim.num_locks
  assert torch.equal(e.sim.lock_mask[0], s.masks[0])
  # no switch: no penalty (rewards are locomotion only: far above -1000)
  _, rew, _, _ = s.step(torch.zeros(2, 1))
  assert (rew > -500).all()
  # world 0 switches to configuration 1, world 1 stays
  _, rew, _, extras = s.step(torch.tensor([[1.0], [0.0]]))
  assert rew[0].item() < -500 and rew[1].item() > -500
  assert s.switches.tolist() == [1, 0]
  assert e.sim.transition_steps[0].item() > 0 or not bool(e.sim.transition_active[0])
  # choosing it again is no switch: no second penalty
  _, rew, _, _ = s.step(torch.tensor([[1.0], [0.0]]))
  assert (rew > -500).all() and s.switches.tolist() == [1, 0]
  ended = s.transition_ended.long()
  for _ in range(40):  # the transition ends and configuration 1's locks engage
    if not bool(e.sim.transition_active[0]):
      break
    s.step(torch.tensor([[1.0], [0.0]]))
    ended += s.transition_ended.long()
  assert not bool(e.sim.transition_active[0])
  assert torch.equal(e.sim.lock_mask[0, :J], s.masks[1])
  assert torch.equal(e.sim.lock_mask[1, :J], s.masks[0])
  # it converged (the task's gains hold the car's weight: test_transition.py), and was seen ending once
  assert bool(e.sim.transition_ok[0]) and ended.tolist() == [1, 0] and s.transition_timeouts.tolist() == [0, 0]


def test_a_transition_that_times_out_is_counted_and_reported():
  """With gains far too weak (kp 1 N m/rad) the car cannot fold its legs: at the time limit (30
  physics steps) the new locks engage anyway, unconverged. The scheduler counts it (per world, per
  episode, and in the training log's /transition_timeouts), not the converged worlds, and not a
  transition that the episode's end cancels; the evaluation's summary and its warning name it."""
  import dataclasses

  from l2r_warp.evaluation import summarize, transition_warning
  from tasks import get_task

  narrow = get_task("car-leg-narrow")
  weak = dataclasses.replace(narrow, scheduler=dataclasses.replace(narrow.scheduler, kp=1.0, kd=0.1, max_steps=30))
  s = _sched(interval=3, penalty=1.0, task=weak)
  e = s.env
  J = e.sim.num_locks
  ended = torch.zeros(2, dtype=torch.long)
  for _ in range(3):  # 30 physics steps are 3 control steps of 10: the limit falls in the 1st or 2nd macro step
    s.step(torch.tensor([[1.0], [0.0]]))
    ended += s.transition_ended.long()
  assert not bool(e.sim.transition_active[0]) and e.sim.transition_steps[0].item() == 30
  assert not bool(e.sim.transition_ok[0])
  assert torch.equal(e.sim.lock_mask[0, :J], s.masks[1])  # engaged at the limit, far from the angles
  assert ended.tolist() == [1, 0] and s.transition_timeouts.tolist() == [1, 0]
  # back to the car, and the episode ends (time limit) one control step into that transition: the
  # restart cancels it, so it is not counted; the ended episode's one timeout is logged
  e.episode_length_buf[0] = e.max_episode_length - 1
  _, _, dones, extras = s.step(torch.tensor([[0.0], [0.0]]))
  assert dones.tolist() == [1, 0]
  assert s.last_episode_transition_timeouts.tolist() == [1, 0] and s.transition_timeouts.tolist() == [0, 0]
  assert float(extras["log"]["/transition_timeouts"]) == 0.5
  assert not s.transition_pending.any()
  # the evaluation's summary over recorded transitions (converged 0/1, seconds), and its warning
  seeds = {"0": {"S": [0.1, 0.2], "median_S": 0.15, "switches": [1, 2], "transitions": [[[0, 4.0]], [[1, 0.3], [1, 0.5]]]}}
  r = summarize({"seeds": seeds})
  assert (r["transitions"], r["transition_timeouts"], r["transition_s_median"]) == (3, 1, 0.5)
  assert "1 of 3 transitions hit the time limit" in transition_warning(r)
  seeds["0"]["transitions"] = [[[1, 0.3]], []]
  assert transition_warning(summarize({"seeds": seeds})) is None
  del seeds["0"]["transitions"]  # an evaluation saved before they were recorded
  assert "transitions" not in summarize({"seeds": seeds}) and transition_warning(summarize({"seeds": seeds})) is None


def test_scheduler_acts_every_interval_steps():
  s = _sched(interval=4)
  before = s.env.episode_length_buf.clone()
  obs, _, _, _ = s.step(torch.zeros(2, 1))
  assert (s.env.episode_length_buf - before).tolist() == [4, 4]
  assert s.max_episode_length == -(-s.env.max_episode_length // 4)
  K = 2
  o = s.env.get_observations()  # progress, the profile (4 rows of 25 on the narrow task: lateral), state, one-hot, transition
  assert o["task"].shape[-1] == 100
  assert obs["policy"].shape == (2, 1 + 100 + o["state"].shape[-1] + K + 1)


def test_a_world_that_ends_mid_interval_restarts_in_the_initial_configuration():
  """World 0 runs configuration 1 (folded legs); its episode times out at the 2nd of 4 control
  steps of an interval. From that control step on it holds configuration 0's locks, its policy
  observation says so, and the scheduler's current choice is 0; world 1 is untouched. The
  training log's /switches counts the ended episode's switch (per finished episode)."""
  s = _sched(interval=4, penalty=1.0)
  e = s.env
  J = e.sim.num_locks
  for _ in range(40):  # switch world 0 to configuration 1 and let the transition finish
    s.step(torch.tensor([[1.0], [0.0]]))
    if not bool(e.sim.transition_active[0]):
      break
  assert torch.allclose(e.sim.lock_angle[0], s.angles[1], atol=1e-5)
  assert not torch.allclose(s.angles[0], s.angles[1], atol=1e-3)
  e.episode_length_buf[0] = e.max_episode_length - 2
  seen = []
  s.observer = lambda dones: seen.append((bool(dones[0]), e.sim.lock_angle[0].clone(), s._obs["design"][0, J:].clone(),
                                          int(s.current[0]), e.sim.lock_angle[1].clone()))
  assert s.switches.tolist() == [1, 0] and s.last_episode_switches.tolist() == [0, 0]
  _, _, dones, extras = s.step(torch.tensor([[1.0], [0.0]]))
  assert [d for d, *_ in seen] == [False, True, False, False]
  assert dones.tolist() == [1, 0] and bool(extras["time_outs"][0])
  # the ended episode's one switch is logged (per finished episode); the new episode has made none
  assert s.switches.tolist() == [0, 0] and s.last_episode_switches.tolist() == [1, 0]
  assert float(extras["log"]["/switches"]) == 0.5
  for k, (_, angle, design, current, other) in enumerate(seen):
    want = s.angles[0] if k >= 1 else s.angles[1]
    assert torch.allclose(angle, want, atol=1e-5) and torch.allclose(design, angle) and current == (0 if k else 1)
    assert torch.allclose(other, s.angles[0], atol=1e-5)


def test_a_restarted_world_does_not_keep_the_ended_episodes_locks():
  """The initial configuration locks only the steering; world 0 ends its episode in the folded
  car (roll -75 deg, knee +75 deg locked). It restarts at the map's start (no joint spread there)
  with every leg joint at its start angle, qpos0 (before session 37 the restart placed it in the
  folded car first, and the legs stayed folded though nothing locked them), and the observation
  the scheduler acts on is the restarted world's own."""
  from tasks.car_leg import FOLDED, WALKER

  s = _sched(interval=1, penalty=1.0, configs=(WALKER, FOLDED))
  e = s.env
  # the rolls and knees: free in the initial configuration, locked at +-75 deg in the folded car
  free = ~s.masks[0].bool() & s.masks[1].bool() & (s.angles[1].abs() > 1.0)
  assert free.sum() == 8
  # world 0 locked in the folded car at once (a transition under the robot's weight may not
  # converge), then stepped until the locks have pulled its legs there
  s.step(torch.zeros(2, 1))
  e.sim.set_configuration(s.masks[1:2] > 0.5, s.angles[1:2], env_ids=[0])
  s.current[0] = 1
  for _ in range(25):
    s.step(torch.tensor([[1.0], [0.0]]))
  q0 = e._qpos0[e._lock_qadr]
  # world 0 is in the folded car, its rolls and knees well away from their start angles
  assert torch.equal(e.sim.lock_mask[0, :e.sim.num_locks], s.masks[1])
  assert ((e.sim.qpos[0, e._lock_qadr] - q0)[free].abs() > 0.8).all()
  e.episode_length_buf[0] = e.max_episode_length - 1
  obs, _, dones, _ = s.step(torch.tensor([[1.0], [0.0]]))
  assert dones.tolist() == [1, 0] and s.current.tolist() == [0, 0]
  q_lock = e.sim.qpos[:, e._lock_qadr]
  assert torch.allclose(q_lock[0, free], q0[free], atol=1e-6), (q_lock[0, free], q0[free])
  assert torch.equal(e.sim.lock_mask[0, :e.sim.num_locks], s.masks[0]) and not bool(e.sim.transition_active[0])
  # what the scheduler acts on is the restarted world's own observation, not a stale one
  assert torch.equal(s._obs["state"], e.get_observations()["state"])
  assert torch.equal(obs["policy"], s.get_observations()["policy"])
  J = e.sim.num_locks
  with pytest.raises(ValueError, match=f"must have {J} entries"):
    e.set_restart_configuration(torch.ones(J - 1, dtype=torch.bool), torch.zeros(J - 1))
  with pytest.raises(ValueError, match="angles must be finite"):
    e.set_restart_configuration(torch.ones(J, dtype=torch.bool), torch.full((J,), float("nan")))
  with pytest.raises(ValueError, match=r"servo must have shape"):
    e.set_restart_configuration(torch.ones(J, dtype=torch.bool), torch.zeros(J), torch.zeros(3))
  with pytest.raises(ValueError, match=r"initial configuration must be in \[0, 2\), got 2"):
    s.initial = 2
  assert s.initial == 0


def test_heuristic_picks_the_primitive_of_the_terrain_ahead():
  s = _sched()
  h = HeuristicScheduler(s, lookahead=2.0)
  e = s.env
  lane_x = e._subtask_x[1].item() + 3.0  # the lane sub-task starts 3 m before the lane
  q = e.sim.qpos.clone()
  q[0, 0], q[1, 0] = e._subtask_x[0].item() + 1.0, lane_x
  e.sim.reset(qpos=q)
  assert h().view(-1).tolist() == [0.0, 1.0]


def test_value_targets_are_ppo_returns():
  """_value_targets is rsl-rl's return: with lambda = 1 and zero values, the discounted reward sum
  plus gamma^k times the value after the window; a time-out bootstraps with the value of the state
  it ended in and cuts the sum there; a crash cuts it with nothing."""
  from l2r_warp.scheduler import _value_targets

  g = 0.9
  r = torch.tensor([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [3.0, 3.0, 3.0]])  # [T, N]: world 0 runs on, 1 times out, 2 crashes
  dones = torch.tensor([[0, 0, 0], [0, 1, 1], [0, 0, 0]], dtype=torch.bool)
  touts = torch.tensor([[0, 0, 0], [0, 1, 0], [0, 0, 0]], dtype=torch.bool)
  v = torch.tensor([[0.0, 0.0, 0.0], [0.0, 5.0, 5.0], [0.0, 0.0, 0.0]])
  last = torch.tensor([10.0, 10.0, 10.0])
  ret = _value_targets(v, last, {"rewards": r, "dones": dones, "time_outs": touts}, g, 1.0)
  assert ret[:, 0].tolist() == pytest.approx([1 + 2 * g + 3 * g**2 + 10 * g**3, 2 + 3 * g + 10 * g**2, 3 + 10 * g])
  assert ret[1, 1].item() == pytest.approx(2 + g * 5) and ret[0, 1].item() == pytest.approx(1 + g * (2 + g * 5))
  assert ret[1, 2].item() == pytest.approx(2) and ret[0, 2].item() == pytest.approx(1 + g * 2)
  assert ret[2].tolist() == pytest.approx([3 + 10 * g] * 3)


def test_warm_start_imitates_the_heuristic():
  """imitate_heuristic: world 0 on the plane, world 1 2.5 m before the lane (within the heuristic's
  lookahead of the lane sub-task's start); the heuristic picks 0 and 1 at every decision.
  After behaviour cloning the actor picks the same, with the label-smoothed cross-entropy's
  minimiser as its probability (1 - eps + eps / K = 0.975 for eps 0.05, K 2), and the critic
  fits PPO's return targets of the heuristic's rewards."""
  from l2r_warp.runner import SchedulerRunner
  from l2r_warp.scheduler import imitate_heuristic, scheduler_train_cfg

  s = _sched(interval=3, penalty=1.0)
  e = s.env
  q = e.sim.qpos.clone()
  q[1, 0] = e._subtask_x[1].item() + 0.5
  e.sim.reset(qpos=q)
  runner = SchedulerRunner(s, scheduler_train_cfg(2, num_steps_per_env=2, hidden=(64, 64)), log_dir=None, device="cpu")
  torch.manual_seed(0)
  fit = imitate_heuristic(runner.alg, s, decisions=4, epochs=300, value_rounds=3, lr=3e-3)
  assert fit["samples"] == 8 and fit["accuracy"] == 1.0 and fit["accuracy_per_choice"] == {0: 1.0, 1: 1.0}
  assert abs(fit["p_heuristic_choice"] - 0.975) < 0.01, fit
  assert fit["value_target_std"] > 0 and fit["value_rmse"] < 0.05 * fit["value_target_std"], fit
  # the fitted actor, as PPO will run it (deterministic output): the heuristic's choices at these states
  obs = s.get_observations()
  assert runner.alg.actor(obs).view(-1).tolist() == [0.0, 1.0]
  with pytest.raises(ValueError, match="label_smoothing must be in"):
    imitate_heuristic(runner.alg, s, decisions=1, label_smoothing=1.0)
  with pytest.raises(ValueError, match="decisions must be >= 1"):
    imitate_heuristic(runner.alg, s, decisions=0)


def test_warm_start_rollout_explores_but_labels_with_the_rule():
  """heuristic_rollout(explore=eps): world 0 on the plane (the rule picks 0), world 1 past the
  lane's start (the rule picks 1). Without exploration the worlds make the rule's one switch
  (world 1's); with eps = 1 every decision takes a uniformly drawn configuration, so the worlds
  switch more often, while every label is still the rule's choice at the state reached, and the
  executed configuration sometimes differs from it (the states a deviation leads to)."""
  from l2r_warp.scheduler import heuristic_rollout

  s = _sched(interval=2)
  e = s.env

  def start():
    s.reset_seeded([0], 2)
    q = e.sim.qpos.clone()
    q[1, 0] = e._subtask_x[1].item() + 0.5
    e.sim.reset(qpos=q)
    s.switches.zero_()

  start()
  data = heuristic_rollout(s, 4)
  assert data["actions"].tolist() == [[0, 1]] * 4 and s.switches.tolist() == [0, 1]
  start()
  taken = []
  step = s.step
  s.step = lambda a: (taken.append(a.view(-1).long().tolist()), step(a))[1]
  data = heuristic_rollout(s, 6, explore=1.0, seed=3)
  s.step = step
  assert data["actions"].tolist() == [[0, 1]] * 6, data["actions"]
  assert taken != [[0, 1]] * 6 and int(s.switches.sum()) > 1, (taken, s.switches)
  with pytest.raises(ValueError, match="explore must be in"):
    heuristic_rollout(s, 1, explore=1.5)


def test_tiny_expert_pipeline_runs_the_tasks_declared_warm_start(tmp_path):
  """train/pipeline.py --configuration expert on car-leg-narrow: the lane primitive starts from the
  warm start the task declares (LANE_START; --init-* shrink it for the CPU, its noise is kept),
  the car, which declares none, from scratch; then the scheduler over both. --no-warm-start is the
  pipeline's way out, and an --init-* flag without any warm start is refused by name."""
  env = dict(os.environ, PYTHONPATH=ROOT)
  run = [sys.executable, os.path.join(ROOT, "train", "pipeline.py"), "--task", "car-leg-narrow", "--num-envs", "2",
         "--max-iterations", "1", "--num-steps-per-env", "2", "--interval", "3", "--device", "cpu", "--small",
         "--configuration", "expert", "--init-steps", "3", "--init-dagger", "0", "--init-updates", "5",
         "--scheduler-init", "uniform", "--log-dir", str(tmp_path), "--run-name", "x"]
  res = subprocess.run(run, capture_output=True, text=True, env=env, timeout=900)
  assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
  assert "sub-task 1 (lane) starts from the warm start its task declares" in res.stdout
  rd = tmp_path / "car-leg-narrow" / "x"
  fit = json.loads((rd / "subtask_1" / "warm_start.json").read_text())
  assert fit["source"] == "task" and (fit["steps"], fit["dagger"], fit["updates"], fit["noise"]) == (3, 0, 5, 0.05), fit
  assert not (rd / "subtask_0" / "warm_start.json").exists() and (rd / "scheduler" / "model_0.pt").exists()
  res = subprocess.run([sys.executable, os.path.join(ROOT, "train", "pipeline.py"), "--task", "car-leg-narrow",
                        "--init-steps", "3"], capture_output=True, text=True, env=env, timeout=120)
  assert res.returncode == 2 and ("--init-steps 3 needs a warm start the task declares for the sub-task (with "
                                  "--configuration expert, not --resume)") in res.stderr, res.stderr


def test_tiny_pipeline_and_evaluation(tmp_path):
  import numpy as np

  env = dict(os.environ, PYTHONPATH=ROOT)
  run = [sys.executable, os.path.join(ROOT, "train", "pipeline.py"), "--task", "car-leg-narrow", "--num-envs", "2",
         "--max-iterations", "1", "--num-steps-per-env", "2", "--interval", "3", "--device", "cpu", "--small",
         "--log-dir", str(tmp_path), "--run-name", "p", "--scheduler-init", "heuristic",
         "--scheduler-init-decisions", "2", "--scheduler-init-lookahead", "3", "--compare", "--eval-episodes", "2", "--eval-seeds", "0",
         "--eval-seconds", "0.36"]
  res = subprocess.run(run, capture_output=True, text=True, env=env, timeout=900)
  assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
  rd = tmp_path / "car-leg-narrow" / "p"
  assert (rd / "subtask_0" / "model_0.pt").exists() and (rd / "subtask_1" / "model_0.pt").exists()
  assert (rd / "scheduler" / "model_0.pt").exists()
  warm = json.loads((rd / "scheduler" / "warm_start.json").read_text())  # --scheduler-init heuristic
  assert warm["decisions"] == 2 and warm["samples"] == 2 * 2 and 0 <= warm["accuracy"] <= 1 and warm["lookahead"] == 3.0
  sd = torch.load(rd / "scheduler" / "model_0.pt", map_location="cpu", weights_only=False)["actor_state_dict"]
  assert sd[[k for k in sd if k.endswith("weight")][-1]].shape[0] == 2  # K = 2 logits
  for mode in ("hierarchy", "heuristic", "primitive"):
    out = tmp_path / f"{mode}.json"
    ev = [sys.executable, os.path.join(ROOT, "scripts", "evaluate.py"), "--task", "car-leg-narrow", "--policy", str(rd),
          "--mode", mode, "--episodes", "2", "--seeds", "0", "1", "--seconds", "0.36", "--interval", "3", "--device", "cpu",
          "--json", str(out)] + (["--scheduler-checkpoint", "0"] if mode == "hierarchy" else [])
    video = mode == "hierarchy" and ctypes.util.find_library("OSMesa") is not None
    if video:
      ev += ["--video", str(tmp_path / "hier.mp4"), "--fps", "25"]
    if mode == "heuristic":  # a USD stage of world 0's episode: no OpenGL needed
      ev += ["--video", str(tmp_path / "heur.usdc"), "--fps", "25"]
    res = subprocess.run(ev, capture_output=True, text=True, env=env, timeout=900)
    assert res.returncode == 0, res.stderr[-2000:]
    data = json.loads(out.read_text())
    if video:  # world 0's episode: 0.36 s (3 decisions of 3 steps of 0.04 s) at 25 fps = 9 frames, then the file
      import imageio.v2 as imageio

      assert len(imageio.mimread(tmp_path / "hier.mp4")) == 9 and data["video"].endswith("hier.mp4")
      assert not list(tmp_path.glob("*.tmp*"))
    if mode == "heuristic":  # 9 frames again, the moving geoms posed at each, the terrain once
      from pxr import Usd

      st = Usd.Stage.Open(str(tmp_path / "heur.usdc"))
      assert data["video_frames"] == 9 and st.GetEndTimeCode() == 8 and not list(tmp_path.glob(".*tmp*"))
      samples = [len(p.GetAttribute("xformOp:translate").GetTimeSamples()) for p in st.Traverse()
                 if p.GetName() == "instance_0"]
      assert set(samples) == {1, 9} and samples.count(9) == 17  # the torso, and four legs of hip, shin, steer, tire
    assert data["mode"] == mode and set(data["seeds"]) == {"0", "1"}
    assert len(data["seeds"]["0"]["S"]) == 2 and isinstance(data["median_S"], float)
    assert data["worlds"] == 2 * 2 and data["device"].startswith("cpu") and 0 < data["wall_clock_s"] < 900
    if mode == "primitive":
      assert data["seeds"]["0"]["switches"] == [0, 0]
    if mode == "hierarchy":
      assert data["scheduler_checkpoint"] == "model_0.pt"
      hier = data
  # a primitive evaluated from its own sub-task's start (the lane, 3 to 100 m before it): 1 decision
  # of 0.12 s leaves it within 0.5 m of there; S still counts from the map's start
  from l2r_warp.evaluation import EvaluationError, evaluate
  from tasks import get_task

  narrow = get_task("car-leg-narrow")
  r = evaluate(narrow, str(rd), "primitive", subtask=1, episodes=2, seeds=[0], device="cpu", interval=3, seconds=0.12,
               start_subtask=1)
  x_lane = narrow.map.segment_starts()[1][0] - 3.0  # its episodes start up to start_spread back from there
  S_lane = (x_lane - narrow.map.x_start) / r["L_map"]
  S_back = S_lane - narrow.subtasks[1].start_spread / r["L_map"]
  assert r["start_subtask"] == 1 and r["seeds"]["0"]["switches"] == [0, 0]
  assert all(S_back - 0.5 / r["L_map"] < v < S_lane + 0.5 / r["L_map"] for v in r["seeds"]["0"]["S"]), (r["seeds"]["0"]["S"], S_lane)
  with pytest.raises(EvaluationError, match="start_subtask must be in"):
    evaluate(narrow, str(rd), "primitive", episodes=2, device="cpu", start_subtask=2)
  with pytest.raises(EvaluationError, match="seeds must name at least one seed"):
    evaluate(narrow, str(rd), "primitive", episodes=2, seeds=[], device="cpu")
  # every seed runs in one batch; a seed's episodes are the same whichever seeds run beside it
  kw = dict(episodes=2, device="cpu", interval=3, seconds=0.24)
  both, one = evaluate(narrow, str(rd), "heuristic", seeds=[0, 1], **kw), evaluate(narrow, str(rd), "heuristic", seeds=[1], **kw)
  assert both["seeds"]["1"]["S"] == pytest.approx(one["seeds"]["1"]["S"], abs=1e-4)
  assert one["lookahead"] == narrow.scheduler.lookahead  # the ablation's rule, swept with lookahead=
  assert evaluate(narrow, str(rd), "heuristic", seeds=[1], lookahead=7.5, **kw)["lookahead"] == 7.5
  with pytest.raises(EvaluationError, match="lookahead 7.5 is the heuristic's"):
    evaluate(narrow, str(rd), "primitive", episodes=2, device="cpu", lookahead=7.5)
  # a scripted controller in place of a primitive (--controller): zero actions in the plane's expert
  # configuration (the car) leave it at rest where it starts, and it is called once per control step
  ctl = tmp_path / "ctl.py"
  ctl.write_text("import torch\nSTEPS = []\n\ndef still(env, step):\n  STEPS.append(step)\n"
                 "  return torch.zeros(env.num_envs, env.num_actions)\n\n"
                 "def push(env, step):\n  env.sim.qvel[:, 0] = 5.0\n  return torch.zeros(env.num_envs, env.num_actions)\n")
  from tasks import import_file

  r0 = evaluate(narrow, str(rd), "primitive", subtask=0, seeds=[0], controllers={0: f"{ctl}:still"}, **kw)
  assert r0["controllers"] == {"0": f"{ctl}:still"} and import_file(str(ctl)).STEPS == list(range(6))  # 0.24 s / 0.04 s
  assert all(abs(v) < 0.02 / r0["L_map"] for v in r0["seeds"]["0"]["S"]), r0["seeds"]["0"]["S"]  # < 2 cm from the start
  rh = evaluate(narrow, str(rd), "heuristic", seeds=[0], controllers={1: f"{ctl}:still"}, **kw)  # beside a trained one
  assert rh["controllers"] == {"1": f"{ctl}:still"} and len(rh["seeds"]["0"]["S"]) == 2
  # a switch is recorded where it was decided: a 1-km lookahead switches every world to the lane's
  # configuration at its first decision, at the map's start, though the lane's controller then pushes
  # the base forward at 5 m/s for the interval (0.12 s: 0.6 m, S 0.003)
  rp = evaluate(narrow, str(rd), "heuristic", seeds=[0], lookahead=1e3, controllers={1: f"{ctl}:push"},
                **dict(kw, seconds=0.12))
  assert rp["seeds"]["0"]["switches"] == [1, 1], rp["seeds"]["0"]
  assert rp["seeds"]["0"]["transitions"] == [[], []] and rp["transitions"] == 0  # 0.12 s: none has ended yet
  assert all(abs(xs[0] - narrow.map.x_start) < 1e-3 for xs in rp["seeds"]["0"]["switch_x"]), rp["seeds"]["0"]
  assert all(v > 0.4 / rp["L_map"] for v in rp["seeds"]["0"]["S"]), rp["seeds"]["0"]["S"]  # it did move
  for ctls, msg in (({2: f"{ctl}:still"}, r"subtask must be in \[0, 2\)"), ({0: f"{ctl}:nothing"}, "has no callable 'nothing'"),
                    ({0: "ctl.txt:still"}, "PATH.py:NAME")):
    with pytest.raises(EvaluationError, match=msg):
      evaluate(narrow, str(rd), "primitive", seeds=[0], controllers=ctls, **kw)
  with pytest.raises(EvaluationError, match="need mode primitive or heuristic"):
    evaluate(narrow, str(rd), "hierarchy", seeds=[0], controllers={0: f"{ctl}:still"}, **kw)
  # --compare ran scripts/compare.py: every policy of the run in one table, the hierarchy against the others
  c = json.loads((rd / "compare.json").read_text())
  names = ["hierarchy", "heuristic", "primitive 0 (plane)", "primitive 1 (lane)"]
  assert list(c["runs"]) == names and all(abs(r["horizon_s"] - 0.36) < 1e-6 for r in c["runs"].values())
  prim = {k: c["runs"][k]["median_S"] for k in names[2:]}
  assert c["best_primitive"] == max(prim, key=prim.get)
  assert c["hierarchy_beats"]["best_primitive"] == (c["runs"]["hierarchy"]["median_S"] > max(prim.values()))
  h0, b0 = c["runs"]["hierarchy"]["seeds"]["0"]["median_S"], c["runs"][c["best_primitive"]]["seeds"]["0"]["median_S"]
  assert c["hierarchy_beats_every_seed"]["best_primitive"] == (h0 > b0)  # one seed here
  # the mean over every episode, beside the median: it sees the episodes far from the rest
  for r in c["runs"].values():
    every = [x for v in r["seeds"].values() for x in v["S"]]
    assert abs(r["mean_S"] - sum(every) / len(every)) < 1e-9
    assert all(abs(v["mean_S"] - sum(v["S"]) / len(v["S"])) < 1e-9 for v in r["seeds"].values())
  assert c["hierarchy_beats_by_mean"]["heuristic"] == (c["runs"]["hierarchy"]["mean_S"] > c["runs"]["heuristic"]["mean_S"])
  # and by 95% bootstrap intervals of the differences (2 episodes a side here: wide, but given)
  assert set(c["hierarchy_minus"]) == {c["best_primitive"], "heuristic"}
  for d in c["hierarchy_minus"].values():
    assert d["episodes"] == [2, 2] and all(d[st]["low"] <= d[st]["diff"] <= d[st]["high"] for st in ("median", "mean"))
  md = (rd / "compare.md").read_text()
  assert all(f"| {n} |" in md for n in names) and "Best single primitive" in md and "| evaluation (s) |" in md
  assert "| mean S |" in md and "By the mean S over every episode" in md
  # what a results table needs of each training: command, card, iterations, env steps, wall-clock
  tr = c["training"]
  assert list(tr) == ["primitive 0", "primitive 1", "scheduler"]
  for r in tr.values():
    assert "train/pipeline.py" in r["command"] and "--task car-leg-narrow" in r["command"]
    assert r["device"].startswith("cpu") and r["num_envs"] == 2 and r["iterations"] == 1
    assert r["env_steps"] == 2 * 2 and 0 < r["wall_clock_s"] < 900
  assert "| scheduler | cpu" in md and "train/pipeline.py" in md
  # compare.py --lookaheads: a heuristic row per lookahead; beating "the heuristic" means beating every row
  sys.path.insert(0, os.path.join(ROOT, "scripts"))
  from compare import main as compare_main

  cj = tmp_path / "c2.json"
  assert compare_main(["--task", "car-leg-narrow", "--policy", str(rd), "--episodes", "2", "--seeds", "0", "--device", "cpu",
                       "--interval", "3", "--seconds", "0.24", "--lookaheads", "7.5", "--json", str(cj)]) == 0
  c2 = json.loads(cj.read_text())
  assert list(c2["runs"])[:3] == ["hierarchy", "heuristic", "heuristic (7.5 m)"] and c2["runs"]["heuristic (7.5 m)"]["lookahead"] == 7.5
  h = c2["runs"]["hierarchy"]["median_S"]
  assert c2["hierarchy_beats"]["heuristic"] == (h > c2["runs"]["heuristic"]["median_S"] and h > c2["runs"]["heuristic (7.5 m)"]["median_S"])
  # export everything from the run's checkpoints; the hierarchy then runs from ONNX alone
  ex = [sys.executable, os.path.join(ROOT, "scripts", "export_onnx.py"), "--task", "car-leg-narrow", "--run", str(rd),
        "--hierarchy"]
  res = subprocess.run(ex, capture_output=True, text=True, env=env, timeout=900)
  assert res.returncode == 0, res.stderr[-2000:]
  for f in ("subtask_0/onnx/control.onnx", "subtask_1/onnx/mask.onnx", "hierarchy/scheduler.onnx",
            "hierarchy/control_1.onnx", "hierarchy/hierarchy.json"):
    assert (rd / f).exists(), f
  from l2r_warp.onnx_runner import OnnxHierarchy

  h = OnnxHierarchy(str(rd / "hierarchy"))
  assert h.meta["interval"] == 3 and h.K == 2
  choices, qpos = h.rollout(make_env("car-leg-narrow", 2, device="cpu"), steps=3)
  assert choices.shape == (1, 2) and np.isfinite(qpos).all()
  # the compact copy of the whole run (what a GPU machine that may be taken back returns) evaluates as a hierarchy
  res = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "compact_checkpoint.py"), str(rd), str(tmp_path / "c")],
                       capture_output=True, text=True, env=env, timeout=300)
  assert res.returncode == 0 and res.stdout.count("MiB") == 3, res.stdout + res.stderr[-2000:]  # 2 primitives, 1 scheduler
  assert "optimizer_state_dict" not in torch.load(tmp_path / "c" / "scheduler" / "model_0.pt", weights_only=False)
  res = subprocess.run([*ev[:ev.index("--policy") + 1], str(tmp_path / "c"), "--mode", "hierarchy", "--episodes", "2",
                        "--seeds", "0", "--seconds", "0.36", "--interval", "3", "--device", "cpu",
                        "--json", str(tmp_path / "c.json")], capture_output=True, text=True, env=env, timeout=900)
  assert res.returncode == 0, res.stderr[-2000:]
  assert len(json.loads((tmp_path / "c.json").read_text())["seeds"]["0"]["S"]) == 2
  # --scheduler-checkpoint: a later model_7.pt whose logits always pick the lane (configuration 1)
  # is what a hierarchy loads by default (one switch in every world, at its first decision), and
  # model_0.pt, named, gives the same episodes as when it was the latest
  ck = torch.load(rd / "scheduler" / "model_0.pt", map_location="cpu", weights_only=False)
  sd = ck["actor_state_dict"]
  w, b = [k for k in sd if k.endswith("weight")][-1], [k for k in sd if k.endswith("bias")][-1]
  sd[w].zero_()
  sd[b].copy_(torch.tensor([-50.0, 50.0]))
  torch.save(ck, rd / "scheduler" / "model_7.pt")
  kw = dict(episodes=2, seeds=[0, 1], device="cpu", interval=3, seconds=0.36)
  r7 = evaluate(narrow, str(rd), "hierarchy", **kw)
  assert r7["scheduler_checkpoint"] == "model_7.pt" and r7["seeds"]["0"]["switches"] == [1, 1], r7["seeds"]["0"]
  r0 = evaluate(narrow, str(rd), "hierarchy", scheduler_checkpoint=0, **kw)
  assert r0["scheduler_checkpoint"] == "model_0.pt"
  assert hier["seeds"]["0"]["switches"] == [0, 0]  # the heuristic's clone stays the car on the plane: it tells them apart
  assert all(r0["seeds"][k][f] == hier["seeds"][k][f] for k in "01" for f in ("S", "switches", "switch_x")), (r0, hier)
  with pytest.raises(EvaluationError, match=r"scheduler_checkpoint 5: .*model_5.pt does not exist; .* holds the iterations \[0, 7\]"):
    evaluate(narrow, str(rd), "hierarchy", scheduler_checkpoint=5, **kw)
  with pytest.raises(EvaluationError, match="scheduler_checkpoint 0 is the learned scheduler's: it needs mode hierarchy"):
    evaluate(narrow, str(rd), "heuristic", scheduler_checkpoint=0, **kw)
  # --primitive-checkpoint: a later model of the lane primitive whose wheels get full throttle is
  # what a primitive's evaluation loads by default; its earlier model, named, gives the same
  # episodes as when it was the latest (a warm-started clone before PPO went on, say)
  from l2r_warp.cli import checkpoint_iterations

  first = checkpoint_iterations(rd / "subtask_1")[-1]
  ref = evaluate(narrow, str(rd), "primitive", subtask=1, **kw)
  ck = torch.load(rd / "subtask_1" / f"model_{first}.pt", map_location="cpu", weights_only=False)
  sd = ck["actor_state_dict"]
  w, b = [k for k in sd if k.startswith("mlp.") and k.endswith("weight")][-1], [k for k in sd if k.startswith("mlp.") and k.endswith("bias")][-1]
  sd[w].zero_()
  sd[b].fill_(1.0)
  torch.save(ck, rd / "subtask_1" / f"model_{first + 9}.pt")
  late = evaluate(narrow, str(rd), "primitive", subtask=1, **kw)
  named = evaluate(narrow, str(rd), "primitive", subtask=1, primitive_checkpoints={1: first}, **kw)
  assert named["primitive_checkpoints"] == {"1": f"model_{first}.pt"} and "primitive_checkpoints" not in late
  assert all(named["seeds"][k]["S"] == ref["seeds"][k]["S"] for k in "01"), (named, ref)
  assert all(late["seeds"][k]["S"] != ref["seeds"][k]["S"] for k in "01"), (late, ref)
  for bad, msg in (({1: first + 5}, rf"primitive checkpoint 1={first + 5}: .* holds the iterations \[(.*, )?{first}, {first + 9}\], not {first + 5}"),
                   ({3: 0}, r"primitive checkpoint 3=0: .* has no subtask_3/")):
    with pytest.raises(EvaluationError, match=msg):
      evaluate(narrow, str(rd), "primitive", subtask=1, primitive_checkpoints=bad, **kw)
  with pytest.raises(EvaluationError, match="primitive_checkpoints .* need mode primitive or heuristic"):
    evaluate(narrow, str(rd), "hierarchy", primitive_checkpoints={1: first}, **kw)


def test_scheduler_cli_rejects_bad_input(tmp_path, capsys):
  env = dict(os.environ, PYTHONPATH=ROOT)
  res = subprocess.run([sys.executable, os.path.join(ROOT, "train", "scheduler.py"), "--task", "car-leg-narrow",
                        "--primitives", str(tmp_path / "missing")], capture_output=True, text=True, env=env, timeout=120)
  assert res.returncode == 2 and "is not a directory" in res.stderr
  res = subprocess.run([sys.executable, os.path.join(ROOT, "train", "pipeline.py"), "--num-envs", "-1"],
                       capture_output=True, text=True, env=env, timeout=120)
  assert res.returncode == 2 and "positive integer" in res.stderr
  # the pipeline checks the primitives' warm starts (the task's declared ones) before anything trains
  res = subprocess.run([sys.executable, os.path.join(ROOT, "train", "pipeline.py"), "--task", "car-leg-narrow",
                        "--configuration", "expert", "--log-dir", str(tmp_path)],
                       capture_output=True, text=True, env=dict(env, WORLD_SIZE="2"), timeout=120)
  assert res.returncode == 2 and ("a warm start runs in one process (each torchrun rank would fit its own): not with "
                                  "torchrun; car-leg-narrow's sub-tasks declare one, so pass --no-warm-start") in res.stderr, \
      res.stderr
  for flags, msg in ((["--init", "heuristic", "--resume"], "--resume continues one"),
                     (["--init", "uniform", "--init-decisions", "3"], "needs --init heuristic (got uniform)"),
                     (["--resume", "--init-lookahead", "4"], "--init-lookahead 4.0 needs --init heuristic"),
                     (["--init", "uniform", "--init-explore", "0.1"], "--init-explore 0.1 needs --init heuristic"),
                     (["--init-explore", "1.5"], "--init-explore: must be a number in [0, 1], got 1.5"),
                     (["--resume"], f"--resume: no model_*.pt checkpoint in {tmp_path / 'scheduler'} "
                      "(--primitives/scheduler, without --run-name)")):
    res = subprocess.run([sys.executable, os.path.join(ROOT, "train", "scheduler.py"), "--task", "car-leg-narrow",
                          "--primitives", str(tmp_path), *flags], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 2 and msg in res.stderr, res.stderr
  res = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "evaluate.py"), "--task", "car-leg-narrow",
                        "--policy", str(tmp_path), "--controller", "x.py:f", "--json", str(tmp_path / "e.json")],
                       capture_output=True, text=True, env=env, timeout=120)
  assert res.returncode == 2 and "--controller is given as SUBTASK=PATH.py:NAME, got 'x.py:f'" in res.stderr, res.stderr
  for flags, msg in ((["--primitive-checkpoint", "1"], "--primitive-checkpoint is given as SUBTASK=IT (integers >= 0), got '1'"),
                     (["--primitive-checkpoint", "1=0", "--primitive-checkpoint", "1=3"], "subtask 1 is given twice")):
    res = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "evaluate.py"), "--task", "car-leg-narrow",
                          "--policy", str(tmp_path), *flags, "--json", str(tmp_path / "e.json")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 2 and msg in res.stderr, res.stderr
  sys.path.insert(0, os.path.join(ROOT, "scripts"))
  from evaluate import main as evaluate_main

  with pytest.raises(SystemExit) as exit_:
    evaluate_main(["--task", "car-leg-narrow", "--policy", str(tmp_path), "--scheduler-checkpoint", "-1", "--json", "e.json"])
  err = capsys.readouterr().err
  assert exit_.value.code == 2 and "--scheduler-checkpoint: must be an integer >= 0, got -1" in err, err
  with pytest.raises(SystemExit) as exit_:  # results are filed by seed: a repeated one would merge two groups
    evaluate_main(["--task", "car-leg-narrow", "--policy", str(tmp_path), "--mode", "heuristic", "--seeds", "0", "3", "0",
                   "--json", str(tmp_path / "e.json")])
  err = capsys.readouterr().err
  assert exit_.value.code == 2 and "seeds must be distinct, got [0, 3, 0] ([0] given twice)" in err, err
  res = subprocess.run([sys.executable, os.path.join(ROOT, "train", "pipeline.py"), "--scheduler-init", "uniform",
                        "--scheduler-init-decisions", "3"],
                       capture_output=True, text=True, env=env, timeout=120)
  assert res.returncode == 2 and "--scheduler-init-decisions 3 needs --scheduler-init heuristic" in res.stderr, res.stderr
  for script, flags, msg in (("scheduler.py", ["--learning-rate", "0"], "--learning-rate: must be a positive finite"),
                             ("scheduler.py", ["--entropy-coef", "-0.1"], "--entropy-coef"),
                             ("pipeline.py", ["--scheduler-lr-schedule", "cosine"], "invalid choice: 'cosine'")):
    res = subprocess.run([sys.executable, os.path.join(ROOT, "train", script), "--task", "car-leg-narrow",
                          *(["--primitives", str(tmp_path)] if script == "scheduler.py" else []), *flags],
                         capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 2 and msg in res.stderr, res.stderr


def test_another_tasks_primitives_are_refused_by_name(tmp_path):
  """A run whose primitives belong to another task (here car-leg-stairs' 20 actuators under
  fly-walk-mount's 28) is refused with exit status 2, naming the checkpoint, the task it was trained
  on and the first tensor whose size differs, by the scheduler's training, the evaluation and the
  export alike, instead of torch's load_state_dict traceback; nothing is written."""
  env = dict(os.environ, PYTHONPATH=ROOT)
  stairs = os.path.join(ROOT, "pretrained", "car-leg-stairs")
  says = ("subtask_0/model_0.pt was trained on task 'car-leg-stairs' (sub-task 0), whose robot or observations "
          "differ from those of task 'fly-walk-mount': actor_state_dict[")
  for cmd in (["train/scheduler.py", "--primitives", stairs, "--num-envs", "2", "--log-dir", str(tmp_path),
               "--run-name", "r"],
              ["scripts/evaluate.py", "--policy", stairs, "--mode", "heuristic", "--episodes", "1", "--seconds", "0.04",
               "--json", str(tmp_path / "e.json")],
              ["scripts/export_onnx.py", "--run", stairs, "--subtask", "0"]):
    res = subprocess.run([sys.executable, os.path.join(ROOT, cmd[0]), "--task", "fly-walk-mount", "--device", "cpu",
                          *cmd[1:]], capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 2 and says in res.stderr, res.stderr
  assert not os.listdir(tmp_path)  # nothing written
  # the export checks what it was asked for before it writes a primitive's ONNX
  exported = sorted(glob.glob(os.path.join(stairs, "subtask_*", "onnx", "*")))  # a user's earlier export stays
  for flags, msg in ((["--subtask", "9"], "--subtask 9: " + stairs + " has no subtask_9/ (it has sub-tasks [0, 1])"),
                     (["--hierarchy"], "--hierarchy: no scheduler checkpoint in " + os.path.join(stairs, "scheduler"))):
    res = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "export_onnx.py"), "--task", "car-leg-stairs",
                          "--run", stairs, "--device", "cpu", *flags], capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 2 and msg in res.stderr, res.stderr
    assert sorted(glob.glob(os.path.join(stairs, "subtask_*", "onnx", "*"))) == exported


def test_scheduler_init_defaults_to_the_heuristic_warm_start():
  """--init unset: a new scheduler starts from the heuristic's warm start (it beat the uniform start
  in both GPU runs that had either, RESULTS.md), --resume continues its checkpoint (no warm start),
  and the paper's uniform start is --init uniform. train/pipeline.py resolves --scheduler-init alike."""
  sys.path.insert(0, os.path.join(ROOT, "train"))
  import scheduler as sched_cli

  def resolved(*flags):
    p = sched_cli.build_parser()
    args = p.parse_args(["--task", "car-leg-narrow", "--primitives", "x", *flags])
    sched_cli.check_init_args(p, args)
    return args.init

  assert resolved() == "heuristic" and resolved("--resume") == "uniform"
  assert resolved("--init", "uniform") == "uniform" and resolved("--init-lookahead", "3") == "heuristic"


def test_scheduler_ppo_flags_reach_its_train_cfg():
  """--learning-rate / --lr-schedule / --entropy-coef (train/pipeline.py: --scheduler-...) override
  scheduler_train_cfg's defaults (3e-4, rsl-rl's adaptive schedule, 0.01) and nothing else; unset,
  the defaults stand. A bad schedule or step is refused by name."""
  sys.path.insert(0, os.path.join(ROOT, "train"))
  import scheduler as sched_cli

  from l2r_warp.scheduler import scheduler_train_cfg

  p = sched_cli.build_parser()
  args = p.parse_args(["--task", "car-leg-narrow", "--primitives", "x", "--learning-rate", "2e-5", "--lr-schedule", "fixed"])
  alg = scheduler_train_cfg(2, **sched_cli.ppo_overrides(args))["algorithm"]
  assert (alg["learning_rate"], alg["schedule"], alg["entropy_coef"]) == (2e-5, "fixed", 0.01)
  default = scheduler_train_cfg(2, **sched_cli.ppo_overrides(p.parse_args(["--task", "car-leg-narrow", "--primitives", "x"])))
  assert (default["algorithm"]["learning_rate"], default["algorithm"]["schedule"]) == (3e-4, "adaptive")
  assert sched_cli.ppo_overrides(p.parse_args(["--task", "car-leg-narrow", "--primitives", "x", "--entropy-coef", "0"])) == {
    "entropy_coef": 0.0}
  for kw, msg in (({"schedule": "cosine"}, "schedule must be 'adaptive' or 'fixed', got 'cosine'"),
                  ({"learning_rate": 0.0}, "learning_rate must be > 0, got 0.0")):
    with pytest.raises(ValueError, match=msg):
      scheduler_train_cfg(2, **kw)


def test_checkpoints_keep_their_joint_angle_layout(tmp_path):
  """A checkpoint records how its policy observed the hinges without limits (ObsParams.joint_angles),
  and one written before that record reads as "raw". A hierarchy builds its env in its primitives'
  layout and refuses primitives that disagree; load_primitive refuses an env of the other layout."""
  import shutil

  from l2r_warp.runner import PrimitiveRunner, primitive_train_cfg
  from l2r_warp.scheduler import load_primitive, make_scheduler_env
  from l2r_warp.task import with_joint_angles
  from tasks import get_task

  narrow = get_task("car-leg-narrow")
  cfg = primitive_train_cfg(narrow, control_hidden=(16,), design_hidden=(16,), num_steps_per_env=2)
  for mode in ("raw", "sincos"):
    runner = PrimitiveRunner(make_env(with_joint_angles(narrow, mode), 2, device="cpu"), cfg, log_dir=None, device="cpu")
    for k in range(2):
      os.makedirs(tmp_path / mode / f"subtask_{k}")
      runner.save(str(tmp_path / mode / f"subtask_{k}" / "model_0.pt"))
  sincos = tmp_path / "sincos" / "subtask_0" / "model_0.pt"
  assert torch.load(sincos, map_location="cpu", weights_only=False)["infos"]["obs_joint_angles"] == "sincos"
  for k in range(2):  # the raw run as checkpoints were written before the record
    old = tmp_path / "raw" / f"subtask_{k}" / "model_0.pt"
    ckpt = torch.load(old, map_location="cpu", weights_only=False)
    assert ckpt["infos"].pop("obs_joint_angles") == "raw"
    torch.save(ckpt, old)
  senv = make_scheduler_env(narrow, str(tmp_path / "raw"), 2, device="cpu")
  mjm = senv.env.sim.mjm
  assert senv.env.obs_joint_angles == "raw"
  assert senv.env.get_observations()["state"].shape[-1] == 11 + (mjm.nq - 7) + (mjm.nv - 6) + 1  # and y (lateral)
  _, rew, _, _ = senv.step(torch.zeros(2, 1))  # the raw primitives act on the raw state
  assert torch.isfinite(rew).all()
  assert make_scheduler_env(narrow, str(tmp_path / "sincos"), 2, device="cpu").env.obs_joint_angles == "sincos"
  shutil.copytree(tmp_path / "raw" / "subtask_0", tmp_path / "mixed" / "subtask_0")
  shutil.copytree(tmp_path / "sincos" / "subtask_1", tmp_path / "mixed" / "subtask_1")
  with pytest.raises(ValueError, match="observe the hinges without limits differently"):
    make_scheduler_env(narrow, str(tmp_path / "mixed"), 2, device="cpu")
  ctl = tmp_path / "ctl.py"  # a scripted controller in sub-task 1's place: its checkpoint is not loaded, nor counted
  ctl.write_text("import torch\n\ndef zero(env, step):\n  return torch.zeros(env.num_envs, env.num_actions)\n")
  assert make_scheduler_env(narrow, str(tmp_path / "mixed"), 2, device="cpu",
                            controllers={1: f"{ctl}:zero"}).env.obs_joint_angles == "raw"
  with pytest.raises(ValueError, match="as 'raw', the env as 'sincos'"):
    load_primitive(str(tmp_path / "raw" / "subtask_0" / "model_0.pt"),
                   make_env(with_joint_angles(narrow, "sincos"), 2, device="cpu"), 0)
  # a checkpoint of the lane before its state observed y (no obs_lateral record) is refused by name
  sub0 = tmp_path / "sincos" / "subtask_0" / "model_0.pt"
  ckpt = torch.load(sub0, map_location="cpu", weights_only=False)
  assert ckpt["infos"].pop("obs_lateral") is True
  torch.save(ckpt, sub0)
  with pytest.raises(ValueError, match=r"does not observe the map's lateral structure \(the base's y, the free half-width ahead\) and the env observes it"):
    load_primitive(str(sub0), make_env(with_joint_angles(narrow, "sincos"), 2, device="cpu"), 0)


def test_exported_hierarchy_runs_without_torch_models(tmp_path, capsys):
  """export_hierarchy + OnnxHierarchy: the scheduler's choice and each control tail's action
  from onnxruntime equal torch's, and a rollout driven by the ONNX files alone matches the
  torch SchedulerEnv rollout (same seed, same choices, qpos within 1e-3 after 6 steps).
  `python -m l2r_warp.onnx_runner` reports the same rollout's S and refuses a directory without
  hierarchy.json and a task whose control inputs differ."""
  import numpy as np

  from l2r_warp.export import ControlHead, export_hierarchy
  from l2r_warp.onnx_runner import OnnxHierarchy
  from l2r_warp.runner import SchedulerRunner
  from l2r_warp.scheduler import scheduler_train_cfg

  s = _sched(interval=3, penalty=1.0)
  runner = SchedulerRunner(s, scheduler_train_cfg(2, num_steps_per_env=2, hidden=(32, 32)), log_dir=None, device="cpu")
  policy = runner.get_inference_policy(device="cpu")
  with torch.no_grad():  # a clear preference for configuration 1, so argmax is not a near-tie
    last = [m for m in policy.mlp.modules() if isinstance(m, torch.nn.Linear)][-1]
    last.bias.copy_(torch.tensor([0.0, 5.0]))
  meta = export_hierarchy(s, policy, str(tmp_path / "hier"))
  assert meta["K"] == 2 and meta["interval"] == 3 and meta["joint_angles"] == "omit"  # car-leg-narrow's
  h = OnnxHierarchy(str(tmp_path / "hier"))

  gobs = s.get_observations()
  with torch.no_grad():
    ref_choice = policy(gobs).view(-1).long().numpy()
  assert np.array_equal(h.choose(gobs["policy"].numpy()), ref_choice)
  obs = s.env.get_observations()
  with torch.no_grad():
    ref_act = ControlHead(s.primitives[1].actor)(obs["state"], obs["task"], obs["design"]).numpy()
  np_obs = {k: v.numpy() for k, v in obs.items()}
  np.testing.assert_allclose(h.control(np.array([1, 1]), np_obs), ref_act, atol=1e-5)

  # torch rollout: 2 decisions x 3 control steps
  ref_env = _sched(interval=3, penalty=1.0)
  o = ref_env.get_observations()
  torch_choices = []
  with torch.inference_mode():
    for _ in range(2):
      c = policy(o)
      torch_choices.append(c.view(-1).long().numpy())
      o, _, _, _ = ref_env.step(c)
  # ONNX rollout on a fresh env from the same seed
  onnx_env = make_env("car-leg-narrow", 2, device="cpu")
  choices, qpos = h.rollout(onnx_env, steps=6)
  assert np.array_equal(choices, np.stack(torch_choices))
  np.testing.assert_allclose(qpos, ref_env.env.sim.qpos.numpy(), atol=1e-3)
  from l2r_warp.task import with_joint_angles

  with pytest.raises(ValueError, match="as 'omit', the env as 'sincos'"):  # an env of the other state layout
    h.rollout(make_env(with_joint_angles(onnx_env.task, "sincos"), 2, device="cpu"), steps=1)

  # its command line: S of each world's first episode from evaluate.py's seeded starts, here 6 control
  # steps (0.24 s), equal to a rollout of the same starts by hand
  from l2r_warp.onnx_runner import main as onnx_main

  seeded = make_env("car-leg-narrow", 2, device="cpu")
  seeded.reset_seeded([3], 2)
  _, qpos = h.rollout(seeded, steps=6)
  by_hand = (qpos[:, 0] - seeded.x_map_start) / seeded.L_map
  assert onnx_main([str(tmp_path / "hier"), "--num-envs", "2", "--seconds", "0.24", "--seed", "3", "--device", "cpu",
                    "--json", str(tmp_path / "run.json")]) == 0
  with open(tmp_path / "run.json") as f:
    out = json.load(f)
  assert out["task"] == "car-leg-narrow" and out["horizon_s"] == pytest.approx(0.24) and len(out["choices"][0]) == 2
  np.testing.assert_allclose(out["S"], by_hand, atol=1e-4)
  for argv, says in (([str(tmp_path)], "has no hierarchy.json"),
                     ([str(tmp_path / "hier"), "--task", "fly-walk-mount"], "was exported for task 'car-leg-narrow', whose "
                      "control inputs")):
    with pytest.raises(SystemExit) as exit_:
      onnx_main([*argv, "--num-envs", "1", "--device", "cpu"])
    assert exit_.value.code == 2
    assert says in capsys.readouterr().err


def test_results_table_names_what_a_resumed_training_continued():
  """compare.py's training table: one row per component with its card, worlds, iterations, env
  steps and wall-clock; its commands, and for a --resume continuation the runs it continued, in
  order (run.json's prior_commands), and for a checkpoint copied from another sub-task what it is
  (run.json's copied_from)."""
  sys.path.insert(0, os.path.join(ROOT, "scripts"))
  from compare import training_table

  first, second = "python train/primitive.py --task T --num-envs 8", "python train/primitive.py --task T --resume"
  md = training_table({
    "primitive 0": {"device": "NVIDIA H200", "num_envs": 4096, "iterations": 60, "env_steps": 5898240,
                    "wall_clock_s": 324.0, "command": "python train/primitive.py --task T --subtask 0"},
    "primitive 1": {"device": "NVIDIA H200", "num_envs": 4096, "iterations": 400, "env_steps": 39321600,
                    "wall_clock_s": 1711.4, "command": "python train/primitive.py --task T --resume --num-envs 4096",
                    "prior_commands": [first, second]},
    "primitive 2": {"device": "NVIDIA H200", "num_envs": 4096, "iterations": 60, "env_steps": 5898240,
                    "wall_clock_s": 324.0, "command": "python train/primitive.py --task T --subtask 0",
                    "copied_from": "subtask_0 (it walks both tunnels)"}})
  assert "| primitive 1 | NVIDIA H200 | 4096 | 400 | 39,321,600 | 1711 |" in md
  assert f"- primitive 1 continued (`--resume`) the runs of `{first}`, then `{second}`" in md
  assert "primitive 0 continued" not in md
  assert "- primitive 2 is a copy of subtask_0 (it walks both tunnels)" in md and "primitive 0 is a copy" not in md


def test_reproduce_rejects_bad_settings_before_any_training(tmp_path):
  """scripts/reproduce.sh checks its settings before the benches and trainings: a PRIM_ITERATIONS
  entry that is not an integer >= 0 or -, a PRIM_SAVE_INTERVAL that is not positive, and a
  sub-task left untrained (entry 0) whose checkpoint is not in the run directory yet. Each gets
  exit status 2 and a message naming the value; nothing is trained."""
  env = dict(os.environ, PYTHONPATH=os.path.abspath(ROOT), PATH=os.path.dirname(sys.executable) + os.pathsep
             + os.environ.get("PATH", ""), TASKS="car-leg-stairs", BENCH="0", OUT_DIR=str(tmp_path / "out"))
  script = os.path.join(ROOT, "scripts", "reproduce.sh")
  for extra, msg in [({"PRIM_ITERATIONS": "60 x"}, "PRIM_ITERATIONS entries must be integers >= 0 or -, got 'x'"),
                     ({"PRIM_SAVE_INTERVAL": "0"}, "PRIM_SAVE_INTERVAL must be a positive integer, got '0'"),
                     ({"PRIM_ITERATIONS": "0 -"}, "PRIM_ITERATIONS entry 0 is 0 (not trained) but "
                      f"{tmp_path / 'out'}/runs/car-leg-stairs/pipeline/subtask_0/ has no model_"),
                     ({"STOP_AFTER": "scheduler"}, "STOP_AFTER must be empty or 'primitives', got 'scheduler'"),
                     ({"PRIM_EXTRA_2": "--action-std 0.5"}, "PRIM_EXTRA_2: car-leg-stairs has sub-tasks 0..1, so '2' is none"),
                     ({"PRIM_COPY": "1:0"}, "PRIM_COPY entries must be DST=SRC sub-task indices, got '1:0'"),
                     ({"PRIM_COPY": "1=1"}, "PRIM_COPY '1=1' copies sub-task 1 onto itself"),
                     ({"PRIM_COPY": "1=0 1=0"}, "PRIM_COPY names sub-task 1 twice as a destination"),
                     ({"PRIM_COPY": "1=0 0=1"}, "cannot be a copy itself"),
                     ({"PRIM_COPY": "2=0"}, "PRIM_COPY: car-leg-stairs has sub-tasks 0..1, so '2' is none of them"),
                     ]:
    res = subprocess.run(["bash", script], capture_output=True, text=True, env={**env, **extra}, timeout=300)
    assert res.returncode == 2 and msg in res.stderr, (extra, res.stdout[-1000:], res.stderr[-1000:])
    assert not (tmp_path / "out" / "logs").exists()


def test_reproduce_copies_a_primitive_in_place_of_another(tmp_path):
  """PRIM_COPY="1=0": sub-task 1 is not trained and needs no checkpoint of its own; after the
  primitives, sub-task 0's directory is copied in its place, byte for byte, and its run.json says
  what it is a copy of (compare.py prints that)."""
  out = tmp_path / "out"
  src = out / "runs" / "car-leg-stairs" / "pipeline" / "subtask_0"
  src.mkdir(parents=True)
  (src / "model_7.pt").write_bytes(b"weights")
  (src / "run.json").write_text(json.dumps({"command": "python train/primitive.py --subtask 0", "iterations": 7}))
  env = dict(os.environ, PYTHONPATH=os.path.abspath(ROOT), PATH=os.path.dirname(sys.executable) + os.pathsep
             + os.environ.get("PATH", ""), TASKS="car-leg-stairs", BENCH="0", OUT_DIR=str(out), PRIM_ITERATIONS="0",
             PRIM_COPY="1=0", STOP_AFTER="primitives")
  res = subprocess.run(["bash", os.path.join(ROOT, "scripts", "reproduce.sh")], capture_output=True, text=True, env=env,
                       timeout=300)
  assert res.returncode == 0, res.stdout[-1000:] + res.stderr[-1000:]
  assert "sub-task 1: not trained, a copy of sub-task 0 (PRIM_COPY)" in res.stdout, res.stdout
  dst = out / "runs" / "car-leg-stairs" / "pipeline" / "subtask_1"
  assert (dst / "model_7.pt").read_bytes() == b"weights"
  run = json.loads((dst / "run.json").read_text())
  assert run == {"command": "python train/primitive.py --subtask 0", "iterations": 7,
                 "copied_from": "subtask_0 (PRIM_COPY)"}
  assert "copied_from" not in json.loads((src / "run.json").read_text())
  assert not list((out / "logs").glob("*_primitive_*.log"))  # nothing was trained


def test_reproduce_without_a_scheduler_still_compares(tmp_path):
  """SCHED_SECONDS=0: no scheduler is trained, but the comparison runs over the primitives in the
  run directory (here the committed fly-walk-mount ones, none trained again): the task's heuristic
  and each primitive, and no hierarchy row. A negative or fractional SCHED_SECONDS is refused."""
  import shutil

  out = tmp_path / "out"
  run = out / "runs" / "fly-walk-mount" / "pipeline"
  run.mkdir(parents=True)
  for d in ("subtask_0", "subtask_1", "subtask_2"):  # subtask_2 is a link to subtask_0
    shutil.copytree(os.path.join(ROOT, "pretrained", "fly-walk-mount", d), run / d, symlinks=True)
  env = dict(os.environ, PYTHONPATH=os.path.abspath(ROOT), PATH=os.path.dirname(sys.executable) + os.pathsep
             + os.environ.get("PATH", ""), TASKS="fly-walk-mount", BENCH="0", OUT_DIR=str(out))
  script = os.path.join(ROOT, "scripts", "reproduce.sh")
  for bad in ("-1", "1.5"):
    res = subprocess.run(["bash", script], capture_output=True, text=True, env={**env, "SCHED_SECONDS": bad}, timeout=300)
    assert res.returncode == 2 and f"SCHED_SECONDS must be an integer >= 0 (0: no scheduler), got '{bad}'" in res.stderr
  res = subprocess.run(["bash", script], capture_output=True, text=True, timeout=900,
                       env={**env, "PRIM_ITERATIONS": "0 0 0", "SCHED_SECONDS": "0", "EPISODES": "1", "SEEDS": "0",
                            "EVAL_SECONDS": "0.2", "EXTRA": "--device cpu"})
  assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
  assert "SCHED_SECONDS=0: no scheduler" in res.stdout
  assert not (run / "scheduler").exists() and not (out / "logs" / "fly-walk-mount_scheduler.log").exists()
  runs = json.loads((run / "compare.json").read_text())["runs"]
  assert "hierarchy" not in runs and any(k.startswith("heuristic") for k in runs), sorted(runs)
  assert sum(k.startswith("primitive") for k in runs) == 3, sorted(runs)


def test_pipeline_copy_trains_the_others_then_copies(tmp_path, monkeypatch):
  """train/pipeline.py --copy 2=0 (PRIM_COPY's equivalent): sub-task 2 is not trained; once the
  others are, sub-task 0's directory is copied in its place (replacing what was there, with no
  temporary left) and marked copied_from, before the scheduler starts. Bad entries exit with
  status 2 and the entry in the message, before anything trains."""
  sys.path.insert(0, os.path.join(ROOT, "train"))
  import pipeline
  import primitive as prim_cli
  import scheduler as sched_cli

  trained, seen = [], {}

  def fake_train_all(args, task, run_dir, subtasks):
    for i in subtasks:
      trained.append(i)
      d = os.path.join(run_dir, f"subtask_{i}")
      os.makedirs(d)
      open(os.path.join(d, "model_3.pt"), "wb").write(f"weights {i}".encode())
      json.dump({"subtask": i}, open(os.path.join(d, "run.json"), "w"))
    stale = os.path.join(run_dir, "subtask_2")  # left by an earlier run: replaced, not merged
    os.makedirs(stale)
    open(os.path.join(stale, "model_9.pt"), "wb").write(b"stale")

  def fake_train_scheduler(args, task, run_dir, out):
    seen.update({d: sorted(os.listdir(os.path.join(run_dir, d))) for d in os.listdir(run_dir)})

  monkeypatch.setattr(prim_cli, "train_all", fake_train_all)
  monkeypatch.setattr(sched_cli, "train_scheduler", fake_train_scheduler)
  assert pipeline.main(["--task", "fly-walk-mount", "--copy", "2=0", "--device", "cpu", "--log-dir", str(tmp_path),
                        "--run-name", "p"]) == 0
  rd = tmp_path / "fly-walk-mount" / "p"
  assert trained == [0, 1]
  assert seen == {f"subtask_{i}": ["model_3.pt", "run.json"] for i in range(3)}, seen  # the copy is there first
  assert (rd / "subtask_2" / "model_3.pt").read_bytes() == b"weights 0"
  assert json.loads((rd / "subtask_2" / "run.json").read_text()) == {"subtask": 0, "copied_from": "subtask_0 (--copy)"}
  assert json.loads((rd / "subtask_0" / "run.json").read_text()) == {"subtask": 0}
  assert sorted(p.name for p in rd.iterdir()) == ["subtask_0", "subtask_1", "subtask_2"]
  from l2r_warp.cli import copy_primitive

  with pytest.raises(FileNotFoundError, match="sub-task 5 cannot be copied to 1"):
    copy_primitive(str(rd), 1, 5, "x")
  env = dict(os.environ, PYTHONPATH=ROOT)
  for flags, msg in ((["--copy", "3=0"], "--copy: fly-walk-mount has sub-tasks 0..2, so '3' is none of them"),
                     (["--copy", "2=0", "1=2"], "--copy: sub-task 2 is copied from, so it cannot be a copy itself")):
    res = subprocess.run([sys.executable, os.path.join(ROOT, "train", "pipeline.py"), "--task", "fly-walk-mount",
                          "--log-dir", str(tmp_path / "bad"), *flags], capture_output=True, text=True, env=env,
                         timeout=120)
    assert res.returncode == 2 and msg in res.stderr, res.stderr
  assert not (tmp_path / "bad").exists()


def test_detached_rejects_bad_input(tmp_path):
  """scripts/detached.sh (reproduce.sh started detached, then polled): one task per run, a poll
  needs a started run and a whole number of seconds, and a second run in the same directory is
  refused rather than mixed with the first. Each gets exit status 2 and a message; nothing starts."""
  script = os.path.join(ROOT, "scripts", "detached.sh")
  res_dir = tmp_path / "res"
  env = dict(os.environ, RES=str(res_dir))
  for args, extra, msg in [(["run"], {"TASKS": "car-leg-stairs fly-walk-mount"}, "TASKS must name one task"),
                           (["run"], {"TASKS": "fly-walk-mount", "MID_CHECKPOINTS": "15 last"},
                            "MID_CHECKPOINTS entries must be integers >= 0, got 'last'"),
                           (["poll", "60"], {}, f"nothing started in {res_dir}"),
                           (["poll", "ten"], {}, "poll SECONDS must be an integer, got 'ten'"),
                           (["launch"], {}, "usage: bash scripts/detached.sh run | poll SECONDS")]:
    res = subprocess.run(["bash", script, *args], capture_output=True, text=True, env={**env, **extra}, timeout=60)
    assert res.returncode == 2 and msg in res.stderr, (args, res.stdout, res.stderr)
    assert not (res_dir / "STARTED").exists()
  res_dir.mkdir()
  (res_dir / "STARTED").write_text("0\n")
  res = subprocess.run(["bash", script, "run"], capture_output=True, text=True, env={**env, "TASKS": "car-leg-stairs"},
                       timeout=60)
  assert res.returncode == 2 and f"{res_dir} already holds a run" in res.stderr, res.stderr
  assert not (res_dir / "detached.log").exists()


def test_detached_partial_poll_returns_finished_results(tmp_path):
  """A PARTIAL poll of a run still going (the export, say) prints the compare table, the
  diagnostic evaluation's and the MID_CHECKPOINTS evaluations' medians once they exist and packs them with the logs into
  partial_small.tgz: a lease that ends before the run still brings its numbers back."""
  import tarfile

  res_dir, collect = tmp_path / "res", tmp_path / "collect"
  run = res_dir / "runs" / "car-leg-stairs" / "pipeline"
  (run / "scheduler").mkdir(parents=True)
  (res_dir / "logs").mkdir()
  (res_dir / "logs" / "export.log").write_text("exporting\n")
  (res_dir / "detached.log").write_text("")
  (res_dir / "STARTED").write_text("0\n")
  (run / "compare.md").write_text("| car-leg-stairs | median S |\n| hierarchy | 0.5400 |\n")
  (run / "compare.json").write_text("{}")
  (run / "scheduler" / "run.json").write_text("{}")
  (run / "diag_subtask_1.json").write_text(json.dumps({"median_S": 0.531, "std_S_across_seeds": 0.002,
                                                       "seeds": {"0": {"median_S": 0.53}, "1": {"median_S": 0.532}}}))
  (run / "hierarchy_model_15.json").write_text(json.dumps({"median_S": 0.456, "std_S_across_seeds": 0.005,
                                                           "seeds": {"0": {"median_S": 0.456}}}))  # MID_CHECKPOINTS="15"
  env = dict(os.environ, RES=str(res_dir), COLLECT=str(collect), PARTIAL="1")
  res = subprocess.run(["bash", os.path.join(ROOT, "scripts", "detached.sh"), "poll", "0"], capture_output=True,
                       text=True, env=env, timeout=120)
  assert res.returncode == 0 and "[detached] still running" in res.stdout, res.stdout + res.stderr
  assert "| hierarchy | 0.5400 |" in res.stdout and "eval diag_subtask_1.json median S 0.531" in res.stdout, res.stdout
  assert "eval hierarchy_model_15.json median S 0.456" in res.stdout, res.stdout
  with tarfile.open(collect / "partial_small.tgz") as t:
    names = set(t.getnames())
  assert {"logs/export.log", "runs/car-leg-stairs/pipeline/compare.md", "runs/car-leg-stairs/pipeline/compare.json",
          "runs/car-leg-stairs/pipeline/diag_subtask_1.json", "runs/car-leg-stairs/pipeline/hierarchy_model_15.json",
          "runs/car-leg-stairs/pipeline/scheduler/run.json"} <= names


def test_side_by_side_rejects_bad_input(tmp_path):
  """scripts/side_by_side.sh (variants of one primitive trained side by side, then evaluated):
  a verb and a positive whole number of seconds, at least one variant, plain unique names, a task
  and a sub-task index each, and a poll needs a launch; a second launch in the same directory is
  refused. Each gets exit status 2 and a message naming the value; nothing starts."""
  script = os.path.join(ROOT, "scripts", "side_by_side.sh")
  ab = tmp_path / "ab"
  env = dict(os.environ, AB=str(ab))
  ok = "a:car-leg-stairs:1:"
  for args, variants, msg in [(["train", "60"], ok, "usage: bash scripts/side_by_side.sh launch SECONDS | poll SECONDS"),
                              (["launch", "0"], ok, "launch SECONDS must be a positive integer, got '0'"),
                              (["launch", "ten"], ok, "launch SECONDS must be a positive integer, got 'ten'"),
                              (["launch", "60"], "", "VARIANTS is empty"),
                              (["launch", "60"], "a b:car-leg-stairs:1:", "variant name must be a plain word"),
                              (["launch", "60"], f"{ok};a:car-leg-stairs:0:", "variant name 'a' is given twice"),
                              (["launch", "60"], "a::1:", "variant 'a' names no task"),
                              (["launch", "60"], "a:car-leg-stairs:one:", "SUBTASK must be a sub-task index, got 'one'"),
                              (["poll", "60"], ok, f"nothing launched in {ab}")]:
    res = subprocess.run(["bash", script, *args], capture_output=True, text=True, env={**env, "VARIANTS": variants},
                         timeout=60)
    assert res.returncode == 2 and msg in res.stderr, (args, variants, res.stdout, res.stderr)
    assert not (ab / "STARTED").exists()
  ab.mkdir()
  (ab / "STARTED").write_text("0\n")
  res = subprocess.run(["bash", script, "launch", "60"], capture_output=True, text=True, env={**env, "VARIANTS": ok},
                       timeout=60)
  assert res.returncode == 2 and f"{ab} already holds a comparison" in res.stderr, res.stderr
  assert not (ab / "logs").exists()


def test_a_new_training_refuses_a_directory_with_earlier_checkpoints(tmp_path):
  """train/primitive.py, train/scheduler.py and train/pipeline.py without --resume refuse a directory
  where an earlier training left checkpoints, before anything trains: its model_7.pt would stay the
  latest checkpoint (which evaluation, export and the scheduler load) beside a new model_5.pt. The
  old file is left as it was, and nothing is written beside it. detached.sh's SEED_RUN copies only
  the primitives for that reason (a seeded scheduler/ would win over the new one), and it refuses a
  SEED_RUN without any."""
  env = dict(os.environ, PYTHONPATH=ROOT)
  cases = [
    ("primitive.py", ["--task", "car-leg-narrow", "--log-dir", str(tmp_path), "--run-name", "r", "--subtask", "1"],
     tmp_path / "car-leg-narrow" / "r" / "subtask_1"),
    ("scheduler.py", ["--task", "car-leg-narrow", "--primitives", str(tmp_path / "prims")], tmp_path / "prims" / "scheduler"),
    ("pipeline.py", ["--task", "car-leg-narrow", "--log-dir", str(tmp_path), "--run-name", "p"],
     tmp_path / "car-leg-narrow" / "p" / "scheduler"),
  ]
  for script, args, d in cases:
    d.mkdir(parents=True)
    (d / "model_7.pt").write_bytes(b"earlier")
    res = subprocess.run([sys.executable, os.path.join(ROOT, "train", script), *args], capture_output=True, text=True,
                         env=env, timeout=120)
    assert res.returncode == 2 and f"{d} already holds model_7.pt of an earlier training" in res.stderr, (script, res.stderr)
    assert "Pass --resume to continue it" in res.stderr
    assert sorted(p.name for p in d.iterdir()) == ["model_7.pt"] and (d / "model_7.pt").read_bytes() == b"earlier"

  seed = tmp_path / "seed"
  (seed / "scheduler").mkdir(parents=True)
  res = subprocess.run(["bash", os.path.join(ROOT, "scripts", "detached.sh"), "run"], capture_output=True, text=True,
                       env=dict(os.environ, RES=str(tmp_path / "res"), TASKS="fly-walk-mount", SEED_RUN=str(seed)),
                       timeout=60)
  assert res.returncode == 2 and f"SEED_RUN {seed} has no subtask_<i>/" in res.stderr, res.stderr
  assert not (tmp_path / "res" / "STARTED").exists()


def _sweep_module():
  sys.path.insert(0, os.path.join(ROOT, "scripts"))
  import sweep_scheduler

  return sweep_scheduler


def test_sweep_scheduler_rejects_bad_input(tmp_path, capsys):
  """scripts/sweep_scheduler.py checks everything before it trains: NAME=FLAGS variants with plain,
  unique names (not 'best'), none setting what the sweep owns, flags that train/scheduler.py takes,
  disjoint selection and report seeds, a primitives run directory, and an --out without a sweep.
  Each is exit status 2 with a message naming the value, and --out stays untouched."""
  sw = _sweep_module()
  out = tmp_path / "sw"
  prims = os.path.join(ROOT, "pretrained", "car-leg-stairs")
  base = ["--task", "car-leg-stairs", "--primitives", prims, "--out", str(out), "--select-seeds", "3", "4",
          "--report-seeds", "0"]
  for flags, msg in [([], "give at least one --variant NAME=FLAGS"),
                     (["--variant", "a"], "--variant is given as NAME=FLAGS (FLAGS may be empty: NAME=), got 'a'"),
                     (["--variant", "a b=--small"], "--variant name must be letters, digits and _.+-"),
                     (["--variant", "a=", "--variant", "a=--small"], "got a more than once"),
                     (["--variant", "best="], "--variant name 'best' is taken"),
                     (["--variant", "a=--primitives /x"], "--variant a: --primitives is set by the sweep itself"),
                     (["--variant", "a=--log-dir=/x"], "--variant a: --log-dir is set by the sweep itself"),
                     (["--variant", "a='--small"], "--variant a: its flags \"'--small\" do not parse"),
                     (["--variant", "a=--learning-rate 0"], "--variant a: train/scheduler.py refuses its flags"),
                     (["--variant", "a=", "--report-seeds", "4", "5"], "must be disjoint"),
                     (["--variant", "a=", "--report-seeds", "0", "1", "0"], "--report-seeds must be distinct, got [0, 1, 0]"),
                     (["--variant", "a=", "--primitives", str(tmp_path)], "is not a run directory with subtask_<i>/")]:
    with pytest.raises(SystemExit) as exit_:
      sw.main([*base, *flags])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and msg in err, (flags, err)
    assert not out.exists()
  out.mkdir()
  (out / "sweep.json").write_text("{}")
  with pytest.raises(SystemExit) as exit_:
    sw.main([*base, "--variant", "a="])
  assert exit_.value.code == 2 and "already holds a sweep" in capsys.readouterr().err


def test_sweep_scheduler_chooses_on_selection_seeds():
  """The chosen checkpoint is the best by the selection seeds' median S (a tie: the later one), and
  'beats the heuristic' is compare.py's two readings: by the median over seeds, and at every seed."""
  sw = _sweep_module()
  sel = {"0": {"median_S": 0.45}, "5": {"median_S": 0.47}, "10": {"median_S": 0.47}, "15": {"median_S": 0.21}}
  assert sw.choose_checkpoint(sel) == 10
  with pytest.raises(ValueError, match="no checkpoint was evaluated"):
    sw.choose_checkpoint({})
  heur = {"median_S": 0.46, "per_seed": {"0": 0.44, "1": 0.47, "2": 0.46}}
  assert sw.beats({"median_S": 0.47, "per_seed": {"0": 0.45, "1": 0.48, "2": 0.47}}, heur) == (True, True)
  assert sw.beats({"median_S": 0.47, "per_seed": {"0": 0.45, "1": 0.46, "2": 0.47}}, heur) == (True, False)
  assert sw.beats({"median_S": 0.46, "per_seed": {"0": 0.45, "1": 0.48, "2": 0.46}}, heur) == (False, False)
  with pytest.raises(ValueError, match="seeds differ"):
    sw.beats({"median_S": 0.5, "per_seed": {"3": 0.5}}, heur)


def test_sweep_scheduler_end_to_end(tmp_path):
  """A one-variant sweep at toy sizes (2 worlds, one iteration, 1-s evaluations, CPU): the training
  over a copy of the primitives, its checkpoint judged on the selection seed only, then the chosen
  checkpoint and the heuristic on the report seed only, the training's scalars read back, and the
  chosen scheduler compact in best/scheduler/."""
  sw = _sweep_module()
  out = tmp_path / "sw"
  rc = sw.main(["--task", "car-leg-stairs", "--primitives", os.path.join(ROOT, "pretrained", "car-leg-stairs"),
                "--out", str(out), "--num-envs", "2", "--max-iterations", "1", "--save-interval", "1", "--small",
                "--device", "cpu", "--variant", "a=--init-decisions 1", "--select-seeds", "7", "--report-seeds", "0",
                "--episodes", "1", "--eval-seconds", "1"])
  s = json.loads((out / "sweep.json").read_text())
  v = s["variants"]["a"]
  assert rc == 0, (out / "a" / "train.log").read_text()[-2000:]
  assert v["train_rc"] == 0 and v["iterations"] == [0] and v["chosen"] == 0
  assert list(v["select"]["0"]["per_seed"]) == ["7"]  # chosen on the selection seed ...
  assert list(v["report_chosen"]["per_seed"]) == ["0"] and list(s["heuristic"]["per_seed"]) == ["0"]  # ... reported on the other
  assert v["report_last"] == v["report_chosen"]  # one checkpoint: the last is the chosen one
  assert v["chosen_minus_heuristic"] is None  # one episode a side: no interval (lead(), tests/test_compare.py)
  rep = json.loads((out / "a" / "report_model_0.json").read_text())
  assert v["report_chosen"]["mean_S"] == rep["mean_S"] and v["report_chosen"]["median_S"] == rep["median_S"]
  assert len(v["scalars"]["learning_rate"]) == 1 and len(v["scalars"]["entropy"]) == 1
  assert s["best"] == {"variant": "a", "iteration": 0}
  assert torch.load(out / "best" / "scheduler" / "model_0.pt", weights_only=False)["compact"]
  assert (out / "best" / "scheduler" / "warm_start.json").exists() and "| a |" in (out / "sweep.md").read_text()

"""The multi-tail primitive: distributions, epsilon-greedy, staged optimisation, design credit
assignment, and a two-iteration training run through train/primitive.py with ONNX export."""

import dataclasses
import json
import math
import os
import re
import subprocess
import sys

import numpy as np
import pytest
import torch

from l2r_warp.primitive import ControlActor, DesignBuffer, DesignTails, MultiTailPPO

ROOT = os.path.join(os.path.dirname(__file__), "..")


def _tails(J=3, T=5):
  torch.manual_seed(0)
  ranges = torch.tensor([[-1.0, 1.0], [0.0, 2.0], [-math.pi, math.pi]])[:J]
  return DesignTails(T, ranges, hidden=(16, 16), init_std=0.7)


def test_design_log_probs_and_entropies_match_torch_distributions():
  d = _tails()
  o_t = torch.randn(6, 5)
  logits = d.mask_actor(o_t)
  mask = (torch.rand(6, 3) < 0.5).float()
  ref_mask = torch.distributions.Bernoulli(logits=logits)
  assert torch.allclose(d.mask_log_prob(d.mask_dist(o_t), mask), ref_mask.log_prob(mask).sum(-1))
  assert torch.allclose(d.mask_dist(o_t).entropy().sum(-1), ref_mask.entropy().sum(-1))
  # angles: Gaussian over u, summed over the locked joints only
  u = torch.randn(6, 3)
  mean = d.angle_actor(torch.cat([o_t, mask], -1))
  ref = torch.distributions.Normal(mean, torch.full_like(mean, 0.7))
  dist = d.angle_dist(o_t, mask)
  assert torch.allclose(d.angle_log_prob(dist, u, mask), (ref.log_prob(u) * mask).sum(-1), atol=1e-6)
  assert torch.allclose(d.angle_entropy(dist, mask), (ref.entropy() * mask).sum(-1), atol=1e-6)
  # squashing maps into each joint's range and back
  a = d.squash(u)
  assert (a >= d.lo).all() and (a <= d.hi).all()
  assert torch.allclose(d.unsquash(a), u, atol=1e-4)


def test_control_log_prob_masks_locked_actuators():
  """Actuators of locked joints leave the control tail's log-probability and entropy."""
  from tensordict import TensorDict

  obs = TensorDict({"state": torch.randn(4, 6), "task": torch.randn(4, 5), "design": torch.zeros(4, 4)}, batch_size=[4])
  obs["design"][0, 0] = 1.0  # world 0 locks joint 0, which actuator 1 drives
  actor = ControlActor(obs, {"actor": ["state", "task", "design"]}, "actor", 3, act_joint=[-1, 0, 1], num_locks=2,
                       hidden_dims=[16], distribution_cfg={"class_name": "GaussianDistribution", "init_std": 0.5})
  actions = actor(obs, stochastic_output=True)
  normal = actor.distribution._distribution
  per_dim = normal.log_prob(actions)
  lp = actor.get_output_log_prob(actions)
  assert torch.allclose(lp[0], per_dim[0, [0, 2]].sum())
  assert torch.allclose(lp[1:], per_dim[1:].sum(-1))
  assert torch.allclose(actor.output_entropy[0], normal.entropy()[0, [0, 2]].sum())


class _FakeAlg(MultiTailPPO):
  """MultiTailPPO's design machinery without PPO's control part."""

  def __init__(self, design, num_envs, **kw):
    self.device = "cpu"
    self.design = design
    self.num_envs = num_envs
    self.eps_greedy, self.eps_start, self.eps_end = kw.get("eps_greedy", True), 0.05, 0.01
    self.stage_opt, self.stage_opt_start_steps = kw.get("stage_opt", True), kw.get("start", 100)
    self.total_steps = 1000
    self.env_steps = 0


def test_epsilon_greedy_rate_and_schedule():
  d = _tails()
  alg = _FakeAlg(d, 1)
  n = 20000
  _, greedy = alg.sample_design(torch.randn(n, 5), eps=0.3)
  rate = greedy.float().mean().item()
  assert abs(rate - 0.3) < 4 * math.sqrt(0.3 * 0.7 / n)
  # greedy rows are uniform: the mask is a fair coin whatever the policy says
  with torch.no_grad():
    d.mask_actor[-1].bias.fill_(10.0)  # the policy always locks
  new, greedy = alg.sample_design(torch.randn(n, 5), eps=0.5)
  assert new["mask"][~greedy].mean().item() > 0.99
  assert abs(new["mask"][greedy].mean().item() - 0.5) < 0.02
  # linear decay from eps_start to eps_end over total_steps; off with the switch
  assert alg.eps == pytest.approx(0.05)
  alg.env_steps = 500
  assert alg.eps == pytest.approx(0.03)
  alg.env_steps = 5000
  assert alg.eps == pytest.approx(0.01)
  alg.eps_greedy = False
  assert alg.eps == 0.0


def test_angle_tail_frozen_until_stage_opt_start():
  """Before stage_opt_start_steps the angle tail's parameters do not move; after, they do;
  with --no-stage-opt they move from the start. The mask tail trains throughout."""
  d = _tails()
  alg = _FakeAlg(d, 8, start=100)
  alg.clip_param, alg.value_loss_coef, alg.max_grad_norm, alg.is_multi_gpu = 0.2, 1.0, 1.0, False
  alg.design_epochs, alg.design_mini_batches, alg.design_entropy_coef = 2, 2, 0.01
  alg.mask_optimizer = torch.optim.Adam(list(d.mask_actor.parameters()) + list(d.mask_critic.parameters()), lr=1e-2)
  alg.angle_optimizer = torch.optim.Adam(list(d.angle_actor.parameters()) + list(d.angle_critic.parameters()), lr=1e-2)
  alg.buffer = DesignBuffer(32, 5, 3, "cpu")

  def fill():
    new, _ = alg.sample_design(torch.randn(16, 5))
    alg.buffer.add(torch.ones(16, dtype=torch.bool), ret=torch.randn(16) * 10, **new)

  def snapshot(m):
    return [p.detach().clone() for p in m.parameters()]

  def moved(before, m):
    return any(not torch.equal(a, b) for a, b in zip(before, m.parameters()))

  for steps, frozen in ((0, True), (99, True), (100, False)):
    alg.env_steps = steps
    assert alg.angle_frozen is frozen
    fill()
    a0, m0 = snapshot(d.angle_actor), snapshot(d.mask_actor)
    alg._design_update("mask")
    if not alg.angle_frozen:
      alg._design_update("angle")
    alg.buffer.clear()
    assert moved(m0, d.mask_actor)
    assert moved(a0, d.angle_actor) is (not frozen)
  alg.stage_opt = False
  alg.env_steps = 0
  assert not alg.angle_frozen


def test_stored_design_log_probs_are_the_epsilon_greedy_behaviour_policy():
  """The PPO ratio of the design tails divides by the probability the design was actually drawn
  with: the mixture (1 - eps) pi + eps uniform. Importance weights 1 / mu of the draws must then
  integrate to the counting measure over masks (each of the 2^J patterns: E[1{m = k} / mu(m)] = 1)
  and, for the angles given a mask, E[g(u) / mu(u | m)] = int g = 1 for a probability density g."""
  d = _tails()
  with torch.no_grad():  # a policy far from uniform, so that pi alone would be visibly wrong
    d.mask_actor[-1].bias.copy_(torch.tensor([3.0, -2.0, 0.5]))
    d.angle_actor[-1].bias.copy_(torch.tensor([1.5, -1.0, 0.0]))
  alg = _FakeAlg(d, 1)
  n, eps = 200_000, 0.3
  torch.manual_seed(1)
  new, _ = alg.sample_design(torch.zeros(n, 5), eps=eps)
  m = new["mask"]
  w = torch.exp(-new["logp_mask"].double())
  code = (m * torch.tensor([1.0, 2.0, 4.0])).sum(-1).long()
  for k in range(8):
    x = w * (code == k)
    assert abs(x.mean().item() - 1.0) < 5 * x.std().item() / math.sqrt(n), k
  # angles of the rows that lock joint 0 only: g = N(0, 1) in u
  rows = code == 1
  u = new["u"][rows, 0].double()
  x = torch.exp(-0.5 * u**2) / math.sqrt(2 * math.pi) * torch.exp(-new["logp_angle"][rows].double())
  assert abs(x.mean().item() - 1.0) < 5 * x.std().item() / math.sqrt(rows.sum().item())
  # without exploration the stored log-probabilities are the policy's own
  new, _ = alg.sample_design(torch.zeros(64, 5), eps=0.0)
  assert torch.allclose(new["logp_mask"], d.mask_log_prob(d.mask_dist(torch.zeros(64, 5)), new["mask"]))


def test_design_update_learns_a_real_signal_and_its_logits_stay_bounded():
  """Return = 30 x (joint 0 locked) + noise (std 57, the spread of an untrained controller's
  returns): the mask tail must learn to lock joint 0, and stay finite and bounded while the
  epsilon-greedy draws keep disagreeing with it. (Dividing by pi instead of the behaviour mixture
  let those draws push the logits up without bound, to NaN within ~50 updates.)"""
  torch.manual_seed(0)
  J, T, n = 6, 5, 200
  d = DesignTails(T, torch.tensor([[-0.8, 0.8]] * J), hidden=(64, 64))
  alg = _FakeAlg(d, n, start=10**9)
  alg.clip_param, alg.value_loss_coef, alg.max_grad_norm, alg.is_multi_gpu = 0.2, 1.0, 1.0, False
  alg.design_epochs, alg.design_mini_batches, alg.design_entropy_coef = 5, 4, 0.01
  alg.mask_optimizer = torch.optim.Adam(list(d.mask_actor.parameters()) + list(d.mask_critic.parameters()), lr=3e-3)
  alg.buffer = DesignBuffer(n, T, J, "cpu")
  o = torch.randn(1, T).expand(n, T).clone()
  peak = 0.0
  for _ in range(80):
    new, _ = alg.sample_design(o, eps=0.05)
    ret = 30.0 * new["mask"][:, 0] + 57.0 * torch.randn(n)
    alg.buffer.add(torch.ones(n, dtype=torch.bool), ret=ret, **new)
    alg._design_update("mask")
    alg.buffer.clear()
    with torch.no_grad():
      logits = d.mask_actor(o[:1])[0]
    assert torch.isfinite(logits).all()
    peak = max(peak, logits.abs().max().item())
  assert torch.sigmoid(logits[0]).item() > 0.9
  assert peak < 15.0, peak


def test_design_target_is_the_episode_return():
  """A synthetic episode: rewards r_t over T steps, then done. The finished design transition
  carries R = sum_t gamma^t r_t (the design critics' target); an unfinished one is not used."""
  d = _tails()
  alg = _FakeAlg(d, 2)
  alg.gamma = 0.9
  alg.buffer = DesignBuffer(8, 5, 3, "cpu")
  z = lambda *s: torch.zeros(2, *s)  # noqa: E731
  alg.pending = {"o_t": z(5), "mask": z(3), "u": z(3), "logp_mask": z(), "logp_angle": z(), "v_mask": z(), "v_angle": z()}
  alg._ret, alg._disc = z(), torch.ones(2)
  rewards = [1.0, 2.0, -0.5, 3.0]
  for t, r in enumerate(rewards):
    done = torch.tensor([t == len(rewards) - 1, False])
    alg._ret += alg._disc * torch.tensor([r, r])
    alg._disc *= alg.gamma
    alg.buffer.add(done, ret=alg._ret, **alg.pending)
    alg._ret.masked_fill_(done, 0.0)
    alg._disc.masked_fill_(done, 1.0)
  expected = sum(0.9**t * r for t, r in enumerate(rewards))
  assert alg.buffer.count.item() == 1
  assert alg.buffer.ret[0].item() == pytest.approx(expected)
  assert alg._ret[0].item() == 0.0 and alg._ret[1].item() == pytest.approx(expected)


def test_train_primitive_cli_two_iterations_and_onnx(tmp_path):
  """Two iterations with 8 worlds through train/primitive.py: a checkpoint and ONNX files
  whose outputs onnxruntime reproduces from the torch modules."""
  import onnxruntime as ort

  env = dict(os.environ, PYTHONPATH=ROOT)
  cmd = [sys.executable, os.path.join(ROOT, "train", "primitive.py"), "--task", "car-leg-stairs", "--num-envs", "8",
         "--max-iterations", "2", "--device", "cpu", "--small", "--log-dir", str(tmp_path), "--run-name", "r",
         "--action-std", "0.4", "--entropy-coef", "0"]
  res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
  assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
  out = tmp_path / "car-leg-stairs" / "r" / "subtask_0"
  ckpt = out / "model_1.pt"
  assert ckpt.exists() and not list(out.glob("*.tmp-*"))
  meta = json.loads((out / "onnx" / "primitive.json").read_text())
  assert meta["task"] == "car-leg-stairs" and len(meta["lockable_joints"]) == 20
  # design.jsonl: one row per checkpoint, the last one at the last iteration; every world starts
  # at the same pose here, so a joint is locked in the deterministic configuration iff p > 0.5
  rows = [json.loads(line) for line in (out / "design.jsonl").read_text().splitlines()]
  last = rows[-1]
  assert last["iteration"] == 1 and last["env_steps"] == 2 * 24 * 8
  assert list(last["p_lock"]) == meta["lockable_joints"]
  assert sorted([*last["locked_deg"], *last["free"]]) == sorted(meta["lockable_joints"])
  clear = {n for n, p in last["p_lock"].items() if abs(p - 0.5) > 1e-5}  # not rounded onto 0.5
  assert {n for n in clear if last["p_lock"][n] > 0.5} == set(last["locked_deg"]) & clear
  assert all(abs(a) <= 45.0 + 1e-3 for n, a in last["locked_deg"].items() if not n.endswith("_wheel"))
  info = json.loads((out / "run.json").read_text())
  assert info["command"].startswith("python ") and "train/primitive.py --task car-leg-stairs" in info["command"]
  assert info["iterations"] == 2 and info["env_steps"] == 2 * 24 * 8 and info["num_envs"] == 8
  assert 0 < info["wall_clock_s"] < 900 and info["versions"]["mujoco-warp"]

  # rebuild the torch modules from the checkpoint and compare with onnxruntime
  from l2r_warp.export import AngleHead, ControlHead, MaskHead
  from l2r_warp.env import make_env
  from l2r_warp.runner import PrimitiveRunner, primitive_train_cfg
  from tasks import get_task

  task = get_task("car-leg-stairs")
  e = make_env(task.id, 2, device="cpu")
  cfg = primitive_train_cfg(task, control_hidden=(256, 256), design_hidden=(128, 128), action_std=0.4, entropy_coef=0.0)
  runner = PrimitiveRunner(e, cfg, log_dir=None, device="cpu")
  assert torch.equal(runner.alg.get_policy().distribution.std_param, torch.full((20,), 0.4))
  assert runner.alg.entropy_coef == 0.0 and primitive_train_cfg(task)["algorithm"]["entropy_coef"] == 0.02
  runner.load(str(ckpt))
  alg = runner.alg
  # --action-std 0.4 started the noise there: 40 updates move it by far less than back to the default 1.0
  assert float(alg.get_policy().distribution.std_param.detach().mean()) < 0.7
  rng = np.random.default_rng(0)
  T, J, S = 75, 20, e.get_observations()["state"].shape[-1]
  task_in = rng.normal(size=(4, T)).astype(np.float32)
  mask_in = (rng.random((4, J)) < 0.5).astype(np.float32)
  state_in = rng.normal(size=(4, S)).astype(np.float32)
  design_in = np.concatenate([mask_in, rng.normal(size=(4, J)).astype(np.float32)], 1)
  with torch.no_grad():
    ref_mask = MaskHead(alg.design)(torch.from_numpy(task_in)).numpy()
    ref_angle = AngleHead(alg.design)(torch.from_numpy(task_in), torch.from_numpy(mask_in)).numpy()
    ref_ctrl = ControlHead(alg.get_policy())(*(torch.from_numpy(x) for x in (state_in, task_in, design_in))).numpy()
  run = lambda f, feeds: ort.InferenceSession(str(out / "onnx" / f)).run(None, feeds)[0]  # noqa: E731
  np.testing.assert_allclose(run("mask.onnx", {"task": task_in}), ref_mask, atol=1e-5)
  np.testing.assert_allclose(run("angle.onnx", {"task": task_in, "mask": mask_in}), ref_angle, atol=1e-5)
  np.testing.assert_allclose(run("control.onnx", {"state": state_in, "task": task_in, "design": design_in}), ref_ctrl,
                             atol=1e-4)
  # the exported deterministic configuration is the tails' output at the sub-task start
  assert len(meta["deterministic_configuration"]["mask"]) == J


def test_resume_goes_on_from_the_curriculum_levels(tmp_path):
  """A primitive's checkpoint keeps each world's terrain-curriculum level (design.jsonl their
  mean), and --resume puts them back: the same number of worlds as they were saved, another
  number drawn from them. Without this a resumed walker restarts at U(0, start)."""
  from l2r_warp.env import make_env
  from l2r_warp.runner import PrimitiveRunner, latest_checkpoint, primitive_train_cfg

  def runner(n, seed):
    env = make_env("car-leg-stairs", n, device="cpu", seed=seed, subtask=1, curriculum=True)
    cfg = primitive_train_cfg(env.task, control_hidden=(32, 32), design_hidden=(32, 32), num_steps_per_env=2,
                              save_interval=1)
    return env, PrimitiveRunner(env, cfg, log_dir=str(tmp_path), device=env.sim.device)

  env, first = runner(2, 0)
  env.restore_terrain_scale(torch.tensor([0.8, 0.9]))  # levels well above the start's U(0, 0.5)
  first.learn(1)
  saved = env.terrain_scale.clone()
  ckpt = torch.load(latest_checkpoint(str(tmp_path)), map_location="cpu", weights_only=False)
  assert torch.equal(ckpt["infos"]["terrain_scale"], saved) and (saved >= 0.7 - 1e-6).all()
  row = json.loads((tmp_path / "design.jsonl").read_text().splitlines()[-1])
  assert row["mean_terrain_scale"] == pytest.approx(float(saved.mean()), abs=1e-4)
  env2, again = runner(2, 5)
  assert not torch.equal(env2.terrain_scale, saved)
  again.resume(str(tmp_path))
  assert torch.equal(env2.terrain_scale, saved)
  env3, more = runner(5, 6)
  more.resume(str(tmp_path))
  assert all(any(abs(v - w) < 1e-6 for w in saved.tolist()) for v in env3.terrain_scale.tolist())


def test_resume_continues_the_run(tmp_path):
  """--resume loads the latest checkpoint and goes on from the next iteration; run.json then
  counts the iterations and env steps of both parts (each at its own number of worlds: 4, then
  2), sums their wall-clock and lists the first part's command. A compact copy of the run
  (scripts/compact_checkpoint.py) holds the same primitive and resumes as well, and without step
  flags PPO goes on at the step schedule the checkpoint was trained with."""
  env = dict(os.environ, PYTHONPATH=ROOT)
  cmd = [sys.executable, os.path.join(ROOT, "train", "primitive.py"), "--task", "car-leg-stairs", "--num-envs", "4",
         "--num-steps-per-env", "4", "--max-iterations", "1", "--device", "cpu", "--small", "--log-dir", str(tmp_path),
         "--run-name", "r", "--save-interval", "1"]
  out = tmp_path / "car-leg-stairs" / "r" / "subtask_0"
  res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
  assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
  first = json.loads((out / "run.json").read_text())
  assert first["iterations"] == 1 and (out / "model_0.pt").exists()
  # a checkpoint of another network size is refused by name (not torch's wall of size mismatches), nothing written
  res = subprocess.run([c for c in cmd if c != "--small"] + ["--resume"], capture_output=True, text=True, env=env,
                       timeout=900)
  assert res.returncode != 0 and "does not fit this run's network" in res.stderr, res.stderr[-3000:]
  assert "(256,)" in res.stderr and "(1024,)" in res.stderr and "Traceback" not in res.stderr, res.stderr[-3000:]
  assert sorted(p.name for p in out.glob("model_*.pt")) == ["model_0.pt"]
  # and one of the other observation layout (the task's leaves the wheels' angles out; --joint-angles sincos)
  assert torch.load(out / "model_0.pt", map_location="cpu", weights_only=False)["infos"]["obs_joint_angles"] == "omit"
  res = subprocess.run(cmd + ["--resume", "--joint-angles", "sincos"], capture_output=True, text=True, env=env,
                       timeout=900)
  assert res.returncode != 0 and "as 'omit', not --joint-angles sincos" in res.stderr, res.stderr[-3000:]
  assert sorted(p.name for p in out.glob("model_*.pt")) == ["model_0.pt"]
  two = [*cmd[:4], "--num-envs", "2", *cmd[6:]]
  res = subprocess.run(two + ["--resume", "--action-std", "0.3", "--lr-schedule", "fixed", "--learning-rate", "1e-4"],
                       capture_output=True, text=True, env=env, timeout=900)
  assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
  assert "resuming from" in res.stdout and (out / "model_1.pt").exists()
  before = re.search(r"action std reset from ([0-9.]+) \(mean\) to 0.3", res.stdout)
  assert before and abs(float(before.group(1)) - 1.0) < 0.1  # one iteration from the default 1.0
  ckpt = torch.load(out / "model_1.pt", map_location="cpu", weights_only=False)
  assert ckpt["iter"] == 1
  assert [g["lr"] for g in ckpt["optimizer_state_dict"]["param_groups"]] == [1e-4]  # fixed, over the resumed optimizer's
  assert float(ckpt["actor_state_dict"]["distribution.std_param"].mean()) < 0.65  # reset to 0.3, then 20 updates
  both = json.loads((out / "run.json").read_text())
  assert both["iterations"] == 2 and both["env_steps"] == 1 * 4 * 4 + 1 * 4 * 2 and both["num_envs"] == 2
  assert both["wall_clock_s"] > first["wall_clock_s"] and "--resume" in both["command"]
  assert both["prior_commands"] == [first["command"]]

  # a compact copy (what a GPU machine that may be taken back can return): no optimizer state,
  # float16 weight matrices within float16 rounding of the originals, the same primitive
  from l2r_warp.env import make_env
  from l2r_warp.runner import COMPACT_MIN_NUMEL
  from l2r_warp.scheduler import load_primitive

  carry = tmp_path / "carry"
  res = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "compact_checkpoint.py"),
                        str(tmp_path / "car-leg-stairs" / "r"), str(carry / "car-leg-stairs" / "r")],
                       capture_output=True, text=True, env=env, timeout=300)
  assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
  small = carry / "car-leg-stairs" / "r" / "subtask_0"
  comp = torch.load(small / "model_1.pt", map_location="cpu", weights_only=False)
  assert (small / "run.json").exists() and (small / "design.jsonl").exists()
  assert not [k for k in comp if k.endswith("optimizer_state_dict")] and comp["iter"] == 1
  halves = 0
  for part in ("actor_state_dict", "critic_state_dict", "design_state_dict"):
    for k, v in ckpt[part].items():
      c = comp[part][k]
      if v.is_floating_point() and v.numel() >= COMPACT_MIN_NUMEL:
        assert c.dtype == torch.float16
        halves += 1
        assert torch.all((c.float() - v).abs() <= v.abs() * 2.0**-11 + 2.0**-24), k  # round to nearest, 11-bit mantissa
      else:
        assert torch.equal(c, v), k
  assert halves >= 2  # the 256 x 256 hidden layers of --small at least
  e = make_env("car-leg-stairs", 4, device="cpu", seed=3, subtask=0)
  orig, back = load_primitive(str(out / "model_1.pt"), e, 0), load_primitive(str(small / "model_1.pt"), e, 0)
  obs = e.get_observations()
  a, b = orig.control(obs), back.control(obs)
  assert torch.allclose(a, b, atol=2e-2) and not torch.allclose(a, torch.zeros_like(a), atol=2e-2)
  assert torch.allclose(orig.angles, back.angles, atol=2e-2)  # (the mask is p > 0.5 of a barely trained tail: not compared)
  # a run whose latest checkpoint is compact already (carried, not trained since) compacts again as a copy
  again = tmp_path / "again"
  res = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "compact_checkpoint.py"),
                        str(carry / "car-leg-stairs" / "r"), str(again)], capture_output=True, text=True, env=env, timeout=300)
  assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
  copied = torch.load(again / "subtask_0" / "model_1.pt", map_location="cpu", weights_only=False)
  assert copied["compact"] == comp["compact"] and all(torch.equal(copied["actor_state_dict"][k], v)
                                                      for k, v in comp["actor_state_dict"].items())
  # --resume from the compact copy: fresh optimizers (saved again), the next iteration, run.json counting on
  res = subprocess.run([*cmd[:-6], "--log-dir", str(carry), "--run-name", "r", "--save-interval", "1", "--resume"],
                       capture_output=True, text=True, env=env, timeout=900)
  assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
  third = torch.load(small / "model_2.pt", map_location="cpu", weights_only=False)
  assert third["iter"] == 2 and "optimizer_state_dict" in third and not third.get("compact")
  # without step flags it goes on as model_1 was trained (fixed at 1e-4), not at the task's adaptive 3e-4
  assert "--resume: PPO goes on at a fixed step of 0.0001 and entropy coefficient 0.02" in res.stdout, res.stdout[-3000:]
  assert [g["lr"] for g in third["optimizer_state_dict"]["param_groups"]] == [1e-4]
  third_info = json.loads((small / "run.json").read_text())
  assert third_info["iterations"] == 3 and third_info["env_steps"] == 16 + 8 + 16
  assert third_info["prior_commands"] == [first["command"], both["command"]]


def test_train_primitive_stops_at_its_time_budget(tmp_path):
  """--max-seconds: with a budget shorter than one iteration, training stops after iteration 0
  of 50 and still writes its final checkpoint, design row and ONNX export."""
  cmd = [sys.executable, os.path.join(ROOT, "train", "primitive.py"), "--task", "car-leg-stairs", "--num-envs", "4",
         "--max-iterations", "50", "--max-seconds", "0.001", "--num-steps-per-env", "4", "--device", "cpu", "--small",
         "--stage-opt-start-steps", "8", "--log-dir", str(tmp_path), "--run-name", "t"]
  res = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=ROOT), timeout=900)
  assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
  out = tmp_path / "car-leg-stairs" / "t" / "subtask_0"
  assert sorted(p.name for p in out.glob("model_*.pt")) == ["model_0.pt"]
  assert "time budget of 0 s reached after iteration 0" in res.stdout
  assert "16 env steps" in res.stdout  # 4 worlds x 4 steps: one iteration
  assert json.loads((out / "design.jsonl").read_text().splitlines()[-1])["iteration"] == 0
  assert (out / "onnx" / "primitive.json").exists()
  ckpt = torch.load(out / "model_0.pt", weights_only=False)
  assert ckpt["infos"]["train_cfg"]["algorithm"]["stage_opt_start_steps"] == 8 and ckpt["env_steps"] == 16


def test_expert_configuration_trains_only_the_control_tail(tmp_path):
  """--configuration expert: every episode runs the sub-task's domain-expert configuration; the
  checkpoint, design.jsonl, the exported mask/angle heads and the scheduler's view of the
  primitive all carry exactly that configuration."""
  import onnxruntime as ort

  from l2r_warp.env import make_env
  from l2r_warp.scheduler import load_primitive

  cmd = [sys.executable, os.path.join(ROOT, "train", "primitive.py"), "--task", "car-leg-stairs", "--subtask", "1",
         "--num-envs", "4", "--max-iterations", "2", "--num-steps-per-env", "4", "--configuration", "expert",
         "--no-warm-start", "--device", "cpu", "--small", "--log-dir", str(tmp_path), "--run-name", "x"]
  res = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=ROOT), timeout=900)
  assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
  out = tmp_path / "car-leg-stairs" / "x" / "subtask_1"
  assert not (out / "warm_start.json").exists() and "warm start" not in res.stdout  # --no-warm-start: from scratch
  env = make_env("car-leg-stairs", 2, device="cpu", subtask=1)
  mask, angles = env.configuration_tensors(env.task.subtasks[1].expert)  # the walker
  ckpt = torch.load(out / "model_1.pt", weights_only=False)
  assert ckpt["fixed_design"]["mask"] == mask.tolist()
  assert np.allclose(ckpt["fixed_design"]["angles"], angles.numpy(), atol=1e-6)
  row = json.loads((out / "design.jsonl").read_text().splitlines()[-1])
  names = env.sim.lockable
  assert row["p_lock"] == {n: float(m) for n, m in zip(names, mask.tolist())}
  assert row["free"] == [n for n, m in zip(names, mask.tolist()) if not m]
  task_in = np.random.default_rng(0).normal(size=(3, 75)).astype(np.float32)
  p = ort.InferenceSession(str(out / "onnx" / "mask.onnx")).run(None, {"task": task_in})[0]
  a = ort.InferenceSession(str(out / "onnx" / "angle.onnx")).run(None, {"task": task_in, "mask": p})[0]
  assert p.shape == (3, 20) and np.array_equal(p, np.tile(mask.float().numpy(), (3, 1)))
  assert np.allclose(a, np.tile(angles.numpy(), (3, 1)), atol=1e-6)
  prim = load_primitive(str(out / "model_1.pt"), env, 1)
  assert torch.equal(prim.mask, mask.float()) and torch.allclose(prim.angles, angles, atol=1e-6)


def test_primitive_train_cfg_refuses_a_bad_step_or_schedule():
  """primitive_train_cfg (the library call behind train/primitive.py, whose argparse refuses these
  first) takes the task's step unless given one, and refuses a schedule other than rsl-rl's two and
  a step that is not > 0, by name."""
  from l2r_warp.runner import primitive_train_cfg
  from tasks import get_task

  task = get_task("car-leg-stairs")
  alg = primitive_train_cfg(task)["algorithm"]
  assert (alg["learning_rate"], alg["schedule"]) == (task.train.learning_rate, "adaptive")
  alg = primitive_train_cfg(task, learning_rate=2e-5, lr_schedule="fixed")["algorithm"]
  assert (alg["learning_rate"], alg["schedule"]) == (2e-5, "fixed")
  for kw, msg in (({"lr_schedule": "cosine"}, "lr_schedule must be 'adaptive' or 'fixed', got 'cosine'"),
                  ({"learning_rate": 0.0}, "learning_rate must be > 0, got 0.0"),
                  ({"learning_rate": -1e-4}, "learning_rate must be > 0, got -0.0001")):
    with pytest.raises(ValueError, match=re.escape(msg)):
      primitive_train_cfg(task, **kw)


@pytest.mark.parametrize("args,msg", [
  (["--task", "nope"], "unknown task"),
  (["--task", "nope.py"], "task file 'nope.py' does not exist"),
  (["--max-seconds", "0"], "positive"),
  (["--action-std", "0"], "positive"),
  (["--entropy-coef", "-0.1"], ">= 0"),
  (["--configuration", "random"], "invalid choice"),
  (["--stage-opt-start-steps", "0"], "positive integer"),
  (["--task", "car-leg-stairs", "--subtask", "9"], "--subtask must be in"),
  (["--num-envs", "0"], "positive integer"),
  (["--max-iterations", "-3"], "must be an integer >= 0, got -3"),
  (["--init-steps", "5"], "--init-steps 5 needs --init-controller"),
  (["--init-dagger", "2"], "--init-dagger 2 needs --init-controller"),
  (["--init-noise", "0.1"], "--init-noise 0.1 needs --init-controller"),
  (["--init-updates", "5"], "--init-updates 5 needs --init-controller"),
  (["--max-iterations", "0"], "--max-iterations 0 (the warm start alone) needs --init-controller"),
  (["--init-controller", "examples/fly_walk_scripted.py:flight_policy", "--configuration", "expert",
    "--init-updates", "0"], "positive integer"),
  (["--learning-rate", "0"], "positive"),
  (["--lr-schedule", "cosine"], "invalid choice"),
  (["--init-controller", "examples/fly_walk_scripted.py:flight_policy", "--configuration", "expert",
    "--init-noise", "-0.1"], ">= 0"),
  (["--init-controller", "examples/fly_walk_scripted.py:flight_policy", "--configuration", "expert",
    "--init-dagger", "-1"], "--init-dagger must be >= 0, got -1"),
  (["--init-controller", "examples/fly_walk_scripted.py:trot_feedback"], "needs --configuration expert"),
  (["--init-controller", "examples/fly_walk_scripted.py:trot_feedback", "--configuration", "expert", "--resume",
    "--run-name", "r"], "--resume continues one"),
  (["--init-controller", "examples/fly_walk_scripted.py:trot_feedback", "--configuration", "expert", "--all-subtasks"],
   "not --all-subtasks"),
  (["--init-controller", "nope.py:f", "--configuration", "expert"], "controller file 'nope.py' does not exist"),
  (["--init-controller", "examples/fly_walk_scripted.py:nope", "--configuration", "expert"], "no callable 'nope'"),
  (["--init-controller", "examples/fly_walk_scripted.py", "--configuration", "expert"], "PATH.py:NAME"),
  (["--init-controller", "examples/fly_walk_scripted.py:trot_feedback", "--configuration", "expert", "--no-warm-start"],
   "--no-warm-start trains from scratch and --init-controller warm-starts: pass one of them"),
  (["--task", "car-leg-narrow", "--subtask", "1", "--configuration", "expert", "--no-warm-start", "--init-steps", "5"],
   "--init-steps 5 needs --init-controller"),
  (["--task", "car-leg-narrow", "--subtask", "1", "--init-dagger", "1"],
   "--init-dagger 1 needs --init-controller, or a warm start the task declares for the sub-task (with "
   "--configuration expert, not --resume)"),
  (["--task", "car-leg-narrow", "--subtask", "0", "--configuration", "expert", "--max-iterations", "0"],
   "--max-iterations 0 (the warm start alone) needs --init-controller"),
  (["--task", "car-leg-narrow", "--all-subtasks", "--configuration", "expert", "--max-iterations", "0"],
   "needs a warm start for every sub-task trained; car-leg-narrow declares none for sub-task 0 (plane)"),
  (["--device", "cuda0"], "--device must be cpu or cuda[:N], got 'cuda0'"),
  (["--device", "cuda:97"], "--device cuda:97: this machine has "),  # no CUDA device, or fewer than 98
  (["--all-subtasks", "--gpus", "97"], "--gpus 97: this machine has "),
  (["--all-subtasks", "--gpus", "-1"], "--gpus -1: a CUDA device index must be >= 0"),
  (["--resume", "--run-name", "nope", "--log-dir", "/nonexistent-l2r-runs"],
   "--resume: no model_*.pt checkpoint in /nonexistent-l2r-runs/car-leg-stairs/nope/subtask_0"),
])
def test_train_primitive_rejects_bad_input(args, msg):
  res = subprocess.run([sys.executable, os.path.join(ROOT, "train", "primitive.py"), *args], capture_output=True,
                       text=True, env=dict(os.environ, PYTHONPATH=ROOT), timeout=120)
  assert res.returncode == 2 and msg in res.stderr


def test_a_warm_started_primitive_fine_tunes_at_a_small_action_std(tmp_path):
  """train/primitive.py --configuration expert on a sub-task whose task declares a warm start
  (car-leg-narrow's lane: tasks/car_leg.py LANE_START), without --init-controller, --action-std or
  --lr-schedule: the primitive starts from the declared clone, with the --init-* flags given over
  the declaration's fields and the others (its noise 0.05) kept, and PPO starts around the clone at
  action std 0.2, not the task's 1.0, and takes fixed steps of 1e-5, not rsl-rl's adaptive ones,
  and says all three; the checkpoint, after one PPO update, holds 0.2 within 0.01 on every actuator
  and Adam's step is still 1e-5 (the adaptive schedule moves it after every minibatch). (At 1.0,
  PPO crashed the lane clone within three iterations, RESULTS.md session 37; one adaptive
  iteration undid it, session 38.) warm_start.json records where the recipe came from and the
  recipe as run."""
  from tasks.car_leg import LANE_START

  res = subprocess.run([sys.executable, os.path.join(ROOT, "train", "primitive.py"), "--task", "car-leg-narrow",
                        "--subtask", "1", "--configuration", "expert", "--init-steps", "4", "--init-dagger", "0",
                        "--init-updates", "50", "--num-envs", "2", "--small", "--max-iterations", "1",
                        "--num-steps-per-env", "2", "--device", "cpu", "--log-dir", str(tmp_path), "--run-name", "w"],
                       capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=ROOT), timeout=600)
  assert res.returncode == 0, res.stderr[-3000:]
  assert (f"sub-task 1 (lane) starts from the warm start its task declares: a clone of {LANE_START.controller} (4 "
          f"steps, 0 DAgger rounds, noise 0.05, 50 updates") in res.stdout, res.stdout[-3000:]
  assert "explores around the clone at action std 0.2" in res.stdout
  assert "fine-tunes the clone at a fixed step of 1e-05" in res.stdout
  ckpt = torch.load(tmp_path / "car-leg-narrow" / "w" / "subtask_1" / "model_0.pt", weights_only=False)
  std = ckpt["actor_state_dict"]["distribution.std_param"]
  assert torch.allclose(std, torch.full_like(std, 0.2), atol=0.01), std
  steps = {g["lr"] for g in ckpt["optimizer_state_dict"]["param_groups"]}
  assert steps == {1e-5}, steps
  fit = json.loads((tmp_path / "car-leg-narrow" / "w" / "subtask_1" / "warm_start.json").read_text())
  assert fit["ppo"] == {"action_std": 0.2, "lr_schedule": "fixed", "learning_rate": 1e-5, "entropy_coef": 0.02,
                        "curriculum": True}, fit
  assert fit["source"] == "task" and fit["controller"] == LANE_START.controller
  assert fit["recipe"] == {**dataclasses.asdict(LANE_START), "steps": 4, "dagger": 0, "updates": 50}, fit["recipe"]
  assert (fit["samples"], fit["noise"], fit["updates"]) == (8, 0.05, 50), fit


def test_a_declared_warm_start_is_checked_and_follows_its_configuration():
  """WarmStart (a sub-task's declared warm start) refuses bad values by name, and a task whose
  sub-task's warm start drives another configuration than the sub-task's expert one (a variant
  made by dataclasses.replace(..., expert=...) that kept the original's) is refused, naming both;
  the registered tasks declare theirs for their own configurations, with controllers that load."""
  from l2r_warp.primitive import load_controller
  from l2r_warp.task import WarmStart
  from tasks import get_task
  from tasks.car_leg import CAR, CLIMBER_START, STAIRS

  for kw, msg in (({"controller": "examples/car_leg_scripted.py"}, "PATH.py:NAME, got 'examples/car_leg_scripted.py'"),
                  ({"steps": 0}, "WarmStart.steps must be an integer > 0, got 0"),
                  ({"updates": 2.5}, "WarmStart.updates must be an integer > 0, got 2.5"),
                  ({"dagger": -1}, "WarmStart.dagger must be an integer >= 0, got -1"),
                  ({"noise": -0.1}, "WarmStart.noise must be >= 0 (an action std), got -0.1"),
                  ({"action_std": 0.0}, "WarmStart.action_std must be > 0, got 0.0"),
                  ({"lr_schedule": "cosine"}, "WarmStart.lr_schedule must be one of ('adaptive', 'fixed'), got 'cosine'"),
                  ({"learning_rate": 0.0}, "WarmStart.learning_rate must be > 0 or None (the task's), got 0.0"),
                  ({"entropy_coef": -1.0}, "WarmStart.entropy_coef must be >= 0 or None (the task's), got -1.0")):
    with pytest.raises(ValueError, match=re.escape(msg)):
      dataclasses.replace(CLIMBER_START, **kw)
  plane, stairs = STAIRS.subtasks
  with pytest.raises(ValueError, match=re.escape("sub-task stairs's warm start drives configuration 'stair-climber', "
                                                 "but its expert configuration is 'car'")):
    dataclasses.replace(STAIRS, id="stairs-by-car", subtasks=[plane, dataclasses.replace(stairs, expert=CAR)])
  declared = 0
  for tid in ("car-leg-stairs", "car-leg-narrow", "fly-walk-mount"):
    for st in get_task(tid).subtasks:
      if st.warm_start is not None:
        declared += 1
        assert st.warm_start.configuration == st.expert.name
        path, _, name = st.warm_start.controller.rpartition(":")
        assert callable(load_controller(f"{os.path.join(ROOT, path)}:{name}"))
  assert declared == 6, declared


def test_chunked_passes_equal_one_pass():
  """The warm start's no_grad passes over all samples go in chunks (a single pass over 6 M samples
  ran the H100 out of memory, RESULTS.md session 39): chunked, the result is the one pass's."""
  from l2r_warp.primitive import _chunked

  x = torch.randn(10, 3)
  fn = lambda c: torch.cat([c.sum(-1, keepdim=True), c * 2], -1)  # noqa: E731
  for chunk in (1, 3, 10, 64):
    assert torch.equal(_chunked(fn, x, chunk=chunk), fn(x))
  assert _chunked(fn, x[:0]).shape == (0, 4)


def test_max_iterations_0_saves_the_clone_before_any_ppo_update(tmp_path):
  """train/primitive.py --init-controller ... --max-iterations 0: the warm start alone. model_0.pt is
  the clone as the cloning left it: Adam has taken no PPO step (its state is empty), and its
  actions are the ones the warm start fitted (the clone's error against the controller on fresh
  states is of the size warm_start.json reports, not the untrained network's)."""
  run = [sys.executable, os.path.join(ROOT, "train", "primitive.py"), "--task", "car-leg-narrow", "--subtask", "1",
         "--configuration", "expert", "--init-controller", "examples/car_leg_narrow_scripted.py:drive_centred",
         "--init-steps", "6", "--init-dagger", "0", "--init-updates", "300", "--num-envs", "2", "--small",
         "--max-iterations", "0", "--device", "cpu", "--log-dir", str(tmp_path), "--run-name", "c"]
  res = subprocess.run(run, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=ROOT), timeout=600)
  assert res.returncode == 0, res.stderr[-3000:]
  out = tmp_path / "car-leg-narrow" / "c" / "subtask_1"
  assert sorted(p.name for p in out.glob("model_*.pt")) == ["model_0.pt"]
  ckpt = torch.load(out / "model_0.pt", weights_only=False)
  assert ckpt["iter"] == 0 and ckpt["optimizer_state_dict"]["state"] == {}, ckpt["optimizer_state_dict"]["state"]
  fit = json.loads((out / "warm_start.json").read_text())
  assert fit["updates"] == 300 and fit["samples"] == 12, fit
  assert (out / "onnx").is_dir()


def test_failed_export_leaves_nothing_half_written(tmp_path):
  """An export that fails midway leaves the previous export untouched and no temporary files."""
  from l2r_warp.export import _atomic_dir

  out = tmp_path / "onnx"
  with _atomic_dir(str(out), {"v": 1}, "meta.json") as d:
    (tmp_path / "x").write_text("")
    open(os.path.join(d, "a.onnx"), "w").close()
  assert json.loads((out / "meta.json").read_text()) == {"v": 1}
  with pytest.raises(RuntimeError):
    with _atomic_dir(str(out), {"v": 2}, "meta.json") as d:
      open(os.path.join(d, "b.onnx"), "w").close()
      raise RuntimeError("disk full")
  assert sorted(p.name for p in out.iterdir()) == ["a.onnx", "meta.json"]
  assert json.loads((out / "meta.json").read_text()) == {"v": 1}
  assert not [p for p in tmp_path.iterdir() if p.name.startswith(".export-")]


def test_controller_warm_start_clones_the_scripted_flight_that_flies():
  """--init-controller (train/primitive.py): behaviour cloning with one DAgger round of
  examples/fly_walk_scripted.py's flight (a PD hover controller, a function of the observed state
  and terrain) into the mount drone's control tail. The controller lifts the drone from x 54 over
  the 15-m mountain (its top at x 65-125) at ~3.7 m/s. The clone, run alone (deterministic mean,
  fresh worlds, 5.6 s), must not crash, must climb above 12 m (the controller's altitude target is
  3 m above the highest ground 15 m ahead: 18 m) and fly more than 5 m forward; a clone that only
  hovers or drifts fails. Its mean is within 20 % of the actions' RMS on the samples, the action
  std is left as it was, and the critic fits the clone's returns to within their standard
  deviation. A learned design is refused, and so is a non-integer number of rounds. The drone's
  episodes start where and how a hand-over leaves it: x 50-54, turned by up to 0.5 rad, its
  rotors at any phase in +-2 pi; a hierarchy's start is unchanged."""
  import dataclasses

  from l2r_warp.env import ReconfigEnv, make_env, quat_yaw
  from l2r_warp.primitive import imitate_controller, load_controller
  from l2r_warp.runner import PrimitiveRunner, primitive_train_cfg, set_learning_rate
  from l2r_warp.task import without_start_spreads
  from tasks import get_task

  STEPS = 120  # control steps (4.8 s) of each warm-start round. The scripted flight spins up for ~20
  # steps, is above 12 m by step 75 and 5 m forward by step ~108, 9 m by step 140
  torch.manual_seed(0)  # the clone's samples and PPO's noise do not depend on the tests run before
  task = get_task("fly-walk-mount")
  n = 8
  # the drone's episodes start spread over x 50-54 (SubTask.start_spread), its sub-task starts at 54
  # and headings within +-0.5 rad (SubTask.start_yaw); a hierarchy's episodes start at the map's start, heading 0
  # and rotor phases within +-2 pi (SubTask.start_joint_spread), every other joint at its rest angle
  drone = make_env(task.id, n, device="cpu", subtask=1)
  qpos, qadr = drone.sim.qpos, torch.as_tensor(drone.sim.lock_qadr, dtype=torch.long)
  spread, yaw = qpos[:, 0], quat_yaw(qpos[:, 3:7])
  assert ((spread >= 50.0) & (spread <= 54.0)).all() and spread.max() - spread.min() > 1.0, spread
  assert (yaw.abs() <= 0.5 + 1e-6).all() and yaw.max() - yaw.min() > 0.25, yaw
  is_hub = torch.tensor([j.endswith("_hub") for j in drone.sim.lockable])
  hubs, rest = qpos[:, qadr[is_hub]], qpos[:, qadr[~is_hub]]
  assert (hubs.abs() <= 2 * math.pi + 1e-5).all() and hubs.std() > 2.0 and torch.equal(rest, torch.zeros_like(rest)), hubs
  qpos = make_env(task.id, 2, device="cpu").sim.qpos
  assert torch.allclose(quat_yaw(qpos[:, 3:7]), torch.zeros(2), atol=1e-6) and torch.allclose(qpos[:, 0], torch.zeros(2)), qpos[:, :7]
  assert torch.equal(qpos[:, qadr], torch.zeros(2, len(qadr))), qpos[:, qadr]
  with pytest.raises(ValueError, match="start_spread must be >= 0 m, got -1.0"):
    dataclasses.replace(task, subtasks=[dataclasses.replace(task.subtasks[1], start_spread=-1.0)])
  with pytest.raises(ValueError, match=r"start_yaw must be in \[0, pi\] rad, got 4.0"):
    dataclasses.replace(task, subtasks=[dataclasses.replace(task.subtasks[1], start_yaw=4.0)])
  with pytest.raises(ValueError, match=r"start_joint_spread names unknown joints \['nope'\]"):
    dataclasses.replace(task, subtasks=[dataclasses.replace(task.subtasks[1], start_joint_spread={"nope": 1.0})])
  with pytest.raises(ValueError, match=r"start_joint_spread\['h0_hub'\] must be >= 0 rad, got -1.0"):
    dataclasses.replace(task, subtasks=[dataclasses.replace(task.subtasks[1], start_joint_spread={"h0_hub": -1.0})])
  # the clone from x 54, heading 0, rotors at phase 0 (the flight from under the tunnel's roof is
  # slower to climb: RESULTS.md; with the turned starts and phases as well, 2,400 samples left one
  # world of 8 crashing: the 16-world, 14,400-sample clone of RESULTS.md session 18 has them)
  task = without_start_spreads(task, 1)
  env = ReconfigEnv(task, n, device="cpu", subtask=1)
  # 12 rollout steps per PPO iteration, not 24: the two iterations below compare schedules, and the
  # env steps are most of this test's time on the CPU
  cfg = primitive_train_cfg(task, control_hidden=(256, 256), design_hidden=(128, 128), action_std=0.5,
                            num_steps_per_env=12)
  runner = PrimitiveRunner(env, cfg, log_dir=None, device="cpu")
  controller = load_controller(os.path.join(ROOT, "examples", "fly_walk_scripted.py") + ":flight_policy")
  with pytest.raises(ValueError, match="fixed configuration"):
    imitate_controller(runner.alg, env, controller, 10)
  runner.alg.set_fixed_design(*env.configuration_tensors(task.subtasks[1].expert))
  with pytest.raises(ValueError, match="dagger must be an integer >= 0, got 0.5"):
    imitate_controller(runner.alg, env, controller, 10, dagger=0.5)
  fit = imitate_controller(runner.alg, env, controller, STEPS, updates=1500, batch_size=512, dagger=1, value_rounds=2)
  assert fit["samples"] == 2 * STEPS * n and fit["updates"] == 1500 and fit["action_rmse"] < 0.2 * fit["action_rms"], fit
  # each sample's own RMS error: the typical (median) sample is fitted as well, and the 99th
  # percentile is no lower than the median
  assert 0.0 < fit["action_error_median"] < 0.2 * fit["action_rms"], fit
  assert fit["action_error_median"] <= fit["action_error_p99"], fit
  assert fit["value_rmse"] < fit["value_target_std"], fit
  assert torch.allclose(runner.alg.get_policy().distribution.std_param, torch.full((28,), 0.5))
  # the normaliser stays frozen under PPO (train mode) and through a checkpoint
  norm = runner.alg.actor.state_normalizer
  mean0, count0 = norm.mean, int(norm.count)
  saved = runner.alg.save()
  runner.alg.train_mode()
  runner.alg.actor.update_normalization({"state": env.get_observations()["state"] + 5.0})
  assert int(norm.count) == count0 and torch.equal(norm.mean, mean0)
  norm.until = None
  runner.alg.load(saved, None, True)
  assert norm.until == count0 == STEPS * n + n, (norm.until, count0)  # round 0 and its last state
  runner.alg.eval_mode()

  mask, angles = runner.alg.fixed_design
  env.set_configuration(mask.bool().expand(n, -1), angles.expand(n, -1))
  x0 = env.sim.qpos[:, 0].clone()
  actor = runner.alg.actor.eval()
  with torch.no_grad():
    for _ in range(140):  # 5.6 s
      _, _, dones, _ = env.step(actor(env.get_observations()))
      assert not dones.any()
  assert (env.sim.qpos[:, 2] > 12.0).all(), env.sim.qpos[:, 2]
  assert ((env.sim.qpos[:, 0] - x0) > 5.0).all(), env.sim.qpos[:, 0] - x0
  # PPO after it. rsl-rl's adaptive schedule grows Adam's step 1.5x per minibatch while the KL is
  # small (up to 1e-2): one iteration moves the clone's rotor commands several times more than a
  # fixed 1e-5 step does (train/primitive.py --lr-schedule fixed --learning-rate 1e-5), which leaves
  # them within 0.05 on the same states (the drone in flight above; 0.007-0.03 against 0.09-0.13 in two runs.
  # From under the tunnel's roof, 16 worlds: 0.7 against 0.07, RESULTS.md session 17). Both
  # iterations collect the same rollout (the same starts and noise): only the schedule differs.
  hub = [env.sim.lockable.index(f"{h}_hub") for h in ("h0", "h1", "h2", "h3")]
  probe = env.get_observations().clone()
  with torch.no_grad():
    a0 = actor(probe)[:, hub]
  saved = runner.alg.save()
  moved = {}
  for schedule, lr in (("fixed", 1e-5), ("adaptive", 3e-4)):
    runner.alg.load(saved, None, True)
    runner.alg.schedule = schedule
    set_learning_rate(runner.alg, lr)
    torch.manual_seed(1)
    env.gen.manual_seed(1)
    env.reset()
    runner.learn(1)
    with torch.no_grad():
      moved[schedule] = (runner.alg.actor.eval()(probe)[:, hub] - a0).abs().max().item()
  print("rotor commands moved by one PPO iteration:", moved)
  assert moved["fixed"] < 0.05 and moved["adaptive"] > 3 * moved["fixed"], moved


def test_clone_error_measures_a_primitive_against_a_controller(tmp_path):
  """scripts/clone_error.py: against itself a primitive is off by exactly 0; against zero actions by
  its own largest action; the joint offsets and yaw are the start the controller sees; bad joint
  names are refused with the lockable ones listed."""
  sys.path.insert(0, os.path.join(ROOT, "scripts"))
  from clone_error import clone_error

  from l2r_warp import make_env
  from l2r_warp.runner import PrimitiveRunner, primitive_train_cfg
  from tasks import get_task

  task = get_task("car-leg-narrow")
  ckpt = tmp_path / "subtask_0" / "model_0.pt"
  os.makedirs(ckpt.parent)
  cfg = primitive_train_cfg(task, control_hidden=(16,), design_hidden=(16,), num_steps_per_env=2)
  PrimitiveRunner(make_env(task, 2, device="cpu"), cfg, log_dir=None, device="cpu").save(str(ckpt))
  ctl = tmp_path / "ctl.py"
  ctl.write_text(
    "import torch\nfrom l2r_warp.scheduler import load_primitive\nSEEN, P = [], {}\n\n"
    f"def same(env, step):\n  if step == 0:\n    SEEN.append(env.sim.qpos.clone())\n"
    f"  P.setdefault('p', load_primitive({str(ckpt)!r}, env, 0))\n  return P['p'].control(env.get_observations())\n\n"
    "def zero(env, step):\n  return torch.zeros(env.num_envs, env.num_actions)\n")
  kw = dict(x=3.0, yaw=0.4, offsets={"fl_wheel": 1.5}, worlds=2, seconds=0.2, device="cpu")
  same = clone_error(task, 0, str(ckpt), f"{ctl}:same", **kw)
  assert same["max_abs_error"] == [0.0, 0.0] and same["ended_at_step"] == [None, None]
  from tasks import import_file

  clone_error(task, 0, str(ckpt), f"{ctl}:same", **{**kw, "offsets": {}})  # the same start without the offset
  q, q_base = import_file(str(ctl)).SEEN[:2]
  env = make_env(task, 1, device="cpu")
  w = int(env.sim.lock_qadr[env.sim.lockable.index("fl_wheel")])
  assert torch.allclose(q[:, 0], torch.tensor(3.0)) and same["start"]["x"] == pytest.approx(3.0)
  # the offset adds to where the primitive's configuration starts the wheel: a fresh primitive's
  # random design may lock it at a small angle (this test failed ~1 run in 3 while it assumed qpos0)
  assert torch.allclose(q[:, w] - q_base[:, w], torch.tensor(1.5))
  assert torch.allclose(q[:, 6], torch.tensor(math.sin(0.2)), atol=1e-6)  # quat z of yaw 0.4
  zero = clone_error(task, 0, str(ckpt), f"{ctl}:zero", **kw)
  assert 0.0 < max(zero["max_abs_error"]) == max(zero["per_actuator_max"].values()) <= 1.0
  with pytest.raises(ValueError, match=r"unknown joints \['nope'\]; lockable joints are"):
    clone_error(task, 0, str(ckpt), f"{ctl}:zero", offsets={"nope": 1.0}, worlds=1, seconds=0.04, device="cpu")

"""The multi-tail primitive (paper Sec. 4): configuration-control co-optimisation on rsl-rl.

- A shared extractor selects, aligns and normalises the observation groups: o_t (`task`),
  o_d (`design`: lock mask and angles) and o_s (`state`, empirically normalised).
- Three tails, each an actor and a critic: the lock mask (Bernoulli per lockable joint, from
  o_t), the lock angles (Gaussian per joint, squashed into the joint's range, from (o_t, mask))
  and the control (Gaussian per actuator, from (o_s, o_t, o_d)).
- `MultiTailPPO` extends rsl-rl's PPO: the control tail is PPO's actor/critic (with the
  actuators of locked joints masked out of its log-probabilities and entropy); the design tails
  are single-step decisions taken at each world's reset, whose reward is the episode's
  discounted return R; their critics regress R and their advantages R - V are normalised apart
  from the control advantages (BodyGen's credit assignment). A design transition enters an
  update once its episode has ended. Epsilon-greedy design exploration and the staged
  optimisation (angle tail frozen until `stage_opt_start_steps`) are switches.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP, EmpiricalNormalization
from rsl_rl.storage import RolloutStorage
from rsl_rl.utils import resolve_class, resolve_obs_groups
from tensordict import TensorDict

SQUASH_EPS = 1e-6


# ---------------------------------------------------------------------------------- control tail
class ControlActor(MLPModel):
  """The control tail's actor: latent = [normalised o_s, o_t, o_d]; log-probabilities and
  entropy sum only over actuators whose joint is not locked (`act_joint`: the lockable joint
  index of each actuator, -1 for none)."""

  def __init__(self, obs, obs_groups, obs_set, output_dim, act_joint=None, num_locks=0, state_normalizer=None,
               **kwargs):
    kwargs.pop("obs_normalization", None)
    super().__init__(obs, obs_groups, obs_set, output_dim, obs_normalization=False, **kwargs)
    if "state" not in self.obs_groups:
      raise ValueError(f"the control tail needs the 'state' group, got {self.obs_groups}")
    self.state_normalizer = state_normalizer or EmpiricalNormalization(obs["state"].shape[-1])
    self.num_locks = int(num_locks)
    aj = torch.as_tensor(act_joint if act_joint is not None else [-1] * output_dim, dtype=torch.long)
    self.register_buffer("act_joint", aj)
    self._free = None

  def get_latent(self, obs, masks=None, hidden_state=None):
    parts = [self.state_normalizer(obs[g]) if g == "state" else obs[g] for g in self.obs_groups]
    if self.num_locks and "design" in obs.keys():
      lock = obs["design"][..., : self.num_locks]
      locked = torch.where(self.act_joint >= 0, lock[..., self.act_joint.clamp(min=0)], torch.zeros_like(lock[..., :1]))
      self._free = 1.0 - (locked > 0.5).float()
    else:
      self._free = None
    return torch.cat(parts, dim=-1)

  def get_output_log_prob(self, outputs):
    lp = self.distribution._distribution.log_prob(outputs)
    return (lp * self._free).sum(-1) if self._free is not None else lp.sum(-1)

  @property
  def output_entropy(self):
    ent = self.distribution._distribution.entropy()
    return (ent * self._free).sum(-1) if self._free is not None else ent.sum(-1)

  def update_normalization(self, obs):
    self.state_normalizer.update(obs["state"])


def set_action_std(actor: MLPModel, std: float) -> float:
  """Sets every action's std of `actor`'s Gaussian to `std` (e.g. a resumed policy whose noise
  grew as large as its whole control range); returns the mean std it had."""
  if not (std > 0 and math.isfinite(std)):
    raise ValueError(f"action std must be a positive finite number, got {std}")
  d = actor.distribution
  with torch.no_grad():
    if d.std_type == "scalar":
      before = float(d.std_param.mean())
      d.std_param.fill_(std)
    else:
      before = float(d.log_std_param.exp().mean())
      d.log_std_param.fill_(math.log(std))
  return before


class ControlCritic(MLPModel):
  """The control tail's critic; shares the actor's o_s normaliser (it does not update it)."""

  def __init__(self, obs, obs_groups, obs_set, output_dim, state_normalizer=None, **kwargs):
    kwargs.pop("obs_normalization", None)
    super().__init__(obs, obs_groups, obs_set, output_dim, obs_normalization=False, **kwargs)
    self.state_normalizer = state_normalizer or EmpiricalNormalization(obs["state"].shape[-1])

  def get_latent(self, obs, masks=None, hidden_state=None):
    return torch.cat([self.state_normalizer(obs[g]) if g == "state" else obs[g] for g in self.obs_groups], dim=-1)

  def update_normalization(self, obs):
    pass  # the actor updates the shared normaliser


# ---------------------------------------------------------------------------------- design tails
class DesignTails(nn.Module):
  """Mask tail (Bernoulli logits from o_t) and angle tail (Gaussian over pre-squash u from
  [o_t, mask]), each with a critic. angle = lo + (hi - lo) (tanh(u) + 1) / 2."""

  def __init__(self, task_dim: int, ranges: torch.Tensor, hidden=(512, 512, 512), activation="elu", init_std=1.0):
    super().__init__()
    J = ranges.shape[0]
    self.num_locks = J
    self.task_dim = task_dim
    self.register_buffer("lo", ranges[:, 0].clone())
    self.register_buffer("hi", ranges[:, 1].clone())
    self.mask_actor = MLP(task_dim, J, list(hidden), activation)
    self.mask_critic = MLP(task_dim, 1, list(hidden), activation)
    self.angle_actor = MLP(task_dim + J, J, list(hidden), activation)
    self.angle_critic = MLP(task_dim + J, 1, list(hidden), activation)
    self.angle_log_std = nn.Parameter(torch.full((J,), math.log(init_std)))
    with torch.no_grad():  # start near p(lock) = 0.5, angle near mid-range
      for m in (self.mask_actor, self.angle_actor):
        last = [l for l in m.modules() if isinstance(l, nn.Linear)][-1]
        last.weight.mul_(0.01)
        last.bias.zero_()

  # distributions
  def mask_dist(self, o_t):
    return torch.distributions.Bernoulli(logits=self.mask_actor(o_t))

  def angle_dist(self, o_t, mask):
    mean = self.angle_actor(torch.cat([o_t, mask], dim=-1))
    return torch.distributions.Normal(mean, self.angle_log_std.exp().expand_as(mean))

  def mask_value(self, o_t):
    return self.mask_critic(o_t).squeeze(-1)

  def angle_value(self, o_t, mask):
    return self.angle_critic(torch.cat([o_t, mask], dim=-1)).squeeze(-1)

  # log-probabilities and entropies: sums over joints (angles: over locked joints only)
  @staticmethod
  def mask_log_prob(dist, mask):
    return dist.log_prob(mask).sum(-1)

  @staticmethod
  def angle_log_prob(dist, u, mask):
    return (dist.log_prob(u) * mask).sum(-1)

  @staticmethod
  def angle_entropy(dist, mask):
    return (dist.entropy() * mask).sum(-1)

  @staticmethod
  def uniform_angle_log_density(u, mask):
    """log-density in u of an angle drawn uniformly over its range (the epsilon-greedy draw),
    summed over locked joints: angle = lo + (hi - lo)(tanh u + 1)/2 gives p(u) = (1 - tanh^2 u)/2."""
    a = u.abs()
    return ((math.log(2.0) - 2.0 * a - 2.0 * nn.functional.softplus(-2.0 * a)) * mask).sum(-1)

  def squash(self, u):
    return self.lo + (self.hi - self.lo) * (torch.tanh(u) + 1.0) * 0.5

  def unsquash(self, angle):
    y = (2.0 * (angle - self.lo) / (self.hi - self.lo) - 1.0).clamp(-1 + SQUASH_EPS, 1 - SQUASH_EPS)
    return torch.atanh(y)

  def deterministic(self, o_t):
    """The primitive's configuration: mask = p > 0.5, angles = squashed means."""
    mask = (torch.sigmoid(self.mask_actor(o_t)) > 0.5).float()
    return mask, self.squash(self.angle_actor(torch.cat([o_t, mask], dim=-1)))


@torch.no_grad()
def design_summary(alg: "MultiTailPPO", o_t: torch.Tensor, names) -> dict:
  """What the primitive builds, by joint name: each joint's lock probability (mean over the rows
  of o_t [n, T]; 0 or 1 for a fixed configuration) and the deterministic configuration at o_t[0]
  (locked joints with their angles in degrees, and the free ones). For logs: a premature "lock
  everything" shows here."""
  mask, angles = alg.deterministic_configuration(o_t[:1])
  p = mask[0] if alg.fixed_design is not None else torch.sigmoid(alg.design.mask_actor(o_t)).mean(0)
  return {
    "p_lock": {n: round(float(v), 6) for n, v in zip(names, p)},
    "locked_deg": {n: round(math.degrees(float(a)), 2) for n, a, m in zip(names, angles[0], mask[0]) if m > 0.5},
    "free": [n for n, m in zip(names, mask[0]) if m <= 0.5],
  }


def joint_ranges(sim) -> torch.Tensor:
  """Lock-angle ranges of the lockable joints; unlimited joints get [-pi, pi]."""
  r = torch.as_tensor(sim.lock_range, dtype=torch.float32).clone()
  unl = ~torch.isfinite(r).all(dim=1)
  r[unl] = torch.tensor([-math.pi, math.pi])
  return r


class DesignBuffer:
  """Finished design transitions (one per ended episode), written without host syncs: each
  step scatters all N rows, rows of worlds whose episode did not end go to a dump slot."""

  def __init__(self, capacity: int, task_dim: int, J: int, device):
    self.capacity = capacity
    f = lambda *s: torch.zeros(capacity + 1, *s, device=device)  # noqa: E731
    self.o_t, self.mask, self.u = f(task_dim), f(J), f(J)
    self.logp_mask, self.logp_angle, self.v_mask, self.v_angle, self.ret = f(), f(), f(), f(), f()
    self.count = torch.zeros((), dtype=torch.long, device=device)

  def add(self, done: torch.Tensor, **rows):
    d = done.long()
    pos = torch.where(done, (self.count + torch.cumsum(d, 0) - 1).clamp(max=self.capacity - 1),
                      torch.full_like(d, self.capacity))
    for k, v in rows.items():
      getattr(self, k).index_copy_(0, pos, v)
    self.count.add_(d.sum()).clamp_(max=self.capacity)  # in place: stays a normal tensor under inference_mode

  def clear(self):
    self.count.zero_()


class MultiTailPPO(PPO):
  def __init__(self, actor, critic, storage, design: DesignTails | None = None, num_envs: int = 1,
               eps_greedy: bool = True, eps_start: float = 0.05, eps_end: float = 0.01, stage_opt: bool = True,
               stage_opt_start_steps: int = 30_000_000, total_steps: int = 1, design_lr: float = 3e-4,
               design_epochs: int = 5, design_mini_batches: int = 4, design_entropy_coef: float = 0.01,
               design_buffer: int | None = None, **kwargs):
    super().__init__(actor, critic, storage, **kwargs)
    self.design = design.to(self.device)
    self.num_envs = num_envs
    self.eps_greedy, self.eps_start, self.eps_end = eps_greedy, eps_start, eps_end
    self.stage_opt, self.stage_opt_start_steps = stage_opt, stage_opt_start_steps
    self.total_steps = max(1, total_steps)
    self.design_epochs, self.design_mini_batches = design_epochs, design_mini_batches
    self.design_entropy_coef = design_entropy_coef
    d = self.design
    self.mask_optimizer = torch.optim.Adam(list(d.mask_actor.parameters()) + list(d.mask_critic.parameters()), lr=design_lr)
    self.angle_optimizer = torch.optim.Adam(
      list(d.angle_actor.parameters()) + list(d.angle_critic.parameters()) + [d.angle_log_std], lr=design_lr)
    J = d.num_locks
    self.env = None  # set by the runner: where configurations are applied
    task_dim = d.task_dim
    self.buffer = DesignBuffer(design_buffer or 4 * num_envs, task_dim, J, self.device)
    z = lambda *s: torch.zeros(num_envs, *s, device=self.device)  # noqa: E731
    self.pending = {"o_t": z(task_dim), "mask": z(J), "u": z(J), "logp_mask": z(), "logp_angle": z(),
                    "v_mask": z(), "v_angle": z()}
    self._ret, self._disc = z(), torch.ones(num_envs, device=self.device)
    self.env_steps = 0
    self._initialised = False
    self.fixed_design: tuple[torch.Tensor, torch.Tensor] | None = None

  def set_fixed_design(self, mask: torch.Tensor, angles: torch.Tensor) -> None:
    """Every episode gets this configuration (mask [J] bool, angles [J]) and the design tails are
    neither sampled nor trained: the control tail of a given configuration, e.g. the domain
    expert's (the paper's manually-designed baseline)."""
    J = self.design.num_locks
    mask = torch.as_tensor(mask, device=self.device).reshape(-1)
    angles = torch.as_tensor(angles, device=self.device, dtype=torch.float32).reshape(-1)
    if mask.numel() != J or angles.numel() != J:
      raise ValueError(f"a fixed design needs {J} mask entries and {J} angles, got {mask.numel()} and {angles.numel()}")
    angles = torch.maximum(torch.minimum(angles, self.design.hi), self.design.lo)
    self.fixed_design = (mask.bool().float(), angles)

  @torch.no_grad()
  def deterministic_configuration(self, o_t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(mask [n, J] in {0, 1}, angles [n, J]) the primitive builds at o_t [n, T]."""
    if self.fixed_design is not None:
      m, a = self.fixed_design
      return m.expand(o_t.shape[0], -1), a.expand(o_t.shape[0], -1)
    return self.design.deterministic(o_t)

  # ------------------------------------------------------------------ schedule
  @property
  def eps(self) -> float:
    if not self.eps_greedy:
      return 0.0
    frac = min(1.0, self.env_steps / self.total_steps)
    return self.eps_start + (self.eps_end - self.eps_start) * frac

  @property
  def angle_frozen(self) -> bool:
    return self.stage_opt and self.env_steps < self.stage_opt_start_steps

  # ------------------------------------------------------------------ design sampling
  @torch.no_grad()
  def sample_design(self, o_t: torch.Tensor, eps: float | None = None):
    """Stages 1 and 2 for every row: mask from o_t, then angles from (o_t, mask); with
    probability eps a row's mask and angles are uniform instead (epsilon-greedy)."""
    d = self.design
    eps = self.eps if eps is None else eps
    n = o_t.shape[0]
    mdist = d.mask_dist(o_t)
    mask = mdist.sample()
    greedy = torch.rand(n, device=o_t.device) < eps
    mask = torch.where(greedy[:, None], torch.bernoulli(torch.full_like(mask, 0.5)), mask)
    adist = d.angle_dist(o_t, mask)
    u = adist.sample()
    uni = d.lo + (d.hi - d.lo) * torch.rand_like(u)
    u = torch.where(greedy[:, None], d.unsquash(uni), u)
    logp_mask, logp_angle = d.mask_log_prob(mdist, mask), d.angle_log_prob(adist, u, mask)
    if eps > 0:
      # the behaviour policy is the mixture (1 - eps) pi + eps uniform: its log-probability is what
      # the PPO ratio divides by. With pi's own, a uniform draw the policy finds near impossible has
      # log pi ~ -logit, and every such row with a negative advantage keeps pushing the logit up at
      # full gradient: a mask that concentrates then grows its logits without bound (to NaN).
      # Angles given the mask: the draw was the policy's with weight w = (1 - eps) pi(m) / mu(m).
      J = mask.shape[-1]
      pol = logp_mask + math.log1p(-eps)
      unif = torch.full_like(logp_mask, math.log(eps) - J * math.log(2.0))  # eps x uniform mask
      logp_mask = torch.logaddexp(pol, unif)
      logp_angle = torch.logaddexp(pol - logp_mask + logp_angle, unif - logp_mask + d.uniform_angle_log_density(u, mask))
    return {
      "o_t": o_t, "mask": mask, "u": u, "logp_mask": logp_mask, "logp_angle": logp_angle,
      "v_mask": d.mask_value(o_t), "v_angle": d.angle_value(o_t, mask),
    }, greedy

  @torch.no_grad()
  def _new_designs(self, obs: TensorDict, where: torch.Tensor):
    """Sample designs for the worlds in `where` (or take the fixed one), apply them, patch
    obs['design']."""
    if self.fixed_design is not None:
      m, a = self.fixed_design
      new = {"mask": m.expand(self.num_envs, -1), "u": self.design.unsquash(a).expand(self.num_envs, -1)}
    else:
      new, _ = self.sample_design(obs["task"])
    for k, v in new.items():
      self.pending[k].copy_(torch.where(where.view(-1, *([1] * (v.dim() - 1))), v, self.pending[k]))
    angles = self.design.squash(self.pending["u"])
    mask = self.pending["mask"]
    self.env.set_configuration(mask > 0.5, angles, validate=False, env_mask=where)
    # a world that just restarted now stands in its design (ReconfigEnv._place): observe that
    now = self.env.get_observations()
    for key in ("task", "state"):
      obs[key].copy_(torch.where(where[:, None], now[key], obs[key]))
    J = self.design.num_locks
    design = obs["design"]
    design[:, :J] = torch.where(where[:, None], mask, design[:, :J])
    design[:, J:] = torch.where(where[:, None], self.env.sim.lock_angle, design[:, J:])

  def act(self, obs):
    if not self._initialised:
      self._new_designs(obs, torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
      self._initialised = True
    return super().act(obs)

  def process_env_step(self, obs, rewards, dones, extras):
    raw = rewards.clone()
    super().process_env_step(obs, rewards, dones, extras)
    self.env_steps += self.num_envs
    self._ret += self._disc * raw
    self._disc *= self.gamma
    done = dones.bool().view(-1)
    self.buffer.add(done, ret=self._ret, **self.pending)
    self._ret.masked_fill_(done, 0.0)
    self._disc.masked_fill_(done, 1.0)
    self._new_designs(obs, done)

  # ------------------------------------------------------------------ updates
  def _design_update(self, which: str) -> dict:
    d, b = self.design, self.buffer
    n = int(b.count.item())
    if self.is_multi_gpu:  # every rank must run the same number of gradient all-reduces
      t = torch.tensor([n], device=b.count.device)
      torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MIN)
      if int(t.item()) < max(2, self.design_mini_batches):
        return {}
    elif n < 2:
      return {}
    o_t, mask, u, ret = b.o_t[:n], b.mask[:n], b.u[:n], b.ret[:n]
    old_logp = (b.logp_mask if which == "mask" else b.logp_angle)[:n]
    old_v = (b.v_mask if which == "mask" else b.v_angle)[:n]
    adv = ret - old_v
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    opt = self.mask_optimizer if which == "mask" else self.angle_optimizer
    params = [p for g in opt.param_groups for p in g["params"]]
    stats = {"surrogate": 0.0, "value": 0.0, "entropy": 0.0}
    count = 0
    chunks = min(self.design_mini_batches, n)
    for _ in range(self.design_epochs):
      perm = torch.randperm(n, device=o_t.device)
      for idx in torch.chunk(perm, chunks):
        if which == "mask":
          dist = d.mask_dist(o_t[idx])
          logp, ent = d.mask_log_prob(dist, mask[idx]), dist.entropy().sum(-1)
          v = d.mask_value(o_t[idx])
        else:
          dist = d.angle_dist(o_t[idx], mask[idx])
          logp, ent = d.angle_log_prob(dist, u[idx], mask[idx]), d.angle_entropy(dist, mask[idx])
          v = d.angle_value(o_t[idx], mask[idx])
        ratio = torch.exp((logp - old_logp[idx]).clamp(-20.0, 20.0))  # no inf * 0 once far off-policy
        a = adv[idx]
        surr = torch.max(-a * ratio, -a * ratio.clamp(1 - self.clip_param, 1 + self.clip_param)).mean()
        vloss = (v - ret[idx]).pow(2).mean()
        loss = surr + self.value_loss_coef * vloss - self.design_entropy_coef * ent.mean()
        opt.zero_grad()
        loss.backward()
        if self.is_multi_gpu:
          from rsl_rl.utils import reduce_gradients_in_buckets

          reduce_gradients_in_buckets(params, self.gpu_world_size, self.grad_reduce_bucket_mb)
        nn.utils.clip_grad_norm_(params, self.max_grad_norm)
        opt.step()
        stats["surrogate"] += surr.item()
        stats["value"] += vloss.item()
        stats["entropy"] += ent.mean().item()
        count += 1
    return {f"{which}/{k}": v / count for k, v in stats.items()}

  def update(self):
    loss_dict = super().update()
    if self.fixed_design is not None:
      self.buffer.clear()
      loss_dict["design/fixed"] = 1.0
      return loss_dict
    loss_dict.update(self._design_update("mask"))
    if not self.angle_frozen:
      loss_dict.update(self._design_update("angle"))
    n = int(self.buffer.count.item())
    if n:
      loss_dict["design/episodes"] = float(n)
      loss_dict["design/return"] = self.buffer.ret[:n].mean().item()
    with torch.no_grad():
      p = torch.sigmoid(self.design.mask_actor(self.pending["o_t"])).mean(0)
      loss_dict["design/mask_prob_mean"] = p.mean().item()
      loss_dict["design/mask_concentration"] = (2 * (p - 0.5).abs()).mean().item()
      loss_dict["design/angle_mean"] = self.env.sim.lock_angle.mean().item() if self.env is not None else 0.0
    loss_dict["design/eps"] = self.eps
    loss_dict["design/angle_frozen"] = float(self.angle_frozen)
    self.buffer.clear()
    return loss_dict

  # ------------------------------------------------------------------ state
  def train_mode(self):
    super().train_mode()
    self.design.train()

  def eval_mode(self):
    super().eval_mode()
    self.design.eval()

  def save(self):
    out = super().save()
    out["design_state_dict"] = self.design.state_dict()
    out["mask_optimizer_state_dict"] = self.mask_optimizer.state_dict()
    out["angle_optimizer_state_dict"] = self.angle_optimizer.state_dict()
    out["env_steps"] = self.env_steps
    out["state_normalizer_until"] = self.actor.state_normalizer.until  # a buffer-less attribute: not in the state dict
    out["fixed_design"] = None if self.fixed_design is None else {
      "mask": self.fixed_design[0].bool().tolist(), "angles": self.fixed_design[1].tolist()}
    return out

  def load(self, loaded_dict, load_cfg, strict):
    it = super().load(loaded_dict, load_cfg, strict)
    self.design.load_state_dict(loaded_dict["design_state_dict"], strict=strict)
    if load_cfg is None or load_cfg.get("optimizer"):
      self.mask_optimizer.load_state_dict(loaded_dict["mask_optimizer_state_dict"])
      self.angle_optimizer.load_state_dict(loaded_dict["angle_optimizer_state_dict"])
    self.env_steps = int(loaded_dict.get("env_steps", 0))
    self.actor.state_normalizer.until = loaded_dict.get("state_normalizer_until")  # a warm start's stays frozen
    fixed = loaded_dict.get("fixed_design")
    self.fixed_design = None
    if fixed is not None:
      self.set_fixed_design(torch.tensor(fixed["mask"]), torch.tensor(fixed["angles"]))
    return it

  def broadcast_parameters(self):
    super().broadcast_parameters()
    for t in self.design.state_dict().values():
      torch.distributed.broadcast(t, src=0)

  @staticmethod
  def construct_algorithm(obs, env, cfg, device):
    alg_class, alg_cfg = resolve_class(cfg["algorithm"])
    actor_class, actor_cfg = resolve_class(cfg["actor"])
    critic_class, critic_cfg = resolve_class(cfg["critic"])
    cfg["obs_groups"] = resolve_obs_groups(obs, cfg["obs_groups"], ["actor", "critic"])
    sim = env.sim
    norm = EmpiricalNormalization(obs["state"].shape[-1])
    actor = actor_class(obs, cfg["obs_groups"], "actor", env.num_actions, act_joint=sim.act_lock.tolist(),
                        num_locks=sim.num_locks, state_normalizer=norm, **actor_cfg).to(device)
    critic = critic_class(obs, cfg["obs_groups"], "critic", 1, state_normalizer=norm, **critic_cfg).to(device)
    storage = RolloutStorage("rl", env.num_envs, cfg["num_steps_per_env"], obs, [env.num_actions], device)
    dcfg = dict(alg_cfg.pop("design_cfg", {}) or {})
    design = DesignTails(obs["task"].shape[-1], joint_ranges(sim), hidden=dcfg.get("hidden_dims", (512, 512, 512)),
                         activation=dcfg.get("activation", "elu"), init_std=dcfg.get("init_std", 1.0))
    alg = alg_class(actor, critic, storage, design=design, num_envs=env.num_envs, device=device, **alg_cfg,
                    multi_gpu_cfg=cfg["multi_gpu"])
    alg.env = env
    return alg


# ---------------------------------------------------------------------------------- warm start
def load_controller(spec: str):
  """A scripted controller from `PATH.py:NAME`: a callable (env, step) -> actions [N, nu] in [-1, 1]
  (the file is imported once, like a task file)."""
  from l2r_warp.task import controller_spec
  from tasks import import_file

  path, name = controller_spec(spec)
  fn = getattr(import_file(path, "controller file"), name, None)
  if not callable(fn):
    raise ValueError(f"controller file {path!r} has no callable {name!r}")
  return fn


def _chunked(fn, x: torch.Tensor, chunk: int = 65536) -> torch.Tensor:
  """fn over x's leading dimension in chunks, concatenated (bounded peak memory on a GPU)."""
  return torch.cat([fn(x[i:i + chunk]) for i in range(0, x.shape[0], chunk)]) if x.shape[0] else fn(x)


def imitate_controller(alg: "MultiTailPPO", env, controller, steps: int, updates: int = 2000, dagger: int = 1,
                       value_rounds: int = 3, lr: float = 1e-3, batch_size: int = 4096, seed: int = 0,
                       noise: float = 0.2) -> dict:
  """Warm start of a fixed-configuration primitive (not in the paper): behaviour cloning of a
  scripted state-feedback `controller(env, step)` (actions [N, nu] in [-1, 1]) into the control
  tail's mean, then a fit of the critic to PPO's return targets of the clone's own rollout.

  Round 0 runs the controller for `steps` control steps in every world (in the fixed
  configuration, re-applied where an episode restarts); each of the `dagger` rounds after it runs
  the clone's mean instead (DAgger): the labels are always the controller's actions at the states
  visited, so the clone learns the corrections from the states its own errors reach. Every round
  executes its actions plus Gaussian `noise` (std, action units; as in DART) and ends with
  `updates` Adam steps on minibatches of `batch_size` over all rounds' samples (MSE over the
  actuators the configuration leaves free). The observation normaliser learns round 0 first and
  is then frozen for good: PPO after the warm start does not move it either (rsl-rl updates it on
  every rollout step, which moves the inputs of a clone whose actions must stay precise; on the
  H200 in session 15 every world of a drone clone crashed within two PPO iterations of such
  drift). The action std stays what it was, so PPO explores around the clone. The controller must
  be a function of the state, which the policy observes: an open-loop one (a gait timed by the
  clock) cannot be cloned (RESULTS.md, session 14).

  Returns the samples, the controller's and the clone's RMS action difference over free actuators
  (on all samples; and the median and 99th percentile of each sample's own RMS difference) and
  the actions' RMS, both rounds' returns per world, and the critic's RMSE
  against its targets with their standard deviation."""
  from l2r_warp.scheduler import _last_linear, _value_targets

  if alg.fixed_design is None:
    raise ValueError("a controller warm start needs a fixed configuration (--configuration expert)")
  for name, v, lo in (("steps", steps, 1), ("updates", updates, 1), ("dagger", dagger, 0),
                      ("value_rounds", value_rounds, 0), ("batch_size", batch_size, 1)):
    if int(v) != v or int(v) < lo:
      raise ValueError(f"{name} must be an integer >= {lo}, got {v}")
  if not noise >= 0.0:
    raise ValueError(f"noise must be >= 0, got {noise}")
  mask, angles = alg.fixed_design
  noise_gen = torch.Generator(device=alg.device).manual_seed(seed)
  gen = torch.Generator(device="cpu").manual_seed(seed)
  n = env.num_envs
  actor, critic = alg.actor, alg.critic

  def reconfigure(where):
    env.set_configuration(mask.bool().expand(n, -1), angles.expand(n, -1), validate=False, env_mask=where)

  def rollout(use_clone: bool):
    obs_l, act_l, rew_l, done_l, tout_l = [], [], [], [], []
    env.reset()
    reconfigure(torch.ones(n, dtype=torch.bool, device=alg.device))
    with torch.no_grad():
      obs = env.get_observations()
      for t in range(int(steps)):
        label = controller(env, t).clamp(-1.0, 1.0)
        a = actor(obs) if use_clone else label
        obs_l.append(obs.clone()), act_l.append(label.clone())
        if noise > 0:
          a = a + noise * torch.randn(a.shape, generator=noise_gen, device=a.device)
        _, r, d, ex = env.step(a.clamp(-1.0, 1.0))
        d = d.bool()
        reconfigure(d)
        obs = env.get_observations()
        rew_l.append(r.float()), done_l.append(d), tout_l.append(ex["time_outs"].bool())
    data = {"rewards": torch.stack(rew_l), "dones": torch.stack(done_l), "time_outs": torch.stack(tout_l)}
    return torch.stack(obs_l), torch.stack(act_l), obs, data

  def fit(params, loss_fn, total):
    opt = torch.optim.Adam(params, lr=lr)
    for _ in range(int(updates)):
      idx = torch.randint(total, (min(int(batch_size), total),), generator=gen).to(alg.device)
      loss = loss_fn(idx)
      opt.zero_grad()
      loss.backward()
      opt.step()

  def action_err(O, A):
    """Squared errors over the free actuators [S, nu] and which actuators are free (1.0) [S, nu]."""
    m = actor.mlp(actor.get_latent(O))
    free = actor._free if actor._free is not None else torch.ones_like(m)
    return ((m - A) ** 2) * free, free

  def bc_loss(O, A):
    err, free = action_err(O, A)
    return err.sum() / free.sum().clamp(min=1.0)

  O_all, A_all, returns = [], [], []
  for k in range(int(dagger) + 1):
    O, A, last, data = rollout(use_clone=k > 0)
    returns.append(data["rewards"].sum(0).mean().item())
    T = O.shape[0]
    O_all.append(O.reshape(T * n)), A_all.append(A.reshape(T * n, -1))
    if k == 0:
      actor.train(), critic.train()
      actor.update_normalization(torch.cat([O_all[0], last]))  # the critic shares this normaliser
      norm = actor.state_normalizer
      norm.until = int(norm.count)  # frozen from here on, PPO's rollouts included (and in checkpoints)
      actor.eval(), critic.eval()
    Ok, Ak = torch.cat(O_all), torch.cat(A_all)
    fit(actor.mlp.parameters(), lambda i: bc_loss(Ok[i], Ak[i]), Ok.shape[0])
  # the critic: PPO's targets of the last round's rollout (round 0's if no DAgger round)
  # no_grad passes over every sample go in chunks: one pass over 500 steps x 4096 worlds x 3 rounds
  # left gigabytes in torch's cache, and the worlds' reset after it ran out of GPU memory on an
  # H100 (RESULTS.md, session 39)
  values = lambda o: _chunked(lambda c: critic(c).view(-1), o)  # noqa: E731
  out_layer = _last_linear(critic.mlp)
  Olast = O_all[-1]
  targets = None
  for _ in range(int(value_rounds)):
    with torch.no_grad():
      v = values(Olast).view(T, n)
      targets = _value_targets(v, values(last), data, alg.gamma, alg.lam).reshape(-1)
      out_layer.bias += (targets - v.reshape(-1)).mean()  # returns are in the hundreds: shift the bias at once
    fit(critic.mlp.parameters(), lambda i: ((values(Olast[i]) - targets[i]) ** 2).mean(), Olast.shape[0])
  with torch.no_grad():
    both = _chunked(lambda i: torch.cat(action_err(Ok[i], Ak[i]), -1), torch.arange(Ok.shape[0], device=Ok.device))
    err, free = both.split(Ak.shape[-1], -1)
    k = free.sum().clamp(min=1.0)
    # each sample's RMS error over its free actuators: the median and the 99th percentile tell a
    # clone that is good almost everywhere (a few wild samples inflate the RMSE) from a poor one
    per = (err.sum(-1) / free.sum(-1).clamp(min=1.0)).sqrt().sort().values
    q = lambda f: per[min(per.numel() - 1, int(f * per.numel()))].item()  # noqa: E731
    out = {"samples": Ok.shape[0], "steps": int(steps), "dagger": int(dagger), "updates": int(updates), "noise": noise,
           "action_rms": ((Ak ** 2) * free).sum().div(k).sqrt().item(),
           "action_rmse": err.sum().div(k).sqrt().item(),
           "action_error_median": q(0.5), "action_error_p99": q(0.99),
           "controller_return_per_world": returns[0], "clone_return_per_world": returns[1:]}
    if targets is not None:
      out["value_rmse"] = (values(Olast) - targets).pow(2).mean().sqrt().item()
      out["value_target_std"] = targets.std().item() if targets.numel() > 1 else 0.0
  del Ok, Ak, O_all, A_all, Olast, both, err, free, per
  if torch.device(alg.device).type == "cuda":
    torch.cuda.empty_cache()  # the simulator allocates from the same GPU, outside torch's cache
  env.reset()
  return out

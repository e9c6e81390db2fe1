"""The hierarchical scheduler over frozen primitives (paper Sec. 5).

- `load_primitives(run_dir, env)`: the K trained primitives of a task (subtask_<i>/model_*.pt),
  frozen, with their deterministic configurations C_i = (mask p > 0.5, angles = squashed means)
  taken at their sub-task's start.
- `SchedulerEnv`: an rsl-rl VecEnv whose action is a configuration index, chosen every
  `interval` (M) control steps from the global observation (map progress, terrain ahead, the
  robot's state, the current configuration, whether a transition runs). Choosing a different
  configuration releases the locks, runs the PD transition controller, then engages the new
  locks; the chosen primitive's control tail drives the robot. A switch costs `switch_penalty`
  once: R = R_locomotion - R_penalty.
- `CategoricalDistribution`: the discrete distribution rsl-rl 5.5 lacks, resolved by name.
- `HeuristicScheduler`: the ablation's rule, the primitive of the sub-terrain ahead.
- `imitate_heuristic`: an optional warm start of the scheduler's PPO from the heuristic's
  choices (behaviour cloning) and returns (the critic), instead of a uniform first policy.
"""

from __future__ import annotations

import glob
import os

import torch
import torch.nn as nn
from rsl_rl.env import VecEnv
from rsl_rl.modules.distribution import Distribution
from tensordict import TensorDict

from l2r_warp.env import ReconfigEnv, checkpoint_joint_angles, require_joint_angles, require_lateral
from l2r_warp.primitive import ControlActor, DesignTails, joint_ranges
from l2r_warp.runner import check_ppo_step, check_state_shapes, checkpoint_infos, latest_checkpoint
from l2r_warp.task import with_joint_angles


# ---------------------------------------------------------------------------------- distribution
class _ArgmaxModule(nn.Module):
  def forward(self, logits):
    return torch.argmax(logits, dim=-1, keepdim=True).float()


def _last_linear(mlp: nn.Module) -> nn.Linear:
  """The output layer of an MLP."""
  return [m for m in mlp.modules() if isinstance(m, nn.Linear)][-1]


class CategoricalDistribution(Distribution):
  """Categorical over `num_choices` choices; the action is one [N, 1] float index (rsl-rl's
  storage holds float actions), so the model's output_dim (the env's num_actions) is 1 and its
  MLP emits num_choices logits. Use as distribution_cfg {"class_name":
  "l2r_warp.scheduler:CategoricalDistribution", "num_choices": K}."""

  def __init__(self, output_dim: int, num_choices: int) -> None:
    if output_dim != 1:
      raise ValueError(f"CategoricalDistribution samples one index: output_dim must be 1, got {output_dim}")
    if num_choices < 1:
      raise ValueError(f"num_choices must be >= 1, got {num_choices}")
    super().__init__(output_dim)
    self.num_choices = int(num_choices)
    self._dist: torch.distributions.Categorical | None = None

  def update(self, mlp_output: torch.Tensor) -> None:
    self._dist = torch.distributions.Categorical(logits=mlp_output)

  def sample(self) -> torch.Tensor:
    return self._dist.sample().unsqueeze(-1).float()

  def deterministic_output(self, mlp_output: torch.Tensor) -> torch.Tensor:
    return torch.argmax(mlp_output, dim=-1, keepdim=True).float()

  def as_deterministic_output_module(self) -> nn.Module:
    return _ArgmaxModule()

  @property
  def input_dim(self) -> int:
    return self.num_choices

  @property
  def mean(self) -> torch.Tensor:
    return self._dist.probs

  @property
  def std(self) -> torch.Tensor:
    p = self._dist.probs
    return (p * (1 - p)).sqrt()

  @property
  def entropy(self) -> torch.Tensor:
    return self._dist.entropy()

  @property
  def params(self) -> tuple[torch.Tensor, ...]:
    return (self._dist.logits,)

  def log_prob(self, outputs: torch.Tensor) -> torch.Tensor:
    return self._dist.log_prob(outputs.squeeze(-1).long())

  def kl_divergence(self, old_params, new_params) -> torch.Tensor:
    old = torch.distributions.Categorical(logits=old_params[0])
    new = torch.distributions.Categorical(logits=new_params[0])
    return torch.distributions.kl_divergence(old, new)

  def init_mlp_weights(self, mlp: nn.Module) -> None:
    last = _last_linear(mlp)
    with torch.no_grad():
      last.weight.mul_(0.01)
      last.bias.zero_()


# ---------------------------------------------------------------------------------- primitives
class Primitive(nn.Module):
  """A frozen primitive: its control tail and its deterministic configuration."""

  def __init__(self, actor: ControlActor, mask: torch.Tensor, angles: torch.Tensor, subtask: int, path: str):
    super().__init__()
    self.actor = actor.eval()
    for p in self.parameters():
      p.requires_grad_(False)
    self.register_buffer("mask", mask)
    self.register_buffer("angles", angles)
    self.subtask, self.path = subtask, path

  @torch.no_grad()
  def control(self, obs: TensorDict) -> torch.Tensor:
    return self.actor(obs)  # deterministic mean


class ScriptedPrimitive(nn.Module):
  """A scripted controller in place of a trained primitive (scripts/evaluate.py --controller): a
  callable `fn(env, step)` -> actions [N, nu] in [-1, 1], like train/primitive.py's
  --init-controller, driving the robot in its sub-task's expert configuration. `step` counts the
  control steps since the primitive was built (every control step calls every primitive once)."""

  def __init__(self, fn, env: ReconfigEnv, subtask: int, spec: str):
    super().__init__()
    mask, angles = env.configuration_tensors(env.task.subtasks[subtask].expert)
    self.register_buffer("mask", mask.float())
    self.register_buffer("angles", angles.float())
    self.fn, self.env, self.subtask, self.path = fn, env, subtask, spec
    self.step = 0

  @torch.no_grad()
  def control(self, obs: TensorDict) -> torch.Tensor:
    act = self.fn(self.env, self.step).clamp(-1.0, 1.0)
    self.step += 1
    return act


def load_primitive(path: str, env: ReconfigEnv, subtask: int) -> Primitive:
  ckpt = torch.load(path, map_location=env.sim.torch_device, weights_only=False)
  cfg = (ckpt.get("infos") or {}).get("train_cfg")
  if cfg is None:
    raise ValueError(f"{path} has no train_cfg: not a checkpoint written by PrimitiveRunner")
  require_joint_angles(env, checkpoint_joint_angles(ckpt.get("infos")), path, "(make_scheduler_env does)")
  require_lateral(env, bool((ckpt.get("infos") or {}).get("obs_lateral")), path)  # absent: written before it existed
  obs = env.get_observations()
  sim = env.sim
  a_cfg = {k: v for k, v in cfg["actor"].items() if k != "class_name"}
  actor = ControlActor(obs, cfg["obs_groups"], "actor", env.num_actions, act_joint=sim.act_lock.tolist(),
                       num_locks=sim.num_locks, **a_cfg).to(sim.torch_device)
  d_cfg = cfg["algorithm"].get("design_cfg", {})
  design = DesignTails(obs["task"].shape[-1], joint_ranges(sim), hidden=d_cfg.get("hidden_dims", (512, 512, 512)),
                       activation=d_cfg.get("activation", "elu")).to(sim.torch_device)
  check_state_shapes(path, ckpt, {"actor_state_dict": actor, "design_state_dict": design}, task_id=env.task.id,
                     what=f"primitive {subtask}")  # another task's primitive: by name, not torch's size mismatch
  actor.load_state_dict(ckpt["actor_state_dict"])
  design.load_state_dict(ckpt["design_state_dict"])
  # the configuration is the design tails' output at the primitive's sub-task start, or the
  # fixed one it was trained with (train/primitive.py --configuration expert)
  fixed = ckpt.get("fixed_design")
  if fixed is not None:
    mask = torch.tensor(fixed["mask"], device=sim.torch_device, dtype=torch.float32)[None]
    angles = torch.tensor(fixed["angles"], device=sim.torch_device, dtype=torch.float32)[None]
  else:
    with torch.no_grad():
      mask, angles = design.deterministic(_subtask_start_obs(env, subtask))
  return Primitive(actor, mask[0], angles[0], subtask, path)


def _subtask_start_obs(env: ReconfigEnv, subtask: int) -> torch.Tensor:
  """o_t of a robot standing at the sub-task's start (the terrain profile there)."""
  x = env._subtask_x[subtask].view(1, 1)
  z = env.ground(x.view(1)) + env.task.robot.start_height
  return env.terrain_profile(x + env._obs_offsets[None, :], z.view(1, 1))


def load_primitives(run_dir: str, env: ReconfigEnv, controllers: dict[int, str] | None = None,
                    checkpoints: dict[int, int] | None = None) -> list[Primitive]:
  """The run's primitives (subtask_<i>/, latest checkpoint each), ordered by sub-task.
  `controllers` {subtask: "PATH.py:NAME"}: scripted controllers (ScriptedPrimitive) in place of,
  or in addition to, those sub-tasks' trained primitives. `checkpoints` {subtask: it}: those
  sub-tasks' model_<it>.pt instead of their latest (e.g. 1: 0, a warm-started clone before PPO
  went on)."""
  from l2r_warp.primitive import load_controller

  controllers = dict(controllers or {})
  n_sub = len(env.task.subtasks)
  for k in controllers:
    if not 0 <= k < n_sub:
      raise ValueError(f"controller for subtask {k}: subtask must be in [0, {n_sub})")
  dirs = _primitive_dirs(run_dir)
  if not dirs and not controllers:
    raise FileNotFoundError(f"no subtask_<i>/ directories with primitives in {run_dir}")
  check_primitive_checkpoints(run_dir, checkpoints, controllers)
  prims = {}
  for d in dirs:
    k = int(d.rsplit("_", 1)[1])
    if k in controllers:
      continue
    path = _primitive_checkpoint(d, checkpoints)
    if path is None:
      raise FileNotFoundError(f"no model_*.pt checkpoint in {d}")
    prims[k] = load_primitive(path, env, k)
  for k, spec in controllers.items():
    prims[k] = ScriptedPrimitive(load_controller(spec), env, k, spec)
  return [prims[k] for k in sorted(prims)]


def _primitive_dirs(run_dir: str) -> list[str]:
  return sorted(glob.glob(os.path.join(run_dir, "subtask_*")), key=lambda p: int(p.rsplit("_", 1)[1]))


def _primitive_checkpoint(d: str, checkpoints: dict[int, int] | None) -> str | None:
  """subtask_<i>/'s checkpoint: model_<it>.pt where `checkpoints` names sub-task i, else its latest."""
  k = int(d.rsplit("_", 1)[1])
  return os.path.join(d, f"model_{checkpoints[k]}.pt") if checkpoints and k in checkpoints else latest_checkpoint(d)


def check_primitive_checkpoints(run_dir: str, checkpoints: dict[int, int] | None, controllers=()) -> None:
  """Refuses, naming the value: a checkpoint for a sub-task the run has no primitive of, one that a
  scripted controller replaces, or an iteration the sub-task's directory does not hold."""
  from l2r_warp.cli import checkpoint_iterations

  for k, it in sorted((checkpoints or {}).items()):
    d = os.path.join(run_dir, f"subtask_{k}")
    if k in controllers:
      raise ValueError(f"primitive checkpoint {k}={it}: a scripted controller replaces sub-task {k}'s primitive")
    if not os.path.isdir(d):
      raise ValueError(f"primitive checkpoint {k}={it}: {run_dir} has no subtask_{k}/ (it has "
                       f"{[os.path.basename(x) for x in _primitive_dirs(run_dir)]})")
    if not os.path.isfile(os.path.join(d, f"model_{it}.pt")):
      raise ValueError(f"primitive checkpoint {k}={it}: {d} holds the iterations {checkpoint_iterations(d)}, not {it}")


def primitives_joint_angles(run_dir: str, task, skip=(), checkpoints: dict[int, int] | None = None) -> str:
  """The `ObsParams.joint_angles` the run's primitives were trained with (the task's own if the
  run has none, e.g. scripted controllers only); a run whose primitives disagree is refused.
  `skip`: sub-tasks whose primitive is not loaded (a scripted controller takes its place);
  `checkpoints`: as load_primitives'."""
  modes = {}
  for d in _primitive_dirs(run_dir):
    path = _primitive_checkpoint(d, checkpoints)
    if path is not None and int(d.rsplit("_", 1)[1]) not in skip:
      modes[path] = checkpoint_joint_angles(checkpoint_infos(path))
  if len(set(modes.values())) > 1:
    raise ValueError(f"the primitives in {run_dir} observe the hinges without limits differently: {modes}; "
                     "retrain the odd ones in the others' layout (train/primitive.py --joint-angles) so that one hierarchy "
                     "can share their observation")
  return next(iter(modes.values()), task.obs.joint_angles)


def primitive_index(primitives, subtask: int) -> int | None:
  """Position among `primitives` of the one trained for `subtask` (None if the run has none)."""
  return next((k for k, pr in enumerate(primitives) if pr.subtask == subtask), None)


# ---------------------------------------------------------------------------------- environment
class SchedulerEnv(VecEnv):
  """Macro steps of M control steps over a ReconfigEnv that starts at the map's start (or, for
  evaluation, where its `subtask` starts)."""

  def __init__(self, env: ReconfigEnv, primitives: list[Primitive], interval: int | None = None,
               switch_penalty: float | None = None, initial: int = 0):
    if env.curriculum is not None:
      raise ValueError("the scheduler runs the task's map: build its ReconfigEnv without a terrain curriculum")
    self.env = env
    self.cfg = env.task
    self.device = env.device
    self.num_envs = env.num_envs
    self.primitives = nn.ModuleList(primitives)
    self.K = len(primitives)
    if self.K < 1:
      raise ValueError("the scheduler needs at least one primitive")
    sp = env.task.scheduler
    self.interval = int(interval or sp.interval)
    if self.interval < 1:
      raise ValueError(f"interval must be >= 1, got {self.interval}")
    self.switch_penalty = float(sp.switch_penalty if switch_penalty is None else switch_penalty)
    self.num_actions = 1
    self.max_episode_length = -(-env.max_episode_length // self.interval)
    dev = env.sim.torch_device
    self.episode_length_buf = torch.empty(self.num_envs, dtype=torch.long, device=dev)
    self.masks = torch.stack([p.mask for p in primitives])  # [K, J]
    self.angles = torch.stack([p.angles for p in primitives])
    # each primitive's sub-task: its servos (what its actions mean) go with its configuration
    self.subtasks = torch.tensor([p.subtask for p in primitives], device=dev)  # [K]
    self.current = torch.empty(self.num_envs, dtype=torch.long, device=dev)  # these four: set by _begin
    self.switches = torch.empty(self.num_envs, dtype=torch.long, device=dev)
    # switches of each world's last finished episode (the training log's /switches; 0 until one ends)
    self.last_episode_switches = torch.zeros(self.num_envs, dtype=torch.long, device=dev)
    self.last_switch_x = torch.empty(self.num_envs, device=dev)
    # the transitions' outcomes, on the device (no host copy): a world's transition is pending from
    # its switch until it ends; one that ends at the time limit engaged its locks unconverged (the
    # gains too weak for the robot's weight: RESULTS.md, session 40), which evaluate.py reports
    self.transition_pending = torch.zeros(self.num_envs, dtype=torch.bool, device=dev)
    self.transition_ended = torch.zeros_like(self.transition_pending)  # at a control step of the last macro step
    self.transition_timeouts = torch.zeros(self.num_envs, dtype=torch.long, device=dev)  # this episode's
    self.last_episode_transition_timeouts = torch.zeros_like(self.transition_timeouts)
    self.initial = initial  # checked; the env's restart configuration follows it
    self.observer = None  # optional callable(dones) after every control step (evaluate.py --video)
    self._begin()

  @property
  def initial(self) -> int:
    """The configuration every episode starts in (an index into the primitives)."""
    return self._initial

  @initial.setter
  def initial(self, k: int) -> None:
    if not 0 <= int(k) < self.K:
      raise ValueError(f"initial configuration must be in [0, {self.K}), got {k}")
    self._initial = int(k)
    # every reset of the env (an episode's end inside step(), reset_seeded) restarts a world in it,
    # with its primitive's servos
    e = self.env
    e.set_restart_configuration(self.masks[k] > 0.5, self.angles[k],
                                e.servo_of(int(self.subtasks[k])) if e.has_servo else None)

  def _begin(self) -> None:
    """Every world in the initial configuration with no switch made, on the env's current states."""
    self.current.fill_(self.initial)
    self.switches.zero_()
    self.episode_length_buf.zero_()
    self.last_switch_x.fill_(float("nan"))
    self.transition_pending.zero_()
    self.transition_ended.zero_()
    self.transition_timeouts.zero_()
    self.env.set_configuration(self.masks[self.current] > 0.5, self.angles[self.current])
    self.env.set_servo(self.subtasks[self.current])
    self._obs = self.env.get_observations()

  def reset_seeded(self, seeds, per_seed: int):
    """ReconfigEnv.reset_seeded (a group of `per_seed` worlds per seed), then every world in the
    initial configuration with no switch made; the next step is every world's first decision."""
    self.env.reset_seeded(seeds, per_seed)
    self._begin()
    return self.get_observations(), {}

  def get_observations(self) -> TensorDict:
    e, o = self.env, self._obs
    x = e.sim.qpos[:, :1]
    progress = (x - e.x_map_start) / e.L_map
    onehot = torch.nn.functional.one_hot(self.current, self.K).float()
    trans = e.sim.transition_active.float()[:, None]
    glob_obs = torch.cat([progress, o["task"], o["state"], onehot, trans], dim=1)
    return TensorDict({"policy": glob_obs}, batch_size=[self.num_envs], device=e.sim.torch_device)

  @torch.no_grad()
  def _controls(self, obs: TensorDict) -> torch.Tensor:
    acts = torch.stack([p.control(obs) for p in self.primitives])  # [K, N, nu]
    return acts.gather(0, self.current.view(1, -1, 1).expand(1, -1, acts.shape[-1]))[0]

  def select(self, choice: torch.Tensor) -> torch.Tensor:
    """Apply configuration choices [N] (long); returns the bool mask of worlds that switched."""
    e = self.env
    choice = choice.long().clamp(0, self.K - 1)
    switch = choice != self.current
    self.current = torch.where(switch, choice, self.current)
    e.start_transition(self.masks[self.current] > 0.5, self.angles[self.current], validate=False, env_mask=switch)
    e.set_servo(self.subtasks[self.current], env_mask=switch)
    self.switches += switch.long()
    self.transition_pending |= switch
    self.last_switch_x = torch.where(switch, e.sim.qpos[:, 0], self.last_switch_x)
    return switch

  def step(self, actions: torch.Tensor):
    e = self.env
    switch = self.select(actions.view(-1))
    self.last_switched = switch
    total = -self.switch_penalty * switch.float()
    done_any = torch.zeros(self.num_envs, dtype=torch.bool, device=total.device)
    time_out = torch.zeros_like(done_any)
    extras = {}
    self.transition_ended.zero_()
    for _ in range(self.interval):
      act = self._controls(self._obs)
      self._obs, rew, dones, extras = e.step(act)
      # a world that ended has restarted at the map's start, standing in the initial configuration
      # (the env's restart configuration, so self._obs already shows it there): its initial
      # primitive drives the rest of this interval, and the next decision is its first
      d = dones.bool()
      self._track_transitions(d)
      self.current = torch.where(d, torch.full_like(self.current, self.initial), self.current)
      if self.observer is not None:
        self.observer(dones)
      alive = ~done_any
      total = total + torch.where(alive, rew, torch.zeros_like(rew))
      time_out |= alive & extras["time_outs"]
      done_any |= d
    self.episode_length_buf += 1
    self.episode_length_buf.masked_fill_(done_any, 0)
    self.last_episode_switches = torch.where(done_any, self.switches, self.last_episode_switches)
    self.switches.masked_fill_(done_any, 0)
    self.last_episode_transition_timeouts = torch.where(done_any, self.transition_timeouts,
                                                        self.last_episode_transition_timeouts)
    self.transition_timeouts.masked_fill_(done_any, 0)
    log = dict(extras.get("log", {}))
    # per finished episode, as /S_last_episode: the running count of the episodes under way rises
    # through an episode (worlds that start together read ~0 early on and the most at the end)
    log["/switches"] = self.last_episode_switches.float().mean()
    log["/switch_rate"] = switch.float().mean()
    log["/transition_timeouts"] = self.last_episode_transition_timeouts.float().mean()
    return self.get_observations(), total, done_any.long(), {"time_outs": time_out, "log": log}

  def _track_transitions(self, done: torch.Tensor) -> None:
    """After a control step: the pending transitions that ended in it, converged or at the time
    limit (`transition_ok` 0). A world whose episode ended has restarted, which cancels its
    transition: that one is not counted."""
    sim = self.env.sim
    active = sim.transition_active.bool()
    ended = self.transition_pending & ~active & ~done
    self.transition_ended |= ended
    self.transition_timeouts += (ended & (sim.transition_ok == 0)).long()
    self.transition_pending &= active & ~done


class HeuristicScheduler:
  """Picks the primitive of the sub-task whose sub-terrain lies `lookahead` metres ahead."""

  def __init__(self, sched_env: SchedulerEnv, lookahead: float | None = None):
    e = sched_env.env
    self.env = sched_env
    self.lookahead = e.task.scheduler.lookahead if lookahead is None else lookahead
    starts = torch.tensor([float(x) for x in e._subtask_x.tolist()], device=e.sim.torch_device)
    order = torch.argsort(starts)
    self.starts, self.order = starts[order], order
    self.by_subtask = {p.subtask: k for k, p in enumerate(sched_env.primitives)}
    # sub-task -> primitive index (0 for a sub-task without one), built once: no host copy per decision
    self.table = torch.tensor([self.by_subtask.get(i, 0) for i in range(len(self.starts))], device=starts.device)

  def __call__(self, obs=None) -> torch.Tensor:
    x = self.env.env.sim.qpos[:, 0] + self.lookahead
    idx = (torch.searchsorted(self.starts, x, right=True) - 1).clamp(min=0)
    return self.table[self.order[idx]].float().unsqueeze(-1)


# ---------------------------------------------------------------------------------- warm start
@torch.no_grad()
def heuristic_rollout(senv: SchedulerEnv, decisions: int, heuristic: HeuristicScheduler | None = None,
                      explore: float = 0.0, seed: int = 0) -> dict:
  """`decisions` macro steps of the heuristic scheduler from `senv`'s current state (its worlds
  restart at the map's start as usual). Returns the policy observations it decided on [T, N, D],
  the observation after the last step [N, D], its choices [T, N] (long), rewards, dones and
  time-outs [T, N]. `explore`: at each decision each world takes a configuration drawn uniformly
  with this probability instead (generator seeded by `seed`); the choices returned stay the
  heuristic's, so they label the states such a deviation leads to (a configuration the rule
  would not be in, a transition under way), and the rewards are those of what was taken."""
  if decisions < 1:
    raise ValueError(f"decisions must be >= 1, got {decisions}")
  if not 0.0 <= explore <= 1.0:
    raise ValueError(f"explore must be in [0, 1], got {explore}")
  h = heuristic or HeuristicScheduler(senv)
  out = {k: [] for k in ("obs", "actions", "rewards", "dones", "time_outs")}
  o = senv.get_observations()
  dev = o["policy"].device
  gen = torch.Generator(device=dev).manual_seed(seed)
  for _ in range(decisions):
    a = h(o)
    out["obs"].append(o["policy"].clone())
    out["actions"].append(a.view(-1).long())
    if explore > 0.0:
      n = a.shape[0]
      pick = torch.rand(n, device=dev, generator=gen) < explore
      other = torch.randint(0, senv.K, (n,), device=dev, generator=gen).to(a.dtype)
      a = torch.where(pick, other, a.view(-1)).view_as(a)
    o, r, d, ex = senv.step(a)
    out["rewards"].append(r.float())
    out["dones"].append(d.bool())
    out["time_outs"].append(ex["time_outs"].bool())
  res = {k: torch.stack(v) for k, v in out.items()}
  res["last_obs"] = o["policy"].clone()
  return res


def _value_targets(values: torch.Tensor, last: torch.Tensor, data: dict, gamma: float, lam: float) -> torch.Tensor:
  """PPO's (rsl-rl's) return targets for values [T, N] of the observations, `last` [N] of the one
  after: a time-out bootstraps with the value of the state it ended in, GAE(lambda) backwards."""
  rew = data["rewards"] + gamma * values * data["time_outs"].float()
  not_term = 1.0 - data["dones"].float()
  adv = torch.zeros_like(last)
  ret = torch.empty_like(values)
  for t in reversed(range(values.shape[0])):
    nxt = last if t == values.shape[0] - 1 else values[t + 1]
    delta = rew[t] + not_term[t] * gamma * nxt - values[t]
    adv = delta + not_term[t] * gamma * lam * adv
    ret[t] = adv + values[t]
  return ret


def imitate_heuristic(alg, senv: SchedulerEnv, decisions: int, epochs: int = 20, value_rounds: int = 5,
                      lr: float = 1e-3, label_smoothing: float = 0.05, batch_size: int = 8192, seed: int = 0,
                      lookahead: float | None = None, explore: float = 0.0) -> dict:
  """Warm start of the scheduler's PPO `alg` (not in the paper, which starts from a uniform
  choice that switches at every other decision): `decisions` macro steps of the heuristic
  scheduler, then behaviour cloning of its choices into the actor's logits (cross-entropy with
  `label_smoothing`: the fitted policy keeps the heuristic's choice with probability
  1 - eps + eps / K, so PPO still explores other switch points) and a fit of the critic to
  PPO's own return targets of the heuristic's rewards (`value_rounds` rounds of GAE targets
  from the critic so far, so the first PPO updates see advantages, not returns). The
  observation normalisers learn the rollouts first. Returns what was fitted: samples, accuracy
  (argmax = heuristic, overall and per choice), mean probability of the heuristic's choice,
  the critic's RMSE against its final targets and their standard deviation. `lookahead`: the
  teacher heuristic's (default: the task's). `explore`: heuristic_rollout's, so the clone also
  learns the rule's choice where a deviation from it leads, and the critic the returns of such a
  noisy rule."""
  for name, v, lo in (("epochs", epochs, 1), ("value_rounds", value_rounds, 0), ("batch_size", batch_size, 1)):
    if int(v) < lo:
      raise ValueError(f"{name} must be >= {lo}, got {v}")
  if not 0.0 <= label_smoothing < 1.0:
    raise ValueError(f"label_smoothing must be in [0, 1), got {label_smoothing}")
  teacher = HeuristicScheduler(senv, lookahead=lookahead)
  data = {k: v.to(alg.device) for k, v in heuristic_rollout(senv, decisions, teacher, explore, seed).items()}
  T, N, D = data["obs"].shape
  X = data["obs"].reshape(T * N, D)
  y = data["actions"].reshape(-1)
  actor, critic = alg.actor, alg.critic
  actor.train(), critic.train()
  for m in (actor, critic):
    m.update_normalization(TensorDict({"policy": torch.cat([X, data["last_obs"]])}, batch_size=[X.shape[0] + N],
                                      device=alg.device))
  td = lambda x: TensorDict({"policy": x}, batch_size=[x.shape[0]], device=alg.device)  # noqa: E731
  logits = lambda x: actor.mlp(actor.get_latent(td(x)))  # noqa: E731
  values = lambda x: critic(td(x)).view(-1)  # noqa: E731
  gen = torch.Generator(device="cpu").manual_seed(seed)

  def fit(params, loss_fn, n_epochs):
    opt = torch.optim.Adam(params, lr=lr)
    for _ in range(n_epochs):
      for idx in torch.randperm(X.shape[0], generator=gen).split(batch_size):
        idx = idx.to(alg.device)
        loss = loss_fn(idx)
        opt.zero_grad()
        loss.backward()
        opt.step()

  ce = nn.CrossEntropyLoss(label_smoothing=label_smoothing)
  fit(actor.parameters(), lambda i: ce(logits(X[i]), y[i]), epochs)
  targets = None
  out_layer = _last_linear(critic.mlp)
  for _ in range(value_rounds):
    with torch.no_grad():
      v = values(X).view(T, N)
      targets = _value_targets(v, values(data["last_obs"]), data, alg.gamma, alg.lam).reshape(-1)
      # the returns are in the thousands: shift the output layer's bias onto their mean at once
      # (Adam's steps of ~lr would take thousands of updates), the fit then learns the rest
      out_layer.bias += (targets - v.reshape(-1)).mean()
    fit(critic.parameters(), lambda i: ((values(X[i]) - targets[i]) ** 2).mean(), epochs)
  with torch.no_grad():
    lg = logits(X)
    pred = lg.argmax(-1)
    p_choice = torch.softmax(lg, -1).gather(1, y[:, None]).mean()
    per_choice = {int(k): (pred[y == k] == k).float().mean().item() for k in torch.unique(y).tolist()}
    out = {"samples": int(X.shape[0]), "lookahead": float(teacher.lookahead), "accuracy": (pred == y).float().mean().item(),
           "accuracy_per_choice": per_choice, "p_heuristic_choice": p_choice.item(),
           "label_smoothing": float(label_smoothing), "explore": float(explore)}
    if targets is not None:
      out["value_rmse"] = (values(X) - targets).pow(2).mean().sqrt().item()
      out["value_target_std"] = targets.std().item() if targets.numel() > 1 else 0.0
  return out


def scheduler_train_cfg(num_choices: int, num_steps_per_env: int = 24, save_interval: int = 50,
                        learning_rate: float = 3e-4, entropy_coef: float = 0.01, hidden=(1024, 1024),
                        schedule: str = "adaptive") -> dict:
  """PPO for the scheduler (Tab. 5: 1024 x 1024, ReLU) with the categorical distribution.
  `schedule`: rsl-rl's "adaptive" learning rate (from `learning_rate`, kept near a KL of 0.01 per
  minibatch) or "fixed"."""
  check_ppo_step(learning_rate, schedule, "schedule")
  if not entropy_coef >= 0:
    raise ValueError(f"entropy_coef must be >= 0, got {entropy_coef}")
  return {
    "num_steps_per_env": num_steps_per_env, "save_interval": save_interval, "logger": "tensorboard",
    "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
    "algorithm": {"class_name": "PPO", "learning_rate": learning_rate, "entropy_coef": entropy_coef,
                  "num_learning_epochs": 5, "num_mini_batches": 4, "clip_param": 0.2, "gamma": 0.99, "lam": 0.95,
                  "value_loss_coef": 1.0, "max_grad_norm": 1.0, "schedule": schedule, "desired_kl": 0.01},
    "actor": {"class_name": "MLPModel", "hidden_dims": list(hidden), "activation": "relu", "obs_normalization": True,
              "distribution_cfg": {"class_name": "l2r_warp.scheduler:CategoricalDistribution",
                                   "num_choices": int(num_choices)}},
    "critic": {"class_name": "MLPModel", "hidden_dims": list(hidden), "activation": "relu", "obs_normalization": True},
  }


def make_scheduler_env(task, primitives_dir: str, num_envs: int, device=None, seed: int = 0, interval=None,
                       switch_penalty=None, start_subtask: int | None = None,
                       controllers: dict[int, str] | None = None,
                       checkpoints: dict[int, int] | None = None) -> SchedulerEnv:
  """A SchedulerEnv over the whole map of `task` (an id or TaskSpec) with the K primitives of
  the run directory `primitives_dir` (subtask_<i>/model_*.pt), frozen. `start_subtask`: episodes
  start where that sub-task starts, in its primitive's configuration (default: the map's start).
  `controllers`: scripted controllers in place of sub-tasks' primitives, `checkpoints`: other
  checkpoints than the latest (load_primitives)."""
  from l2r_warp.env import make_env

  if isinstance(task, str):
    from tasks import get_task

    task = get_task(task)
  check_primitive_checkpoints(primitives_dir, checkpoints, set(controllers or {}))
  task = with_joint_angles(task, primitives_joint_angles(primitives_dir, task, skip=set(controllers or {}),
                                                        checkpoints=checkpoints))
  env = make_env(task, num_envs, device=device, seed=seed, subtask=start_subtask)
  prims = load_primitives(primitives_dir, env, controllers, checkpoints)
  initial = 0
  if start_subtask is not None:
    initial = primitive_index(prims, start_subtask)
    if initial is None:
      raise ValueError(f"start_subtask {start_subtask}: no primitive of that sub-task in {primitives_dir}")
  return SchedulerEnv(env, prims, interval=interval, switch_penalty=switch_penalty, initial=initial)

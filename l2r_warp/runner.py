"""`PrimitiveRunner`: rsl-rl's OnPolicyRunner for the multi-tail primitive (its learning loop
is reused as is; the design stages live in MultiTailPPO.process_env_step), with atomic
checkpoints, resume and ONNX export, and the default training configuration (Tab. 5-6)."""

from __future__ import annotations

import json
import os
import shlex
import sys
import time

import torch
from rsl_rl.runners import OnPolicyRunner

from l2r_warp.cli import LR_SCHEDULES, latest_checkpoint  # noqa: F401 (latest_checkpoint: also l2r_warp.runner's)
from l2r_warp.evaluation import write_json
from l2r_warp.task import TaskSpec


def set_learning_rate(alg, learning_rate: float) -> None:
  """Sets PPO's step on the algorithm and on every param group of its optimizer (rsl-rl's
  `load` restores a saved optimizer with its own rate, which the config's does not override)."""
  alg.learning_rate = learning_rate
  for group in alg.optimizer.param_groups:
    group["lr"] = learning_rate


def check_ppo_step(learning_rate: float, schedule: str, schedule_name: str = "lr_schedule") -> None:
  """PPO's step and its schedule, as primitive_train_cfg and scheduler_train_cfg take them."""
  if schedule not in LR_SCHEDULES:
    raise ValueError(f"{schedule_name} must be 'adaptive' or 'fixed', got {schedule!r}")
  if not learning_rate > 0:
    raise ValueError(f"learning_rate must be > 0, got {learning_rate}")


def primitive_train_cfg(task: TaskSpec, eps_greedy: bool = True, stage_opt: bool = True, control_hidden=(1024, 1024, 1024),
                        design_hidden=(512, 512, 512), num_steps_per_env: int = 24, save_interval: int = 50,
                        logger: str = "tensorboard", action_std: float | None = None,
                        entropy_coef: float | None = None, learning_rate: float | None = None,
                        lr_schedule: str = "adaptive") -> dict:
  """rsl-rl's config of a task's primitive. `action_std` / `entropy_coef` / `learning_rate`
  override the task's TrainParams (the control tail's initial std; Tab. 6's entropy coefficient;
  PPO's Adam step). `lr_schedule`: rsl-rl's "adaptive" (the step grows 1.5x per minibatch while
  the KL is below desired_kl / 2, up to 1e-2) or "fixed"."""
  tr = task.train
  learning_rate = tr.learning_rate if learning_rate is None else float(learning_rate)
  check_ppo_step(learning_rate, lr_schedule)
  action_std = tr.action_std if action_std is None else action_std
  entropy_coef = tr.entropy_coef if entropy_coef is None else entropy_coef
  return {
    "num_steps_per_env": num_steps_per_env,
    "save_interval": save_interval,
    "logger": logger,
    "check_for_nan": True,
    "obs_groups": {"actor": ["state", "task", "design"], "critic": ["state", "task", "design"]},
    "algorithm": {
      "class_name": "l2r_warp.primitive:MultiTailPPO",
      "learning_rate": learning_rate, "entropy_coef": entropy_coef, "num_learning_epochs": 5,
      "num_mini_batches": 4, "clip_param": 0.2, "gamma": 0.99, "lam": 0.95, "value_loss_coef": 1.0,
      "max_grad_norm": 1.0, "schedule": lr_schedule, "desired_kl": 0.01,
      "eps_greedy": eps_greedy, "eps_start": tr.eps_start, "eps_end": tr.eps_end,
      "stage_opt": stage_opt, "stage_opt_start_steps": tr.stage_opt_start_steps, "design_lr": tr.learning_rate,
      "design_cfg": {"hidden_dims": list(design_hidden), "activation": "elu", "init_std": 1.0},
    },
    "actor": {"class_name": "l2r_warp.primitive:ControlActor", "hidden_dims": list(control_hidden), "activation": "elu",
              "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": action_std,
                                   "std_type": "scalar"}},
    "critic": {"class_name": "l2r_warp.primitive:ControlCritic", "hidden_dims": list(control_hidden), "activation": "elu"},
  }


def rank_layout(num_envs: int, device: str | None) -> tuple[int, int, str | None, int]:
  """(world size, global rank, device, worlds of this rank) under torchrun (WORLD_SIZE, RANK,
  LOCAL_RANK); without it (1, 0, device, num_envs). Each rank simulates num_envs / G worlds,
  on cuda:LOCAL_RANK unless the device is cpu (gloo ranks)."""
  world = int(os.getenv("WORLD_SIZE", "1"))
  rank, local = int(os.getenv("RANK", "0")), int(os.getenv("LOCAL_RANK", "0"))
  if world > 1:
    if num_envs % world:
      raise SystemExit(f"--num-envs {num_envs} must be divisible by the {world} ranks")
    if device is None or device.startswith("cuda"):
      device = f"cuda:{local}" if torch.cuda.is_available() else "cpu"
  return world, rank, device, num_envs // world


def check_ranks_agree(runner: "AtomicRunner", what: str) -> None:
  """After training under torchrun: every rank must hold the same parameters (else exit)."""
  if not runner.is_distributed:
    return
  rank = runner.gpu_global_rank
  agree = runner.parameters_agree()
  print(f"[{what}] rank {rank}: parameters {'identical' if agree else 'DIFFER'} on {runner.gpu_world_size} ranks")
  if not agree:
    raise SystemExit(f"rank {rank}: parameters differ across ranks after training")


def checkpoint_infos(path: str) -> dict:
  """The `infos` a checkpoint was saved with (train_cfg, task, obs_joint_angles, ...), read
  without its tensors (memory-mapped), for deciding how to build what loads it."""
  return torch.load(path, map_location="cpu", weights_only=False, mmap=True).get("infos") or {}


def atomic_torch_save(obj, path: str) -> None:
  """torch.save to a temporary name, then renamed: never a half-written checkpoint."""
  tmp = f"{path}.tmp-{os.getpid()}"
  torch.save(obj, tmp)
  os.replace(tmp, path)


# rsl-rl load_cfg for a policy's use (evaluation, export) or a compact checkpoint: no optimizer state
WEIGHTS_ONLY = {"actor": True, "critic": True, "optimizer": False, "iteration": True}
COMPACT_MIN_NUMEL = 65536  # tensors this large (the MLPs' weight matrices) are stored in float16


def compact_checkpoint(src: str, dst: str, copy_compact: bool = False) -> str:
  """A checkpoint small enough to carry off a machine that may be taken back (a Tab. 5
  primitive with Adam state is ~80 MB; this is ~13 MB): the optimizer states are dropped and
  every floating tensor of COMPACT_MIN_NUMEL elements or more is stored as float16 (biases,
  observation normalisers and stds stay float32). It loads like the original (train/scheduler.py
  --primitives, scripts/evaluate.py, export) and `--resume` continues from it with fresh
  optimizers. Atomic, like every checkpoint here. A checkpoint that is compact already is an
  error, or with `copy_compact` copied as it is (a run continued from compact checkpoints)."""
  ckpt = torch.load(src, map_location="cpu", weights_only=False)
  if ckpt.get("compact"):
    if not copy_compact:
      raise ValueError(f"{src} is already a compact checkpoint")
    os.makedirs(os.path.dirname(os.path.abspath(dst)), exist_ok=True)
    atomic_torch_save(ckpt, dst)
    return dst

  def shrink(v):
    if isinstance(v, dict):
      return {k: shrink(x) for k, x in v.items()}
    if torch.is_tensor(v) and v.is_floating_point() and v.numel() >= COMPACT_MIN_NUMEL:
      return v.to(torch.float16)
    return v

  out = {k: shrink(v) for k, v in ckpt.items() if not k.endswith("optimizer_state_dict")}
  out["compact"] = {"dtype": "float16", "min_numel": COMPACT_MIN_NUMEL, "from": os.path.basename(src)}
  os.makedirs(os.path.dirname(os.path.abspath(dst)), exist_ok=True)
  atomic_torch_save(out, dst)
  return dst


def check_state_shapes(path: str, ckpt: dict, modules: dict, task_id: str | None = None, what: str = "--resume",
                       hint: str = "") -> None:
  """Raise ValueError naming the first tensor of checkpoint `path` whose shape differs from this run's
  network, instead of torch's wall of size mismatches halfway through loading. `modules` maps a
  checkpoint key to the module it loads into. Where the checkpoint was trained on a task other than
  `task_id` the message says so (its robot or observation differ); otherwise it ends with `hint`
  (e.g. --resume's: the --small it was trained with)."""
  for key, module in modules.items():
    saved = ckpt.get(key)
    if module is None or saved is None:
      continue
    here = {k: tuple(v.shape) for k, v in module.state_dict().items()}
    there = {k: tuple(v.shape) for k, v in saved.items() if hasattr(v, "shape")}
    if here != there:
      k = sorted(n for n in here.keys() | there.keys() if here.get(n) != there.get(n))[0]
      shapes = f"{key}[{k!r}] is {there.get(k, 'absent')} there and {here.get(k, 'absent')} here"
      infos = ckpt.get("infos") or {}
      trained = infos.get("task")
      if task_id is not None and trained is not None and trained != task_id:
        sub = infos.get("subtask")
        raise ValueError(f"{what}: {path} was trained on task {trained!r}"
                         f"{'' if sub is None else f' (sub-task {sub})'}, whose robot or observations differ from "
                         f"those of task {task_id!r}: {shapes}")
      raise ValueError(f"{what}: {path} does not fit this run's network: {shapes}{hint}")


def _card(device) -> str:
  if str(device).startswith("cuda") and torch.cuda.is_available():
    return torch.cuda.get_device_name(torch.device(device))
  return f"cpu ({os.cpu_count()} cores)"


def _versions() -> dict:
  from importlib import metadata

  out = {}
  for dist in ("torch", "warp-lang", "mujoco", "mujoco-warp", "rsl-rl-lib"):
    try:
      out[dist] = metadata.version(dist)
    except metadata.PackageNotFoundError:
      out[dist] = None
  return out


_destroy_registered = False


def _destroy_process_group_at_exit() -> None:
  """Every entry point (primitive, --all-subtasks, scheduler, pipeline) shares one process group
  per process; left to interpreter teardown, a gloo rank could abort at exit ("terminate called
  without an active exception") after its work was done. Destroy it once, at exit."""
  global _destroy_registered
  if not _destroy_registered:
    import atexit

    atexit.register(lambda: torch.distributed.is_initialized() and torch.distributed.destroy_process_group())
    _destroy_registered = True


class TimeBudgetReached(Exception):
  """Raised inside rsl-rl's loop when `AtomicRunner.time_budget_s` has passed."""


class AtomicRunner(OnPolicyRunner):
  """OnPolicyRunner whose checkpoints are atomic and carry the training config; `resume`;
  `time_budget_s` (None: off): training stops after the first iteration that ends that many
  seconds after `learn()` began, with a final checkpoint as if it had been the last (under
  torchrun every rank stops at the same iteration: the ranks agree by an all-reduce).
  Under torchrun it also runs on CPU processes (gloo), e.g. for tests; on GPUs it is rsl-rl's
  NCCL set-up (one GPU per rank, device cuda:LOCAL_RANK)."""

  time_budget_s: float | None = None
  _learn_t0: float | None = None
  _prior = None  # (iterations, env steps, wall-clock, commands) of the runs a --resume continues

  def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
    self._learn_t0 = time.monotonic()
    if not self.time_budget_s:
      return super().learn(num_learning_iterations, init_at_random_ep_len)
    t0, log = self._learn_t0, self.logger.log

    def log_then_check(*args, **kwargs):
      log(*args, **kwargs)
      stop = time.monotonic() - t0 >= self.time_budget_s
      if self.is_distributed:
        flag = torch.tensor([float(stop)], device=self.device)
        torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
        stop = bool(flag.item())
      if stop:
        raise TimeBudgetReached

    self.logger.log = log_then_check
    try:
      super().learn(num_learning_iterations, init_at_random_ep_len)
    except TimeBudgetReached:
      if self.logger.writer is not None:
        self.save(os.path.join(self.logger.log_dir, f"model_{self.current_learning_iteration}.pt"))
        self.logger.stop_logging_writer()
      print(f"time budget of {self.time_budget_s:.0f} s reached after iteration {self.current_learning_iteration}")
    finally:
      self.logger.log = log

  def _configure_multi_gpu(self) -> None:
    world = int(os.getenv("WORLD_SIZE", "1"))
    if world <= 1 or str(self.device).startswith("cuda"):
      super()._configure_multi_gpu()
    else:
      self.gpu_world_size, self.is_distributed = world, True
      self.gpu_local_rank = int(os.getenv("LOCAL_RANK", "0"))
      self.gpu_global_rank = int(os.getenv("RANK", "0"))
      self.cfg["multi_gpu"] = {"global_rank": self.gpu_global_rank, "local_rank": self.gpu_local_rank, "world_size": world}
      if not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend="gloo", rank=self.gpu_global_rank, world_size=world)
    if torch.distributed.is_initialized():
      _destroy_process_group_at_exit()

  def parameters_agree(self) -> bool:
    """True when every rank holds the same parameters (an all-gather of their checksums)."""
    if not self.is_distributed:
      return True
    models = [self.alg.get_policy(), self.alg.critic] + ([self.alg.design] if hasattr(self.alg, "design") else [])
    flat = torch.cat([p.detach().double().flatten() for m in models for p in m.parameters()])
    sums = torch.stack([flat.sum(), (flat * torch.arange(1, flat.numel() + 1, dtype=flat.dtype, device=flat.device)).sum()])
    gathered = [torch.zeros_like(sums) for _ in range(self.gpu_world_size)]
    torch.distributed.all_gather(gathered, sums)
    return all(torch.equal(g, gathered[0]) for g in gathered)

  def save(self, path: str, infos: dict | None = None) -> None:
    """Atomic: written to a temporary name, then renamed; never a half-written checkpoint."""
    saved = self.alg.save()
    saved["iter"] = self.current_learning_iteration
    saved["infos"] = {"train_cfg": self.cfg, "task": self.env.cfg.id, "subtask": getattr(self.env, "subtask", None),
                      "interval": getattr(self.env, "interval", None),
                      "obs_joint_angles": getattr(getattr(self.env, "env", self.env), "obs_joint_angles", None),
                      "obs_lateral": getattr(getattr(self.env, "env", self.env), "obs_lateral", None),
                      **(infos or {})}
    atomic_torch_save(saved, path)
    self.logger.save_model(path, self.current_learning_iteration)
    write_json(self.run_info(), os.path.join(os.path.dirname(path), "run.json"))

  def run_info(self) -> dict:
    """What a results table needs of this training, rewritten at every checkpoint (so a run cut
    off keeps the figures of its last one): the command, the card, versions, iterations, env
    steps and the wall-clock of learn() (summed over --resume continuations, whose commands are
    listed in `prior_commands`; env steps count each part at its own number of worlds)."""
    this = time.monotonic() - self._learn_t0 if self._learn_t0 is not None else 0.0
    iters = self.current_learning_iteration + 1
    prior_iters, prior_steps, prior_wall, prior_cmds = self._prior or (0, 0, 0.0, [])
    info = {
      "command": shlex.join(["python", *sys.argv]), "device": _card(self.device), "versions": _versions(),
      "num_envs": self.env.num_envs * self.gpu_world_size, "gpus": self.gpu_world_size, "iterations": iters,
      "env_steps": prior_steps + (iters - prior_iters) * self.cfg["num_steps_per_env"] * self.env.num_envs
      * self.gpu_world_size,
      "wall_clock_s": round(prior_wall + this, 1),
      "time_budget_s": self.time_budget_s,
    }
    if prior_cmds:
      info["prior_commands"] = prior_cmds
    return info

  def check_fits(self, path: str, ckpt: dict | None = None, what: str = "load", hint: str = "") -> None:
    """check_state_shapes of checkpoint `path` (`ckpt`: already loaded) against this runner's networks."""
    if ckpt is None:
      ckpt = torch.load(path, map_location="cpu", weights_only=False)
    check_state_shapes(path, ckpt, {"actor_state_dict": self.alg.get_policy(),
                                    "critic_state_dict": getattr(self.alg, "_raw_critic", None),
                                    "design_state_dict": getattr(self.alg, "design", None)},
                       task_id=self.env.cfg.id, what=what, hint=hint)

  def resume(self, run_dir: str) -> str:
    path = latest_checkpoint(run_dir)
    if path is None:
      raise FileNotFoundError(f"--resume: no model_*.pt checkpoint in {run_dir}")
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    compact = ckpt.get("compact")
    self.check_fits(path, ckpt, "--resume", "; resume with the network flags it was trained with (--small or not)")
    # a compact checkpoint has no optimizer state: the optimizers start afresh
    infos = self.load(path, load_cfg=WEIGHTS_ONLY if compact else None) or {}
    self.current_learning_iteration += 1
    scale = infos.get("terrain_scale")
    if scale is not None and getattr(self.env, "terrain_scale", None) is not None:
      self.env.restore_terrain_scale(scale)  # the curriculum goes on from its levels, not from its start
    info = os.path.join(run_dir, "run.json")
    if os.path.exists(info):
      with open(info) as f:
        prior = json.load(f)
      self._prior = (self.current_learning_iteration, int(prior.get("env_steps", 0)),
                     float(prior.get("wall_clock_s", 0.0)), [*prior.get("prior_commands", []), prior.get("command", "?")])
    return path


class PrimitiveRunner(AtomicRunner):
  """Also appends the design tails' state to <log_dir>/design.jsonl at every checkpoint (lock
  probability per joint, the deterministic configuration by name): the curve of what the
  primitive is building, next to tensorboard's scalars."""

  def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
    per_it = self.cfg["num_steps_per_env"] * self.env.num_envs
    self.alg.total_steps = self.alg.env_steps + num_learning_iterations * per_it
    super().learn(num_learning_iterations, init_at_random_ep_len)

  def save(self, path: str, infos: dict | None = None) -> None:
    scale = getattr(self.env, "terrain_scale", None)  # the curriculum's levels, for --resume
    scale = None if scale is None else scale.detach().to("cpu", torch.float32).clone()
    super().save(path, {**({"terrain_scale": scale} if scale is not None else {}), **(infos or {})})
    from l2r_warp.primitive import design_summary

    row = {"iteration": self.current_learning_iteration, "env_steps": self.alg.env_steps,
           "mean_S_last_episode": round(float(self.env.last_episode_S.mean()), 5),
           **({"mean_terrain_scale": round(float(scale.mean()), 4)} if scale is not None else {}),
           **design_summary(self.alg, self.alg.pending["o_t"], self.env.sim.lockable)}
    with open(os.path.join(os.path.dirname(path), "design.jsonl"), "a") as f:
      f.write(json.dumps(row) + "\n")


class SchedulerRunner(AtomicRunner):
  """rsl-rl's runner over a SchedulerEnv (PPO with the categorical distribution)."""

"""ONNX export of a trained primitive: mask tail (probabilities), angle tail (angles from the
squashed means) and control tail (mean action, o_s normalisation baked in), plus metadata.
Files are written into a temporary directory and renamed into place: all or nothing."""

from __future__ import annotations

import contextlib
import copy
import json
import os
import shutil
import tempfile

import torch
import torch.nn as nn


class MaskHead(nn.Module):
  def __init__(self, design):
    super().__init__()
    self.mlp = copy.deepcopy(design.mask_actor)

  def forward(self, task):
    return torch.sigmoid(self.mlp(task))


class AngleHead(nn.Module):
  def __init__(self, design):
    super().__init__()
    self.mlp = copy.deepcopy(design.angle_actor)
    self.register_buffer("lo", design.lo.clone())
    self.register_buffer("hi", design.hi.clone())

  def forward(self, task, mask):
    u = self.mlp(torch.cat([task, mask], dim=-1))
    return self.lo + (self.hi - self.lo) * (torch.tanh(u) + 1.0) * 0.5


class FixedHead(nn.Module):
  """A constant row per input row (a fixed configuration's mask or angles), batch kept dynamic;
  the inputs enter as zeros so that the exported graph keeps them."""

  def __init__(self, value: torch.Tensor):
    super().__init__()
    self.register_buffer("value", value.detach().float().clone())

  def forward(self, task, mask=None):
    zero = 0.0 * task[:, :1] if mask is None else 0.0 * (task[:, :1] + mask[:, :1])
    return self.value.expand(task.shape[0], -1) + zero


class ControlHead(nn.Module):
  def __init__(self, actor):
    super().__init__()
    self.norm = copy.deepcopy(actor.state_normalizer).eval()
    self.mlp = copy.deepcopy(actor.mlp)
    self.groups = list(actor.obs_groups)

  def forward(self, state, task, design):
    parts = {"state": self.norm(state), "task": task, "design": design}
    return self.mlp(torch.cat([parts[g] for g in self.groups], dim=-1))


def _onnx(module: nn.Module, inputs: tuple, path: str, input_names, output_names, metadata: dict):
  module = module.cpu().eval()
  kw = dict(export_params=True, opset_version=18, input_names=input_names, output_names=output_names,
            dynamic_axes={n: {0: "batch"} for n in input_names + output_names})
  try:
    torch.onnx.export(module, inputs, path, dynamo=False, **kw)
  except TypeError:
    torch.onnx.export(module, inputs, path, **kw)
  import onnx

  model = onnx.load(path)
  for k, v in metadata.items():
    entry = model.metadata_props.add()
    entry.key, entry.value = k, v if isinstance(v, str) else json.dumps(v)
  onnx.save(model, path)


@contextlib.contextmanager
def _atomic_dir(out_dir: str, meta: dict | None, meta_name: str, prefix: str = ".export-"):
  """Yields a temporary directory to fill; on success writes meta_name (unless meta is None) and
  renames it to out_dir (replacing it), on failure removes it: all files or none."""
  parent = os.path.dirname(os.path.abspath(out_dir)) or "."
  os.makedirs(parent, exist_ok=True)
  tmp = tempfile.mkdtemp(prefix=prefix, dir=parent)
  try:
    yield tmp
    if meta is not None:
      with open(os.path.join(tmp, meta_name), "w") as f:
        json.dump(meta, f, indent=2)
    if os.path.exists(out_dir):
      shutil.rmtree(out_dir)
    os.replace(tmp, out_dir)
  except BaseException:
    shutil.rmtree(tmp, ignore_errors=True)
    raise


def _servo_meta(env, subtask: int | None) -> list:
  """[nu] of [kp, kd, scale] per actuator (l2r_warp.task.Servo; [0, 0, 1]: a motor, torque =
  gear * action), as the simulator applies them while this sub-task's primitive drives."""
  if subtask is None:
    return [[0.0, 0.0, 1.0]] * env.sim.nu
  return env.servo_of(subtask).cpu().tolist()


def export_primitive(alg, env, out_dir: str, subtask: int | None = None) -> dict:
  """Writes mask.onnx, angle.onnx, control.onnx and primitive.json into out_dir."""
  design, actor = alg.design, alg.get_policy()
  obs = env.get_observations()
  fixed = getattr(alg, "fixed_design", None)
  mask, angles = alg.deterministic_configuration(obs["task"][:1])
  sim = env.sim
  meta = {
    "task": env.task.id,
    "subtask": subtask,
    "lockable_joints": list(sim.lockable),
    "actuators": [sim.mjm.actuator(i).name for i in range(sim.nu)],
    "observation": {
      "task": {"size": int(obs["task"].shape[-1]), "layout": "ground, ceiling, water surface minus base z at "
               f"x + {env.task.obs.spacing} * k - {env.task.obs.behind}, k < {env.task.obs.count}, then the free "
               f"half-width there if lateral; clipped to +-{env.task.obs.clip}"},
      "design": {"size": int(obs["design"].shape[-1]), "layout": "lock mask [J] then lock angles [J], unlimited hinges' wrapped into [-pi, pi)"},
      "state": {"size": int(obs["state"].shape[-1]), "layout": "height above ground, base quat (w,x,y,z), base-frame "
                "linear velocity, angular velocity, hinge angles (qpos order: q of a hinge with limits; of one "
                "without, (sin q, cos q) if joint_angles is sincos, nothing if omit, else q), hinge qvel, then "
                f"base y clipped to +-{env.task.obs.clip} if lateral",
                "joint_angles": env.obs_joint_angles, "lateral": env.obs_lateral},
      "control_input_order": list(actor.obs_groups),
    },
    "deterministic_configuration": {"mask": mask[0].bool().tolist(), "angles": angles[0].tolist(),
                                    "from": "fixed (the domain expert's)" if fixed is not None else
                                    "o_t at the sub-task's start"},
    "control_dt": env.dt,
    "action_range": [-1.0, 1.0],
    "servo": _servo_meta(env, subtask),
  }
  with _atomic_dir(out_dir, meta, "primitive.json") as tmp:
    T, J, S = obs["task"].shape[-1], sim.num_locks, obs["state"].shape[-1]
    mask_head = FixedHead(fixed[0]) if fixed is not None else MaskHead(design)
    angle_head = FixedHead(fixed[1]) if fixed is not None else AngleHead(design)
    _onnx(mask_head, (torch.zeros(1, T),), os.path.join(tmp, "mask.onnx"), ["task"], ["mask_prob"], meta)
    _onnx(angle_head, (torch.zeros(1, T), torch.zeros(1, J)), os.path.join(tmp, "angle.onnx"), ["task", "mask"],
          ["angles"], meta)
    _onnx(ControlHead(actor), (torch.zeros(1, S), torch.zeros(1, T), torch.zeros(1, 2 * J)),
          os.path.join(tmp, "control.onnx"), ["state", "task", "design"], ["action"], meta)
  return meta


def export_hierarchy(sched_env, scheduler_policy, out_dir: str) -> dict:
  """The whole hierarchy as ONNX: scheduler.onnx (global observation -> configuration index),
  control_<k>.onnx per primitive (its control tail), hierarchy.json (the K configurations,
  the interval M, the observation layouts). `l2r_warp.onnx_runner` runs it."""
  e, sim = sched_env.env, sched_env.env.sim
  obs = e.get_observations()
  gobs = sched_env.get_observations()["policy"]
  meta = {
    "task": e.task.id,
    "K": sched_env.K,
    "interval": sched_env.interval,
    "switch_penalty": sched_env.switch_penalty,
    "initial": sched_env.initial,
    "lockable_joints": list(sim.lockable),
    "actuators": [sim.mjm.actuator(i).name for i in range(sim.nu)],
    "configurations": [{"subtask": p.subtask, "mask": p.mask.bool().tolist(), "angles": p.angles.tolist(),
                        "servo": _servo_meta(e, p.subtask)} for p in sched_env.primitives],
    "scheduler_observation": {"size": int(gobs.shape[-1]), "layout": "[(x - x_map_start) / L_map, task (o_t), state "
                              "(o_s), one-hot current configuration (K), transition active]"},
    "control_inputs": {"state": int(obs["state"].shape[-1]), "task": int(obs["task"].shape[-1]),
                       "design": int(obs["design"].shape[-1])},
    "joint_angles": e.obs_joint_angles,  # the state's hinges without limits: "raw", "sincos" or "omit" (primitive.json)
    "lateral": e.obs_lateral,  # the state ends with the base's y, the profile with the free half-width
    "x_map_start": e.x_map_start,
    "L_map": e.L_map,
    "control_dt": e.dt,
    "transition": {"kp": e.task.scheduler.kp, "kd": e.task.scheduler.kd, "tol_q": e.task.scheduler.tol_q,
                   "tol_v": e.task.scheduler.tol_v, "max_steps": e.task.scheduler.max_steps},
  }
  with _atomic_dir(out_dir, meta, "hierarchy.json") as tmp:
    onnx_sched = scheduler_policy.as_onnx(verbose=False)
    _onnx(onnx_sched, (torch.zeros(1, gobs.shape[-1]),), os.path.join(tmp, "scheduler.onnx"), ["obs"], ["choice"], meta)
    S, T, D = (obs[k].shape[-1] for k in ("state", "task", "design"))
    for k, p in enumerate(sched_env.primitives):
      _onnx(ControlHead(p.actor), (torch.zeros(1, S), torch.zeros(1, T), torch.zeros(1, D)),
            os.path.join(tmp, f"control_{k}.onnx"), ["state", "task", "design"], ["action"], meta)
  return meta

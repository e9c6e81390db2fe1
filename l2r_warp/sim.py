"""`Simulator`: N MuJoCo-Warp worlds of one model, with fluid forces, joint locks and the
configuration transition controller. The one module that knows MJWarp's memory layout.

One control step (`step()`) is `decimation` physics steps; each physics step runs
  transition check (kernels/transition.py) -> masked actuation / PD (kernels/lock.py)
  -> mujoco_warp.step, whose passive callback runs kernels/fluid.py at every integrator stage.
The whole control step is captured once and replayed: a CUDA graph on CUDA, Warp's CPU capture
(replayed in C++, ~20x faster than launching MJWarp's ~4,000 kernels a step from Python) on the
CPU; both step exactly as eager launches do. Nothing in `step()` copies to the host. State is
exposed as zero-copy torch views (`qpos`, `qvel`, ...).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
from typing import Mapping, Sequence

import mujoco
import numpy as np
import torch
import warp as wp

import mujoco_warp as mjw
from mujoco_warp._src.types import OverflowType

from kernels.fluid import launch_fluid
from kernels.contact import launch_touch
from kernels.lock import launch_apply_lock, launch_ctrl
from kernels.transition import launch_start_transition, launch_transition
from l2r_warp.fluid import build_fluid_geoms
from l2r_warp.media import GeomFluid, Media

_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)

# overflow bit -> the setting that raises the buffer
_OVERFLOW_SETTINGS = {
  OverflowType.NEFC: "njmax (constraint rows per world)",
  OverflowType.NJMAX_NNZ: "njmax_nnz (non-zeros of the constraint Jacobian)",
  OverflowType.BROADPHASE: "nconmax (contacts per world; or naconmax for all worlds)",
  OverflowType.NARROWPHASE: "nconmax (contacts per world; or naconmax for all worlds)",
  OverflowType.CCD: "nccdmax (convex-collision contacts per world)",
  OverflowType.HFIELD: "nconmax (height-field contacts)",
  OverflowType.NVMAX: "nvmax (active dofs per world)",
}


class SimulationOverflowError(RuntimeError):
  """A contact or constraint buffer overflowed: results of the affected worlds are wrong."""


@dataclasses.dataclass
class TransitionConfig:
  """PD transition controller: tau = kp (target - q) - kd qd, per physics step."""

  kp: float = 300.0
  kd: float = 20.0
  tol_q: float = 0.05  # rad
  tol_v: float = 0.5  # rad/s
  max_steps: int = 1000  # physics steps

  def __post_init__(self):
    for name in ("kp", "kd", "tol_q", "tol_v"):
      v = float(getattr(self, name))
      if not math.isfinite(v) or v < 0:
        raise ValueError(f"TransitionConfig.{name} must be finite and >= 0, got {v!r}")
    if int(self.max_steps) < 1:
      raise ValueError(f"TransitionConfig.max_steps must be >= 1, got {self.max_steps!r}")


def default_device() -> str:
  return "cuda:0" if torch.cuda.is_available() and wp.get_cuda_device_count() > 0 else "cpu"


def _init_warp():
  if "WARP_CACHE_PATH" not in os.environ and not wp.config.kernel_cache_dir:
    cache = os.path.join(os.path.expanduser("~"), ".cache", "l2r_warp", "warp")
    wp.config.kernel_cache_dir = cache
  if not os.environ.get("L2R_VERBOSE"):
    wp.config.quiet = True
    if hasattr(wp, "LOG_WARNING"):
      wp.config.log_level = wp.LOG_WARNING  # no line per compiled module
  wp.init()


def _as_spec(model) -> mujoco.MjSpec:
  if isinstance(model, mujoco.MjSpec):
    return model.copy()
  if isinstance(model, str):
    return mujoco.MjSpec.from_string(model)
  raise TypeError(f"model must be an MJCF string or a mujoco.MjSpec, got {type(model).__name__}")


class Simulator:
  """Batched MJWarp worlds with fluid media, per-world joint locks and transitions.

  Args:
    model: MJCF string or `mujoco.MjSpec` (copied; the caller's spec is not modified).
    num_envs: number of worlds N.
    device: "cpu", "cuda:0", ...; default: CUDA when available.
    media: `Media` (air plus water volumes); None: no fluid forces at all.
    lockable: joint names that can be locked, in the order of the configuration's columns;
      default: every hinge. J = len(lockable).
    decimation: physics steps per control step.
    fluid_coeffs: per-geom `GeomFluid` overrides, by geom name.
    fluid_cells: cells per axis for submerged volumes of boxes, cylinders, capsules, meshes.
    fluid_groups: only geoms of these MuJoCo geom groups feel the fluid (default: all).
    transition: `TransitionConfig` of the PD transition controller.
    lock_solref: solref of the lock constraints (default: (2 timestep, 1), the stiffest that
      MuJoCo integrates stably).
    power_limits: joint name -> W: the control of that joint's actuators is limited so that
      |torque * joint velocity| <= the limit.
    nconmax, njmax, naconmax: MJWarp buffer sizes (defaults: MJWarp's guess; njmax adds one
      row per lockable joint).
    check_overflow_every: check MJWarp's overflow flags every this many control steps (one
      host read); 0: only when `check_overflow()` is called.
    graph: capture the control step once and replay it (default True: a CUDA graph on CUDA,
      Warp's C++-replayed capture on the CPU); False launches every kernel from Python.
    touch_geoms: geom names whose contacts are flagged: `touched` [N] is True for the worlds
      where one of them was in contact at any physics sub-step of the last control step.
  """

  def __init__(
    self,
    model,
    num_envs: int,
    device: str | None = None,
    media: Media | None = None,
    lockable: Sequence[str] | None = None,
    decimation: int = 1,
    fluid_coeffs: Mapping[str, GeomFluid] | None = None,
    fluid_cells: int = 4,
    fluid_groups: Sequence[int] | None = None,
    transition: TransitionConfig | None = None,
    lock_solref: Sequence[float] | None = None,
    power_limits: Mapping[str, float] | None = None,
    nconmax: int | None = None,
    njmax: int | None = None,
    naconmax: int | None = None,
    check_overflow_every: int = 1000,
    graph: bool | None = None,
    touch_geoms: Sequence[str] | None = None,
  ):
    if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool) or num_envs < 1:
      raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
    if not isinstance(decimation, (int, np.integer)) or decimation < 1:
      raise ValueError(f"decimation must be a positive integer, got {decimation!r}")
    if media is not None and not isinstance(media, Media):
      raise TypeError(f"media must be a l2r_warp.Media or None, got {type(media).__name__}")
    if check_overflow_every < 0:
      raise ValueError(f"check_overflow_every must be >= 0, got {check_overflow_every}")
    _init_warp()
    self.num_envs = int(num_envs)
    self.decimation = int(decimation)
    self.media = media
    self.transition = transition or TransitionConfig()
    self.check_overflow_every = int(check_overflow_every)
    self.device = device or default_device()
    self.wp_device = wp.get_device(self.device)
    self.torch_device = torch.device(self.device)

    spec = _as_spec(model)
    probe = spec.compile()
    self.lockable = self._resolve_lockable(probe, lockable)
    self.num_locks = len(self.lockable)
    solref = list(lock_solref) if lock_solref is not None else [2.0 * probe.opt.timestep, 1.0]
    for name in self.lockable:
      spec.add_equality(
        name=f"lock/{name}", type=mujoco.mjtEq.mjEQ_JOINT, name1=name, active=0, data=[0.0] * 12, solref=solref
      )
    if media is not None:
      # our kernel replaces MuJoCo's own fluid model
      spec.option.density = 0.0
      spec.option.viscosity = 0.0
    self.spec = spec
    self.mjm = spec.compile()
    self.mjd = mujoco.MjData(self.mjm)
    mujoco.mj_forward(self.mjm, self.mjd)
    mjm = self.mjm
    if media is not None:
      g = np.asarray(mjm.opt.gravity)
      if abs(g[0]) > 1e-9 or abs(g[1]) > 1e-9 or g[2] >= 0:
        raise ValueError(f"water volumes assume gravity along -z, the model has gravity {g.tolist()}")
      both = mujoco.mjtDisableBit.mjDSBL_SPRING | mujoco.mjtDisableBit.mjDSBL_DAMPER
      if (mjm.opt.disableflags & both) == both:
        raise ValueError("media need MJWarp's passive callback, which is skipped when both the spring and damper flags are disabled")

    self.nu = mjm.nu
    self._host_tables(mjm, power_limits or {})
    geom_names = [mjm.geom(i).name for i in range(mjm.ngeom)]
    unknown = sorted(set(touch_geoms or ()) - set(geom_names))
    if unknown:
      raise ValueError(f"touch_geoms {unknown} are not geoms of the model")
    self.touch_geoms = list(touch_geoms or ())
    touch = set(self.touch_geoms)
    touch_flag = np.array([int(n in touch) for n in geom_names] or [0], np.int32)

    with wp.ScopedDevice(self.wp_device):
      self.m = mjw.put_model(mjm, batch_sizes={"eq_data": self.num_envs})
      if njmax is None:
        njmax = mjw._src.io._default_njmax(mjm) + self.num_locks
      self.d = mjw.put_data(mjm, self.mjd, nworld=self.num_envs, nconmax=nconmax, njmax=njmax, naconmax=naconmax)
      self._alloc_buffers(mjm, fluid_coeffs, fluid_cells, fluid_groups)
      self._touch_geom = wp.array(touch_flag, dtype=int)
      self._touched = wp.zeros(self.num_envs, dtype=int)
    self.njmax = njmax
    if media is not None:
      self.m.callback.passive = self._passive

    self._make_views()
    self._step_count = 0
    self._graph = None
    self._use_graph = True if graph is None else bool(graph)
    # On CUDA all our work (warp kernels and the torch ops on our buffers) runs on warp's stream
    # for this device; public methods order it after the caller's torch stream and back.
    self._stream = wp.get_stream(self.wp_device) if self.wp_device.is_cuda else None
    self._tstream = wp.stream_to_torch(self._stream) if self._stream is not None else None

  # ------------------------------------------------------------------ construction helpers
  @staticmethod
  def _resolve_lockable(mjm: mujoco.MjModel, lockable) -> list[str]:
    names = [mjm.joint(i).name for i in range(mjm.njnt)]
    types = {mjm.joint(i).name: int(mjm.jnt_type[i]) for i in range(mjm.njnt)}
    if lockable is None:
      return [n for n in names if types[n] == _HINGE]
    lockable = list(lockable)
    unknown = [n for n in lockable if n not in types]
    if unknown:
      raise ValueError(f"lockable joints {unknown} are not in the model; its joints are {names}")
    wrong = [n for n in lockable if types[n] not in (_HINGE, _SLIDE)]
    if wrong:
      raise ValueError(f"lockable joints {wrong} are not hinge or slide joints (only those can be locked)")
    if len(set(lockable)) != len(lockable):
      raise ValueError(f"lockable lists a joint twice: {lockable}")
    return lockable

  def _host_tables(self, mjm: mujoco.MjModel, power_limits: Mapping[str, float]):
    J = self.num_locks
    jid = [mjm.joint(n).id for n in self.lockable]
    eq_names = [mjm.equality(i).name for i in range(mjm.neq)]
    self.lock_qadr = np.array([mjm.jnt_qposadr[j] for j in jid], np.int32)
    self.lock_dadr = np.array([mjm.jnt_dofadr[j] for j in jid], np.int32)
    self.lock_eq = np.array([eq_names.index(f"lock/{n}") for n in self.lockable], np.int32)
    self.lock_limited = np.array([int(mjm.jnt_limited[j]) for j in jid], np.int32)
    rng = np.array([mjm.jnt_range[j] for j in jid], np.float32).reshape(J, 2)
    rng[self.lock_limited == 0] = (-np.inf, np.inf)
    self.lock_range = rng
    self.lock_qpos0 = np.array([mjm.qpos0[a] for a in self.lock_qadr], np.float32)
    # actuators: which lockable joint each drives (joint transmission only)
    lock_of_joint = {j: i for i, j in enumerate(jid)}
    act_lock = np.full(mjm.nu, -1, np.int32)
    lock_act = np.full(J, -1, np.int32)
    for a in range(mjm.nu):
      if mjm.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
        i = lock_of_joint.get(int(mjm.actuator_trnid[a, 0]))
        if i is not None:
          act_lock[a] = i
          if lock_act[i] < 0:
            lock_act[i] = a
    self.act_lock, self.lock_act = act_lock, lock_act
    self.act_gear = np.array(mjm.actuator_gear[:, 0], np.float32) if mjm.nu else np.zeros(0, np.float32)
    crange = np.array(mjm.actuator_ctrlrange, np.float32).reshape(mjm.nu, 2)
    crange[np.asarray(mjm.actuator_ctrllimited, bool) == 0] = (-np.inf, np.inf)
    self.act_ctrlrange = crange
    self.act_dadr = np.zeros(mjm.nu, np.int32)
    self.act_qadr = np.zeros(mjm.nu, np.int32)
    self.act_power = np.full(mjm.nu, np.inf, np.float32)
    joint_names = [mjm.joint(i).name for i in range(mjm.njnt)]
    unknown = sorted(set(power_limits) - set(joint_names))
    if unknown:
      raise ValueError(f"power_limits name unknown joints {unknown}")
    for a in range(mjm.nu):
      if mjm.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
        jnt = int(mjm.actuator_trnid[a, 0])
        self.act_dadr[a] = mjm.jnt_dofadr[jnt]
        self.act_qadr[a] = mjm.jnt_qposadr[jnt]
        limit = power_limits.get(joint_names[jnt])
        if limit is not None:
          if not (limit > 0 and math.isfinite(limit)):
            raise ValueError(f"power limit of {joint_names[jnt]} must be finite and > 0, got {limit}")
          self.act_power[a] = limit
    self.act_position = np.array(
      [int(mjm.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE) for a in range(mjm.nu)], np.int32
    )

  def _alloc_buffers(self, mjm, fluid_coeffs, fluid_cells, fluid_groups):
    N, J = self.num_envs, max(self.num_locks, 1)
    f32 = wp.float32
    self._wlk = {
      "qadr": wp.array(self.lock_qadr if self.num_locks else np.zeros(1, np.int32), dtype=int),
      "dadr": wp.array(self.lock_dadr if self.num_locks else np.zeros(1, np.int32), dtype=int),
      "eq": wp.array(self.lock_eq if self.num_locks else np.zeros(1, np.int32), dtype=int),
      "act": wp.array(self.lock_act if self.num_locks else np.zeros(1, np.int32), dtype=int),
      "limited": wp.array(self.lock_limited if self.num_locks else np.zeros(1, np.int32), dtype=int),
      "range": wp.array(self.lock_range if self.num_locks else np.zeros((1, 2), np.float32), dtype=wp.vec2),
      "qpos0": wp.array(self.lock_qpos0 if self.num_locks else np.zeros(1, np.float32), dtype=f32),
      "kp": wp.full(J, self.transition.kp, dtype=f32),
      "kd": wp.full(J, self.transition.kd, dtype=f32),
    }
    nu = max(self.nu, 1)
    pad = lambda a, shape, dt: a if self.nu else np.zeros(shape, dt)  # noqa: E731
    self._wact = {
      "lock": wp.array(pad(self.act_lock, 1, np.int32), dtype=int),
      "gear": wp.array(pad(self.act_gear, 1, np.float32), dtype=f32),
      "ctrlrange": wp.array(pad(self.act_ctrlrange, (1, 2), np.float32), dtype=wp.vec2),
      "position": wp.array(pad(self.act_position, 1, np.int32), dtype=int),
      "dadr": wp.array(pad(self.act_dadr, 1, np.int32), dtype=int),
      "power": wp.array(pad(self.act_power, 1, np.float32), dtype=f32),
      "qadr": wp.array(pad(self.act_qadr, 1, np.int32), dtype=int),
    }
    self._servo = wp.zeros((N, nu), dtype=wp.vec3)  # per world and actuator: (kp, kd, scale); zeros: motor
    self._action = wp.zeros((N, nu), dtype=f32)
    self._lock_mask = wp.zeros((N, J), dtype=f32)
    self._lock_angle = wp.zeros((N, J), dtype=f32)
    self._cfg_mask = wp.zeros((N, J), dtype=f32)  # staging for set_configuration / transitions
    self._cfg_angle = wp.zeros((N, J), dtype=f32)
    self._world_sel = wp.zeros(N, dtype=int)
    self._trans_active = wp.zeros(N, dtype=int)
    self._trans_steps = wp.zeros(N, dtype=int)
    self._trans_ok = wp.zeros(N, dtype=int)
    self._trans_mask = wp.zeros((N, J), dtype=f32)
    self._trans_target = wp.zeros((N, J), dtype=f32)
    self._reset_mask = wp.zeros(N, dtype=bool)
    self._xfrc_extra = wp.zeros((N, mjm.nbody), dtype=wp.spatial_vector)
    if self.media is not None:
      self.fluid_geoms = build_fluid_geoms(mjm, fluid_coeffs, fluid_cells, fluid_groups)
      fg = self.fluid_geoms
      self._wfg = {
        "enabled": wp.array(fg.enabled, dtype=int),
        "shape": wp.array(fg.shape, dtype=int),
        "size": wp.array(fg.size, dtype=wp.vec3),
        "volume": wp.array(fg.volume, dtype=f32),
        "cd": wp.array(fg.cd, dtype=f32),
        "cl": wp.array(fg.cl, dtype=f32),
        "lift_axis": wp.array(fg.lift_axis, dtype=int),
        "plan_area": wp.array(fg.plan_area, dtype=f32),
        "r_eq": wp.array(fg.r_eq, dtype=f32),
        "rbound": wp.array(fg.rbound, dtype=f32),
        "cell_adr": wp.array(fg.cell_adr, dtype=int),
        "cell_num": wp.array(fg.cell_num, dtype=int),
        "cell_pos": wp.array(fg.cell_pos, dtype=wp.vec3),
        "cell_half": wp.array(fg.cell_half, dtype=wp.vec3),
        "cell_vol": wp.array(fg.cell_vol, dtype=f32),
      }
      wa = self.media.water_arrays()
      self._wmedia = {
        "air_density": float(self.media.air_density),
        "air_viscosity": float(self.media.air_viscosity),
        "count": int(wa["count"]),
        "lo": wp.array(wa["lo"], dtype=wp.vec3),
        "hi": wp.array(wa["hi"], dtype=wp.vec3),
        "density": wp.array(wa["density"], dtype=f32),
        "viscosity": wp.array(wa["viscosity"], dtype=f32),
      }
    elif fluid_coeffs:
      raise ValueError("fluid_coeffs were given but media is None (no fluid forces are computed)")

  def _make_views(self):
    t = wp.to_torch
    d = self.d
    self.qpos = t(d.qpos)
    self.qvel = t(d.qvel)
    self.ctrl = t(d.ctrl)
    self.xpos = t(d.xpos)
    self.xquat = t(d.xquat)  # (w, x, y, z)
    self.xipos = t(d.xipos)
    self.cvel = t(d.cvel)  # (angular, linear) about subtree_com of the body's root
    self.subtree_com = t(d.subtree_com)
    self.geom_xpos = t(d.geom_xpos)
    self.xfrc_applied = t(d.xfrc_applied)  # (force, torque) at xipos, as last computed
    self.xfrc_extra = t(self._xfrc_extra)  # user forces, added to xfrc_applied every step
    self.time = t(d.time)
    self.action = t(self._action)[:, : self.nu]
    self.servo = t(self._servo)[:, : self.nu]  # [N, nu, 3]: see set_servo
    self.lock_mask = t(self._lock_mask)[:, : self.num_locks]
    self.lock_angle = t(self._lock_angle)[:, : self.num_locks]
    self.transition_active = t(self._trans_active)
    self.transition_steps = t(self._trans_steps)
    self.transition_ok = t(self._trans_ok)
    self.eq_active = t(d.eq_active)
    self._lock_mask_t, self._lock_angle_t = t(self._lock_mask), t(self._lock_angle)  # [N, max(J, 1)]
    self._cfg_mask_t = t(self._cfg_mask)
    self._cfg_angle_t = t(self._cfg_angle)
    self._world_sel_t = t(self._world_sel)
    self._reset_mask_t = t(self._reset_mask)
    self.body_rootid = torch.as_tensor(self.mjm.body_rootid, device=self.torch_device, dtype=torch.long)
    self._touched_t = t(self._touched)
    self._lock_unlimited_t = torch.as_tensor(self.lock_limited[: self.num_locks] == 0, device=self.torch_device)

  # ------------------------------------------------------------------ physics
  def _passive(self, m, d):
    launch_fluid(m, d, self._wfg, self._wmedia, self._xfrc_extra)

  def _physics_step(self):
    if self.touch_geoms:
      self._touched.zero_()
    for _ in range(self.decimation):
      if self.num_locks:
        launch_transition(self)
      if self.nu:
        launch_ctrl(self)
      if self.media is None:
        wp.copy(self.d.xfrc_applied, self._xfrc_extra)
      mjw.step(self.m, self.d)
      if self.touch_geoms:
        launch_touch(self)

  @property
  def touched(self) -> torch.Tensor:
    """[N] bool: a `touch_geoms` geom was in contact at some sub-step of the last control step
    (MJWarp's collision pass at the start of each sub-step)."""
    return self._touched_t > 0

  @contextlib.contextmanager
  def _scoped(self):
    if self._stream is None:
      with wp.ScopedDevice(self.wp_device):
        yield
      return
    caller = torch.cuda.current_stream(self.torch_device)
    self._tstream.wait_stream(caller)  # events only: no host synchronisation
    with torch.cuda.stream(self._tstream), wp.ScopedStream(self._stream):
      yield
    caller.wait_stream(self._tstream)

  def step(self, action: torch.Tensor | None = None):
    """One control step. `action` [N, nu] (optional) is copied into `self.action` on the device."""
    if action is not None:
      if action.shape != self.action.shape:
        raise ValueError(f"action must have shape {tuple(self.action.shape)}, got {tuple(action.shape)}")
      self.action.copy_(action)
    with self._scoped():
      if self._use_graph:
        if self._graph is None:
          self._physics_step()  # compile and warm up outside the capture, which records without executing
          with wp.ScopedCapture(device=self.wp_device) as cap:
            self._physics_step()
          self._graph = cap.graph
        else:
          wp.capture_launch(self._graph, stream=self._stream)
      else:
        self._physics_step()
    self._step_count += 1
    if self.check_overflow_every and self._step_count % self.check_overflow_every == 0:
      self.check_overflow()

  def forward(self):
    """Recompute every derived quantity (kinematics, velocities, fluid forces) from qpos/qvel."""
    with self._scoped():
      if self.media is None:
        wp.copy(self.d.xfrc_applied, self._xfrc_extra)
      mjw.forward(self.m, self.d)

  def check_overflow(self):
    """Raise `SimulationOverflowError` naming the setting to raise if a buffer overflowed."""
    flags = int(np.bitwise_or.reduce(self.d.overflow.numpy())) if self.num_envs else 0
    bad = [s for bit, s in _OVERFLOW_SETTINGS.items() if flags & int(bit)]
    if bad:
      raise SimulationOverflowError(
        f"MJWarp buffer overflow (flags {flags:#x}); raise {', '.join(sorted(set(bad)))} in Simulator(...) "
        f"(now nconmax={self.d.naconmax // self.num_envs} per world, njmax={self.d.njmax})"
      )

  # ------------------------------------------------------------------ resets and configurations
  def _env_ids(self, env_ids) -> torch.Tensor:
    if env_ids is None:
      return torch.arange(self.num_envs, device=self.torch_device)
    ids = torch.as_tensor(env_ids, device=self.torch_device).long().reshape(-1)
    return ids

  def _check_ids(self, ids: torch.Tensor):
    if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self.num_envs):
      raise ValueError(f"env_ids must lie in [0, {self.num_envs}), got min {int(ids.min())} max {int(ids.max())}")

  def reset(self, env_ids=None, qpos: torch.Tensor | None = None, qvel: torch.Tensor | None = None,
            validate: bool = True, mask: torch.Tensor | None = None, forward: bool = True):
    """Reset worlds to the model's initial state, or to qpos/qvel: [len(env_ids), nq/nv] rows
    for `env_ids`, or, with a bool `mask` [N] instead of ids, full [N, nq/nv] tensors of which
    the masked rows are used (no host synchronisation: for resets inside a training step).
    Configurations are re-applied, transitions cancelled, and, with `forward`, every derived
    quantity (kinematics, contacts) recomputed. forward=False leaves those of the reset worlds
    stale until the next step(), which recomputes them from qpos/qvel before integrating
    (derived quantities after a step are those of its last sub-step's start anyway); it saves a
    full MJWarp forward of all worlds, e.g. for the masked resets inside every control step."""
    if mask is not None:
      if env_ids is not None:
        raise ValueError("give env_ids or mask, not both")
      sel = mask.to(device=self.torch_device, dtype=torch.bool).reshape(-1)
      rows = None
      if validate and sel.shape != (self.num_envs,):
        raise ValueError(f"mask must have shape ({self.num_envs},), got {tuple(mask.shape)}")
    else:
      rows = self._env_ids(env_ids)
      if validate:
        self._check_ids(rows)
      sel = None
    count = self.num_envs if rows is None else rows.numel()
    if validate:
      for name, val, n in (("qpos", qpos, self.mjm.nq), ("qvel", qvel, self.mjm.nv)):
        if val is not None:
          if tuple(val.shape) != (count, n):
            raise ValueError(f"{name} must have shape ({count}, {n}), got {tuple(val.shape)}")
          if not bool(torch.isfinite(val).all()):
            raise ValueError(f"{name} contains NaN or inf")
    with self._scoped():
      if sel is None:
        self._reset_mask_t.zero_()
        self._reset_mask_t[rows] = True
      else:
        self._reset_mask_t.copy_(sel)
      sel = self._reset_mask_t
      mjw.reset_data(self.m, self.d, reset=self._reset_mask)
      if rows is None:
        col = sel[:, None]
        if qpos is not None:
          self.qpos.copy_(torch.where(col, qpos.to(self.qpos), self.qpos))
        if qvel is not None:
          self.qvel.copy_(torch.where(col, qvel.to(self.qvel), self.qvel))
        self.xfrc_extra.mul_(~sel[:, None, None])
      else:
        if qpos is not None:
          self.qpos[rows] = qpos.to(self.qpos)
        if qvel is not None:
          self.qvel[rows] = qvel.to(self.qvel)
        self.xfrc_extra[rows] = 0.0
      if self.num_locks:
        self._world_sel_t.copy_(sel)
        self._cfg_mask_t.copy_(self._lock_mask_t)
        self._cfg_angle_t.copy_(self._lock_angle_t)
        launch_apply_lock(self, self._world_sel, self._cfg_mask, self._cfg_angle)
      if forward:
        self.forward()

  def _stage_configuration(self, mask, angles, env_ids, validate: bool, env_mask=None):
    J = self.num_locks
    if J == 0:
      raise ValueError("this model has no lockable joints")
    if env_mask is not None:
      # full [N, J] mask/angles, applied where env_mask: no host synchronisation
      sel = env_mask.to(device=self.torch_device).reshape(-1)
      if validate and (tuple(mask.shape) != (self.num_envs, J) or tuple(angles.shape) != (self.num_envs, J)):
        raise ValueError(f"with env_mask, mask and angles must have shape ({self.num_envs}, {J})")
      self._world_sel_t.copy_(sel.to(self._world_sel_t.dtype))
      self._cfg_mask_t[:, :J] = mask.to(device=self.torch_device, dtype=torch.float32)
      self._cfg_angle_t[:, :J] = angles.to(device=self.torch_device, dtype=torch.float32)
      return
    ids = self._env_ids(env_ids)
    mask = torch.as_tensor(mask, device=self.torch_device)
    angles = torch.as_tensor(angles, device=self.torch_device)
    if validate:
      self._check_ids(ids)
      want = (ids.numel(), J)
      if tuple(mask.shape) != want:
        raise ValueError(f"mask must have shape {want} (worlds x lockable joints {self.lockable}), got {tuple(mask.shape)}")
      if tuple(angles.shape) != want:
        raise ValueError(f"angles must have shape {want} (worlds x lockable joints), got {tuple(angles.shape)}")
      if not bool(torch.isfinite(angles.float()).all()):
        bad = torch.nonzero(~torch.isfinite(angles.float()))[0].tolist()
        raise ValueError(f"angles must be finite; entry {bad} (joint {self.lockable[bad[1]]!r}) is {angles[bad[0], bad[1]].item()}")
    self._world_sel_t.zero_()
    self._world_sel_t[ids] = 1
    self._cfg_mask_t[ids, :J] = mask.to(torch.float32)
    self._cfg_angle_t[ids, :J] = angles.to(torch.float32)

  def set_configuration(self, mask, angles, env_ids=None, validate: bool = True, env_mask=None):
    """Lock now: `mask` bool [n, J] and `angles` [n, J] in `lockable` order for worlds
    `env_ids` (default all), or [N, J] for the worlds where the bool `env_mask` [N] is set.
    Angles are clamped into each joint's range."""
    self._stage_configuration(mask, angles, env_ids, validate, env_mask)
    with self._scoped():
      launch_apply_lock(self, self._world_sel, self._cfg_mask, self._cfg_angle)

  def start_transition(self, mask, angles, env_ids=None, validate: bool = True, env_mask=None):
    """Release the locks of worlds `env_ids` and drive their joints to the new configuration
    with the PD transition controller; the new locks engage when it converges (see
    `transition_active`, `transition_steps`, `transition_ok`). With `env_mask` as in
    set_configuration."""
    self._stage_configuration(mask, angles, env_ids, validate, env_mask)
    with self._scoped():
      launch_start_transition(self, self._world_sel, self._cfg_mask, self._cfg_angle)

  def set_servo(self, servo, env_ids=None, env_mask=None):
    """What the action means per world and actuator: `servo` [nu, 3] or [n, nu, 3] of (kp, kd,
    scale) for worlds `env_ids` (default all), or [N, nu, 3] applied where the bool `env_mask`
    [N] is set (no host synchronisation). kp > 0: a position servo (target scale * action, rad or
    m); kp = 0 < kd: a velocity servo (target scale * action per s); (0, 0, *): the plain motor.
    See kernels/lock.py."""
    servo = torch.as_tensor(servo, device=self.torch_device, dtype=torch.float32)
    if servo.shape[-2:] != (self.nu, 3):
      raise ValueError(f"servo must end in shape ({self.nu}, 3) (actuators x (kp, kd, scale)), got {tuple(servo.shape)}")
    with self._scoped():
      if env_mask is not None:
        sel = env_mask.to(device=self.torch_device).reshape(-1, 1, 1).bool()
        self.servo.copy_(torch.where(sel, servo.expand(self.num_envs, -1, -1), self.servo))
        return
      ids = self._env_ids(env_ids)
      self._check_ids(ids)
      self.servo[ids] = servo.expand(ids.numel(), -1, -1) if servo.dim() == 2 else servo

  def lowest_points(self, qpos: torch.Tensor) -> torch.Tensor:
    """World z of the lowest point of the robot's colliding geoms (those on a body other than the
    world) in the pose `qpos` [N, nq], per world [N]; the simulation's own state is untouched
    (MJWarp's kinematics runs on a second, contact-free Data). Exact for spheres, capsules,
    cylinders, ellipsoids and boxes; meshes and the rest by their bounding box. No host copy."""
    return self.geom_lowest_points(qpos).min(dim=1).values

  def geom_lowest_points(self, qpos: torch.Tensor) -> torch.Tensor:
    """lowest_points per geom: [N, G] for the geoms `low_geoms` (ids, in model order)."""
    if tuple(qpos.shape) != (self.num_envs, self.mjm.nq):
      raise ValueError(f"qpos must have shape ({self.num_envs}, {self.mjm.nq}), got {tuple(qpos.shape)}")
    if not hasattr(self, "_probe"):
      mjm = self.mjm
      g = [i for i in range(mjm.ngeom) if mjm.geom_bodyid[i] != 0 and (mjm.geom_contype[i] or mjm.geom_conaffinity[i])]
      if not g:
        raise ValueError("the model has no colliding geom off the world body")
      with wp.ScopedDevice(self.wp_device):
        self._probe = mjw.make_data(mjm, nworld=self.num_envs, nconmax=1, njmax=1)
      dev = self.torch_device
      self._probe_qpos = wp.to_torch(self._probe.qpos)
      self.low_geoms = g
      self._low_geoms = torch.as_tensor(g, device=dev, dtype=torch.long)
      typ = mjm.geom_type[g]
      size = torch.as_tensor(mjm.geom_size[g], device=dev, dtype=torch.float32)
      aabb = torch.as_tensor(mjm.geom_aabb[g], device=dev, dtype=torch.float32).reshape(-1, 6)
      T = mujoco.mjtGeom
      kind = {int(T.mjGEOM_SPHERE): 0, int(T.mjGEOM_CAPSULE): 1, int(T.mjGEOM_CYLINDER): 2,
              int(T.mjGEOM_ELLIPSOID): 3, int(T.mjGEOM_BOX): 4}
      self._low_kind = torch.as_tensor([kind.get(int(k), 5) for k in typ], device=dev)
      self._low_size, self._low_aabb = size, aabb
    with self._scoped():
      self._probe_qpos.copy_(qpos.to(self._probe_qpos))
      mjw.kinematics(self.m, self._probe)
      g = self._low_geoms
      z = wp.to_torch(self._probe.geom_xpos)[:, g, 2]  # [N, G]
      r2 = wp.to_torch(self._probe.geom_xmat)[:, g, 2, :]  # world z of each geom axis [N, G, 3]
      s, k = self._low_size, self._low_kind
      az = r2[..., 2].abs()  # capsules and cylinders lie along their z axis
      ext = torch.stack([
        s[:, 0].expand_as(z),  # sphere
        az * s[:, 1] + s[:, 0],  # capsule: the end cap
        az * s[:, 1] + s[:, 0] * torch.sqrt((1.0 - az * az).clamp(min=0.0)),  # cylinder: the rim
        torch.sqrt(((r2 * s) ** 2).sum(-1)),  # ellipsoid: its support along -z
        (r2.abs() * s).sum(-1),  # box: the lowest corner
        (r2.abs() * self._low_aabb[:, 3:]).sum(-1) - (r2 * self._low_aabb[:, :3]).sum(-1),  # bounding box
      ], dim=-1).gather(-1, k.expand_as(z).unsqueeze(-1)).squeeze(-1)
      return z - ext

  def design_obs(self) -> torch.Tensor:
    """The configuration as the policy observes it, [N, 2J]: lock mask, then lock angles, those of
    unlimited hinges (wheels, rotor hubs) wrapped into [-pi, pi). A lock on such a joint engages at
    the turn nearest its position (hundreds of rad after a drive), but the design is the angle mod
    2 pi, the same at the episode's start as after a switch."""
    a = self.lock_angle
    wrapped = torch.remainder(a + math.pi, 2 * math.pi) - math.pi
    return torch.cat([self.lock_mask, torch.where(self._lock_unlimited_t, wrapped, a)], dim=1)

  # ------------------------------------------------------------------ helpers
  def body_id(self, name: str) -> int:
    bid = mujoco.mj_name2id(self.mjm, mujoco.mjtObj.mjOBJ_BODY, name)
    if bid < 0:
      raise ValueError(f"no body named {name!r}")
    return bid

  def body_velocity(self, body: int) -> tuple[torch.Tensor, torch.Tensor]:
    """World-frame linear velocity of the body's frame origin and its angular velocity, [N, 3]."""
    ang, lin = self.cvel[:, body, :3], self.cvel[:, body, 3:]
    com = self.subtree_com[:, int(self.mjm.body_rootid[body])]
    return lin + torch.cross(ang, self.xpos[:, body] - com, dim=-1), ang

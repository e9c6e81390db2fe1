"""`ReconfigEnv`: a task as an rsl-rl 5.5 VecEnv over the batched simulator.

Observation groups (TensorDict): `task` (o_t, terrain ahead), `design` (o_d, lock mask and
angles), `state` (o_s, proprioception). Everything is computed with torch ops on the
simulator's zero-copy views: no host synchronisation in `step()`.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from l2r_warp.media import Media
from l2r_warp.robot import add_robot
from l2r_warp.sim import Simulator, TransitionConfig, default_device
from l2r_warp.task import TaskSpec
from l2r_warp.terrain import NO_CEILING

_INTEGRATORS = {
  "Euler": mujoco.mjtIntegrator.mjINT_EULER,
  "RK4": mujoco.mjtIntegrator.mjINT_RK4,
  "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
  "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
}


def _quat_rotate_inv(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
  """Rotate world vectors v into the frame of quaternions q (w, x, y, z)."""
  w, xyz = q[:, :1], q[:, 1:]
  t = 2.0 * torch.cross(xyz, v, dim=-1)
  return v - w * t + torch.cross(xyz, t, dim=-1)


def quat_yaw(q: torch.Tensor) -> torch.Tensor:
  """The heading (rad, about +z, 0 along +x) of quaternions q (w, x, y, z), one per row."""
  w, x, y, z = q.unbind(-1)
  return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y ** 2 + z ** 2))


def quat_roll_pitch(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
  """(roll about +x, > 0: left side up; pitch about +y, > 0: nose down) in rad of quaternions q
  (w, x, y, z), one per row (ZYX Euler angles)."""
  w, x, y, z = q.unbind(-1)
  roll = torch.atan2(2 * (w * x + y * z), 1 - 2 * (x ** 2 + y ** 2))
  pitch = torch.asin((2 * (w * y - z * x)).clamp(-1, 1))
  return roll, pitch


def build_spec(task: TaskSpec) -> tuple[mujoco.MjSpec, dict, Media | None]:
  spec = mujoco.MjSpec()
  spec.modelname = task.id
  spec.compiler.degree = False
  spec.option.timestep = task.sim.timestep
  if task.sim.integrator not in _INTEGRATORS:
    raise ValueError(f"task {task.id}: integrator must be one of {sorted(_INTEGRATORS)}, got {task.sim.integrator!r}")
  spec.option.integrator = _INTEGRATORS[task.sim.integrator]
  spec.option.gravity = [0.0, 0.0, -task.sim.gravity]
  task.map.add_to(spec)
  task.map.add_water_visuals(spec)
  # long maps make MuJoCo's extent huge; keep the near clip plane at robot scale for rendering
  spec.stat.extent = 10.0
  starts = task.map.segment_starts()
  x0, z0 = task.map.x_start, starts[0][1]
  fluid = add_robot(spec, task.robot, pos=(x0, 0.0, z0 + task.robot.start_height))
  water = task.map.water()
  media = None
  if task.sim.air is not None or water:
    rho, mu = task.sim.air if task.sim.air is not None else (0.0, 0.0)
    media = Media(air_density=rho, air_viscosity=mu, water=water)
  light = spec.worldbody.add_light(pos=[0, 0, 30], dir=[0, 0, -1])
  light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
  light.mode = mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM
  spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                   rgb1=[0.6, 0.75, 0.9], rgb2=[0.1, 0.15, 0.25], width=256, height=256)
  return spec, fluid, media


class ReconfigEnv(VecEnv):
  """`curriculum`: with a `subtask` that declares a `TerrainCurriculum`, scale each world's relief
  by its own level (training primitives); otherwise every world sees the task's map."""

  def __init__(self, task: TaskSpec, num_envs: int, device: str | None = None, seed: int = 0, subtask: int | None = None,
               curriculum: bool = False):
    if subtask is not None and not (0 <= subtask < len(task.subtasks)):
      raise ValueError(f"task {task.id}: subtask must be in [0, {len(task.subtasks)}), got {subtask}")
    self.task = task
    self.cfg = task
    self.device = device or default_device()
    self.num_envs = int(num_envs)
    spec, fluid, media = build_spec(task)
    # ceilings and walls end an episode on touch, at any physics sub-step (Simulator.touched)
    touch = [g.name for g in spec.geoms if g.name.startswith(("ceil/", "wall/"))]
    self.sim = Simulator(
      spec, self.num_envs, device=self.device, media=media, lockable=task.robot.lockable,
      decimation=task.sim.decimation, fluid_coeffs=fluid or None, power_limits=task.robot.power_limits,
      njmax=task.sim.njmax, nconmax=task.sim.nconmax, touch_geoms=touch,
      transition=TransitionConfig(kp=task.scheduler.kp, kd=task.scheduler.kd, tol_q=task.scheduler.tol_q,
                                  tol_v=task.scheduler.tol_v, max_steps=task.scheduler.max_steps),
    )
    sim = self.sim
    dev = sim.torch_device
    self.num_actions = sim.nu
    self.max_episode_length = task.max_episode_length
    self.dt = task.sim.timestep * task.sim.decimation
    self.subtask = subtask
    self.gen = torch.Generator(device=dev).manual_seed(seed)

    prof = task.map.profiles()
    self._px0, self._pdx = float(prof["x0"]), float(prof["dx"])
    self._ground = torch.as_tensor(prof["ground"], device=dev)
    self._ceiling = torch.as_tensor(prof["ceiling"], device=dev)
    self._surface = torch.as_tensor(prof["surface"], device=dev)
    self._halfwidth = torch.as_tensor(prof["halfwidth"], device=dev)
    self._scale = None  # per-world relief scale of the terrain curriculum (None: the task's map)
    self.curriculum = task.subtasks[subtask].curriculum if curriculum and subtask is not None else None
    if self.curriculum is not None:
      self._init_curriculum(prof)
    r = task.reward
    if r.updown and r.updown_clearance is not None:  # highest ground over [x, x + lookahead], per profile bin
      n = max(1, int(math.ceil(r.updown_lookahead / self._pdx)) + 1)
      padded = torch.cat([self._ground, self._ground[-1:].expand(n - 1)])
      self._ground_ahead_max = padded.unfold(0, n, 1).amax(dim=1)
    self.L_map = task.map.L_map
    self.x_map_start = task.map.x_start
    seg = task.map.segment_starts()
    self._subtask_x = torch.tensor(
      [st.x if st.x is not None else seg[st.segment][0] + st.offset for st in task.subtasks], device=dev
    )
    self._subtask_spread = torch.tensor([float(st.start_spread) for st in task.subtasks], device=dev)
    self._spread = any(st.start_spread > 0 for st in task.subtasks)  # else no draw: other tasks' starts as before
    self._subtask_yaw = torch.tensor([float(st.start_yaw) for st in task.subtasks], device=dev)
    self._yaw_spread = any(st.start_yaw > 0 for st in task.subtasks)
    self._subtask_y = torch.tensor([float(st.start_y) for st in task.subtasks], device=dev)
    self._y_spread = any(st.start_y > 0 for st in task.subtasks)
    # per sub-task, each lockable joint's start-angle spread (rad; 0: its qpos0)
    spread = [[float(st.start_joint_spread.get(j, 0.0)) for j in sim.lockable] for st in task.subtasks]
    self._joint_spread = torch.tensor(spread, device=dev).view(len(task.subtasks), -1)
    self._joint_spread_on = bool((self._joint_spread > 0).any())
    self._lock_qadr = torch.as_tensor(sim.lock_qadr, device=dev, dtype=torch.long)
    self._lock_dadr = torch.as_tensor(sim.lock_dadr, device=dev, dtype=torch.long)
    o = task.obs
    self._obs_offsets = torch.arange(o.count, device=dev, dtype=torch.float32) * o.spacing - o.behind
    self._hinge_q = torch.arange(7, sim.mjm.nq, device=dev)
    # the hinges' angle features, in qpos order: q of a hinge with limits; (sin q, cos q) of one
    # without (task.obs.joint_angles "sincos"), none of one without ("omit"), or q as is ("raw")
    self.obs_joint_angles = o.joint_angles
    self.obs_lateral = bool(o.lateral)
    unlimited = [int(sim.mjm.jnt_qposadr[j]) - 7 for j in range(1, sim.mjm.njnt) if not _hinge_limited(sim.mjm, j)]
    self._unlimited_q = torch.tensor(unlimited, device=dev, dtype=torch.long)
    self._sincos = o.joint_angles == "sincos" and bool(unlimited)
    if self._sincos:  # gather index into cat([q, sin q_unlimited, cos q_unlimited])
      nh, nu = sim.mjm.nq - 7, len(unlimited)
      order = []
      for i in range(nh):
        order += [nh + unlimited.index(i), nh + nu + unlimited.index(i)] if i in unlimited else [i]
      self._angle_order = torch.tensor(order, device=dev, dtype=torch.long)
    self._omit = o.joint_angles == "omit" and bool(unlimited)
    if self._omit:
      keep = [i for i in range(sim.mjm.nq - 7) if i not in unlimited]
      self._angle_keep = torch.tensor(keep, device=dev, dtype=torch.long)
    self._hinge_v = torch.arange(6, sim.mjm.nv, device=dev)
    self._qpos0 = torch.as_tensor(sim.mjm.qpos0, device=dev, dtype=torch.float32)
    self._act_dof = torch.as_tensor(sim.act_dadr, device=dev, dtype=torch.long)
    self._act_gear = torch.as_tensor(sim.act_gear, device=dev)
    self._servo_table = self._servo_tables(task)  # [sub-tasks, nu, 3]: each primitive's servos
    self.has_servo = bool((self._servo_table[..., :2] > 0).any())
    if subtask is not None:
      self.set_servo(subtask)

    N = self.num_envs
    self.episode_length_buf = torch.zeros(N, dtype=torch.long, device=dev)
    self.subtask_buf = torch.zeros(N, dtype=torch.long, device=dev)
    self.start_x = torch.zeros(N, device=dev)
    self._last_x = torch.zeros(N, device=dev)
    self._last_z = torch.zeros(N, device=dev)
    self._target_yaw = torch.zeros(N, device=dev)
    self.nonfinite_resets = torch.zeros((), dtype=torch.long, device=dev)
    self._restart = None  # set_restart_configuration's (mask, angles, servo), each [N, ...]
    self.last_episode_S = torch.zeros(N, device=dev)  # S of each world's last finished episode
    if task.start_pose == "configured":
      # how far the robot's lowest point is above the ground in the model's own start pose (every
      # joint at qpos0, the base start_height up): where _place puts it in any configuration
      q0 = torch.as_tensor(sim.mjm.qpos0, device=dev, dtype=torch.float32).expand(N, -1).contiguous()
      self._start_clearance = sim.lowest_points(q0)[0] - (float(sim.mjm.qpos0[2]) - task.robot.start_height)
    self.reset()

  # ------------------------------------------------------------------ terrain lookups
  def _profile(self, table: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    idx = ((x - self._px0) / self._pdx).round().long().clamp(0, table.numel() - 1)
    return table[idx]

  def _relief(self, h: torch.Tensor) -> torch.Tensor:
    """Heights h ([N] or [N, k], one row per world) under each world's curriculum scale."""
    if self._scale is None:
      return h
    s = self._scale if h.dim() == 1 else self._scale[:, None]
    return self._base + s * (h - self._base)

  def ground(self, x):
    return self._relief(self._profile(self._ground, x))

  def ceiling(self, x):
    c = self._profile(self._ceiling, x)
    if self._scale is None:
      return c
    return torch.where(self._profile(self._ceiling_open, x), self.ground(x) + NO_CEILING, c)

  def lowest_ceiling(self, x, reach: float):
    """The lowest ceiling over [x - reach, x + reach], sampled every reach / 4: a robot reaching
    `reach` metres fore and aft of x is under a roof wherever this is."""
    return torch.stack([self.ceiling(x + reach * k / 4) for k in range(-4, 5)]).amin(0)

  def halfwidth(self, x):
    """The free half-width at x: walls stand at |y| >= it (the map's half-width where there are none)."""
    return self._profile(self._halfwidth, x)

  def terrain_profile(self, xs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """o_t at sample points xs ([N, count]) for bases at height z ([N, 1]): ground, ceiling and
    water surface minus z, then (ObsParams.lateral) the free half-width; clipped to +-obs.clip."""
    parts = [self.ground(xs) - z, self.ceiling(xs) - z, self.surface(xs) - z]
    if self.obs_lateral:
      parts.append(self.halfwidth(xs))
    return torch.cat(parts, dim=1).clamp(-self.task.obs.clip, self.task.obs.clip)

  def surface(self, x):
    w = self._profile(self._surface, x)
    if self._scale is None:
      return w
    return torch.where(self._profile(self._wet, x), w, self.ground(x))

  # ------------------------------------------------------------------ terrain curriculum
  def _init_curriculum(self, prof):
    """Finds the boxes the curriculum moves (floor/* and wall/*; ceilings keep their height) and
    gives every world its starting level."""
    mjm, dev, c = self.sim.mjm, self.sim.torch_device, self.curriculum
    self._base = float(self.task.map.base_height)
    self._ceiling_open = torch.as_tensor(prof["ceiling"] - prof["ground"] >= NO_CEILING - 1e-3, device=dev)
    self._wet = torch.as_tensor(prof["surface"] > prof["ground"] + 1e-6, device=dev)
    idx, z0, rel = [], [], []
    for g in range(mjm.ngeom):
      name = mjm.geom(g).name
      if not name.startswith(("floor/", "wall/")) or mjm.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
        continue
      if mjm.geom_bodyid[g] != 0 or not np.allclose(mjm.geom_quat[g], (1, 0, 0, 0), atol=1e-9):
        raise ValueError(f"task {self.task.id}: the terrain curriculum moves static axis-aligned boxes; "
                         f"geom {name} is rotated (a Slope) or not static")
      idx.append(g)
      z0.append(mjm.geom_pos[g, 2])
      rel.append(mjm.geom_pos[g, 2] + mjm.geom_size[g, 2] - self._base)
    self._relief_geoms = torch.tensor(idx, dtype=torch.long, device=dev)
    self._relief_z0 = torch.tensor(z0, dtype=torch.float32, device=dev)
    self._relief_top = torch.tensor(rel, dtype=torch.float32, device=dev)
    u = torch.rand(self.num_envs, generator=self.gen, device=dev)
    self._scale = c.min_scale + u * (c.start - c.min_scale)
    self._apply_relief(torch.ones(self.num_envs, dtype=torch.bool, device=dev))

  def _apply_relief(self, mask: torch.Tensor):
    """Moves the masked worlds' relief boxes (their static geom_xpos, which MJWarp computes once
    and never again) so that each top sits at base + s * (top - base)."""
    if self._relief_geoms.numel() == 0:
      return
    gz = self.sim.geom_xpos[:, self._relief_geoms, 2]
    z = self._relief_z0 + (self._scale[:, None] - 1.0) * self._relief_top
    self.sim.geom_xpos[:, self._relief_geoms, 2] = torch.where(mask[:, None], z, gz)

  def _update_curriculum(self, done: torch.Tensor, x: torch.Tensor):
    c = self.curriculum
    progress = x - self.start_x
    delta = (done & (progress >= c.promote)).float() - (done & (progress < c.demote)).float()
    self._scale.copy_((self._scale + c.step * delta).clamp(c.min_scale, 1.0))
    self._apply_relief(done)

  @property
  def terrain_scale(self) -> torch.Tensor | None:
    """Each world's relief scale (None without a curriculum)."""
    return self._scale

  def restore_terrain_scale(self, saved) -> None:
    """Puts the curriculum back where a checkpoint left it (`--resume`): `saved` holds the relief
    scales of the run that wrote it, one per world of that run. The same number of worlds takes
    them as they are; another number draws each world's scale from them (with replacement), so
    the levels keep their distribution. Every world then restarts on its relief."""
    if self._scale is None:
      raise ValueError(f"task {self.task.id}: restore_terrain_scale needs an env built with curriculum=True")
    s = torch.as_tensor(saved, dtype=torch.float32).flatten().to(self._scale.device)
    c = self.curriculum
    if s.numel() == 0 or not torch.isfinite(s).all() or (s < c.min_scale - 1e-6).any() or (s > 1.0 + 1e-6).any():
      raise ValueError(f"task {self.task.id}: the saved terrain scales ({s.numel()} values, "
                       f"{s.min().item() if s.numel() else 'none'} to {s.max().item() if s.numel() else 'none'}) "
                       f"must be at least one finite value, each in [{c.min_scale}, 1]")
    if s.numel() != self.num_envs:
      s = s[torch.randint(s.numel(), (self.num_envs,), generator=self.gen, device=s.device)]
    self._scale.copy_(s.clamp(c.min_scale, 1.0))
    self._apply_relief(torch.ones(self.num_envs, dtype=torch.bool, device=self._scale.device))
    self.reset()

  # ------------------------------------------------------------------ resets
  def reset(self):
    self.reset_idx(torch.arange(self.num_envs, device=self.sim.torch_device))
    return self.get_observations(), {}

  def _start_states(self, n: int, gen: torch.Generator | None = None):
    dev = self.sim.torch_device
    gen = self.gen if gen is None else gen
    t = self.task
    if self.subtask is None:
      sub = torch.zeros(n, dtype=torch.long, device=dev)
    else:
      sub = torch.full((n,), self.subtask, dtype=torch.long, device=dev)
    x = self._subtask_x[sub]
    y = (torch.rand(n, generator=gen, device=dev) * 2 - 1) * t.start_y
    yaw = (torch.rand(n, generator=gen, device=dev) * 2 - 1) * t.start_yaw
    if self._spread and self.subtask is not None:  # a primitive's episodes; the map's start is fixed
      x = x - torch.rand(n, generator=gen, device=dev) * self._subtask_spread[sub]
    if self._yaw_spread and self.subtask is not None:
      yaw = yaw + (torch.rand(n, generator=gen, device=dev) * 2 - 1) * self._subtask_yaw[sub]
    if self._y_spread and self.subtask is not None:  # drawn last: tasks without it keep their starts
      y = y + (torch.rand(n, generator=gen, device=dev) * 2 - 1) * self._subtask_y[sub]
    z = self.ground(x) + t.robot.start_height
    qpos = self._qpos0.expand(n, -1).clone()
    qpos[:, 0], qpos[:, 1], qpos[:, 2] = x, y, z
    qpos[:, 3], qpos[:, 6] = torch.cos(yaw / 2), torch.sin(yaw / 2)
    qpos[:, 4:6] = 0.0
    if self._joint_spread_on and self.subtask is not None:
      s = self._joint_spread[sub]
      qpos[:, self._lock_qadr] += (torch.rand(s.shape, generator=gen, device=dev) * 2 - 1) * s
    qvel = torch.zeros(n, self.sim.mjm.nv, device=dev)
    return sub, qpos, qvel

  def reset_idx(self, ids: torch.Tensor):
    """Reset the worlds `ids` to their sub-task's start (host-side ids; see _reset_mask)."""
    mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.sim.torch_device)
    mask[ids] = True
    self._reset_mask(mask)

  def reset_seeded(self, seeds, per_seed: int):
    """Restarts every world, in groups of `per_seed` worlds (one group per seed, in order), each
    group's start states drawn from a generator of its own seed: a group starts as the same
    seed's group does in any other env (evaluation runs all its seeds in one batch this way,
    where the GPU step costs the same for 256 worlds as for 4096)."""
    seeds = [int(v) for v in seeds]
    if per_seed < 1 or len(seeds) * per_seed != self.num_envs:
      raise ValueError(f"reset_seeded: {len(seeds)} seeds x {per_seed} worlds per seed must be the env's "
                       f"{self.num_envs} worlds")
    dev = self.sim.torch_device
    parts = [self._start_states(per_seed, torch.Generator(device=dev).manual_seed(v)) for v in seeds]
    states = tuple(torch.cat([p[i] for p in parts]) for i in range(3))
    self._reset_mask(torch.ones(self.num_envs, dtype=torch.bool, device=dev), states=states)
    return self.get_observations(), {}

  def _reset_mask(self, mask: torch.Tensor, forward: bool = True, states=None):
    """Reset the masked worlds; no host synchronisation (used inside step(), without the MJWarp
    forward: observations read qpos/qvel only, and the next step recomputes the rest)."""
    sub, qpos, qvel = self._start_states(self.num_envs) if states is None else states
    self.sim.reset(qpos=qpos, qvel=qvel, validate=False, mask=mask, forward=False)
    m = mask
    self.subtask_buf.copy_(torch.where(m, sub, self.subtask_buf))
    self.start_x.copy_(torch.where(m, qpos[:, 0], self.start_x))
    self._last_x.copy_(torch.where(m, qpos[:, 0], self._last_x))
    self._target_yaw.masked_fill_(m, 0.0)
    self.episode_length_buf.masked_fill_(m, 0)
    if self._restart is not None:  # into the restart configuration before _place stands them in it
      rmask, rangles, rservo = self._restart
      self.sim.set_configuration(rmask, rangles, validate=False, env_mask=m)
      if rservo is not None:
        self.sim.set_servo(rservo, env_mask=m)
    self._place(m)
    if forward:
      self.sim.forward()

  def _place(self, mask: torch.Tensor):
    """The worlds in `mask` start their episode in the configuration they are locked in: each
    locked joint at its lock angle and at rest, and the base moved up (or down) until the robot's
    lowest point is as high above the ground under it as in the model's own start pose (every
    joint at qpos0, the base start_height up). Started at qpos0 instead, the locks would pull the
    joints to their angles in the first step (a folded car's legs swing through the floor and
    throw it 6 m up: RESULTS.md, session 34). Nothing moves for a configuration at qpos0 (the
    car). A task with start_pose "model" keeps the model's pose. No host copy."""
    sim = self.sim
    q, v = sim.qpos, sim.qvel
    if self.task.start_pose == "model":  # the old start, for checkpoints that learned from it
      self._last_z.copy_(torch.where(mask, q[:, 2], self._last_z))
      return
    if sim.num_locks:
      locked = (sim.lock_mask > 0.5) & mask[:, None]
      q[:, self._lock_qadr] = torch.where(locked, sim.lock_angle, q[:, self._lock_qadr])
      v[:, self._lock_dadr] = torch.where(locked, torch.zeros_like(sim.lock_angle), v[:, self._lock_dadr])
    lift = self.ground(q[:, 0]) + self._start_clearance - sim.lowest_points(q)
    # below 0.1 mm it is float32 kinematics' rounding: such starts stay bitwise as they were
    q[:, 2] += torch.where(mask & (lift.abs() > 1e-4), lift, torch.zeros_like(lift))
    self._last_z.copy_(torch.where(mask, q[:, 2], self._last_z))

  def _started(self, env_ids=None, env_mask=None) -> torch.Tensor:
    """Worlds among `env_ids` / `env_mask` (default all) that have not stepped since their reset."""
    fresh = self.episode_length_buf == 0
    if env_mask is not None:
      return fresh & env_mask.to(device=fresh.device).reshape(-1).bool()
    if env_ids is None:
      return fresh
    sel = torch.zeros_like(fresh)
    sel[self.sim._env_ids(env_ids)] = True
    return fresh & sel

  def set_configuration(self, mask, angles, env_ids=None, validate: bool = True, env_mask=None):
    """Simulator.set_configuration; a world that has not stepped since its reset also starts in
    it (_place), so a configuration chosen at an episode's start does not jerk the joints. Such a
    world's derived quantities (sim.xpos, contacts) follow at its next step, or sim.forward()."""
    self.sim.set_configuration(mask, angles, env_ids, validate=validate, env_mask=env_mask)
    self._place(self._started(env_ids, env_mask))

  def set_restart_configuration(self, mask=None, angles=None, servo=None):
    """The configuration every world restarts in from now on, when a reset (step()'s end of an
    episode, reset(), reset_seeded()) restarts it: `mask` [J] bool and `angles` [J] in `lockable`
    order, and optionally `servo` [nu, 3] (Simulator.set_servo). It is locked before the world is
    placed (_place), so the observation step() returns already holds the restarted world in it,
    standing in it, with any joint it leaves unlocked at its start angle (not where the ended
    episode's configuration had locked it), and any transition in flight cancelled. No mask (the
    default): a restarted world keeps the configuration it ended in (primitive training, where it
    never changes). No host synchronisation at the resets."""
    if mask is None:
      if angles is not None or servo is not None:
        raise ValueError("set_restart_configuration: angles and servo need a mask")
      self._restart = None
      return
    sim, N, J = self.sim, self.num_envs, self.sim.num_locks
    mask = torch.as_tensor(mask, device=sim.torch_device).reshape(-1).bool()
    angles = torch.as_tensor(angles, device=sim.torch_device, dtype=torch.float32).reshape(-1)
    if mask.numel() != J or angles.numel() != J:
      raise ValueError(f"set_restart_configuration: mask and angles must have {J} entries (lockable joints "
                       f"{sim.lockable}), got {mask.numel()} and {angles.numel()}")
    if not bool(torch.isfinite(angles).all()):
      raise ValueError(f"set_restart_configuration: angles must be finite, got {angles.tolist()}")
    if servo is not None:
      servo = torch.as_tensor(servo, device=sim.torch_device, dtype=torch.float32)
      if tuple(servo.shape) != (sim.nu, 3):
        raise ValueError(f"set_restart_configuration: servo must have shape ({sim.nu}, 3), got {tuple(servo.shape)}")
      servo = servo.expand(N, -1, -1)
    # float32 as Simulator stages it: no conversion in the resets inside step()
    self._restart = (mask.float().expand(N, -1), angles.expand(N, -1), servo)

  @property
  def restart_configuration(self):
    """What set_restart_configuration set: (mask, angles, servo) per world, or None; assigning
    such a value back restores it (onnx_runner does, after its rollout)."""
    return self._restart

  @restart_configuration.setter
  def restart_configuration(self, value) -> None:
    if value is not None and (len(value) != 3 or tuple(value[0].shape) != (self.num_envs, self.sim.num_locks)):
      raise ValueError("restart_configuration: None or a value read from restart_configuration")
    self._restart = value

  def start_transition(self, mask, angles, env_ids=None, validate: bool = True, env_mask=None):
    self.sim.start_transition(mask, angles, env_ids, validate=validate, env_mask=env_mask)

  def configuration_tensors(self, config) -> tuple[torch.Tensor, torch.Tensor]:
    """(mask [J] bool, angles [J]) of a `Configuration` in the lockable order."""
    names = self.sim.lockable
    mask = torch.tensor([n in config.locks for n in names], device=self.sim.torch_device)
    angles = torch.tensor([float(config.locks.get(n, 0.0)) for n in names], device=self.sim.torch_device)
    return mask, angles

  def set_expert_configuration(self, subtask: int | None = None, env_ids=None):
    """Lock the sub-task's expert configuration and give its primitive's actions their meaning
    (set_servo)."""
    k = subtask if subtask is not None else (self.subtask or 0)
    mask, angles = self.configuration_tensors(self.task.subtasks[k].expert)
    n = self.num_envs if env_ids is None else len(env_ids)
    self.set_configuration(mask.expand(n, -1), angles.expand(n, -1), env_ids)
    self.set_servo(k, env_ids)

  def _servo_tables(self, task: TaskSpec) -> torch.Tensor:
    sim = self.sim
    mjm = sim.mjm
    joint_of = {mjm.joint(int(mjm.actuator_trnid[a, 0])).name: a for a in range(sim.nu)
                if mjm.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT}
    table = torch.zeros(len(task.subtasks), sim.nu, 3)
    for k, st in enumerate(task.subtasks):
      for joint, sv in st.servo.items():
        if joint not in joint_of:
          raise ValueError(f"task {task.id}: sub-task {st.name!r} has a servo on {joint!r}, which no actuator drives "
                           f"(actuated joints: {sorted(joint_of)})")
        table[k, joint_of[joint]] = torch.tensor([sv.kp, sv.kd, sv.scale])
    return table.to(sim.torch_device)

  def servo_of(self, subtask) -> torch.Tensor:
    """The servos [..., nu, 3] of sub-task(s) `subtask` (an int or a LongTensor of indices)."""
    return self._servo_table[subtask]

  def set_servo(self, subtask, env_ids=None, env_mask=None):
    """Give worlds `env_ids` (or those where `env_mask`) the servos of sub-task `subtask`'s
    primitive: an int, or a LongTensor of sub-task indices, one per world (all N with env_mask or
    without env_ids, else one per id)."""
    if isinstance(subtask, int) and not 0 <= subtask < len(self.task.subtasks):
      raise ValueError(f"task {self.task.id}: subtask must be in [0, {len(self.task.subtasks)}), got {subtask}")
    if not self.has_servo and env_mask is not None:
      return  # every primitive drives motors: nothing to change inside a step
    self.sim.set_servo(self.servo_of(subtask), env_ids=env_ids, env_mask=env_mask)

  # ------------------------------------------------------------------ observations
  def get_observations(self) -> TensorDict:
    sim = self.sim
    qpos, qvel = sim.qpos, sim.qvel
    pos, quat = qpos[:, :3], qpos[:, 3:7]
    o = self.task.obs
    xs = pos[:, :1] + self._obs_offsets[None, :]
    z = pos[:, 2:3]
    terrain = self.terrain_profile(xs, z)
    lin = _quat_rotate_inv(quat, qvel[:, :3])
    height = pos[:, 2] - self.ground(pos[:, 0])
    parts = [height[:, None], quat, lin, qvel[:, 3:6], self._angle_features(qpos), qvel[:, self._hinge_v]]
    if self.obs_lateral:
      parts.append(pos[:, 1:2].clamp(-o.clip, o.clip))
    state = torch.cat(parts, dim=1)
    design = sim.design_obs()
    return TensorDict({"task": terrain, "design": design, "state": state}, batch_size=[self.num_envs], device=sim.torch_device)

  def _angle_features(self, qpos: torch.Tensor) -> torch.Tensor:
    q = qpos[:, self._hinge_q]
    if self._omit:
      return q[:, self._angle_keep]
    if not self._sincos:
      return q
    u = q[:, self._unlimited_q]
    return torch.cat([q, torch.sin(u), torch.cos(u)], dim=1)[:, self._angle_order]

  # ------------------------------------------------------------------ step
  def step(self, actions: torch.Tensor):
    sim, t = self.sim, self.task
    sim.step(actions.clamp(-1.0, 1.0))
    self.episode_length_buf += 1
    qpos, qvel = sim.qpos, sim.qvel
    x, y, z = qpos[:, 0], qpos[:, 1], qpos[:, 2]
    finite = torch.isfinite(qpos).all(dim=1) & torch.isfinite(qvel).all(dim=1)
    x = torch.where(finite, x, self._last_x)
    z = torch.where(finite, z, self._last_z)

    # reward
    r = t.reward
    vx = (x - self._last_x) / self.dt
    vz = (z - self._last_z) / self.dt
    forward = r.forward * vx
    rew = forward
    if r.updown:
      ground_x, ceil_x = self.ground(x), self.ceiling(x)
      if r.updown_reach > 0:  # in a tunnel while any of the robot is
        ceil_x = self.lowest_ceiling(x, r.updown_reach)
      ahead = x + r.updown_lookahead
      covered = (ceil_x - ground_x < r.updown_threshold) | (ground_x > r.updown_threshold)
      descend = self.ceiling(ahead) - self.ground(ahead) < r.updown_threshold
      climb = self.ground(ahead) > z + r.updown_threshold
      rise = vz
      if r.updown_clearance is not None:
        cap = self._relief(self._profile(self._ground_ahead_max, x)) + r.updown_clearance
        rise = (torch.minimum(z, cap) - torch.minimum(self._last_z, cap)) / self.dt
      up = torch.where(covered, torch.zeros_like(vz), torch.where(descend, -vz, rise)) * r.updown
      fwd = torch.where(~covered & (descend | climb), torch.zeros_like(forward), forward)
      rew = fwd + up
    if r.heading:
      rew = rew - r.heading * (quat_yaw(qpos[:, 3:7]) - self._target_yaw).abs()
    if r.energy:
      power = (sim.ctrl * self._act_gear * qvel[:, self._act_dof]).abs().sum(dim=1)
      rew = rew - r.energy * power

    # terminations
    tm = t.termination
    quat = qpos[:, 3:7]
    up_z = 1 - 2 * (quat[:, 1] ** 2 + quat[:, 2] ** 2)  # z of the base's up axis
    tilt = torch.acos(up_z.clamp(-1, 1))
    height = z - self.ground(x)
    term = (tilt > tm.max_tilt) | (height < tm.min_height) | ~finite
    if tm.max_height is not None:
      term |= height > tm.max_height
    if tm.max_lateral is not None:
      term |= y.abs() > tm.max_lateral
    term |= z > self.ceiling(x)
    if tm.contact:
      term |= sim.touched
    time_out = self.episode_length_buf >= self.max_episode_length
    if self._scale is not None:  # a curriculum episode ends (as a time-out) once it earns its promotion;
      # at full relief there is none to earn, so it runs on: the rest of the sub-task (e.g. the
      # drone's descent after the mountain) is trained only there
      time_out |= (x - self.start_x >= self.curriculum.promote) & (self._scale < 1.0)
    rew = torch.where(term, rew - r.crash_penalty, rew)
    rew = torch.where(finite, rew, torch.full_like(rew, -r.crash_penalty))
    dones = term | time_out

    S = (x - self.x_map_start) / self.L_map
    self.last_episode_S.copy_(torch.where(dones, S, self.last_episode_S))
    nonfinite = (~finite).sum()
    self.nonfinite_resets += nonfinite
    extras = {
      "time_outs": time_out & ~term,
      "log": {
        "/S": S.mean(),
        "/S_last_episode": self.last_episode_S.mean(),
        "/crashes": (term & finite).float().sum(),
        "/nonfinite_resets": nonfinite.float(),
      },
      "S": S,
    }
    if self._scale is not None:
      extras["log"]["/terrain_scale"] = self._scale.mean()
      extras["log"]["/terrain_scale_max"] = self._scale.max()
      self._update_curriculum(dones, x)  # before the reset: new starts stand on the new relief
    self._last_x.copy_(x)
    self._last_z.copy_(z)
    self._reset_mask(dones, forward=False)
    return self.get_observations(), rew, dones.long(), extras


def _hinge_limited(mjm, j: int) -> bool:
  """Whether joint `j` (after the free base, so a hinge) has limits."""
  if int(mjm.jnt_type[j]) != int(mujoco.mjtJoint.mjJNT_HINGE):
    raise ValueError(f"joint {mjm.joint(j).name}: the state observation takes every joint after the free base "
                     f"to be a hinge, got type {int(mjm.jnt_type[j])}")
  return bool(mjm.jnt_limited[j])


def checkpoint_joint_angles(infos: dict | None) -> str:
  """How the checkpoint's policy observed the hinges without limits: "raw" for checkpoints
  written before `ObsParams.joint_angles` existed (they all observed raw angles)."""
  return (infos or {}).get("obs_joint_angles", "raw")


def require_joint_angles(env: "ReconfigEnv", mode: str, what: str, hint: str = "") -> None:
  """Refuses `what` (a checkpoint, an exported hierarchy), which observes the hinges without
  limits as `mode`, on an env that observes them otherwise."""
  if mode != env.obs_joint_angles:
    raise ValueError(f"{what} observes the hinges without limits as {mode!r}, the env as {env.obs_joint_angles!r}: "
                     f"build the env from with_joint_angles(task, {mode!r}) {hint}".rstrip())


def require_lateral(env: "ReconfigEnv", lateral: bool, what: str) -> None:
  """Refuses `what` (a checkpoint, an exported hierarchy), which does (not) observe the map's lateral
  structure, on an env that observes it otherwise (ObsParams.lateral)."""
  if bool(lateral) != env.obs_lateral:
    seen = ("observes", "does not observe")
    raise ValueError(f"{what} {seen[not lateral]} the map's lateral structure (the base's y, the free half-width "
                     f"ahead) and the env {seen[not env.obs_lateral]} it "
                     f"(task {env.task.id!r}, ObsParams.lateral={env.obs_lateral}): it was trained on another version of "
                     f"the task's observation; retrain it, or build the env from a TaskSpec with obs.lateral={bool(lateral)}")


def make_env(task: str | TaskSpec, num_envs: int, device: str | None = None, seed: int = 0,
             subtask: int | None = None, curriculum: bool = False) -> ReconfigEnv:
  """Builds a registered task (by id) or a TaskSpec as a ReconfigEnv."""
  if isinstance(task, str):
    from tasks import get_task

    task = get_task(task)
  if not isinstance(num_envs, int) or num_envs < 1:
    raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
  return ReconfigEnv(task, num_envs, device=device, seed=seed, subtask=subtask, curriculum=curriculum)

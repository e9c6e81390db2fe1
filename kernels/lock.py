"""Joint locks: per-world equality constraints plus masked actuation.

A lockable joint j owns a single-joint equality constraint `lk_eq[j]` (declared in the model,
inactive by default). Locking world w's joint j at angle a sets `eq_active[w, lk_eq[j]]` and
`eq_data[w, lk_eq[j]][0] = a - qpos0[j]` (MuJoCo: q - qpos0 = data[0]). The angle is clamped
into the joint's range; for an unlimited hinge (wheel, rotor hub) the lock engages at the
angle equivalent to `a` modulo 2 pi that is nearest the joint's current position, so a wheel
that has turned many times is not wound back.

`ctrl_kernel` writes MJWarp's `ctrl` from the policy's action (clipped to the control range),
zeroing the actuators of locked joints and limiting power-limited ones to |tau w| <= P; while a
world is in a configuration transition (kernels/transition.py) the actuators of lockable joints
get the PD transition command instead, clipped and power-limited alike (the same motor), and the
other actuators get zero. Before session 41 the transition's torque skipped the power limit: a
car folding at 12 m/s braked its held wheels at 300 N m, ~18 kW on a 1-kW motor.

A world's actuator may be a servo (`servo[w, a]` = (kp, kd, scale), set per primitive): with
kp > 0 the action a is a joint-position target, tau = kp (scale a - q) - kd qd; with kp = 0 and
kd > 0 a joint-velocity target, tau = kd (scale a - qd); (0, 0, *) is the plain motor,
tau = gear a. The servo runs at every physics sub-step, inside the control step that holds the
action, and its ctrl = tau / gear is clipped and power-limited like a motor's.
"""

import warp as wp


@wp.func
def lock_target(q: float, a: float, limited: int, lo: float, hi: float) -> float:
  """Joint position a lock at angle a aims for, given the joint's current position q."""
  if limited != 0:
    return wp.clamp(a, lo, hi)
  two_pi = 2.0 * wp.pi
  d = a - q
  d = d - two_pi * wp.floor((d + wp.pi) / two_pi)
  return q + d


vec12 = wp.types.vector(12, float)


@wp.func
def set_lock(
  eq_active_out: wp.array2d[bool], eq_data_out: wp.array2d[vec12], worldid: int, eq: int, locked: bool,
  target: float, qpos0: float,
):
  """Switch world `worldid`'s lock constraint `eq` on or off, aimed at joint position `target`."""
  eq_active_out[worldid, eq] = locked
  data = eq_data_out[worldid, eq]
  data[0] = target - qpos0
  eq_data_out[worldid, eq] = data


@wp.kernel(enable_backward=False)
def apply_lock_kernel(
  # Locks:
  lk_qadr: wp.array[int],
  lk_eq: wp.array[int],
  lk_limited: wp.array[int],
  lk_range: wp.array[wp.vec2],
  lk_qpos0: wp.array[float],
  # In:
  world_sel: wp.array[int],
  mask_in: wp.array2d[float],
  angle_in: wp.array2d[float],
  qpos_in: wp.array2d[float],
  # Out:
  lock_mask_out: wp.array2d[float],
  lock_angle_out: wp.array2d[float],
  trans_active_out: wp.array[int],
  eq_active_out: wp.array2d[bool],
  eq_data_out: wp.array2d[vec12],
):
  worldid, j = wp.tid()
  if world_sel[worldid] == 0:
    return
  rng = lk_range[j]
  q = qpos_in[worldid, lk_qadr[j]]
  target = lock_target(q, angle_in[worldid, j], lk_limited[j], rng[0], rng[1])
  locked = mask_in[worldid, j] > 0.5
  lock_mask_out[worldid, j] = wp.where(locked, 1.0, 0.0)
  lock_angle_out[worldid, j] = target
  set_lock(eq_active_out, eq_data_out, worldid, lk_eq[j], locked, target, lk_qpos0[j])
  trans_active_out[worldid] = 0  # an explicit configuration cancels a transition in flight


@wp.kernel(enable_backward=False)
def ctrl_kernel(
  # Actuators:
  act_lock: wp.array[int],
  act_gear: wp.array[float],
  act_ctrlrange: wp.array[wp.vec2],
  act_position: wp.array[int],
  act_dadr: wp.array[int],
  act_power: wp.array[float],
  act_qadr: wp.array[int],
  servo_in: wp.array2d[wp.vec3],
  # Locks:
  lk_qadr: wp.array[int],
  lk_dadr: wp.array[int],
  # Transition:
  kp: wp.array[float],
  kd: wp.array[float],
  trans_active_in: wp.array[int],
  trans_target_in: wp.array2d[float],
  # In:
  action_in: wp.array2d[float],
  lock_mask_in: wp.array2d[float],
  qpos_in: wp.array2d[float],
  qvel_in: wp.array2d[float],
  # Out:
  ctrl_out: wp.array2d[float],
):
  worldid, a = wp.tid()
  j = act_lock[a]
  rng = act_ctrlrange[a]
  if trans_active_in[worldid] != 0:
    if j < 0:
      ctrl_out[worldid, a] = 0.0
      return
    target = trans_target_in[worldid, j]
    if act_position[a] != 0:
      ctrl_out[worldid, a] = wp.clamp(target, rng[0], rng[1])
      return
    q = qpos_in[worldid, lk_qadr[j]]
    qd = qvel_in[worldid, lk_dadr[j]]
    tau = kp[j] * (target - q) - kd[j] * qd
    u = wp.clamp(tau / act_gear[a], rng[0], rng[1])  # the same motor: its power limit below holds too
  else:
    u = wp.clamp(action_in[worldid, a], rng[0], rng[1])
    servo = servo_in[worldid, a]
    if servo[0] > 0.0:  # position servo
      tau = servo[0] * (servo[2] * u - qpos_in[worldid, act_qadr[a]]) - servo[1] * qvel_in[worldid, act_dadr[a]]
      u = wp.clamp(tau / act_gear[a], rng[0], rng[1])
    elif servo[1] > 0.0:  # velocity servo
      u = wp.clamp(servo[1] * (servo[2] * u - qvel_in[worldid, act_dadr[a]]) / act_gear[a], rng[0], rng[1])
    if j >= 0:
      if lock_mask_in[worldid, j] > 0.5:
        u = 0.0
  power = act_power[a]
  if power < 1.0e30:  # |gear * u * w| <= power
    w = wp.abs(qvel_in[worldid, act_dadr[a]]) * wp.abs(act_gear[a])
    if w * wp.abs(u) > power:
      u = wp.sign(u) * power / w
  ctrl_out[worldid, a] = u


def launch_apply_lock(sim, world_sel: wp.array, mask: wp.array, angle: wp.array):
  lk = sim._wlk
  wp.launch(
    apply_lock_kernel,
    dim=(sim.num_envs, sim.num_locks),
    inputs=[lk["qadr"], lk["eq"], lk["limited"], lk["range"], lk["qpos0"], world_sel, mask, angle, sim.d.qpos],
    outputs=[sim._lock_mask, sim._lock_angle, sim._trans_active, sim.d.eq_active, sim.m.eq_data],
  )


def launch_ctrl(sim):
  act, lk = sim._wact, sim._wlk
  wp.launch(
    ctrl_kernel,
    dim=(sim.num_envs, sim.nu),
    inputs=[
      act["lock"], act["gear"], act["ctrlrange"], act["position"], act["dadr"], act["power"], act["qadr"], sim._servo,
      lk["qadr"], lk["dadr"], lk["kp"], lk["kd"], sim._trans_active, sim._trans_target,
      sim._action, sim._lock_mask, sim.d.qpos, sim.d.qvel,
    ],
    outputs=[sim.d.ctrl],
  )

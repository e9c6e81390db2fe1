"""The PD transition controller (paper Sec. 5.1): moves a world from one configuration to another.

`start_transition_kernel` (per world, per lockable joint) releases the world's locks and sets
each joint's PD target: the new lock angle for joints the new configuration locks, the joint's
current position for the others (held still). A lockable joint without an actuator cannot be
driven, so its new lock engages at once and its constraint moves it.

While a world's transition is active, `kernels/lock.py:ctrl_kernel` sends
tau = kp (target - q) - kd qd (divided by the gear, clipped to the control range and
power-limited like any command; a position servo gets the target itself) to the actuators of
lockable joints, once per physics step.
`transition_kernel` (per world, before each physics step) counts the steps and checks every
actuated joint that the new configuration locks: |target - q| <= tol_q and |qd| <= tol_v. When
all are within tolerance, or after `max_steps` physics steps, the new locks engage (eq_active,
eq_data), the transition ends, `trans_ok` says whether it converged and `trans_steps` how long it
ran. The joints left free are held during the transition but not checked: no lock engages on
them, and their primitive drives them once it ends. Checking them too kept fly-walk-mount's drone
from ever becoming the walker again (RESULTS.md, session 41): the walker's free hubs had been
spinning as rotors, and its free inner blade segments sagged under the robot's weight, so the
transition always ran to its 4-s limit.
The lock angles (the design observation's) are the new configuration's from the start, as
`set_configuration` records them: a joint left free is held at q but keeps the design's angle.
"""

import warp as wp

from kernels.lock import lock_target, set_lock, vec12


@wp.kernel(enable_backward=False)
def start_transition_kernel(
  # Locks:
  lk_qadr: wp.array[int],
  lk_eq: wp.array[int],
  lk_act: wp.array[int],
  lk_limited: wp.array[int],
  lk_range: wp.array[wp.vec2],
  lk_qpos0: wp.array[float],
  # In:
  world_sel: wp.array[int],
  mask_in: wp.array2d[float],
  angle_in: wp.array2d[float],
  qpos_in: wp.array2d[float],
  # Out:
  trans_mask_out: wp.array2d[float],
  trans_target_out: wp.array2d[float],
  lock_mask_out: wp.array2d[float],
  lock_angle_out: wp.array2d[float],
  trans_active_out: wp.array[int],
  trans_steps_out: wp.array[int],
  trans_ok_out: wp.array[int],
  eq_active_out: wp.array2d[bool],
  eq_data_out: wp.array2d[vec12],
):
  worldid, j = wp.tid()
  if world_sel[worldid] == 0:
    return
  q = qpos_in[worldid, lk_qadr[j]]
  rng = lk_range[j]
  locked = mask_in[worldid, j] > 0.5
  target = q
  if locked:
    target = lock_target(q, angle_in[worldid, j], lk_limited[j], rng[0], rng[1])
  trans_mask_out[worldid, j] = wp.where(locked, 1.0, 0.0)
  trans_target_out[worldid, j] = target
  engage_now = locked and lk_act[j] < 0
  set_lock(eq_active_out, eq_data_out, worldid, lk_eq[j], engage_now, target, lk_qpos0[j])
  lock_mask_out[worldid, j] = wp.where(engage_now, 1.0, 0.0)
  # the new configuration's angle, as set_configuration records it (a joint it leaves free is held
  # at q during the transition, but its angle is the design's, not where the joint happens to be)
  lock_angle_out[worldid, j] = lock_target(q, angle_in[worldid, j], lk_limited[j], rng[0], rng[1])
  # every thread of this world writes the same values
  trans_active_out[worldid] = 1
  trans_steps_out[worldid] = 0
  trans_ok_out[worldid] = 0


@wp.kernel(enable_backward=False)
def transition_kernel(
  # Locks:
  nlock: int,
  lk_qadr: wp.array[int],
  lk_dadr: wp.array[int],
  lk_eq: wp.array[int],
  lk_act: wp.array[int],
  lk_qpos0: wp.array[float],
  # Transition parameters:
  tol_q: float,
  tol_v: float,
  max_steps: int,
  # In:
  trans_mask_in: wp.array2d[float],
  trans_target_in: wp.array2d[float],
  qpos_in: wp.array2d[float],
  qvel_in: wp.array2d[float],
  # Out:
  trans_active_out: wp.array[int],
  trans_steps_out: wp.array[int],
  trans_ok_out: wp.array[int],
  lock_mask_out: wp.array2d[float],
  eq_active_out: wp.array2d[bool],
  eq_data_out: wp.array2d[vec12],
):
  worldid = wp.tid()
  if trans_active_out[worldid] == 0:
    return
  ok = int(1)
  for j in range(nlock):
    if lk_act[j] < 0 or trans_mask_in[worldid, j] < 0.5:  # engaged at once, or left free
      continue
    e = trans_target_in[worldid, j] - qpos_in[worldid, lk_qadr[j]]
    if wp.abs(e) > tol_q or wp.abs(qvel_in[worldid, lk_dadr[j]]) > tol_v:
      ok = 0
  steps = trans_steps_out[worldid]
  if ok == 0 and steps < max_steps:
    trans_steps_out[worldid] = steps + 1
    return
  # engage the new configuration (its angles were recorded when the transition started)
  for j in range(nlock):
    locked = trans_mask_in[worldid, j] > 0.5
    target = trans_target_in[worldid, j]
    set_lock(eq_active_out, eq_data_out, worldid, lk_eq[j], locked, target, lk_qpos0[j])
    lock_mask_out[worldid, j] = wp.where(locked, 1.0, 0.0)
  trans_active_out[worldid] = 0
  trans_ok_out[worldid] = ok


def launch_start_transition(sim, world_sel: wp.array, mask: wp.array, angle: wp.array):
  lk = sim._wlk
  wp.launch(
    start_transition_kernel,
    dim=(sim.num_envs, sim.num_locks),
    inputs=[lk["qadr"], lk["eq"], lk["act"], lk["limited"], lk["range"], lk["qpos0"], world_sel, mask, angle, sim.d.qpos],
    outputs=[
      sim._trans_mask, sim._trans_target, sim._lock_mask, sim._lock_angle,
      sim._trans_active, sim._trans_steps, sim._trans_ok, sim.d.eq_active, sim.m.eq_data,
    ],
  )


def launch_transition(sim):
  lk, tc = sim._wlk, sim.transition
  wp.launch(
    transition_kernel,
    dim=sim.num_envs,
    inputs=[
      sim.num_locks, lk["qadr"], lk["dadr"], lk["eq"], lk["act"], lk["qpos0"],
      float(tc.tol_q), float(tc.tol_v), int(tc.max_steps),
      sim._trans_mask, sim._trans_target, sim.d.qpos, sim.d.qvel,
    ],
    outputs=[
      sim._trans_active, sim._trans_steps, sim._trans_ok, sim._lock_mask, sim.d.eq_active, sim.m.eq_data,
    ],
  )

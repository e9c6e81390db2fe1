"""The PD transition controller and buffer-overflow reporting."""

import math
import os
import sys

import pytest
import torch

from l2r_warp import SimulationOverflowError, Simulator, TransitionConfig, make_env
from l2r_warp.env import quat_roll_pitch
from tasks import get_task

# Two actuated hinges about z (no gravity load) and one unactuated hinge.
ARM = """<mujoco>
  <compiler angle="radian"/>
  <option timestep="0.004" integrator="Euler"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body name="a">
      <joint name="j1" type="hinge" axis="0 0 1" range="-2 2" armature="0.05"/>
      <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.03" mass="1"/>
      <body name="b" pos="0.4 0 0">
        <joint name="j2" type="hinge" axis="0 0 1" range="-2 2" armature="0.05"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="0.5"/>
        <body name="c" pos="0.3 0 0">
          <joint name="passive" type="hinge" axis="0 0 1" range="-2 2" damping="0.1"/>
          <geom type="sphere" pos="0.1 0 0" size="0.03" mass="0.1"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="j1" gear="20" ctrlrange="-1 1"/>
    <motor joint="j2" gear="20" ctrlrange="-1 1"/>
  </actuator>
</mujoco>"""


def test_transition_reaches_target_and_locks():
  """From the free configuration, lock j1 at 0.8 and passive at -0.5 and keep j2 free: the PD
  controller drives j1 to 0.8 within (tol_q, tol_v) in bounded steps, holding j2 where it was
  (a free joint is held but not waited for); then the locks engage (passive's lock engages at
  once: it has no actuator) and hold."""
  tc = TransitionConfig(kp=40.0, kd=4.0, tol_q=0.02, tol_v=0.2, max_steps=800)
  sim = Simulator(ARM, 2, device="cpu", transition=tc)
  sim.reset(qpos=torch.tensor([[0.0, 0.3, 0.0], [0.0, 0.3, 0.0]]))
  sim.start_transition(torch.tensor([[1, 0, 1], [1, 0, 1]]), torch.tensor([[0.8, 0.0, -0.5], [0.8, 0.0, -0.5]]),
                       env_ids=[0, 1])
  assert sim.transition_active.tolist() == [1, 1]
  steps = 0
  while bool(sim.transition_active.any()) and steps < 1000:
    sim.step(torch.full((2, 2), 0.7))  # the policy's action is ignored during a transition
    steps += 1
  assert sim.transition_active.tolist() == [0, 0]
  assert sim.transition_ok.tolist() == [1, 1]
  n = sim.transition_steps[0].item()
  assert 10 < n < 800 and steps == n + 1
  q = sim.qpos[0]
  assert abs(q[0].item() - 0.8) <= 0.02 and abs(q[1].item() - 0.3) <= 0.02
  assert sim.lock_mask[0].tolist() == [1.0, 0.0, 1.0]
  # the lock angles (the design observation's) are the new configuration's: j2, held at 0.3 while
  # the others moved, keeps its designed 0.0
  assert sim.lock_angle[0].tolist() == pytest.approx([0.8, 0.0, -0.5], abs=1e-6)
  # locked now: j1 holds against full command, j2 (free) moves with the policy again
  for _ in range(100):
    sim.step(torch.ones(2, 2))
  assert abs(sim.qpos[0, 0].item() - 0.8) < 2e-3
  assert abs(sim.qpos[0, 2].item() + 0.5) < 2e-2
  assert abs(sim.qpos[0, 1].item() - 0.3) > 0.2


# A lockable hinge and an unlimited rotor on separate bodies: their dynamics are independent.
ROTOR = """<mujoco>
  <compiler angle="radian"/>
  <option timestep="0.004" integrator="Euler" gravity="0 0 0"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body name="arm">
      <joint name="j1" type="hinge" axis="0 0 1" range="-2 2" armature="0.05"/>
      <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.03" mass="1"/>
    </body>
    <body name="rotor" pos="1 0 0">
      <joint name="spin" type="hinge" axis="0 0 1" armature="0.01"/>
      <geom type="cylinder" size="0.3 0.01" mass="5"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="j1" gear="100" ctrlrange="-1 1"/>
    <motor joint="spin" gear="100" ctrlrange="-1 1"/>
  </actuator>
</mujoco>"""


def test_a_joint_left_free_does_not_hold_up_the_transition():
  """Lock j1 at 0.8 and leave the rotor free. Its hinge is independent of j1's, so the transition
  takes the same number of steps whether the rotor rests or spins at 60 rad/s: convergence asks
  the locked joints only (no lock engages on a free one, and its primitive drives it afterwards).
  The count is the closed form's: j1 is a critically damped PD (kp 40, kd 2 sqrt(kp I), I its
  inertia about the hinge with armature, from MuJoCo's mass matrix), whose error from rest falls
  as 0.8 (1 + w t) e^(-w t), w = sqrt(kp / I), below tol_q 0.02 at the t found here (to 10%).
  Before session 41 the spinning rotor had to come back to its start angle and stop as well: 97
  steps against 74 (0.296 s; the closed form's 0.288)."""
  import mujoco
  import numpy as np

  mjm = mujoco.MjModel.from_xml_string(ROTOR)
  mjd = mujoco.MjData(mjm)
  mujoco.mj_forward(mjm, mjd)
  full = np.zeros((mjm.nv, mjm.nv))
  mujoco.mj_fullM(mjm, mjd, full)
  I = float(full[0, 0])
  kp = 40.0
  kd = 2 * math.sqrt(kp * I)
  tc = TransitionConfig(kp=kp, kd=kd, tol_q=0.02, tol_v=10.0, max_steps=2000)
  steps = {}
  for spin in (0.0, 60.0):
    sim = Simulator(ROTOR, 1, device="cpu", transition=tc)
    sim.reset(qvel=torch.tensor([[0.0, spin]]))
    sim.start_transition(torch.tensor([[1, 0]]), torch.tensor([[0.8, 0.0]]))
    n = 0
    while bool(sim.transition_active[0]) and n < 2100:
      sim.step()
      n += 1
    assert bool(sim.transition_ok[0]), spin
    steps[spin] = sim.transition_steps[0].item()
    assert abs(sim.qpos[0, 0].item() - 0.8) <= 0.02
  assert steps[0.0] == steps[60.0], steps
  # critically damped from rest: e(t) = 0.8 (1 + w t) e^(-w t) <= 0.02, w = sqrt(kp / I)
  w = math.sqrt(kp / I)
  t = next(k * 0.004 for k in range(1, 5000) if 0.8 * (1 + w * k * 0.004) * math.exp(-w * k * 0.004) <= 0.02)
  assert abs(steps[0.0] * 0.004 - t) <= 0.1 * t, (steps, t)


def test_transition_times_out_and_reports_failure():
  """With too little gain to reach the target in max_steps, the transition ends at max_steps,
  reports failure and engages the locks anyway (their constraint then pulls the joint)."""
  tc = TransitionConfig(kp=0.5, kd=0.5, tol_q=0.01, tol_v=0.1, max_steps=50)
  sim = Simulator(ARM, 1, device="cpu", transition=tc)
  sim.reset()
  sim.start_transition(torch.tensor([[1, 1, 0]]), torch.tensor([[1.5, -1.5, 0.0]]))
  for _ in range(52):
    sim.step()
  assert sim.transition_active.item() == 0
  assert sim.transition_ok.item() == 0
  assert sim.transition_steps.item() == 50
  assert bool(sim.eq_active[0, 0]) and bool(sim.eq_active[0, 1])


def test_bad_transition_config():
  with pytest.raises(ValueError, match="max_steps"):
    TransitionConfig(max_steps=0)
  with pytest.raises(ValueError, match="kp"):
    TransitionConfig(kp=float("nan"))


def test_contact_overflow_is_reported_with_the_setting_to_raise():
  """Eight boxes landing on a plane make 32 contacts; with room for 4 MJWarp flags an overflow
  and the simulator names nconmax instead of silently dropping contacts; likewise njmax."""
  boxes = "".join(
    f'<body pos="{i * 0.5} 0 0.3"><freejoint/><geom type="box" size="0.1 0.1 0.1"/></body>' for i in range(8)
  )
  xml = f'<mujoco><worldbody><geom type="plane" size="10 10 0.1"/>{boxes}</worldbody></mujoco>'
  sim = Simulator(xml, 1, device="cpu", naconmax=4, check_overflow_every=0)
  for _ in range(150):  # they fall 0.2 m onto the plane in ~0.2 s
    sim.step()
  with pytest.raises(SimulationOverflowError, match="nconmax"):
    sim.check_overflow()
  # 32 pyramidal contacts need 128 constraint rows: too many for njmax = 64
  rows = Simulator(xml, 1, device="cpu", njmax=64, check_overflow_every=0)
  for _ in range(150):
    rows.step()
  with pytest.raises(SimulationOverflowError, match="njmax"):
    rows.check_overflow()
  ok = Simulator(xml, 1, device="cpu", njmax=256, check_overflow_every=0)
  for _ in range(150):
    ok.step()
  ok.check_overflow()
  assert ok.qpos[0, 2].item() == pytest.approx(0.1, abs=5e-3)  # resting on the plane


@pytest.mark.parametrize("task_id, before, after", [("car-leg-stairs", 1, 0), ("car-leg-narrow", 0, 1)])
def test_car_leg_switch_converges_under_the_robots_weight(task_id, before, after):
  """A switch on car-leg's plane converges: from the stair climber holding its stance into the car,
  and from the car at rest into the folded car. Closed form first: in the car each hip roll carries
  a quarter of the robot's weight 0.8 m out (its wheel), so the transition's PD holds it within
  the tolerance only if kp tol_q > M g / 4 * 0.8 (106 N m; the former kp 300 gave 30 N m: a 0.35-rad
  sag, no convergence, the locks snapped at the 4-s limit and the robot flipped, RESULTS.md session
  40). Then in the simulator: the transition converges within 1 s (transition_ok, every actuated
  joint within tol_q and tol_v: a PD that chatters at the physics rate fails it), the episode runs
  on and the torso stays within 30 deg of level for 1 s more."""
  sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "examples"))
  from car_leg_scripted import climb_stairs

  task = get_task(task_id)
  sp = task.scheduler
  env = make_env(task, 1, device="cpu", subtask=0)
  env.reset()
  M = float(env.sim.mjm.body_mass.sum())
  assert sp.kp * sp.tol_q > M * 9.81 / 4 * 0.8, (sp.kp, sp.tol_q, M)
  env.set_expert_configuration(before)
  stance = (lambda: climb_stairs(env)) if task_id == "car-leg-stairs" else (lambda: torch.zeros(1, env.sim.nu))
  for _ in range(int(1.0 / env.dt)):  # standing in the first configuration (the climber in its stance)
    _, _, dones, _ = env.step(stance())
    assert not dones[0]
  mask, angles = env.configuration_tensors(task.subtasks[after].expert)
  env.start_transition(mask[None], angles[None])
  env.set_servo(after)
  steps = 0
  while bool(env.sim.transition_active[0]):
    _, _, dones, _ = env.step(torch.zeros(1, env.sim.nu))
    assert not dones[0]
    steps += 1
    assert steps * env.dt <= 1.0, f"{task_id}: the transition to {task.subtasks[after].expert.name} has not converged in 1 s"
  assert bool(env.sim.transition_ok[0])
  for _ in range(int(1.0 / env.dt)):
    _, _, dones, _ = env.step(torch.zeros(1, env.sim.nu))
    assert not dones[0]
    roll, pitch = quat_roll_pitch(env.sim.qpos[:, 3:7])
    assert max(abs(roll.item()), abs(pitch.item())) < math.radians(30), (roll.item(), pitch.item())


def test_fly_walk_drone_switches_back_into_the_walker_with_its_rotors_spinning():
  """fly-walk-mount's drone, 1 s into the scripted take-off (rotors at ~100 rad/s), switches back
  into the walker, as a scheduler does when the robot drifts back under the tunnel's exit. The
  walker locks the outer blade segments and leaves the hubs and inner segments free. The
  transition converges within 1 s (at the task's kp 300, kd 20), though the free hubs are still
  off the angles they were held at: they are not waited for. Until session 41 they were, and this
  switch ran to its 4-s limit in every rollout (17 of 208 transitions of the committed hierarchy
  on an H200, all of them this one)."""
  sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "examples"))
  from fly_walk_scripted import flight_policy

  task = get_task("fly-walk-mount")
  env = make_env(task, 1, device="cpu", subtask=1)
  env.reset()
  env.set_expert_configuration(1)
  sim = env.sim
  for k in range(int(1.0 / env.dt)):
    _, _, dones, _ = env.step(flight_policy(env, k))
    assert not dones[0]
  hubs = [j for j, n in enumerate(sim.lockable) if n.endswith("_hub")]
  spin = sim.qvel[0, sim.lock_dadr[hubs]].abs()
  assert bool((spin > 50).all()), spin
  held = sim.qpos[0, sim.lock_qadr[hubs]].clone()
  mask, angles = env.configuration_tensors(task.subtasks[0].expert)
  assert not bool(mask[hubs].any())  # the walker leaves its hubs free
  env.start_transition(mask[None], angles[None])
  env.set_servo(0)
  steps = 0
  while bool(sim.transition_active[0]):
    _, _, dones, _ = env.step(torch.zeros(1, sim.nu))
    assert not dones[0]
    steps += 1
    assert steps * env.dt <= 1.0, "the drone has not become the walker in 1 s"
  assert bool(sim.transition_ok[0])
  off = (sim.qpos[0, sim.lock_qadr[hubs]] - held).abs()
  assert bool((off > task.scheduler.tol_q).any()), off
  locked = torch.nonzero(mask).flatten()
  assert bool((sim.lock_mask[0, locked] == 1).all())

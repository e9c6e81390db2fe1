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
  controller drives j1 to 0.8 and holds j2 where it was, within (tol_q, tol_v), in bounded
  steps; then the locks engage (passive's lock engages at once: it has no actuator) and hold."""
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

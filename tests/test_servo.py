"""Servo actions (l2r_warp.task.Servo): the action as a joint-position or joint-velocity target,
run by the control kernel at every physics sub-step, against closed forms."""

import math

import pytest
import torch

from l2r_warp import Simulator
from l2r_warp.task import Servo
from tests.conftest import G

# A point mass m at L on a hinge about y, horizontal at q = 0: gravity's torque on the hinge is
# m g L cos q (rotation about +y lowers +x). Joint damping 0, no armature.
M, L, GEAR = 2.0, 0.5, 100.0
ARM = f"""<mujoco>
  <option timestep="0.002" integrator="Euler" gravity="0 0 -{G}"/>
  <worldbody>
    <body name="arm">
      <joint name="hinge" type="hinge" axis="0 1 0" range="-90 90" limited="true"/>
      <geom type="sphere" pos="{L} 0 0" size="0.02" mass="{M}" contype="0" conaffinity="0"/>
    </body>
    <body name="wheel" pos="0 2 0">
      <joint name="spin" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.2 0.2 0.2"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="arm" joint="hinge" gear="{GEAR}" ctrlrange="-1 1"/>
    <motor name="spin" joint="spin" gear="{GEAR}" ctrlrange="-1 1"/>
  </actuator>
</mujoco>"""
I_WHEEL = 0.2


@pytest.fixture(scope="module")
def sim():
  return Simulator(ARM, 3, device="cpu", lockable=["hinge", "spin"], decimation=5)


def _equilibrium(kp: float, target: float) -> float:
  """q with kp (target - q) + m g L cos q = 0 (Newton)."""
  q = target
  for _ in range(50):
    f = kp * (target - q) + M * G * L * math.cos(q)
    q -= f / (-kp - M * G * L * math.sin(q))
  return q


def test_position_servo_settles_where_its_spring_balances_gravity(sim):
  """World 0: servo kp 200, kd 8, scale 1 with action 0.5 (target 0.5 rad); world 1: kp 400,
  action -0.3. Each settles at kp (target - q) = m g L cos q (0.5413 and -0.2768 rad) to within
  1e-4 rad; world 2, a motor with the same action 0.5, falls to the joint limit instead (its
  torque 50 N m is constant)."""
  sim.reset()
  servo = torch.zeros(3, 2, 3)
  servo[0, 0] = torch.tensor([200.0, 8.0, 1.0])
  servo[1, 0] = torch.tensor([400.0, 8.0, 1.0])
  sim.set_servo(servo)
  sim.set_configuration(torch.tensor([[0, 1]] * 3, dtype=torch.bool), torch.zeros(3, 2))  # the wheel locked
  act = torch.tensor([[0.5, 0.0], [-0.3, 0.0], [0.5, 0.0]])
  for _ in range(400):  # 4 s
    sim.step(act)
  q = sim.qpos[:, 0]
  want = [_equilibrium(200.0, 0.5), _equilibrium(400.0, -0.3)]
  assert abs(want[0] - 0.5413) < 1e-3 and abs(want[1] + 0.2768) < 1e-3
  for w in range(2):
    assert abs(q[w].item() - want[w]) < 1e-4, (w, q[w].item(), want[w])
  assert sim.qvel[:2, 0].abs().max().item() < 1e-4
  assert q[2].item() > 1.4  # the motor's 50 N m beat gravity's 9.8 N m: the arm swung up to +90 deg


def test_velocity_servo_spins_a_wheel_up_as_its_discrete_first_order_law(sim):
  """A free wheel (I = 0.2) under a velocity servo kd 20, scale 10, action 0.8 (8 rad/s): at
  every Euler sub-step w += dt kd (8 - w) / I, so after n sub-steps w = 8 (1 - (1 - dt kd / I)^n)
  exactly; checked after 10, 40 and 200 sub-steps to 1e-4 relative. The servo's torque stays
  inside the motor's +-gear: at w = 0, kd * 8 = 160 N m > 100, so it starts clipped at 100 N m
  for the first sub-steps; the law holds from the step at which it stops clipping."""
  sim.reset()
  servo = torch.zeros(3, 2, 3)
  servo[:, 1] = torch.tensor([0.0, 20.0, 10.0])
  sim.set_servo(servo)
  sim.set_configuration(torch.tensor([[1, 0]] * 3, dtype=torch.bool), torch.zeros(3, 2))  # the arm locked
  dt, a = 0.002, 20.0 * 0.002 / I_WHEEL
  # clipped phase: w grows by dt * 100 / I per sub-step while kd (8 - w) > 100, i.e. w < 3
  w, n_clip = 0.0, 0
  while 20.0 * (8.0 - w) > GEAR:
    w += dt * GEAR / I_WHEEL
    n_clip += 1
  act = torch.tensor([[0.0, 0.8]] * 3)
  done = 0
  for steps in (2, 8, 40):  # control steps of 5 sub-steps
    for _ in range(steps - done):
      sim.step(act)
    done = steps
    n = 5 * steps - n_clip
    want = 8.0 - (8.0 - w) * (1.0 - a) ** n
    got = sim.qvel[0, 1].item()
    assert abs(got - want) < 1e-4 * want, (steps, got, want)
  assert (sim.qvel[:, 1] - sim.qvel[0, 1]).abs().max().item() < 1e-6


def test_locked_joint_ignores_its_servo_and_motor_worlds_are_untouched(sim):
  """A servo on a locked joint gives no torque (the lock holds its angle); set_servo with
  env_mask changes only the selected worlds."""
  sim.reset(qpos=torch.tensor([[0.2, 0.0]] * 3))
  sim.set_servo(torch.zeros(2, 3))
  servo = torch.zeros(3, 2, 3)
  servo[..., 0, :] = torch.tensor([300.0, 10.0, 1.0])
  sim.set_servo(servo, env_mask=torch.tensor([True, False, True]))
  assert sim.servo[1].abs().sum().item() == 0 and sim.servo[0, 0, 0].item() == 300.0
  sim.set_configuration(torch.tensor([[1, 1]] * 3, dtype=torch.bool), torch.tensor([[0.2, 0.0]] * 3))
  for _ in range(20):
    sim.step(torch.tensor([[1.0, 0.0]] * 3))  # a servo would drive it to 1 rad
  assert sim.ctrl[:, 0].abs().max().item() == 0.0
  assert (sim.qpos[:, 0] - 0.2).abs().max().item() < 2e-3


def test_servo_rejects_bad_gains_and_unknown_joints():
  with pytest.raises(ValueError, match="kp"):
    Servo(kp=-1.0, kd=1.0)
  with pytest.raises(ValueError, match="needs kp > 0"):
    Servo()
  with pytest.raises(ValueError, match="scale"):
    Servo(kp=1.0, scale=0.0)
  with pytest.raises(ValueError, match="finite"):
    Servo(kp=float("nan"))
  s = Simulator(ARM, 1, device="cpu", lockable=["hinge", "spin"])
  with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
    s.set_servo(torch.zeros(3, 3))


def test_the_stair_climbers_servos_follow_its_primitive_in_a_hierarchy():
  """car-leg-stairs: the stair climber (sub-task 1) declares servos, the car (sub-task 0) none.
  A primitive's env carries its sub-task's servos; in a SchedulerEnv each world has those of the
  primitive that drives it: switching world 0 to the climber gives it the climber's, world 1
  keeps the car's motors."""
  from l2r_warp import make_env
  from l2r_warp.scheduler import SchedulerEnv, ScriptedPrimitive

  env = make_env("car-leg-stairs", 2, device="cpu", subtask=1)
  names = [env.sim.mjm.actuator(i).name for i in range(env.sim.nu)]
  roll, wheel, steer = names.index("act/fl_roll"), names.index("act/fl_wheel"), names.index("act/fl_steer")
  assert env.sim.servo[:, roll].tolist() == [[1000.0, 50.0, pytest.approx(math.pi / 4)]] * 2
  assert env.sim.servo[:, wheel, :2].tolist() == [[0.0, 15.0]] * 2
  assert env.sim.servo[:, steer].abs().sum().item() == 0.0  # locked in the climber: a motor
  env.set_expert_configuration(0)
  assert env.sim.servo.abs().sum().item() == 0.0

  zero = lambda e, step: torch.zeros(e.num_envs, e.sim.nu)  # noqa: E731
  prims = [ScriptedPrimitive(zero, env, k, "zero") for k in (0, 1)]
  sched = SchedulerEnv(env, prims, interval=1, switch_penalty=0.0, initial=0)
  assert env.sim.servo.abs().sum().item() == 0.0
  sched.select(torch.tensor([1, 0]))
  assert env.sim.servo[0, roll, 0].item() == 1000.0
  assert env.sim.servo[1].abs().sum().item() == 0.0
  sched.select(torch.tensor([0, 0]))
  assert env.sim.servo.abs().sum().item() == 0.0

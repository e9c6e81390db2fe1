"""Joint locks (equality constraints per world) and masked actuation."""

import math

import pytest
import torch

from l2r_warp import Simulator
from tests.conftest import free_bodies_xml

# A horizontal arm on a hinge about y, under gravity: the lock carries m g L/2 of torque.
ARM = """<mujoco>
  <option timestep="0.004" integrator="Euler"/>
  <worldbody>
    <body name="arm">
      <joint name="hinge" type="hinge" axis="0 1 0" range="-90 90" limited="true"/>
      <geom type="capsule" fromto="0 0 0 0.5 0 0" size="0.03" mass="2" contype="0" conaffinity="0"/>
      <body name="tip" pos="0.5 0 0">
        <joint name="wrist" type="hinge" axis="0 1 0"/>
        <geom type="sphere" pos="0.1 0 0" size="0.05" mass="0.5" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor name="m" joint="hinge" gear="10" ctrlrange="-1 1"/></actuator>
</mujoco>"""


@pytest.fixture(scope="module")
def arm_sim():
  return Simulator(ARM, 4, device="cpu", lockable=["hinge", "wrist"])


def _run(sim, steps, ctrl=None):
  traj = []
  for _ in range(steps):
    if ctrl is not None:
      sim.action[:] = ctrl
    sim.step()
    traj.append(sim.qpos.clone())
  return torch.stack(traj)


def test_lock_holds_under_gravity_and_free_joint_swings(arm_sim):
  """Gravity pulls the arm down with ~(2*0.25 + 0.5*0.6) * 9.81 = 7.8 N m. Locked at 0.3 rad
  the hinge stays within 1e-3 rad of 0.3 for 1000 steps; free, it swings through > 1 rad.
  World 0 locked and world 1 free start from the same state and evolve differently."""
  sim = arm_sim
  sim.reset()
  start = torch.tensor([[0.3, 0.0]] * 4)
  sim.reset(qpos=start)
  mask = torch.tensor([[1, 1], [0, 0], [1, 0], [1, 1]], dtype=torch.bool)
  angles = torch.tensor([[0.3, 0.0]] * 4)
  sim.set_configuration(mask, angles)
  traj = _run(sim, 1000)
  hinge = traj[:, :, 0]
  assert (hinge[:, 0] - 0.3).abs().max().item() < 1e-3
  assert (traj[:, 0, 1]).abs().max().item() < 1e-3  # the locked wrist too
  assert hinge[:, 1].max().item() > 0.3 + 1.0  # the free arm falls (rotation about +y lowers +x)
  assert (hinge[:, 0] - hinge[:, 1]).abs().max().item() > 1.0
  # world 2: hinge locked, wrist free: the wrist swings, the hinge holds
  assert (hinge[:, 2] - 0.3).abs().max().item() < 1e-3
  assert traj[:, 2, 1].abs().max().item() > 0.5
  assert torch.equal(sim.lock_mask, mask.float())


def test_control_on_locked_joint_does_nothing(arm_sim):
  """Two worlds locked alike, one with full motor command and one with none: identical
  trajectories, and the locked actuator's ctrl reads 0. Unlocked, the command moves the arm."""
  sim = arm_sim
  sim.reset(qpos=torch.tensor([[0.2, 0.0]] * 4))
  sim.set_configuration(torch.tensor([[1, 0], [1, 0], [0, 0], [0, 0]]), torch.tensor([[0.2, 0.0]] * 4))
  cmd = torch.tensor([[1.0], [0.0], [1.0], [0.0]])
  traj = _run(sim, 200, ctrl=cmd)
  assert torch.equal(traj[:, 0], traj[:, 1])
  assert sim.ctrl[0, 0].item() == 0.0 and sim.ctrl[2, 0].item() == 1.0
  assert (traj[-1, 2, 0] - traj[-1, 3, 0]).abs().item() > 0.1


def test_lock_angle_is_clamped_and_unlimited_joint_locks_nearest_turn(arm_sim):
  sim = arm_sim
  sim.reset(qpos=torch.tensor([[0.0, 4 * math.pi + 0.1]] * 4))
  sim.set_configuration(torch.ones(4, 2, dtype=torch.bool), torch.tensor([[3.0, 0.2]] * 4))
  assert sim.lock_angle[0, 0].item() == pytest.approx(math.pi / 2, abs=1e-6)  # range is +-90 deg
  # the wrist is unlimited and has turned twice: it locks at 0.2 + 4 pi, not at 0.2
  assert sim.lock_angle[0, 1].item() == pytest.approx(4 * math.pi + 0.2, abs=1e-5)
  # the policy observes the design: the unlimited wrist's angle mod 2 pi, in [-pi, pi)
  assert sim.design_obs()[0].tolist() == pytest.approx([1.0, 1.0, math.pi / 2, 0.2], abs=1e-5)
  # a transition that frees the turned wrist records the new configuration's angle for it (the
  # turn nearest its position, 4 pi - 0.3), not where it is (4 pi + 0.1); observed, -0.3
  sim.start_transition(torch.tensor([[True, False]] * 4), torch.tensor([[0.4, -0.3]] * 4))
  assert sim.lock_angle[0].tolist() == pytest.approx([0.4, 4 * math.pi - 0.3], abs=1e-5)
  assert sim.design_obs()[0].tolist() == pytest.approx([0.0, 0.0, 0.4, -0.3], abs=1e-5)
  for _ in range(1000):  # until the hinge's PD converges and its lock engages; the wrist swings
    if not bool(sim.transition_active.any()):
      break
    sim.step()
  assert sim.transition_active.tolist() == [0] * 4 and abs(sim.qpos[0, 1].item() - (4 * math.pi + 0.1)) > 1e-3
  assert sim.design_obs()[0].tolist() == pytest.approx([1.0, 0.0, 0.4, -0.3], abs=1e-5)


def test_configuration_for_a_subset_and_reset_keeps_it(arm_sim):
  sim = arm_sim
  sim.reset()
  sim.set_configuration(torch.zeros(4, 2, dtype=torch.bool), torch.zeros(4, 2))
  sim.set_configuration(torch.tensor([[1, 0]]), torch.tensor([[0.5, 0.0]]), env_ids=[2])
  assert sim.lock_mask[:, 0].tolist() == [0.0, 0.0, 1.0, 0.0]
  sim.reset(env_ids=[2])
  assert sim.lock_mask[2, 0].item() == 1.0 and bool(sim.eq_active[2, 0])
  traj = _run(sim, 100)
  # pulled from 0 to 0.5 by the constraint (time constant 2 dt), then held
  assert (traj[0, 2, 0] - 0.5).abs().item() > 0.2
  assert (traj[60:, 2, 0] - 0.5).abs().max().item() < 3e-3


def test_bad_configuration_input(arm_sim):
  sim = arm_sim
  with pytest.raises(ValueError, match=r"mask must have shape \(4, 2\)"):
    sim.set_configuration(torch.zeros(4, 3), torch.zeros(4, 2))
  with pytest.raises(ValueError, match="angles must be finite.*'wrist'"):
    sim.set_configuration(torch.zeros(4, 2), torch.tensor([[0.0, float("nan")]] * 4))
  with pytest.raises(ValueError, match="env_ids must lie in"):
    sim.set_configuration(torch.zeros(1, 2), torch.zeros(1, 2), env_ids=[7])
  with pytest.raises(ValueError, match=r"action must have shape"):
    sim.step(torch.zeros(3, 1))
  with pytest.raises(ValueError, match="not in the model"):
    Simulator(ARM, 1, device="cpu", lockable=["elbow"])
  with pytest.raises(ValueError, match="num_envs"):
    Simulator(ARM, 0, device="cpu")
  with pytest.raises(ValueError, match="not hinge or slide"):
    Simulator(free_bodies_xml('<body><freejoint name="f"/><geom type="sphere" size="0.1"/></body>'), 1,
              device="cpu", lockable=["f"])


def test_same_seed_same_trajectory():
  """Deterministic on CPU: the same seeded random actions give bit-identical trajectories."""
  def rollout(seed):
    sim = Simulator(ARM, 2, device="cpu")
    gen = torch.Generator().manual_seed(seed)
    sim.reset(qpos=torch.rand(2, 2, generator=gen) - 0.5)
    traj = []
    for _ in range(100):
      sim.step(torch.rand(2, 1, generator=gen) * 2 - 1)
      traj.append(sim.qpos.clone())
    return torch.stack(traj)
  a, b, c = rollout(3), rollout(3), rollout(4)
  assert torch.equal(a, b)
  assert not torch.equal(a, c)


def test_power_limit_caps_torque_times_speed():
  """A wheel motor (gear 10) limited to 5 W: spinning at 10 rad/s with full command it may
  apply only 5 / 10 = 0.5 N m, i.e. ctrl = 0.05; at rest the full command passes."""
  xml = """<mujoco><option timestep="0.002" integrator="Euler" gravity="0 0 0"/>
    <worldbody><body><joint name="w" type="hinge" axis="0 0 1"/>
      <geom type="cylinder" size="0.1 0.02" mass="1" contype="0" conaffinity="0"/></body></worldbody>
    <actuator><motor joint="w" gear="10" ctrlrange="-1 1"/></actuator></mujoco>"""
  sim = Simulator(xml, 2, device="cpu", power_limits={"w": 5.0})
  sim.reset(qvel=torch.tensor([[10.0], [0.0]]))
  sim.step(torch.ones(2, 1))
  assert sim.ctrl[0, 0].item() == pytest.approx(0.05, rel=1e-4)
  assert sim.ctrl[1, 0].item() == 1.0
  with pytest.raises(ValueError, match="power_limits name unknown joints"):
    Simulator(xml, 1, device="cpu", power_limits={"x": 5.0})


def test_power_limited_brake_removes_energy_at_the_power_limit():
  """A flywheel (I = m r^2 / 2 = 0.005 kg m^2) spinning at w0 = 100 rad/s, braked with the full
  command through a 5-W limit (gear 10: the cap binds while w > 5 / 10): its kinetic energy falls
  at exactly P, so w(t)^2 = w0^2 - 2 P t / I, and it turns I (w0^3 - w^3) / (3 P) rad meanwhile
  (the car's braking distance m v^3 / (12 P) over four wheels; examples/car_leg_scripted.py plans
  its stop with it). At t = 2 s: w = 77.46 rad/s after 178.4 rad."""
  xml = """<mujoco><option timestep="0.002" integrator="Euler" gravity="0 0 0"/>
    <worldbody><body><joint name="w" type="hinge" axis="0 0 1"/>
      <geom type="cylinder" size="0.1 0.02" mass="1" contype="0" conaffinity="0"/></body></worldbody>
    <actuator><motor joint="w" gear="10" ctrlrange="-1 1"/></actuator></mujoco>"""
  inertia, power, w0 = 0.005, 5.0, 100.0
  sim = Simulator(xml, 2, device="cpu", power_limits={"w": power})
  sim.reset(qvel=torch.tensor([[w0], [w0]]))
  brake = torch.tensor([[-1.0], [0.0]])  # world 1 coasts: no loss without the brake
  for _ in range(1000):
    sim.step(brake)
  w = math.sqrt(w0 ** 2 - 2 * power * 2.0 / inertia)
  assert sim.qvel[0, 0].item() == pytest.approx(w, rel=2e-3)
  assert sim.qpos[0, 0].item() == pytest.approx(inertia * (w0 ** 3 - w ** 3) / (3 * power), rel=2e-3)
  assert sim.qvel[1, 0].item() == pytest.approx(w0, rel=1e-5)


def test_captured_step_steps_exactly_as_eager_launches():
  """The control step is captured once and replayed (Warp's CPU capture here, a CUDA graph on a
  card): on a quadruped half in water (contacts, fluid forces, locks), with random actions, a
  configuration transition, a servo change and a reset of one world between steps, the replayed
  step gives bit-identical states to launching every kernel from Python. A kernel argument read
  once at capture instead of from a device buffer (a value set between steps) would differ."""
  from l2r_warp import Media, WaterVolume
  from l2r_warp.models import quadruped_xml

  def rollout(graph, n=3, steps=14):
    sim = Simulator(quadruped_xml(), n, device="cpu", media=Media(water=[WaterVolume((-50, -50, -1), (50, 50, 0.2))]),
                    graph=graph, njmax=128)
    gen = torch.Generator().manual_seed(0)
    sim.set_configuration(torch.rand(n, sim.num_locks, generator=gen) < 0.3, torch.rand(n, sim.num_locks, generator=gen) - 0.5)
    out = []
    for i in range(steps):
      if i == 4:
        sim.start_transition(torch.ones(1, sim.num_locks, dtype=torch.bool), torch.full((1, sim.num_locks), 0.2), env_ids=[1])
      if i == 7:
        sim.set_servo(torch.tensor([[40.0, 2.0, 1.0]] * sim.nu), env_ids=[0])
      if i == 10:
        sim.reset(env_ids=[2])
      sim.step(torch.rand(n, sim.nu, generator=gen) * 2 - 1)
      out.append(torch.cat([sim.qpos, sim.qvel], 1).clone())
    return torch.stack(out), sim
  eager, e = rollout(False)
  replayed, r = rollout(True)
  assert e._graph is None and r._graph is not None  # the default captures
  assert (eager[5:, 1] - eager[4:-1, 1]).abs().max() > 1e-3  # it moves
  assert torch.equal(replayed, eager), (replayed - eager).abs().max()


# A free body and a hinged child carrying one geom of each shape lowest_points treats, at tilted
# local poses; the hinge's geom is a mesh (a tetrahedron: bounded by its box).
SHAPES = """<mujoco>
  <asset><mesh name="tet" vertex="0 0 0  0.3 0 0  0 0.2 0  0 0 0.25"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="base" pos="0 0 1">
      <freejoint/>
      <geom type="sphere" size="0.07" pos="0.3 0 0"/>
      <geom type="capsule" size="0.04 0.2" pos="-0.2 0.1 0" euler="0.4 0.9 0"/>
      <geom type="cylinder" size="0.1 0.05" pos="0 -0.3 0.1" euler="1.1 0 0.3"/>
      <geom type="ellipsoid" size="0.12 0.05 0.08" pos="0.1 0.2 -0.1" euler="0.3 -0.5 0.8"/>
      <geom type="box" size="0.1 0.05 0.15" pos="-0.3 -0.2 0.05" euler="0.2 0.3 -0.6"/>
      <geom type="sphere" size="0.05" pos="0 0 0.5" contype="0" conaffinity="0"/>
      <body name="arm" pos="0.4 0 0">
        <joint name="hinge" type="hinge" axis="0 1 0"/>
        <geom type="mesh" mesh="tet" pos="0.1 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def _surface_low(m, d, g, n=4000, seed=0):
  """Brute force: the lowest of points on geom g's surface (directions on a sphere for the
  curved shapes, the corners for boxes, the vertices for meshes), from MuJoCo's own poses."""
  import mujoco
  import numpy as np

  rng = np.random.default_rng(seed)
  u = rng.normal(size=(n, 3))
  u /= np.linalg.norm(u, axis=1, keepdims=True)
  c, R, s, t = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g], m.geom_type[g]
  T = mujoco.mjtGeom
  if t == T.mjGEOM_SPHERE:
    local = s[0] * u
  elif t == T.mjGEOM_CAPSULE:
    local = s[0] * u + np.outer(np.sign(u[:, 2]), [0, 0, s[1]])
  elif t == T.mjGEOM_CYLINDER:
    a = rng.uniform(0, 2 * np.pi, n)
    local = np.stack([s[0] * np.cos(a), s[0] * np.sin(a), s[1] * np.sign(rng.uniform(-1, 1, n))], 1)
  elif t == T.mjGEOM_ELLIPSOID:
    local = s[:3] * u
  elif t == T.mjGEOM_BOX:
    local = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]) * s[:3]
  else:  # mesh: its bounding box's corners in the geom frame
    ab = m.geom_aabb[g].reshape(6)
    local = ab[:3] + np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]) * ab[3:]
  return (c + local @ R.T)[:, 2].min()


def test_lowest_points_match_the_shapes_surfaces():
  """Simulator.geom_lowest_points for three random poses (tilted base, bent hinge): each
  colliding geom's lowest surface point, sampled from MuJoCo's own geom poses, within 2 mm (the
  sampling's resolution), and lowest_points their minimum; the non-colliding sphere on top does
  not count. The sim's own state is untouched."""
  import mujoco
  import numpy as np

  sim = Simulator(SHAPES, 3, device="cpu")
  m = mujoco.MjModel.from_xml_string(SHAPES)
  d = mujoco.MjData(m)
  rng = np.random.default_rng(1)
  q = np.zeros((3, m.nq))
  for w in range(3):
    quat = rng.normal(size=4)
    q[w, :7] = [0.2 * w, -0.1, 1.0 + w, *(quat / np.linalg.norm(quat))]
    q[w, 7] = rng.uniform(-2, 2)
  before = sim.qpos.clone()
  qt = torch.tensor(q, dtype=torch.float32)
  per_geom, low = sim.geom_lowest_points(qt), sim.lowest_points(qt)
  assert torch.equal(sim.qpos, before)
  assert sim.low_geoms == [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0 and m.geom_contype[g]]
  for w in range(3):
    d.qpos[:] = q[w]
    mujoco.mj_kinematics(m, d)
    want = [_surface_low(m, d, g) for g in sim.low_geoms]
    for i, g in enumerate(sim.low_geoms):  # each shape on its own
      assert abs(per_geom[w, i].item() - want[i]) < 2e-3, (w, mujoco.mjtGeom(m.geom_type[g]).name, per_geom[w, i].item(), want[i])
    assert abs(low[w].item() - min(want)) < 2e-3


def test_a_transition_brakes_a_held_wheel_at_the_power_limit():
  """A transition holds a joint that the new configuration leaves free where it was, with the
  PD (kd 10: 1,000 N m asked of the 100 rad/s flywheel, clipped to the gear's 10 N m). Through
  the motor's 5-W limit that torque is capped like any command: the flywheel loses kinetic energy
  at exactly P, w(t)^2 = w0^2 - 2 P t / I, as test_power_limited_brake_removes_energy_at_the_power_limit
  (the limit binds while w > 5 / 10). Without the cap it stops in 0.05 s."""
  from l2r_warp import TransitionConfig

  xml = """<mujoco><option timestep="0.002" integrator="Euler" gravity="0 0 0"/>
    <worldbody><body><joint name="w" type="hinge" axis="0 0 1"/>
      <geom type="cylinder" size="0.1 0.02" mass="1" contype="0" conaffinity="0"/></body>
      <body pos="1 0 0"><joint name="arm" type="hinge" axis="0 0 1" range="-2 2"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" mass="0.5" contype="0" conaffinity="0"/></body></worldbody>
    <actuator><motor joint="w" gear="10" ctrlrange="-1 1"/><motor joint="arm" gear="10" ctrlrange="-1 1"/></actuator>
    </mujoco>"""
  inertia, power, w0 = 0.005, 5.0, 100.0
  tc = TransitionConfig(kp=0.0, kd=10.0, tol_q=1e-6, tol_v=1e-6, max_steps=100000)  # never converges here
  sim = Simulator(xml, 1, device="cpu", power_limits={"w": power}, transition=tc)
  sim.reset(qvel=torch.tensor([[w0, 0.0]]))
  sim.start_transition(torch.tensor([[0, 1]]), torch.tensor([[0.0, 1.0]]))  # lock the arm at 1; the wheel is free
  for _ in range(1000):  # 2 s
    sim.step()
  assert bool(sim.transition_active[0])
  w = math.sqrt(w0 ** 2 - 2 * power * 2.0 / inertia)  # 77.46 rad/s
  assert sim.qvel[0, 0].item() == pytest.approx(w, rel=2e-3)

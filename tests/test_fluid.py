"""Fluid forces against closed forms: buoyancy, equilibrium depths, terminal velocity, drag, lift."""

import math

import numpy as np
import pytest
import torch

from l2r_warp import GeomFluid, Media, Simulator, WaterVolume
from tests.conftest import G, free_bodies_xml

RHO_W = 1000.0
RHO_A = 1.225
MU_A = 1.5e-5
POOL = WaterVolume(lo=(-50, -50, -20), hi=(50, 50, 0))  # surface at z = 0


def ball_fraction_below(t: float) -> float:
  """Fraction of a ball's volume below a plane at height t (in radii) above its centre."""
  h = min(max(t, -1.0), 1.0) + 1.0
  return h * h * (3 - h) / 4


def test_floating_equilibria_and_sinking(device):
  """Density 500 sphere floats half submerged; density 250 flat box floats a quarter of its
  height deep; density 2000 sinks. Equilibrium of weight and Archimedes: rho_b V = rho_w V_sub
  (air buoyancy included: V_sub/V = (rho_b - rho_a)/(rho_w - rho_a)). The free joints carry
  damping, which settles the bobbing faster without moving the equilibrium. Tolerance +-3%."""
  r = 0.1
  bodies = f"""
    <body name="ball" pos="0 0 0.04"><joint type="free" damping="20"/>
      <geom type="sphere" size="{r}" density="500"/></body>
    <body name="plate" pos="3 0 0.06"><joint type="free" damping="20"/>
      <geom type="box" size="0.2 0.2 0.05" density="250"/></body>
    <body name="stone" pos="6 0 0.0"><freejoint/>
      <geom type="sphere" size="{r}" density="2000"/></body>"""
  sim = Simulator(free_bodies_xml(bodies), 1, device=device, media=Media(water=[POOL]))
  z = []
  for _ in range(500):  # 2 s
    sim.step()
    z.append(sim.qpos[0, [2, 9, 16]].clone())
  z = torch.stack(z)
  z_ball, z_plate = z[-50:, 0].mean().item(), z[-50:, 1].mean().item()

  frac_ball = ball_fraction_below(-z_ball / r)  # surface at height -z_ball above the centre
  expected_ball = (500 - RHO_A) / (RHO_W - RHO_A)
  assert abs(frac_ball - 0.5) < 0.03 * 0.5
  assert abs(frac_ball - expected_ball) < 0.01 * expected_ball

  draft_frac = (0.05 - z_plate) / 0.1
  assert abs(draft_frac - 0.25) < 0.03 * 0.25
  # still upright
  assert abs(sim.qpos[0, 10].item()) > 0.999

  # the stone sinks, faster and faster until drag balances
  assert z[-1, 2].item() < -1.0
  assert (z[1:, 2] < z[:-1, 2]).all()


def test_terminal_velocity_rk4(device):
  """A sphere sinking in water reaches v_t = sqrt(2 (m - rho_w V) g / (rho_w C_d A)) (+-2%).
  RK4 calls the fluid kernel at all four stages; the Stokes term changes v_t by < 0.1%."""
  r, rho_s, cd = 0.05, 2000.0, 0.47
  V, A = 4 / 3 * math.pi * r**3, math.pi * r**2
  m = rho_s * V
  v_t = math.sqrt(2 * (m - RHO_W * V) * G / (RHO_W * cd * A))
  bodies = f'<body name="b" pos="0 0 -0.5"><freejoint/><geom name="g" type="sphere" size="{r}" density="{rho_s}"/></body>'
  sim = Simulator(
    free_bodies_xml(bodies, integrator="RK4"), 1, device=device, media=Media(water=[POOL]),
    fluid_coeffs={"g": GeomFluid(cd=cd)},
  )
  for _ in range(400):  # 1.6 s; tanh(g' t / v_t) > 0.999 by then
    sim.step()
  vz = -sim.qvel[0, 2].item()
  assert abs(vz - v_t) < 0.02 * v_t, (vz, v_t)
  # and not before: after 0.2 s it is still well below v_t
  sim.reset(qpos=torch.tensor([[0, 0, -0.5, 1, 0, 0, 0]], dtype=torch.float32))
  for _ in range(50):
    sim.step()
  assert -sim.qvel[0, 2].item() < 0.8 * v_t


def _forces(xml: str, qpos: list[float], qvel: list[float] | None = None, coeffs=None, media=None, body=1):
  sim = Simulator(xml, 1, device="cpu", media=media or Media(water=[POOL]), fluid_coeffs=coeffs)
  q = torch.tensor([qpos], dtype=torch.float32)
  v = torch.tensor([qvel or [0.0] * 6], dtype=torch.float32)
  sim.reset(qpos=q, qvel=v)
  f = sim.xfrc_applied[0, body].double()
  return f[:3].numpy(), f[3:].numpy(), sim


def _quat_axis_angle(axis, angle):
  axis = np.asarray(axis, float) / np.linalg.norm(axis)
  return [math.cos(angle / 2), *(math.sin(angle / 2) * axis)]


@pytest.mark.parametrize("shape,size,volume", [
  ("capsule", "0.05 0.2", math.pi * 0.05**2 * 0.4 + 4 / 3 * math.pi * 0.05**3),
  ("box", "0.1 0.2 0.05", 8 * 0.1 * 0.2 * 0.05),
])
def test_half_submerged_link_gets_half_buoyancy(shape, size, volume):
  """A link whose centre sits on the surface displaces half its volume whatever its tilt
  (it is centrally symmetric): buoyancy = rho_w g V / 2 (+ air on the other half). Fully
  submerged: rho_w g V. In air: rho_a g V. Tolerance 0.5%."""
  xml = free_bodies_xml(f'<body name="b"><freejoint/><geom type="{shape}" size="{size}"/></body>')
  quat = _quat_axis_angle([1, 0.3, 0], 0.7)
  half, _, _ = _forces(xml, [0, 0, 0, *quat])
  full, _, _ = _forces(xml, [0, 0, -1, *quat])
  air, _, _ = _forces(xml, [0, 0, 2, *quat])
  assert full[2] == pytest.approx(RHO_W * G * volume, rel=5e-3)
  assert half[2] == pytest.approx((RHO_W + RHO_A) / 2 * G * volume, rel=5e-3)
  assert air[2] == pytest.approx(RHO_A * G * volume, rel=5e-3)
  assert abs(half[0]) < 1e-6 and abs(half[1]) < 1e-6  # no horizontal force at rest


def test_tilted_box_submerged_volume_against_closed_form():
  """A box turned 45 deg about its long axis floats on an edge: with the surface at depth d
  above that edge, the submerged cross-section is a triangle of area d^2, V_sub = L d^2
  (exact). Each cell's submerged volume is exact for a box at any pose, so the sum must agree
  to 0.5% (float32)."""
  L, h = 0.6, 0.1  # long axis length, half side of the square section
  xml = free_bodies_xml(f'<body name="b"><freejoint/><geom type="box" size="{L / 2} {h} {h}"/></body>')
  quat = _quat_axis_angle([1, 0, 0], math.pi / 4)
  edge = h * math.sqrt(2)
  vol = L * (2 * h) ** 2
  for d in (0.05, 0.1, 0.2):
    f, _, _ = _forces(xml, [0, 0, edge - d, *quat])
    v_sub = L * d * d if d <= edge else vol - L * (2 * edge - d) ** 2
    expected = G * (RHO_W * v_sub + RHO_A * (vol - v_sub))
    assert f[2] == pytest.approx(expected, rel=5e-3), d


def test_tilted_capsule_is_turned_by_buoyancy():
  """A floating capsule tilted out of the horizontal displaces more water at its lower end:
  buoyancy acts at the centroid of the submerged volume, below-and-toward that end, so its
  torque about the centre of mass turns the capsule back toward horizontal."""
  xml = free_bodies_xml(
    '<body name="b"><joint type="free" damping="0.5"/><geom type="capsule" size="0.05 0.3" density="500"/></body>'
  )
  # axis (local z) tilted 30 deg below horizontal toward +x: rotate about y by 90 + 30 deg
  tilt = math.radians(30)
  quat = _quat_axis_angle([0, 1, 0], math.pi / 2 + tilt)
  force, torque, sim = _forces(xml, [0, 0, 0, *quat])
  # local z now points along (sin 120, 0, cos 120): the +x end is the lower one. Buoyancy's
  # centroid lies toward +x, so its torque r x F points along -y, the rotation that lifts +x.
  assert torque[1] < -1e-3, torque
  # and over 2 s the tilt decays
  def tilt_now():
    R = sim.d.geom_xmat.numpy()[0, 0]
    return math.degrees(math.asin(min(1.0, abs(R[2, 2]))))
  start = tilt_now()
  for _ in range(500):
    sim.step()
  assert start == pytest.approx(30, abs=0.5)
  assert tilt_now() < 10


def test_drag_in_air_and_water():
  """A sphere moving at v gets F = 1/2 rho C_d pi r^2 v^2 + 6 pi mu r v against its velocity,
  with the air's density in air and the water's in water (+-0.5%)."""
  r, v = 0.1, 2.0
  xml = free_bodies_xml(f'<body name="b"><freejoint/><geom type="sphere" size="{r}"/></body>')
  for z, rho, mu in ((3.0, RHO_A, MU_A), (-3.0, RHO_W, 1e-3)):
    f, _, _ = _forces(xml, [0, 0, z, 1, 0, 0, 0], [v, 0, 0, 0, 0, 0])
    expected = 0.5 * rho * 0.47 * math.pi * r * r * v * v + 6 * math.pi * mu * r * v
    assert -f[0] == pytest.approx(expected, rel=5e-3)
    assert abs(f[1]) < 1e-9


@pytest.mark.parametrize("alpha_deg", [10.0, -10.0, 30.0])
def test_flat_plate_lift(alpha_deg):
  """A flat plate (box 1.0 x 0.5 x 0.01, normal = local z) moving at U along +x with angle
  of attack alpha (nose up > 0) gets lift perpendicular to v of magnitude
  1/2 rho C_l sin(2 alpha) A_plan U^2, upward for alpha > 0 and downward for alpha < 0, and
  drag 1/2 rho C_d A_proj U^2 (+ Stokes) along -v, A_proj = A_plan |sin alpha| + edges."""
  U, cl, cd = 10.0, 1.0, 1.05
  hx, hy, hz = 0.5, 0.25, 0.005
  xml = free_bodies_xml(f'<body name="p"><freejoint/><geom type="box" size="{hx} {hy} {hz}"/></body>')
  alpha = math.radians(alpha_deg)
  quat = _quat_axis_angle([0, 1, 0], -alpha)  # pitch nose (+x end) up by alpha
  f, t, _ = _forces(xml, [0, 0, 5, *quat], [U, 0, 0, 0, 0, 0], media=Media())
  vol = 8 * hx * hy * hz
  a_plan = 4 * hx * hy
  lift = f[2] - RHO_A * G * vol  # vertical = perpendicular to v here
  expected_lift = 0.5 * RHO_A * cl * math.sin(2 * abs(alpha)) * a_plan * U * U
  assert abs(lift) == pytest.approx(expected_lift, rel=1e-3)
  assert math.copysign(1, lift) == math.copysign(1, alpha_deg)
  # drag: box projected area along the flow direction in the plate's frame
  u_local = np.array([math.cos(alpha), 0, math.sin(alpha)])
  a_proj = 4 * (hy * hz * abs(u_local[0]) + hx * hz * abs(u_local[1]) + hx * hy * abs(u_local[2]))
  r_eq = (3 * vol / (4 * math.pi)) ** (1 / 3)
  expected_drag = 0.5 * RHO_A * cd * a_proj * U * U + 6 * math.pi * MU_A * r_eq * U
  assert -f[0] == pytest.approx(expected_drag, rel=1e-3)
  assert abs(f[1]) < 1e-6 and np.abs(t).max() < 1e-6  # all at the centre of mass


def test_bad_media_input():
  with pytest.raises(ValueError, match="hi > lo"):
    WaterVolume(lo=(0, 0, 0), hi=(1, 1, -1))
  with pytest.raises(ValueError, match="density"):
    WaterVolume(lo=(0, 0, 0), hi=(1, 1, 1), density=-5)
  with pytest.raises(ValueError, match="air_density"):
    Media(air_density=float("nan"))
  with pytest.raises(ValueError, match="lift_axis"):
    GeomFluid(lift_axis=3)
  xml = free_bodies_xml('<body name="b"><freejoint/><geom name="g" type="sphere" size="0.1"/></body>')
  with pytest.raises(ValueError, match="unknown geoms"):
    Simulator(xml, 1, device="cpu", media=Media(), fluid_coeffs={"nope": GeomFluid(cd=1)})

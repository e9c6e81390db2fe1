"""Fluid forces per geom, per world: buoyancy, drag, lift and viscous drag (paper Sec. 3, Eq. 1).

One thread per (world, body) sums the forces of the body's geoms and writes
`xfrc_applied[w, b] = xfrc_extra[w, b] + fluid`, as (force, torque about the body's COM
`xipos`) in the world frame. Writing (never only adding) makes the kernel safe to call at every
integrator stage from MJWarp's passive callback; a fixed summation order per body makes it
deterministic.

Per geom, from the current kinematics:

- submerged volume V_k and its centroid c_k in each water volume k (exact for spheres and
  ellipsoids, from cells for the other shapes: see `l2r_warp/fluid.py`); the water volume's
  horizontal bounds are tested at the cell centres (at the geom centre for spheres/ellipsoids);
- buoyancy: rho_air g V at the geom centre, plus (rho_k - rho_air) g V_k at c_k: the exact
  Archimedes force of the displaced fluid, at the centroid of the displaced volume;
- the density and viscosity around the geom, rho = f rho_water + (1 - f) rho_air with f the
  submerged fraction (likewise mu);
- v: velocity of the geom centre relative to the (still) medium, from `cvel`;
- drag F_d = -1/2 rho cd A(v) |v| v, A(v) the area projected on the plane normal to v;
- lift of flat links, F_l = 1/2 rho cl sin(2 alpha) A_plan |v|^2 n_l, alpha the angle between v
  and the link's plane (normal n), n_l the unit vector perpendicular to v in the plane of v and
  n, pointing against the normal component of v (a plate moving down is pushed up);
- linear viscous drag (Stokes) -6 pi mu r_eq v and viscous torque -8 pi mu r_eq^3 w, which
  dominate at low Reynolds number.
Forces act at the geom centre except buoyancy (above).
"""

import warp as wp

SHAPE_SPHERE = wp.constant(0)
SHAPE_ELLIPSOID = wp.constant(1)
SHAPE_AXES = wp.constant(2)
SHAPE_CYLINDER = wp.constant(3)
SHAPE_CAPSULE = wp.constant(4)


@wp.func
def ball_fraction_below(t: float) -> float:
  """Fraction of a unit ball's volume below the plane at signed height t (centre at 0)."""
  h = wp.clamp(t, -1.0, 1.0) + 1.0
  return h * h * (3.0 - h) * 0.25


@wp.func
def ball_moment_below(t: float) -> float:
  """Fraction below times the height of its centroid, for a unit ball (<= 0)."""
  tc = wp.clamp(t, -1.0, 1.0)
  # moment of the cap below tc: integral of z * pi (1 - z^2) dz over [-1, tc], over 4/3 pi
  return 0.75 * (0.5 * tc * tc - 0.25 * tc * tc * tc * tc - 0.25)


@wp.func
def projected_area(shape: int, size: wp.vec3, u: wp.vec3) -> float:
  """Area projected on the plane normal to the local unit direction u."""
  if shape == SHAPE_SPHERE:
    return wp.pi * size[0] * size[0]
  if shape == SHAPE_ELLIPSOID:
    a = size[0]
    b = size[1]
    c = size[2]
    return wp.pi * wp.sqrt((b * c * u[0]) ** 2.0 + (a * c * u[1]) ** 2.0 + (a * b * u[2]) ** 2.0)
  if shape == SHAPE_AXES:
    return size[0] * wp.abs(u[0]) + size[1] * wp.abs(u[1]) + size[2] * wp.abs(u[2])
  side = 4.0 * size[0] * size[1] * wp.sqrt(wp.max(0.0, 1.0 - u[2] * u[2]))
  if shape == SHAPE_CYLINDER:
    return wp.pi * size[0] * size[0] * wp.abs(u[2]) + side
  return wp.pi * size[0] * size[0] + side  # capsule


@wp.func
def _cube_pos(x: wp.float64) -> wp.float64:
  y = wp.max(x, wp.float64(0.0))
  return y * y * y


@wp.func
def box_fraction_below(t: float, w: wp.vec3) -> float:
  """Fraction of a box's volume below height t (box centre at 0), w[i] = 2 h_i |R_zi| the
  vertical extent each of its edges spans. The height of a uniform point in a box is a sum of
  three uniform variables, so this is their CDF: exact for any orientation. Extents below 5%
  of the largest are treated as zero (an error below ~1% of that box's volume near the ends)."""
  # sort descending
  a = wp.max(w[0], wp.max(w[1], w[2]))
  c = wp.min(w[0], wp.min(w[1], w[2]))
  b = w[0] + w[1] + w[2] - a - c
  half = 0.5 * (a + b + c)
  if t <= -half:
    return 0.0
  if t >= half:
    return 1.0
  eps = 0.05 * a
  if b < eps:  # one edge spans the height
    return wp.clamp(t / a + 0.5, 0.0, 1.0)
  if c < eps:  # two: trapezoidal density
    x = t + 0.5 * (a + b)
    if x <= b:
      return x * x / (2.0 * a * b)
    if x <= a:
      return (x - 0.5 * b) / a
    y = a + b - x
    return 1.0 - y * y / (2.0 * a * b)
  # three: (1 / (6 a b c)) sum over the 8 corners of +-(x - corner)_+^3, on the lower half
  flip = t > 0.0
  X = wp.float64(wp.where(flip, -t, t) + half)
  A = wp.float64(a)
  B = wp.float64(b)
  C = wp.float64(c)
  acc = _cube_pos(X) - _cube_pos(X - A) - _cube_pos(X - B) - _cube_pos(X - C)
  acc += _cube_pos(X - A - B) + _cube_pos(X - A - C) + _cube_pos(X - B - C) - _cube_pos(X - A - B - C)
  f = float(acc / (wp.float64(6.0) * A * B * C))
  return wp.where(flip, 1.0 - f, f)


@wp.func
def submerged(
  shape: int,
  size: wp.vec3,
  volume: float,
  rbound: float,
  cell_adr: int,
  cell_num: int,
  cell_pos: wp.array[wp.vec3],
  cell_half: wp.array[wp.vec3],
  cell_vol: wp.array[float],
  p: wp.vec3,
  rot: wp.mat33,
  lo: wp.vec3,
  hi: wp.vec3,
) -> wp.vec4:
  """Submerged volume (w) and volume-weighted centroid (xyz, to divide by w) in one box."""
  # quick rejection / full immersion from the bounding sphere
  if p[2] - rbound >= hi[2] or p[2] + rbound <= lo[2]:
    return wp.vec4(0.0)
  if p[0] + rbound < lo[0] or p[0] - rbound > hi[0] or p[1] + rbound < lo[1] or p[1] - rbound > hi[1]:
    return wp.vec4(0.0)
  inside_xy = p[0] - rbound >= lo[0] and p[0] + rbound <= hi[0] and p[1] - rbound >= lo[1] and p[1] + rbound <= hi[1]
  if inside_xy and p[2] + rbound <= hi[2] and p[2] - rbound >= lo[2]:
    return wp.vec4(p[0] * volume, p[1] * volume, p[2] * volume, volume)

  if shape == SHAPE_SPHERE or shape == SHAPE_ELLIPSOID:
    if p[0] < lo[0] or p[0] > hi[0] or p[1] < lo[1] or p[1] > hi[1]:
      return wp.vec4(0.0)
    # e = A A^T e_z with A = R diag(size): support hz = sqrt(e_z . e)
    ez_local = wp.vec3(rot[2, 0] * size[0], rot[2, 1] * size[1], rot[2, 2] * size[2])
    e = rot * wp.vec3(ez_local[0] * size[0], ez_local[1] * size[1], ez_local[2] * size[2])
    hz = wp.length(ez_local)
    t_hi = (hi[2] - p[2]) / hz
    t_lo = (lo[2] - p[2]) / hz
    frac = ball_fraction_below(t_hi) - ball_fraction_below(t_lo)
    mom = ball_moment_below(t_hi) - ball_moment_below(t_lo)
    v = frac * volume
    # centroid offset in ball space is mom/frac along the plane normal; mapped: (mom/frac) e / hz
    return wp.vec4(p[0] * v, p[1] * v, p[2] * v, v) + wp.vec4(e[0], e[1], e[2], 0.0) * (mom * volume / hz)

  acc = wp.vec4(0.0)
  for i in range(cell_num):
    c = cell_adr + i
    q = p + rot * cell_pos[c]
    if q[0] < lo[0] or q[0] > hi[0] or q[1] < lo[1] or q[1] > hi[1]:
      continue
    h = cell_half[c]
    w = wp.vec3(2.0 * wp.abs(rot[2, 0]) * h[0], 2.0 * wp.abs(rot[2, 1]) * h[1], 2.0 * wp.abs(rot[2, 2]) * h[2])
    hz = 0.5 * (w[0] + w[1] + w[2])
    frac = box_fraction_below(hi[2] - q[2], w) - box_fraction_below(lo[2] - q[2], w)
    if frac > 0.0:
      v = cell_vol[c] * frac
      # centroid height: middle of the cell's wet span (exact when the cell is upright)
      z_mid = 0.5 * (wp.max(q[2] - hz, lo[2]) + wp.min(q[2] + hz, hi[2]))
      acc += wp.vec4(q[0] * v, q[1] * v, z_mid * v, v)
  return acc


@wp.kernel(enable_backward=False)
def fluid_kernel(
  # Model:
  body_geomadr: wp.array[int],
  body_geomnum: wp.array[int],
  body_rootid: wp.array[int],
  opt_gravity: wp.array[wp.vec3],
  # Fluid geoms:
  fg_enabled: wp.array[int],
  fg_shape: wp.array[int],
  fg_size: wp.array[wp.vec3],
  fg_volume: wp.array[float],
  fg_cd: wp.array[float],
  fg_cl: wp.array[float],
  fg_lift_axis: wp.array[int],
  fg_plan_area: wp.array[float],
  fg_r_eq: wp.array[float],
  fg_rbound: wp.array[float],
  fg_cell_adr: wp.array[int],
  fg_cell_num: wp.array[int],
  cell_pos: wp.array[wp.vec3],
  cell_half: wp.array[wp.vec3],
  cell_vol: wp.array[float],
  # Media:
  air_density: float,
  air_viscosity: float,
  nwater: int,
  water_lo: wp.array[wp.vec3],
  water_hi: wp.array[wp.vec3],
  water_density: wp.array[float],
  water_viscosity: wp.array[float],
  # Data in:
  geom_xpos_in: wp.array2d[wp.vec3],
  geom_xmat_in: wp.array2d[wp.mat33],
  xipos_in: wp.array2d[wp.vec3],
  subtree_com_in: wp.array2d[wp.vec3],
  cvel_in: wp.array2d[wp.spatial_vector],
  xfrc_extra_in: wp.array2d[wp.spatial_vector],
  # Data out:
  xfrc_applied_out: wp.array2d[wp.spatial_vector],
):
  worldid, bodyid = wp.tid()
  extra = xfrc_extra_in[worldid, bodyid]
  num = body_geomnum[bodyid]
  if bodyid == 0 or num == 0:
    xfrc_applied_out[worldid, bodyid] = extra
    return

  gravity = opt_gravity[worldid % opt_gravity.shape[0]]
  xipos = xipos_in[worldid, bodyid]
  com = subtree_com_in[worldid, body_rootid[bodyid]]
  cvel = cvel_in[worldid, bodyid]
  ang = wp.spatial_top(cvel)
  lin = wp.spatial_bottom(cvel)

  force = wp.vec3(0.0)
  torque = wp.vec3(0.0)
  adr = body_geomadr[bodyid]
  for k in range(num):
    g = adr + k
    if fg_enabled[g] == 0:
      continue
    p = geom_xpos_in[worldid, g]
    rot = geom_xmat_in[worldid, g]
    shape = fg_shape[g]
    size = fg_size[g]
    vol = fg_volume[g]
    arm = p - xipos

    # --- buoyancy and the medium around the geom
    f_buoy = -gravity * (air_density * vol)
    t_buoy = wp.cross(arm, f_buoy)
    vsub = float(0.0)
    rho_w = float(0.0)
    mu_w = float(0.0)
    for w in range(nwater):
      s = submerged(
        shape, size, vol, fg_rbound[g], fg_cell_adr[g], fg_cell_num[g], cell_pos, cell_half, cell_vol,
        p, rot, water_lo[w], water_hi[w],
      )
      vw = s[3]
      if vw > 0.0:
        centroid = wp.vec3(s[0], s[1], s[2]) / vw
        fb = -gravity * ((water_density[w] - air_density) * vw)
        f_buoy += fb
        t_buoy += wp.cross(centroid - xipos, fb)
        vsub += vw
        rho_w += water_density[w] * vw
        mu_w += water_viscosity[w] * vw
    frac = wp.min(vsub / vol, 1.0)
    rho = air_density * (1.0 - frac)
    mu = air_viscosity * (1.0 - frac)
    if vsub > 0.0:
      rho += frac * rho_w / vsub
      mu += frac * mu_w / vsub
    force += f_buoy
    torque += t_buoy

    # --- velocity-dependent forces at the geom centre
    v = lin + wp.cross(ang, p - com)
    r_eq = fg_r_eq[g]
    f = v * (-6.0 * wp.pi * mu * r_eq)
    speed = wp.length(v)
    if speed > 1.0e-9:
      u = v / speed
      u_local = wp.transpose(rot) * u
      area = projected_area(shape, size, u_local)
      f += v * (-0.5 * rho * fg_cd[g] * area * speed)
      axis = fg_lift_axis[g]
      if axis >= 0:
        n = wp.vec3(rot[0, axis], rot[1, axis], rot[2, axis])
        c = wp.dot(u, n)
        n_perp = n - c * u
        sin_a = wp.min(wp.abs(c), 1.0)
        cos_a = wp.length(n_perp)
        if cos_a > 1.0e-9:
          n_lift = n_perp * (-wp.sign(c) / cos_a)
          f += n_lift * (0.5 * rho * fg_cl[g] * 2.0 * sin_a * cos_a * fg_plan_area[g] * speed * speed)
    force += f
    torque += wp.cross(arm, f) + ang * (-8.0 * wp.pi * mu * r_eq * r_eq * r_eq)

  xfrc_applied_out[worldid, bodyid] = extra + wp.spatial_vector(force, torque)


def launch_fluid(m, d, fg: dict, media: dict, xfrc_extra: wp.array):
  """Writes xfrc_extra + fluid forces into d.xfrc_applied (m, d: mujoco_warp Model and Data;
  fg, media: the warp arrays and scalars built by l2r_warp.sim)."""
  wp.launch(
    fluid_kernel,
    dim=(d.nworld, m.nbody),
    inputs=[
      m.body_geomadr, m.body_geomnum, m.body_rootid, m.opt.gravity,
      fg["enabled"], fg["shape"], fg["size"], fg["volume"], fg["cd"], fg["cl"], fg["lift_axis"],
      fg["plan_area"], fg["r_eq"], fg["rbound"], fg["cell_adr"], fg["cell_num"],
      fg["cell_pos"], fg["cell_half"], fg["cell_vol"],
      media["air_density"], media["air_viscosity"], media["count"],
      media["lo"], media["hi"], media["density"], media["viscosity"],
      d.geom_xpos, d.geom_xmat, d.xipos, d.subtree_com, d.cvel, xfrc_extra,
    ],
    outputs=[d.xfrc_applied],
  )

"""Host-side preparation of the per-geom data that `kernels/fluid.py` reads.

What the kernel needs of each geom, computed once from the compiled `mujoco.MjModel`:

- its shape class and the sizes that give the area it projects on the plane normal to any
  direction (exact for spheres, ellipsoids, boxes, cylinders and capsules; for a convex mesh,
  A(u) = sum_k A_k |u_k| with A_k its exact projected areas along its local axes, which is exact
  when the flow is along an axis and within ~25% otherwise);
- its volume (exact for primitives; a convex mesh's volume from its triangles);
- cells that tile it, for the submerged volume of shapes without a closed form. Spheres and
  ellipsoids need none: their submerged volume and its centroid are exact (an ellipsoid is an
  affine image of a ball, and a horizontal plane maps to a plane). Boxes, cylinders, capsules and
  meshes are cut into an n x n x n grid over their local bounding box; each cell carries the
  volume of the shape inside it (sub-sampled), rescaled so the cells add up to the exact volume.
  In the kernel a cell's submerged fraction is linear in its vertical extent, so the submerged
  volume is continuous in the pose, exact for an upright box or cylinder at any depth, and
  within ~1% of the exact value for tilted or lying shapes at n = 4;
- its drag and lift coefficients (`GeomFluid`, defaults by type in `media.py`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

import mujoco
import numpy as np

from l2r_warp.media import DEFAULT_CD, DEFAULT_CL, FLAT_RATIO, GeomFluid

# Shape classes used by the kernel.
SHAPE_SPHERE = 0
SHAPE_ELLIPSOID = 1
SHAPE_AXES = 2  # projected area sum_k A_k |u_k| (boxes exactly, convex meshes approximately)
SHAPE_CYLINDER = 3
SHAPE_CAPSULE = 4

_G = mujoco.mjtGeom
_TYPE_NAMES = {
  int(_G.mjGEOM_SPHERE): "sphere",
  int(_G.mjGEOM_ELLIPSOID): "ellipsoid",
  int(_G.mjGEOM_BOX): "box",
  int(_G.mjGEOM_CYLINDER): "cylinder",
  int(_G.mjGEOM_CAPSULE): "capsule",
  int(_G.mjGEOM_MESH): "mesh",
}


@dataclasses.dataclass
class FluidGeoms:
  """Per-geom arrays (length ngeom) and the cells of all geoms (flat)."""

  enabled: np.ndarray  # int32
  shape: np.ndarray  # int32
  size: np.ndarray  # (ngeom, 3) float32: semi-axes / radius,half-length / projected areas A_k
  volume: np.ndarray
  cd: np.ndarray
  cl: np.ndarray
  lift_axis: np.ndarray  # int32, -1: none
  plan_area: np.ndarray  # area normal to lift_axis
  r_eq: np.ndarray  # radius of the sphere of equal volume (viscous terms)
  rbound: np.ndarray  # radius of a sphere around the geom (quick in/out tests)
  cell_adr: np.ndarray  # int32
  cell_num: np.ndarray  # int32
  cell_pos: np.ndarray  # (ncell, 3) local centres
  cell_half: np.ndarray  # (ncell, 3) local half-extents
  cell_vol: np.ndarray  # (ncell,)

  @property
  def ngeom_fluid(self) -> int:
    return int(self.enabled.sum())


def _mesh_geometry(mjm: mujoco.MjModel, mesh_id: int):
  """Vertices (geom frame), outward face planes, volume and axis projected areas of a convex mesh."""
  va, vn = mjm.mesh_vertadr[mesh_id], mjm.mesh_vertnum[mesh_id]
  fa, fn = mjm.mesh_faceadr[mesh_id], mjm.mesh_facenum[mesh_id]
  verts = np.asarray(mjm.mesh_vert[va : va + vn], dtype=np.float64)
  faces = np.asarray(mjm.mesh_face[fa : fa + fn], dtype=np.int64)
  tri = verts[faces]  # (nf, 3, 3)
  centre = verts.mean(axis=0)
  n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
  area2 = np.linalg.norm(n, axis=1)
  keep = area2 > 1e-12
  tri, n, area2 = tri[keep], n[keep], area2[keep]
  # orient outward (the mesh is convex for collision, so the centre is inside)
  flip = np.einsum("ij,ij->i", n, tri[:, 0] - centre) < 0
  n[flip] *= -1
  normals = n / area2[:, None]
  offsets = np.einsum("ij,ij->i", normals, tri[:, 0])
  volume = float(np.sum(np.abs(np.einsum("ij,ij->i", tri[:, 0] - centre, n))) / 6.0)
  proj = 0.5 * np.abs(normals * (0.5 * area2)[:, None]).sum(axis=0)  # (3,) projected areas
  return verts, normals, offsets, volume, proj


def _inside(shape: str, size: np.ndarray, pts: np.ndarray, planes=None) -> np.ndarray:
  x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
  if shape == "box":
    return np.ones(len(pts), bool)
  if shape == "cylinder":
    return x * x + y * y <= size[0] ** 2
  if shape == "capsule":
    r, h = size[0], size[1]
    zc = np.clip(z, -h, h)
    return x * x + y * y + (z - zc) ** 2 <= r * r
  if shape == "mesh":
    normals, offsets = planes
    return np.all(pts @ normals.T <= offsets[None, :] + 1e-12, axis=1)
  raise ValueError(shape)


def _cells(shape: str, half: np.ndarray, volume: float, n: int, sub: int = 4, planes=None):
  """Grid cells over the local box [-half, half] with the shape's volume inside each."""
  edges = [np.linspace(-h, h, n + 1) for h in half]
  centres = [0.5 * (e[1:] + e[:-1]) for e in edges]
  cx, cy, cz = np.meshgrid(*centres, indexing="ij")
  pos = np.stack([cx.ravel(), cy.ravel(), cz.ravel()], axis=1)
  cell_half = np.broadcast_to(half / n, pos.shape).copy()
  # fraction of each cell inside the shape, from sub^3 sample points
  s = (np.arange(sub) + 0.5) / sub * 2 - 1  # in (-1, 1)
  ox, oy, oz = np.meshgrid(s, s, s, indexing="ij")
  offs = np.stack([ox.ravel(), oy.ravel(), oz.ravel()], axis=1) * (half / n)
  pts = (pos[:, None, :] + offs[None, :, :]).reshape(-1, 3)
  frac = _inside(shape, half, pts, planes).reshape(len(pos), -1).mean(axis=1)
  keep = frac > 0
  pos, cell_half, frac = pos[keep], cell_half[keep], frac[keep]
  vol = frac * np.prod(2 * half / n)
  vol *= volume / vol.sum()
  return pos, cell_half, vol


def _lift_axis_default(shape: str, half: np.ndarray) -> int:
  if shape not in ("box", "mesh"):
    return -1
  order = np.argsort(half)
  thin, mid = half[order[0]], half[order[1]]
  return int(order[0]) if thin < FLAT_RATIO * mid else -1


def build_fluid_geoms(
  mjm: mujoco.MjModel,
  coeffs: Mapping[str, GeomFluid] | None = None,
  cells_per_axis: int = 4,
  groups: Sequence[int] | None = None,
) -> FluidGeoms:
  """Fluid data of every geom of a moving body (planes, height fields and SDFs excluded).
  `groups` limits them to geoms of those MuJoCo geom groups (e.g. to leave out visual
  duplicates of collision geoms); `coeffs[name].enabled = False` excludes one geom."""
  if cells_per_axis < 1 or cells_per_axis > 16:
    raise ValueError(f"cells_per_axis must be in [1, 16], got {cells_per_axis}")
  coeffs = dict(coeffs or {})
  names = [mjm.geom(i).name for i in range(mjm.ngeom)]
  unknown = sorted(set(coeffs) - set(names))
  if unknown:
    raise ValueError(f"fluid coefficients given for unknown geoms {unknown}; geoms are {names}")

  ng = mjm.ngeom
  out = {k: np.zeros(ng, np.float32) for k in ("volume", "cd", "cl", "plan_area", "r_eq", "rbound")}
  enabled = np.zeros(ng, np.int32)
  shape = np.zeros(ng, np.int32)
  size = np.zeros((ng, 3), np.float32)
  lift_axis = np.full(ng, -1, np.int32)
  cell_adr = np.zeros(ng, np.int32)
  cell_num = np.zeros(ng, np.int32)
  cpos, chalf, cvol = [], [], []
  ncell = 0

  for g in range(ng):
    gtype = int(mjm.geom_type[g])
    tname = _TYPE_NAMES.get(gtype)
    user = coeffs.get(names[g], GeomFluid())
    grouped_out = groups is not None and int(mjm.geom_group[g]) not in groups
    static = mjm.geom_bodyid[g] == 0
    if tname is None or static or (grouped_out and names[g] not in coeffs) or not user.enabled:
      cell_adr[g] = ncell
      continue
    gs = np.asarray(mjm.geom_size[g], np.float64)
    planes = None
    if tname == "sphere":
      half = np.array([gs[0]] * 3)
      vol = 4.0 / 3.0 * math.pi * gs[0] ** 3
      shape[g], size[g] = SHAPE_SPHERE, half
    elif tname == "ellipsoid":
      half = gs.copy()
      vol = 4.0 / 3.0 * math.pi * gs.prod()
      shape[g], size[g] = SHAPE_ELLIPSOID, half
    elif tname == "box":
      half = gs.copy()
      vol = 8.0 * gs.prod()
      shape[g] = SHAPE_AXES
      size[g] = [4 * half[1] * half[2], 4 * half[0] * half[2], 4 * half[0] * half[1]]
    elif tname == "cylinder":
      half = np.array([gs[0], gs[0], gs[1]])
      vol = math.pi * gs[0] ** 2 * 2 * gs[1]
      shape[g], size[g] = SHAPE_CYLINDER, [gs[0], gs[1], 0.0]
    elif tname == "capsule":
      half = np.array([gs[0], gs[0], gs[1] + gs[0]])
      vol = math.pi * gs[0] ** 2 * 2 * gs[1] + 4.0 / 3.0 * math.pi * gs[0] ** 3
      shape[g], size[g] = SHAPE_CAPSULE, [gs[0], gs[1], 0.0]
    else:  # mesh
      verts, normals, offsets, vol, proj = _mesh_geometry(mjm, int(mjm.geom_dataid[g]))
      half = np.max(np.abs(verts), axis=0)
      planes = (normals, offsets)
      shape[g], size[g] = SHAPE_AXES, proj

    enabled[g] = 1
    out["volume"][g] = vol
    out["cd"][g] = DEFAULT_CD[tname] if user.cd is None else user.cd
    axis = _lift_axis_default(tname, half) if user.lift_axis is None else user.lift_axis
    lift_axis[g] = axis
    out["cl"][g] = (DEFAULT_CL if axis >= 0 else 0.0) if user.cl is None else user.cl
    if axis >= 0:
      if shape[g] == SHAPE_AXES:
        out["plan_area"][g] = size[g][axis]
      else:
        other = [half[k] for k in range(3) if k != axis]
        out["plan_area"][g] = 4 * other[0] * other[1]
    out["r_eq"][g] = (3 * vol / (4 * math.pi)) ** (1 / 3)
    out["rbound"][g] = float(np.linalg.norm(half)) if tname != "sphere" else gs[0]

    cell_adr[g] = ncell
    if tname in ("box", "cylinder", "capsule", "mesh"):
      p, h, v = _cells(tname, half, vol, cells_per_axis, planes=planes)
      cpos.append(p)
      chalf.append(h)
      cvol.append(v)
      cell_num[g] = len(v)
      ncell += len(v)

  if ncell == 0:  # keep arrays non-empty for the kernel
    cpos, chalf, cvol = [np.zeros((1, 3))], [np.zeros((1, 3))], [np.zeros(1)]
  return FluidGeoms(
    enabled=enabled,
    shape=shape,
    size=size,
    lift_axis=lift_axis,
    cell_adr=cell_adr,
    cell_num=cell_num,
    cell_pos=np.concatenate(cpos).astype(np.float32),
    cell_half=np.concatenate(chalf).astype(np.float32),
    cell_vol=np.concatenate(cvol).astype(np.float32),
    **out,
  )

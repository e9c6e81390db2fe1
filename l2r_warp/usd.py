"""A time-sampled USD recording of one world (Newton's ViewerUSD writes the stage): every visible
geom of the MuJoCo model as a USD prim, moving geoms posed at every frame, the terrain once. It
needs no OpenGL, so it works on any headless machine; open the file in usdview, Omniverse,
Blender or Houdini. Used by scripts/evaluate.py --video FILE.usd and scripts/render.py --out
FILE.usd; needs the [usd] extra (newton, usd-core).
"""

from __future__ import annotations

import os

import numpy as np

USD_SUFFIXES = (".usd", ".usda", ".usdc")


def is_usd(path: str | None) -> bool:
  return bool(path) and os.path.splitext(path)[1].lower() in USD_SUFFIXES


class UsdRecorder:
  """Frames of one world's (qpos, qvel), like viz.Recorder, written to `path` (.usd or .usdc:
  binary; .usda: text) at `fps` time codes per second. The file appears on `close()`, atomically:
  a failed or interrupted run leaves none. A geom is a prim under /root/geoms named after its index
  and name (`g12_fl_tire`), with its MuJoCo colour and opacity; geoms of alpha 0 are left out, and
  height fields (unused by the tasks here) are refused."""

  def __init__(self, mjm, path: str, fps: float = 25.0):
    if not is_usd(path):
      raise ValueError(f"a USD recording's path must end in {', '.join(USD_SUFFIXES)}, got {path!r}")
    if not fps > 0:
      raise ValueError(f"fps must be > 0, got {fps}")
    try:
      import newton
      import warp as wp
      from newton.viewer import ViewerUSD
    except ImportError as err:
      raise ImportError(f"a USD recording needs newton and usd-core: pip install -e '.[usd]' ({err})") from None
    import mujoco

    self._mj, self._wp, self._newton = mujoco, wp, newton
    self.mjm, self.mjd = mjm, mujoco.MjData(mjm)
    self.path, self.fps, self.frames = path, float(fps), 0
    head, tail = os.path.split(os.path.abspath(path))
    stem, suffix = os.path.splitext(tail)
    os.makedirs(head, exist_ok=True)
    self._tmp = os.path.join(head, f".{stem}.tmp-{os.getpid()}{suffix}")
    self.geoms = [g for g in (self._geom(i) for i in range(mjm.ngeom)) if g is not None]
    self.viewer = ViewerUSD(self._tmp, fps=max(1, round(self.fps)), up_axis="Z", num_frames=None)

  def _geom(self, i: int) -> dict | None:
    m, mj, newton = self.mjm, self._mj, self._newton
    rgba = m.mat_rgba[m.geom_matid[i]] if m.geom_matid[i] >= 0 else m.geom_rgba[i]
    if rgba[3] <= 0:
      return None
    t, size, src = int(m.geom_type[i]), m.geom_size[i], None
    name = mj.mj_id2name(m, mj.mjtObj.mjOBJ_GEOM, i) or ""
    G = mj.mjtGeom
    if t == G.mjGEOM_PLANE:  # MuJoCo's half-sizes, 0 = infinite (newton draws 1 km)
      kind, scale = newton.GeoType.PLANE, (2 * size[0], 2 * size[1])
    elif t == G.mjGEOM_SPHERE:
      kind, scale = newton.GeoType.SPHERE, (size[0],)
    elif t == G.mjGEOM_CAPSULE:  # radius, half-length of the cylinder part, along local z in both
      kind, scale = newton.GeoType.CAPSULE, (size[0], size[1])
    elif t == G.mjGEOM_CYLINDER:
      kind, scale = newton.GeoType.CYLINDER, (size[0], size[1])
    elif t == G.mjGEOM_ELLIPSOID:
      kind, scale = newton.GeoType.ELLIPSOID, tuple(size[:3])
    elif t == G.mjGEOM_BOX:  # half-extents in both
      kind, scale = newton.GeoType.BOX, tuple(size[:3])
    elif t == G.mjGEOM_MESH:  # the compiled mesh's vertices are in the geom's frame
      d = m.geom_dataid[i]
      v0, nv, f0, nf = m.mesh_vertadr[d], m.mesh_vertnum[d], m.mesh_faceadr[d], m.mesh_facenum[d]
      src = newton.Mesh(np.array(m.mesh_vert[v0:v0 + nv], dtype=np.float32),
                        np.array(m.mesh_face[f0:f0 + nf], dtype=np.int32).ravel(), compute_inertia=False)
      kind, scale = newton.GeoType.MESH, (1.0, 1.0, 1.0)
    else:
      raise ValueError(f"geom {name or str(i)!r}: type {G(t).name} is not recorded to USD (planes, spheres, capsules, "
                       "cylinders, ellipsoids, boxes and meshes are)")
    label = "g%d%s" % (i, "_" + "".join(c if c.isalnum() else "_" for c in name) if name else "")
    return {"id": i, "name": f"/geoms/{label}", "kind": kind, "scale": tuple(float(x) for x in scale), "src": src,
            "rgb": tuple(float(x) for x in rgba[:3]), "alpha": float(rgba[3]), "static": m.geom_bodyid[i] == 0}

  def add(self, qpos, qvel) -> None:
    mj, wp, d = self._mj, self._wp, self.mjd
    d.qpos[:] = np.asarray(qpos)
    d.qvel[:] = np.asarray(qvel)
    mj.mj_kinematics(self.mjm, d)
    self.viewer.begin_frame(self.frames / self.fps)
    quat = np.empty(4)
    for g in self.geoms:
      if g["static"] and self.frames > 0:  # the terrain: its first pose holds for the whole stage
        continue
      i = g["id"]
      mj.mju_mat2Quat(quat, d.geom_xmat[i])  # (w, x, y, z) -> warp's (x, y, z, w)
      xform = wp.transform(wp.vec3(*d.geom_xpos[i]), wp.quat(quat[1], quat[2], quat[3], quat[0]))
      self.viewer.log_shapes(g["name"], g["kind"], g["scale"], wp.array([xform], dtype=wp.transform, device="cpu"),
                             colors=wp.array([wp.vec3(*g["rgb"])], dtype=wp.vec3, device="cpu"),
                             opacities=wp.array([g["alpha"]], dtype=wp.float32, device="cpu"), geo_src=g["src"])
    self.viewer.end_frame()
    self.frames += 1

  def close(self, keep: bool = True) -> None:
    self.viewer.close()  # saves the stage to the temporary path
    if keep and self.frames:
      os.replace(self._tmp, self.path)
    elif os.path.exists(self._tmp):
      os.remove(self._tmp)

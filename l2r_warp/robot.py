"""Robots declared as data, built into a `mujoco.MjSpec`.

A robot is a tree of `Body`s (each with `Geom`s and hinge `Joint`s) under a free-floating root,
plus torque `Actuator`s. Task files (`tasks/`) only declare these dataclasses; `add_robot`
is the one place that turns them into MuJoCo elements.

Angles are radians. Joint roles: "limb" (legs, shoulders, blade folds), "wheel", "rotor" (hubs
and propellers: unlimited, their thrust comes only from the fluid kernel acting on their
blades) and "passive" (no actuator). Every hinge is lockable unless `lockable=False`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import mujoco
import numpy as np

from l2r_warp.media import GeomFluid

Vec3 = tuple[float, float, float]
ROLES = ("limb", "wheel", "rotor", "passive")
SHAPES = {
  "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
  "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
  "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
  "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
  "box": mujoco.mjtGeom.mjGEOM_BOX,
  "mesh": mujoco.mjtGeom.mjGEOM_MESH,
}


@dataclasses.dataclass(frozen=True)
class Geom:
  """A link's shape. `fromto` (capsule/cylinder/box) or `size` + `pos`/`euler` (radians, xyz)."""

  shape: str
  size: Sequence[float] = ()
  fromto: Sequence[float] | None = None
  pos: Vec3 = (0.0, 0.0, 0.0)
  euler: Vec3 = (0.0, 0.0, 0.0)
  quat: Sequence[float] | None = None  # (w, x, y, z); overrides euler
  name: str | None = None
  density: float | None = None
  mass: float | None = None
  friction: Sequence[float] | None = None
  vertices: Sequence[Vec3] | None = None  # convex mesh (shape="mesh"), in the geom frame
  fluid: GeomFluid | None = None
  rgba: Sequence[float] | None = None
  contype: int | None = None
  conaffinity: int | None = None

  def __post_init__(self):
    if self.shape not in SHAPES:
      raise ValueError(f"Geom.shape must be one of {sorted(SHAPES)}, got {self.shape!r}")
    if self.shape == "mesh" and not self.vertices:
      raise ValueError("a mesh Geom needs vertices")
    if self.fromto is None and self.shape != "mesh" and not self.size:
      raise ValueError(f"Geom {self.name or self.shape} needs size or fromto")


@dataclasses.dataclass(frozen=True)
class Joint:
  """A hinge. `range` None: unlimited (wheels, rotors)."""

  name: str
  axis: Vec3
  range: tuple[float, float] | None = None
  role: str = "limb"
  pos: Vec3 = (0.0, 0.0, 0.0)
  armature: float = 0.0
  damping: float = 0.0
  frictionloss: float = 0.0
  lockable: bool = True

  def __post_init__(self):
    if self.role not in ROLES:
      raise ValueError(f"Joint {self.name}: role must be one of {ROLES}, got {self.role!r}")
    if self.range is not None and not self.range[0] < self.range[1]:
      raise ValueError(f"Joint {self.name}: range must be (lo, hi) with lo < hi, got {self.range}")


@dataclasses.dataclass(frozen=True)
class Body:
  name: str
  pos: Vec3 = (0.0, 0.0, 0.0)
  euler: Vec3 = (0.0, 0.0, 0.0)
  geoms: Sequence[Geom] = ()
  joints: Sequence[Joint] = ()
  children: Sequence["Body"] = ()


@dataclasses.dataclass(frozen=True)
class Actuator:
  """A torque motor on a joint: torque = gear * ctrl, ctrl in ctrlrange. `power_limit` (W)
  caps |torque * joint velocity| (applied by the simulator's control kernel)."""

  joint: str
  gear: float
  ctrlrange: tuple[float, float] = (-1.0, 1.0)
  power_limit: float | None = None


@dataclasses.dataclass(frozen=True)
class Robot:
  name: str
  root: Body
  actuators: Sequence[Actuator] = ()
  density: float = 1000.0
  start_height: float = 0.5
  contact_solref: tuple[float, float] | None = None
  self_collision: bool = False
  connects: Sequence[tuple[str, str, Vec3]] = ()  # (body1, body2, anchor in body1): closed loops

  def joints(self) -> list[Joint]:
    out: list[Joint] = []

    def walk(b: Body):
      out.extend(b.joints)
      for c in b.children:
        walk(c)

    walk(self.root)
    return out

  @property
  def lockable(self) -> list[str]:
    return [j.name for j in self.joints() if j.lockable]

  @property
  def power_limits(self) -> dict[str, float]:
    return {a.joint: a.power_limit for a in self.actuators if a.power_limit is not None}


def _quat(euler: Vec3) -> list[float]:
  q = np.zeros(4)
  mujoco.mju_euler2Quat(q, np.asarray(euler, float), "xyz")
  return q.tolist()


# Robot geoms collide with the world (contype 1 -> conaffinity 1 of terrain) but not with each
# other unless self_collision: robot contype 2, conaffinity 1; terrain contype 1, conaffinity 2.
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1


def add_robot(spec: mujoco.MjSpec, robot: Robot, pos: Vec3 = (0.0, 0.0, 0.0), yaw: float = 0.0) -> dict[str, GeomFluid]:
  """Adds the robot under a free joint named `root`; returns its per-geom fluid coefficients."""
  fluid: dict[str, GeomFluid] = {}
  names = set()
  counter = [0]

  def add_body(parent, b: Body, root=False):
    if b.name in names:
      raise ValueError(f"robot {robot.name}: body name {b.name!r} used twice")
    names.add(b.name)
    body = parent.add_body(name=b.name, pos=list(b.pos), quat=_quat(b.euler))
    if root:
      body.add_freejoint(name="root")
    for j in b.joints:
      kw = dict(name=j.name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=list(j.axis), pos=list(j.pos),
                armature=j.armature, damping=j.damping, frictionloss=j.frictionloss)
      if j.range is not None:
        kw.update(range=list(j.range), limited=mujoco.mjtLimited.mjLIMITED_TRUE)
      else:
        kw.update(limited=mujoco.mjtLimited.mjLIMITED_FALSE)
      body.add_joint(**kw)
    for g in b.geoms:
      counter[0] += 1
      gname = g.name or f"{b.name}/g{counter[0]}"
      kw = dict(name=gname, type=SHAPES[g.shape])
      if g.fromto is not None:
        kw["fromto"] = list(g.fromto)
        kw["size"] = list(g.size) + [0.0] * (3 - len(g.size))
      else:
        kw["pos"] = list(g.pos)
        kw["quat"] = list(g.quat) if g.quat is not None else _quat(g.euler)
        if g.size:
          kw["size"] = list(g.size) + [0.0] * (3 - len(g.size))
      if g.shape == "mesh":
        mesh_name = f"{gname}/mesh"
        spec.add_mesh(name=mesh_name, uservert=np.asarray(g.vertices, float).ravel().tolist())
        kw["meshname"] = mesh_name
      if g.mass is not None:
        kw["mass"] = g.mass
      else:
        kw["density"] = g.density if g.density is not None else robot.density
      if g.friction is not None:
        kw["friction"] = list(g.friction) + [0.0] * (3 - len(g.friction))
      kw["rgba"] = list(g.rgba) if g.rgba is not None else [0.9, 0.45, 0.15, 1.0]
      kw["contype"] = g.contype if g.contype is not None else (ROBOT_CONTYPE | (1 if robot.self_collision else 0))
      kw["conaffinity"] = g.conaffinity if g.conaffinity is not None else (
        ROBOT_CONAFFINITY | (2 if robot.self_collision else 0))
      if robot.contact_solref is not None:
        kw["solref"] = list(robot.contact_solref)
      body.add_geom(**kw)
      if g.fluid is not None:
        fluid[gname] = g.fluid
    for c in b.children:
      add_body(body, c)
    return body

  root = dataclasses.replace(robot.root, pos=tuple(np.add(robot.root.pos, pos)), euler=(0.0, 0.0, yaw))
  add_body(spec.worldbody, root, root=True)
  joint_names = {j.name for j in robot.joints()}
  for a in robot.actuators:
    if a.joint not in joint_names:
      raise ValueError(f"robot {robot.name}: actuator on unknown joint {a.joint!r}")
    spec.add_actuator(
      name=f"act/{a.joint}", target=a.joint, trntype=mujoco.mjtTrn.mjTRN_JOINT,
      gear=[a.gear, 0, 0, 0, 0, 0], ctrlrange=list(a.ctrlrange), ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
    )
  for b1, b2, anchor in robot.connects:
    spec.add_equality(type=mujoco.mjtEq.mjEQ_CONNECT, name1=b1, name2=b2, objtype=mujoco.mjtObj.mjOBJ_BODY,
                      data=list(anchor) + [0.0] * 9)
  return fluid


def blade_vertices(span: float, chord: float, thickness: float, taper: float = 0.6) -> list[Vec3]:
  """A tapered flat convex blade along +y (root at y=0), chord along x, thin along z."""
  h = thickness / 2
  c0, c1 = chord / 2, chord * taper / 2
  return [(x, y, z) for (x, y) in ((-c0, 0.0), (c0, 0.0), (-c1, span), (c1, span)) for z in (-h, h)]


def axis_angle(axis: Vec3, angle: float) -> np.ndarray:
  q = np.zeros(4)
  mujoco.mju_axisAngle2Quat(q, np.asarray(axis, float), angle)
  return q


def compose(*quats) -> list[float]:
  """q1 * q2 * ...: rotate by q1, then by q2 about the rotated axes."""
  out = np.array([1.0, 0, 0, 0])
  for q in quats:
    r = np.zeros(4)
    mujoco.mju_mulQuat(r, out, np.asarray(q, float))
    out = r
  return out.tolist()


def deg(v: float) -> float:
  return math.radians(v)

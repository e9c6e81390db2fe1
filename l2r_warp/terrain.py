"""Terrains as sequences of sub-terrains along +x, built as static MuJoCo boxes.

A `Map` lays its sub-terrains end to end from `x_start`; `L_map` is the length of the challenge
section (the sub-terrains as listed), after which the last sub-terrain's pattern repeats until
`x_end` (paper Sec. 6.1: the terrain continues beyond L_map for agents with S > 1).

Besides the geoms, a map gives height profiles on a regular grid along x (`profiles()`): the
ground height, the ceiling height (`NO_CEILING` where open) and the water surface (the ground
where dry). The simulated and the observed terrain come from the same segments, so they agree.
Geoms named `ceil/*` and `wall/*` are the ones whose contact ends an episode.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import mujoco
import numpy as np

from l2r_warp.media import WaterVolume

NO_CEILING = 100.0  # metres above the ground, where there is no ceiling
TERRAIN_CONTYPE, TERRAIN_CONAFFINITY = 1, 2  # see robot.py: robot geoms collide with these


@dataclasses.dataclass
class _Builder:
  """Accumulates boxes, water volumes and profile pieces while segments are laid out."""

  width: float
  plane_z: float | None = None  # a plane covers the floor at this height: no floor boxes there
  boxes: list = dataclasses.field(default_factory=list)  # (name, centre, half, euler_y)
  water: list = dataclasses.field(default_factory=list)
  ground: list = dataclasses.field(default_factory=list)  # (x0, x1, z0, z1) linear pieces
  ceiling: list = dataclasses.field(default_factory=list)  # (x0, x1, z)
  surface: list = dataclasses.field(default_factory=list)  # (x0, x1, z)
  halfwidth: list = dataclasses.field(default_factory=list)  # (x0, x1, w): walls at |y| >= w
  n: int = 0

  def box(self, kind: str, x0: float, x1: float, z0: float, z1: float, y0: float | None = None, y1: float | None = None):
    y0 = -self.width / 2 if y0 is None else y0
    y1 = self.width / 2 if y1 is None else y1
    self.n += 1
    self.boxes.append((f"{kind}/{self.n}", ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2),
                       ((x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2), 0.0))

  def floor(self, x0: float, x1: float, z: float, depth: float = 1.0):
    if self.plane_z is None or abs(z - self.plane_z) > 1e-9:
      self.box("floor", x0, x1, z - depth, z)
    self.ground.append((x0, x1, z, z))


@dataclasses.dataclass(frozen=True)
class Plane:
  length: float

  def build(self, b: _Builder, x: float, z: float) -> tuple[float, float]:
    b.floor(x, x + self.length, z)
    return x + self.length, z


@dataclasses.dataclass(frozen=True)
class Tunnel:
  """Flat ground under a ceiling `clearance` above it; with `width`, also walls at |y| > width/2."""

  length: float
  clearance: float = 1.4
  width: float | None = None

  def build(self, b, x, z):
    b.floor(x, x + self.length, z)
    b.box("ceil", x, x + self.length, z + self.clearance, z + self.clearance + 1.0)
    b.ceiling.append((x, x + self.length, z + self.clearance))
    if self.width is not None:
      for y0, y1 in ((self.width / 2, self.width / 2 + 0.5), (-self.width / 2 - 0.5, -self.width / 2)):
        b.box("wall", x, x + self.length, z, z + self.clearance, y0=y0, y1=y1)
      b.halfwidth.append((x, x + self.length, self.width / 2))
    return x + self.length, z


@dataclasses.dataclass(frozen=True)
class Mountain:
  """A block `height` high and `length` long (its front face a wall/* geom), then the ground
  returns to its level."""

  length: float
  height: float

  def build(self, b, x, z):
    b.box("floor", x, x + self.length, z - 1.0, z + self.height - 0.02)
    b.box("wall", x - 0.02, x, z, z + self.height)  # the front face: touching it ends the episode
    b.box("floor", x, x + self.length, z + self.height - 0.02, z + self.height)
    b.ground.append((x, x + self.length, z + self.height, z + self.height))
    return x + self.length, z


@dataclasses.dataclass(frozen=True)
class Pit:
  width: float
  depth: float

  def build(self, b, x, z):
    b.floor(x, x + self.width, z - self.depth)
    return x + self.width, z


@dataclasses.dataclass(frozen=True)
class Stairs:
  tread: float
  rise: float
  count: int
  down: bool = False

  def build(self, b, x, z):
    sign = -1.0 if self.down else 1.0
    for i in range(self.count):
      top = z + sign * self.rise * (i + 1)
      b.floor(x + i * self.tread, x + (i + 1) * self.tread, top, depth=1.0 + self.rise * self.count)
    return x + self.count * self.tread, z + sign * self.rise * self.count


@dataclasses.dataclass(frozen=True)
class NarrowLane:
  """Flat ground between two walls: free width `width` (|y| < width / 2). The walls reach out to
  the map's edges (as TASKS' 199-m-wide ones do), so the lane is the only way on: with 1-m walls a
  trained car drove around them (RESULTS.md, session 34)."""

  length: float
  width: float
  wall_height: float = 2.0

  def build(self, b, x, z):
    if not 0 < self.width < b.width:
      raise ValueError(f"NarrowLane.width must be in (0, the map's width {b.width}), got {self.width}")
    b.floor(x, x + self.length, z)
    b.box("wall", x, x + self.length, z, z + self.wall_height, y0=self.width / 2, y1=b.width / 2)
    b.box("wall", x, x + self.length, z, z + self.wall_height, y0=-b.width / 2, y1=-self.width / 2)
    b.halfwidth.append((x, x + self.length, self.width / 2))
    return x + self.length, z


@dataclasses.dataclass(frozen=True)
class Slope:
  length: float  # horizontal
  angle: float  # radians; > 0 rises, < 0 descends

  def build(self, b, x, z):
    dz = self.length * math.tan(self.angle)
    run = math.hypot(self.length, dz)
    b.n += 1
    # a rotated box whose top face runs from (x, z) to (x + length, z + dz)
    t = 0.5
    cx, cz = x + self.length / 2 + t * math.sin(self.angle), z + dz / 2 - t * math.cos(self.angle)
    b.boxes.append((f"floor/{b.n}", (cx, 0.0, cz), (run / 2, b.width / 2, t), -self.angle))
    b.ground.append((x, x + self.length, z, z + dz))
    return x + self.length, z + dz


@dataclasses.dataclass(frozen=True)
class WaterPool:
  """A basin `depth` deep and `length` long, filled to the surrounding ground level."""

  length: float
  depth: float
  density: float = 1000.0
  viscosity: float = 1e-3

  def build(self, b, x, z):
    b.floor(x, x + self.length, z - self.depth)
    b.water.append(WaterVolume(lo=(x, -b.width / 2, z - self.depth), hi=(x + self.length, b.width / 2, z),
                               density=self.density, viscosity=self.viscosity))
    b.surface.append((x, x + self.length, z))
    return x + self.length, z


SubTerrain = Plane | Tunnel | Mountain | Pit | Stairs | NarrowLane | Slope | WaterPool


@dataclasses.dataclass(frozen=True)
class Map:
  """Sub-terrains from `x_start`; the challenge is the listed `segments`; then the last one
  repeats up to `x_end`. `lead` metres of flat ground come before `x_start` (for starts
  behind the map's start) unless the first segment covers it."""

  segments: Sequence[SubTerrain]
  x_start: float = 0.0
  x_end: float | None = None
  lead: float = 20.0
  width: float = 40.0
  resolution: float = 0.1
  base_height: float = 0.0
  lead_segment: SubTerrain | None = None  # what lies before x_start (default: Plane)

  def __post_init__(self):
    if not self.segments:
      raise ValueError("a Map needs at least one sub-terrain")
    if self.resolution <= 0:
      raise ValueError(f"Map.resolution must be > 0, got {self.resolution}")

  @property
  def uses_plane(self) -> bool:
    """Maps without pits or pools stand on one plane at base_height (cheaper contacts)."""
    segs = list(self.segments) + ([self.lead_segment] if self.lead_segment else [])
    return not any(isinstance(s, (Pit, WaterPool)) for s in segs)

  def _layout(self):
    b = _Builder(width=self.width, plane_z=self.base_height if self.uses_plane else None)
    lead = self.lead_segment or Plane(self.lead)
    length = getattr(lead, "length", None) or getattr(lead, "width", None) or self.lead
    x, z = self.x_start - length, self.base_height
    x, z = lead.build(b, x, z)
    starts = []
    for seg in self.segments:
      starts.append((x, z))
      x, z = seg.build(b, x, z)
    L_map = x - self.x_start
    x_end = self.x_end if self.x_end is not None else self.x_start + 3 * L_map
    last = self.segments[-1]
    while x < x_end:
      x, z = last.build(b, x, z)
    return b, starts, L_map, x

  @property
  def L_map(self) -> float:
    return self._layout()[2]

  def segment_starts(self) -> list[tuple[float, float]]:
    """(x, ground z) where each listed sub-terrain begins."""
    return self._layout()[1]

  def water(self) -> list[WaterVolume]:
    return self._layout()[0].water

  def add_to(self, spec: mujoco.MjSpec):
    b, _, _, x_last = self._layout()
    if self.uses_plane:
      x0 = self.x_start - self.lead
      spec.worldbody.add_geom(
        name="floor/plane", type=mujoco.mjtGeom.mjGEOM_PLANE, pos=[(x0 + x_last) / 2, 0, self.base_height],
        size=[(x_last - x0) / 2 + 10, self.width / 2, 0.1], contype=TERRAIN_CONTYPE, conaffinity=TERRAIN_CONAFFINITY,
        rgba=[0.55, 0.6, 0.55, 1],
      )
    for name, centre, half, pitch in b.boxes:
      q = np.zeros(4)
      mujoco.mju_euler2Quat(q, np.array([0.0, pitch, 0.0]), "xyz")
      spec.worldbody.add_geom(
        name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(centre), size=list(half), quat=q.tolist(),
        contype=TERRAIN_CONTYPE, conaffinity=TERRAIN_CONAFFINITY,
        rgba=[0.6, 0.6, 0.65, 1] if name.startswith("floor") else [0.8, 0.5, 0.4, 0.5],
      )

  def add_water_visuals(self, spec: mujoco.MjSpec):
    """Translucent boxes showing the water volumes (visual only: they collide with nothing and,
    being static, feel no fluid force)."""
    for i, w in enumerate(self.water()):
      centre = [(a + b) / 2 for a, b in zip(w.lo, w.hi)]
      half = [(b - a) / 2 for a, b in zip(w.lo, w.hi)]
      spec.worldbody.add_geom(name=f"water/{i}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=centre, size=half, contype=0,
                              conaffinity=0, group=1, rgba=[0.2, 0.45, 0.8, 0.35])

  def profiles(self) -> dict[str, np.ndarray]:
    """Ground, ceiling and water surface on x = x0 + i * resolution, i < n; and the free
    half-width (walls at |y| >= it: a lane's, a walled tunnel's; the map's half-width elsewhere)."""
    b, _, _, x_last = self._layout()
    x0 = min(p[0] for p in b.ground)
    n = int(math.ceil((x_last - x0) / self.resolution)) + 1
    xs = x0 + np.arange(n) * self.resolution
    ground = np.full(n, -np.inf)
    for a, c, z0, z1 in b.ground:
      sel = (xs >= a - 1e-9) & (xs <= c + 1e-9)
      zz = z0 + (z1 - z0) * (xs[sel] - a) / max(c - a, 1e-9)
      ground[sel] = np.maximum(ground[sel], zz)
    ground[~np.isfinite(ground)] = self.base_height
    ceiling = ground + NO_CEILING
    for a, c, z in b.ceiling:
      sel = (xs >= a) & (xs < c)
      ceiling[sel] = z
    surface = ground.copy()
    for a, c, z in b.surface:
      sel = (xs >= a) & (xs <= c)
      surface[sel] = np.maximum(surface[sel], z)
    halfwidth = np.full(n, self.width / 2)
    for a, c, w in b.halfwidth:
      sel = (xs >= a) & (xs < c)
      halfwidth[sel] = np.minimum(halfwidth[sel], w)
    return {"x0": np.float32(x0), "dx": np.float32(self.resolution), "ground": ground.astype(np.float32),
            "ceiling": ceiling.astype(np.float32), "surface": surface.astype(np.float32),
            "halfwidth": halfwidth.astype(np.float32)}

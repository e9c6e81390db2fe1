"""Fluid media around the robot: air everywhere, plus any number of water volumes.

The numbers default to the paper's Tab. 4 (air 1.225 kg/m^3, 1.5e-5 Pa s; water 1000 kg/m^3,
1e-3 Pa s). A water volume is an axis-aligned box whose top face is the free surface; gravity is
assumed to point along -z (the simulator checks this when media are given).

Per-geom fluid coefficients (`GeomFluid`) live here too: they describe how a link interacts with
a medium (drag and lift coefficients, which local axis is a flat link's surface normal), not the
medium itself, but they are the other half of the same force model (`kernels/fluid.py`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

Vec3 = tuple[float, float, float]


def _finite_positive(name: str, value: float, allow_zero: bool = True) -> float:
  value = float(value)
  if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
    bound = ">= 0" if allow_zero else "> 0"
    raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
  return value


@dataclasses.dataclass(frozen=True)
class WaterVolume:
  """An axis-aligned box of water; its top face (z = hi[2]) is the free surface."""

  lo: Vec3
  hi: Vec3
  density: float = 1000.0
  viscosity: float = 1e-3

  def __post_init__(self):
    lo = tuple(float(v) for v in self.lo)
    hi = tuple(float(v) for v in self.hi)
    if len(lo) != 3 or len(hi) != 3:
      raise ValueError(f"WaterVolume lo and hi must be 3-vectors, got lo={self.lo!r} hi={self.hi!r}")
    if not all(math.isfinite(v) for v in lo + hi):
      raise ValueError(f"WaterVolume bounds must be finite, got lo={lo} hi={hi}")
    if not all(h > l for l, h in zip(lo, hi)):
      raise ValueError(f"WaterVolume needs hi > lo on every axis, got lo={lo} hi={hi}")
    object.__setattr__(self, "lo", lo)
    object.__setattr__(self, "hi", hi)
    _finite_positive("WaterVolume.density", self.density, allow_zero=False)
    _finite_positive("WaterVolume.viscosity", self.viscosity)

  @property
  def surface(self) -> float:
    return self.hi[2]

  def contains_xy(self, x: float, y: float) -> bool:
    return self.lo[0] <= x <= self.hi[0] and self.lo[1] <= y <= self.hi[1]


@dataclasses.dataclass(frozen=True)
class Media:
  """Air (everywhere) plus water volumes (assumed not to overlap)."""

  air_density: float = 1.225
  air_viscosity: float = 1.5e-5
  water: Sequence[WaterVolume] = ()

  def __post_init__(self):
    _finite_positive("Media.air_density", self.air_density)
    _finite_positive("Media.air_viscosity", self.air_viscosity)
    water = tuple(self.water)
    for i, w in enumerate(water):
      if not isinstance(w, WaterVolume):
        raise TypeError(f"Media.water[{i}] must be a WaterVolume, got {type(w).__name__}")
    object.__setattr__(self, "water", water)

  def water_arrays(self) -> dict[str, np.ndarray]:
    """Flat arrays for the kernel; always at least one (unused) row so no array is empty."""
    n = max(1, len(self.water))
    lo = np.zeros((n, 3), np.float32)
    hi = np.zeros((n, 3), np.float32)
    rho = np.zeros(n, np.float32)
    mu = np.zeros(n, np.float32)
    for i, w in enumerate(self.water):
      lo[i], hi[i], rho[i], mu[i] = w.lo, w.hi, w.density, w.viscosity
    return {"lo": lo, "hi": hi, "density": rho, "viscosity": mu, "count": len(self.water)}


# Drag coefficients per MuJoCo geom type, for flow across the body (textbook values at high
# Reynolds number: sphere 0.47, long cylinder in cross flow ~1.0, cube ~1.05).
DEFAULT_CD = {"sphere": 0.47, "ellipsoid": 0.47, "capsule": 1.0, "cylinder": 1.0, "box": 1.05, "mesh": 1.05}
# A box or mesh whose smallest half-extent is below this fraction of the middle one is a flat
# link (wing, blade, fin): it gets lift about its thinnest axis with DEFAULT_CL.
FLAT_RATIO = 0.25
DEFAULT_CL = 1.0


@dataclasses.dataclass(frozen=True)
class GeomFluid:
  """Fluid coefficients of one geom. None means: the default for its type and shape.

  cd: drag coefficient (F_d = -1/2 rho cd A |v| v, A projected normal to v).
  cl: lift coefficient of a flat link: F_l = 1/2 rho cl sin(2 alpha) A_plan |v|^2 n_l.
  lift_axis: local axis (0, 1, 2) that is the flat link's surface normal; -1 disables lift.
  enabled: False excludes the geom from every fluid force (buoyancy included).
  """

  cd: float | None = None
  cl: float | None = None
  lift_axis: int | None = None
  enabled: bool = True

  def __post_init__(self):
    if self.cd is not None:
      _finite_positive("GeomFluid.cd", self.cd)
    if self.cl is not None:
      _finite_positive("GeomFluid.cl", self.cl)
    if self.lift_axis is not None and self.lift_axis not in (-1, 0, 1, 2):
      raise ValueError(f"GeomFluid.lift_axis must be -1, 0, 1 or 2, got {self.lift_axis!r}")

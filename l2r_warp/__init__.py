"""l2r-warp: GPU-batched simulation and RL for reconfigurable robots."""

from l2r_warp.media import GeomFluid, Media, WaterVolume
from l2r_warp.sim import SimulationOverflowError, Simulator, TransitionConfig, default_device

__all__ = [
  "GeomFluid",
  "Media",
  "WaterVolume",
  "SimulationOverflowError",
  "Simulator",
  "TransitionConfig",
  "default_device",
]

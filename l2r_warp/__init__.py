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


def make_env(*args, **kwargs):
  """See l2r_warp.env.make_env (imported lazily: it pulls in rsl-rl and the task registry)."""
  from l2r_warp.env import make_env as _make_env

  return _make_env(*args, **kwargs)

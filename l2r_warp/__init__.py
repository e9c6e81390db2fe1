"""l2r-warp: GPU-batched simulation and RL for reconfigurable robots.

The names below are imported on first use (PEP 562), so that `import tasks` or a command line's
argument check does not pull in MJWarp, Warp and torch (~6 s) before it has anything to simulate."""

_LAZY = {
  "GeomFluid": "l2r_warp.media",
  "Media": "l2r_warp.media",
  "WaterVolume": "l2r_warp.media",
  "SimulationOverflowError": "l2r_warp.sim",
  "Simulator": "l2r_warp.sim",
  "TransitionConfig": "l2r_warp.sim",
  "default_device": "l2r_warp.sim",
}

__all__ = [*_LAZY, "make_env"]


def __getattr__(name: str):
  if name in _LAZY:
    import importlib

    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value
  raise AttributeError(f"module 'l2r_warp' has no attribute {name!r}")


def make_env(*args, **kwargs):
  """See l2r_warp.env.make_env (imported lazily: it pulls in rsl-rl and the task registry)."""
  from l2r_warp.env import make_env as _make_env

  return _make_env(*args, **kwargs)

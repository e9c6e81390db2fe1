"""Offscreen video of one world with a tracking camera (headless: set MUJOCO_GL=osmesa or egl
before mujoco is imported), or its USD stage (l2r_warp.usd, no OpenGL). Used by scripts/render.py
and scripts/evaluate.py --video."""

from __future__ import annotations

import os

import numpy as np


def robot_span(xpos: np.ndarray) -> float:
  """The robot's extent (m) from its bodies' world positions (body 0, the world, excluded)."""
  pts = np.asarray(xpos)[1:]
  return max(0.1, float(np.linalg.norm(pts.max(0) - pts.min(0))))


def check_recording_path(path: str) -> str:
  """'mp4' or 'usd' by the path's suffix; ValueError naming the path and what is allowed."""
  from l2r_warp.usd import USD_SUFFIXES, is_usd

  if is_usd(path):
    return "usd"
  if os.path.splitext(path)[1].lower() == ".mp4":
    return "mp4"
  raise ValueError(f"a recording is an .mp4 video or a USD stage ({', '.join(USD_SUFFIXES)}), got {path!r}")


def open_recorder(mjm, path: str, fps: float = 25.0, width: int = 640, height: int = 360, distance: float = 3.0):
  """A Recorder (mp4) or a UsdRecorder for `path`, by its suffix; both take add(qpos, qvel) and
  close(keep), and write their file atomically on close."""
  if check_recording_path(path) == "usd":
    from l2r_warp.usd import UsdRecorder

    return UsdRecorder(mjm, path, fps)
  return Recorder(mjm, path, fps, width, height, distance=distance)


class Recorder:
  """Frames of one world's (qpos, qvel) rendered from a camera tracking the robot's root body;
  `add` appends them to `path` (mp4), which appears on `close()`, atomically: a failed or
  interrupted run leaves no file. Without a path, `render` gives single images."""

  def __init__(self, mjm, path: str | None = None, fps: float = 25.0, width: int = 640, height: int = 360,
               distance: float = 3.0, elevation: float = -20.0, azimuth: float = 60.0):
    import mujoco

    self._mj = mujoco
    self.mjm, self.mjd = mjm, mujoco.MjData(mjm)
    self.path, self.fps, self.writer = path, fps, None
    self.renderer = mujoco.Renderer(mjm, height=height, width=width)
    self.cam = mujoco.MjvCamera()
    self.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    self.cam.trackbodyid = 1  # the robot's root
    self.cam.distance, self.cam.elevation, self.cam.azimuth = distance, elevation, azimuth
    self.frames = 0

  def render(self, qpos, qvel) -> np.ndarray:
    self.mjd.qpos[:] = np.asarray(qpos)
    self.mjd.qvel[:] = np.asarray(qvel)
    self._mj.mj_forward(self.mjm, self.mjd)
    self.renderer.update_scene(self.mjd, camera=self.cam)
    return self.renderer.render()

  def add(self, qpos, qvel) -> None:
    if self.writer is None:
      import imageio.v2 as imageio

      os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
      self.writer = imageio.get_writer(self.path + ".tmp.mp4", fps=max(1, round(self.fps)), macro_block_size=1)
    self.writer.append_data(self.render(qpos, qvel))
    self.frames += 1

  def close(self, keep: bool = True) -> None:
    self.renderer.close()
    if self.writer is None:
      return
    self.writer.close()
    if keep:
      os.replace(self.path + ".tmp.mp4", self.path)
    else:
      os.remove(self.path + ".tmp.mp4")

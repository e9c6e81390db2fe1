"""scripts/render.py renders a task headless (OSMesa): a still of the map with its robot and a
short video. Needs libOSMesa (Debian: libosmesa6; .ci/run installs it)."""

import ctypes.util
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.join(os.path.dirname(__file__), "..")

if ctypes.util.find_library("OSMesa") is None:
  pytest.skip("libOSMesa is not installed (apt-get install libosmesa6)", allow_module_level=True)


def _render(*args):
  env = dict(os.environ, PYTHONPATH=ROOT, MUJOCO_GL="osmesa")
  res = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "render.py"), *args], capture_output=True,
                       text=True, env=env, timeout=600)
  assert res.returncode == 0, res.stderr[-3000:]
  return res


def test_still_shows_the_robot(tmp_path):
  import imageio.v2 as imageio

  out = tmp_path / "still.png"
  _render("--task", "car-leg-stairs", "--subtask", "1", "--still", str(out), "--width", "320", "--height", "180")
  img = imageio.imread(out)[..., :3].astype(int)
  assert img.shape == (180, 320, 3) and img.std() > 10
  orange = (img[..., 0] > 120) & (img[..., 1] < 110) & (img[..., 2] < 80)  # robot geoms are orange
  assert orange.sum() > 20


def test_video_with_expert_configuration(tmp_path):
  import imageio.v2 as imageio

  out = tmp_path / "car.mp4"
  res = _render("--task", "car-leg-stairs", "--config", "expert", "--action", "0.3", "--seconds", "0.4", "--out", str(out),
                "--width", "160", "--height", "96")
  frames = imageio.mimread(out)
  assert len(frames) >= 5 and not list(tmp_path.glob("*.tmp*"))
  assert "S =" in res.stdout


def test_render_rejects_bad_input(tmp_path):
  env = dict(os.environ, PYTHONPATH=ROOT)
  res = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "render.py"), "--task", "nope", "--still", "x.png"],
                       capture_output=True, text=True, env=env, timeout=120)
  assert res.returncode == 2 and "unknown task" in res.stderr

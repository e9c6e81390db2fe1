"""The USD recording (l2r_warp.usd, Newton's ViewerUSD): every visible geom posed as MuJoCo poses
it at each frame, the terrain written once, and the file atomic. Checked against MuJoCo's own
forward kinematics of the same states (float32 in the file: 1e-6)."""

import os

import mujoco
import numpy as np
import pytest
from pxr import Usd, UsdGeom  # usd-core: the [usd] extra, part of [test]

from l2r_warp.usd import UsdRecorder

XML = """<mujoco><option timestep="0.002"/>
<asset><mesh name="tet" vertex="0 0 0  0.2 0 0  0 0.2 0  0 0 0.2"/></asset>
<worldbody>
  <geom name="floor" type="plane" size="5 5 0.1" rgba="0.5 0.5 0.5 1"/>
  <geom name="step" type="box" pos="2 0 0.1" size="0.25 1 0.1" euler="0 0 30"/>
  <geom name="ghost" type="box" pos="0 3 0" size="0.1 0.1 0.1" rgba="1 1 1 0"/>
  <body name="b" pos="0 0 1"><freejoint/>
    <geom name="cap" type="capsule" size="0.1 0.3" rgba="1 0 0 0.5"/>
    <geom name="tip" type="mesh" mesh="tet" pos="0.5 0 0" euler="0 40 0"/>
    <geom name="ball" type="sphere" size="0.05" pos="0 0.4 0"/>
  </body>
</worldbody></mujoco>"""


def _pose(stage, label, t):
  """World position and rotation (column vectors) of a recorded geom at time code t."""
  M = np.array(UsdGeom.Xformable(stage.GetPrimAtPath(f"/root/geoms/{label}/instance_0")).ComputeLocalToWorldTransform(t))
  return M[3, :3], M[:3, :3].T  # USD's row-vector convention


def test_usd_recording_poses_every_geom_as_mujoco(tmp_path):
  m = mujoco.MjModel.from_xml_string(XML)
  d = mujoco.MjData(m)
  d.qvel[:] = [1.0, 0.0, 2.0, 3.0, -2.0, 5.0]  # thrown and spinning: every frame a new pose
  path = tmp_path / "out" / "ep.usda"
  rec = UsdRecorder(m, str(path), fps=10)
  expected = []
  for _ in range(4):
    rec.add(d.qpos.copy(), d.qvel.copy())
    mujoco.mj_kinematics(m, d)
    expected.append((d.geom_xpos.copy(), d.geom_xmat.copy()))
    for _ in range(50):  # 0.1 s between frames
      mujoco.mj_step(m, d)
  assert not path.exists()  # atomic: nothing at the path before close
  rec.close()
  assert path.exists() and os.listdir(tmp_path / "out") == ["ep.usda"]
  st = Usd.Stage.Open(str(path))
  assert st.GetTimeCodesPerSecond() == 10 and st.GetEndTimeCode() == 3
  labels = {"g0_floor": 0, "g1_step": 1, "g3_cap": 3, "g4_tip": 4, "g5_ball": 5}
  recorded = {p.GetName() for p in st.GetPrimAtPath("/root/geoms").GetChildren()}
  assert recorded == set(labels)  # the alpha-0 geom (g2_ghost) is left out
  turned = 0.0
  for k, (xpos, xmat) in enumerate(expected):
    for label, i in labels.items():
      pos, rot = _pose(st, label, k)
      np.testing.assert_allclose(pos, xpos[i], atol=1e-6, err_msg=f"{label} at frame {k}")
      np.testing.assert_allclose(rot, xmat[i].reshape(3, 3), atol=1e-6, err_msg=f"{label} at frame {k}")
    turned = max(turned, np.abs(xmat[3] - expected[0][1][3]).max())
  assert turned > 0.5  # the check above saw real rotations, not one pose repeated
  # the terrain is written once; a moving geom has a sample per frame
  trans = lambda label: st.GetPrimAtPath(f"/root/geoms/{label}/instance_0").GetAttribute("xformOp:translate")  # noqa: E731
  assert trans("g1_step").GetTimeSamples() == [0.0] and trans("g3_cap").GetTimeSamples() == [0.0, 1.0, 2.0, 3.0]
  color = UsdGeom.PrimvarsAPI(st.GetPrimAtPath("/root/geoms/g3_cap/instance_0"))
  assert tuple(color.GetPrimvar("displayColor").Get(0)[0]) == (1.0, 0.0, 0.0)
  assert color.GetPrimvar("displayOpacity").Get(0)[0] == pytest.approx(0.5)


def test_usd_recording_refuses_bad_input_and_leaves_no_file(tmp_path):
  m = mujoco.MjModel.from_xml_string(XML)
  with pytest.raises(ValueError, match=r"must end in \.usd, \.usda, \.usdc, got '.*ep\.mp4'"):
    UsdRecorder(m, str(tmp_path / "ep.mp4"))
  with pytest.raises(ValueError, match="fps must be > 0, got 0"):
    UsdRecorder(m, str(tmp_path / "ep.usd"), fps=0)
  hf = mujoco.MjModel.from_xml_string('<mujoco><asset><hfield name="h" nrow="2" ncol="2" size="1 1 0.1 0.1"/></asset>'
                                      '<worldbody><geom name="land" type="hfield" hfield="h"/></worldbody></mujoco>')
  with pytest.raises(ValueError, match="geom 'land': type mjGEOM_HFIELD is not recorded to USD"):
    UsdRecorder(hf, str(tmp_path / "ep.usd"))
  rec = UsdRecorder(m, str(tmp_path / "ep.usdc"))
  rec.add(np.r_[0, 0, 1, 1, 0, 0, 0.0], np.zeros(6))
  rec.close(keep=False)  # an interrupted rollout: no file, no temporary left behind
  assert os.listdir(tmp_path) == []


def test_render_writes_a_usd_stage_without_opengl(tmp_path):
  """scripts/render.py --out FILE.usda: one frame per control step at 25 fps (dt 0.04 s), with no
  MUJOCO_GL set; a suffix that is neither a video nor USD is refused before anything runs."""
  import subprocess
  import sys

  root = os.path.join(os.path.dirname(__file__), "..")
  env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
  env["PYTHONPATH"] = root
  cmd = [sys.executable, os.path.join(root, "scripts", "render.py"), "--task", "car-leg-stairs", "--config", "expert",
         "--action", "0.3", "--seconds", "0.4"]
  res = subprocess.run([*cmd, "--out", str(tmp_path / "car.usda")], capture_output=True, text=True, env=env, timeout=600)
  assert res.returncode == 0, res.stderr[-3000:]
  st = Usd.Stage.Open(str(tmp_path / "car.usda"))
  assert st.GetEndTimeCode() == 9 and st.GetTimeCodesPerSecond() == 25  # 10 frames
  tires = [p for p in st.GetPrimAtPath("/root/geoms").GetChildren() if p.GetName().endswith("_tire")]
  assert len(tires) == 4
  res = subprocess.run([*cmd, "--out", str(tmp_path / "car.gif")], capture_output=True, text=True, env=env, timeout=120)
  assert res.returncode == 2 and "--out: a recording is an .mp4 video or a USD stage (.usd, .usda, .usdc), got" in res.stderr
  assert sorted(os.listdir(tmp_path)) == ["car.usda"]

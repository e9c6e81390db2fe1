"""Contact flags over the physics sub-steps of a control step (Simulator.touched): a ball that
hits a ceiling and bounces off inside one control step is flagged, though the contact list of
the last sub-step no longer holds that contact; contacts with unflagged geoms are not."""

import mujoco
import pytest
import torch

from l2r_warp.sim import Simulator

XML = """
<mujoco><option timestep="0.002" gravity="0 0 -9.81"/>
<worldbody>
  <geom name="floor" type="plane" size="5 5 0.1"/>
  <geom name="ceil/0" type="box" pos="0 0 1.5" size="1 1 0.5" solref="0.004 0.1"/>
  <body name="ball" pos="0 0 0.8"><freejoint/><geom name="ball" type="sphere" size="0.1" solref="0.004 0.1"/></body>
</worldbody></mujoco>"""


def _ceiling_contacts(sim) -> list[int]:
  """Worlds with a ball-ceiling contact in MJWarp's current contact list."""
  n = int(sim.d.nacon.numpy()[0])
  geom, world = sim.d.contact.geom.numpy()[:n], sim.d.contact.worldid.numpy()[:n]
  ceil = sim.mjm.geom("ceil/0").id
  return sorted({int(w) for g, w in zip(geom, world) if ceil in g})


def test_touch_is_flagged_at_any_substep():
  # world 0: thrown up at 4 m/s from 0.1 m below the ceiling: it reaches it after ~26 ms
  # (0.1 = 4 t - g t^2 / 2) and bounces straight off; world 1: resting on the floor
  sim = Simulator(mujoco.MjSpec.from_string(XML), 2, device="cpu", decimation=25, touch_geoms=["ceil/0"])
  qpos = sim.qpos.clone()
  qpos[1, 2] = 0.1
  qvel = torch.zeros(2, 6)
  qvel[0, 2] = 4.0
  sim.reset(qpos=qpos, qvel=qvel)
  sim.step()  # 25 sub-steps of 2 ms
  assert sim.touched.tolist() == [True, False]
  # the bounce is over by the end of the control step: the last sub-step's contacts miss it
  assert sim.qvel[0, 2].item() < -1.0 and _ceiling_contacts(sim) == []
  assert int(sim.d.nacon.numpy()[0]) >= 1  # the resting ball's floor contact is listed, not flagged
  sim.step()  # falling away: cleared
  assert sim.touched.tolist() == [False, False]


def test_touch_geoms_must_exist():
  with pytest.raises(ValueError, match=r"touch_geoms \['ceil/9'\] are not geoms"):
    Simulator(mujoco.MjSpec.from_string(XML), 1, device="cpu", touch_geoms=["ceil/9"])

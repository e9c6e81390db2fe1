"""Small reference models: the 12-hinge quadruped used by `scripts/bench.py` and the quick start."""

from __future__ import annotations


def quadruped_xml(timestep: float = 0.004, integrator: str = "RK4", legs: int = 4) -> str:
  """A quadruped of capsules on a plane: per leg a hip yaw, a hip pitch and a knee (3 hinges),
  so 12 hinges and 12 torque motors (gear 30) for 4 legs. Density 1000, torso 0.6 x 0.3 m."""
  if legs < 1:
    raise ValueError(f"legs must be >= 1, got {legs}")
  import math

  leg_xml = []
  for i in range(legs):
    ang = 2 * math.pi * (i + 0.5) / legs
    cx, cy = 0.3 * math.cos(ang), 0.2 * math.sin(ang)
    dx, dy = 0.25 * math.cos(ang), 0.25 * math.sin(ang)
    leg_xml.append(f"""
      <body name="hip{i}" pos="{cx:.4f} {cy:.4f} 0">
        <joint name="yaw{i}" type="hinge" axis="0 0 1" range="-0.6 0.6"/>
        <geom type="capsule" fromto="0 0 0 {dx:.4f} {dy:.4f} 0" size="0.04"/>
        <body name="thigh{i}" pos="{dx:.4f} {dy:.4f} 0">
          <joint name="pitch{i}" type="hinge" axis="{-dy:.4f} {dx:.4f} 0" range="-1.2 1.2"/>
          <geom type="capsule" fromto="0 0 0 {dx:.4f} {dy:.4f} 0" size="0.035"/>
          <body name="shin{i}" pos="{dx:.4f} {dy:.4f} 0">
            <joint name="knee{i}" type="hinge" axis="{-dy:.4f} {dx:.4f} 0" range="-2.0 0.3"/>
            <geom name="foot{i}" type="capsule" fromto="0 0 0 0 0 -0.35" size="0.03"/>
          </body>
        </body>
      </body>""")
  acts = "".join(
    f'<motor joint="{j}{i}" gear="30" ctrlrange="-1 1"/>' for i in range(legs) for j in ("yaw", "pitch", "knee")
  )
  return f"""<mujoco model="quadruped">
  <compiler angle="radian"/>
  <option timestep="{timestep}" integrator="{integrator}"/>
  <default>
    <joint armature="0.02" damping="0.5"/>
    <geom density="1000" friction="1 0.05 0.01" contype="1" conaffinity="0"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="50 50 0.1" contype="0" conaffinity="1"/>
    <body name="torso" pos="0 0 0.45">
      <freejoint/>
      <geom type="box" size="0.3 0.15 0.05"/>{''.join(leg_xml)}
    </body>
  </worldbody>
  <actuator>{acts}</actuator>
</mujoco>"""

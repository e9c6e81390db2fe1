"""Contact flags accumulated over the physics sub-steps of a control step.

A task ends an episode when the robot touches a ceiling or a wall. Reading MJWarp's contact
list once per control step sees only the last sub-step's collision pass, so a robot that hits
a ceiling and bounces off within one control step (decimation 10: 40 ms) goes unnoticed.
`touch_kernel` runs after every sub-step (inside the captured graph) and ORs into a per-world
flag whether any listed contact involves a flagged geom; the flags are cleared at the start of
each control step.
"""

import warp as wp


@wp.kernel(enable_backward=False)
def touch_kernel(
  nacon: wp.array[int],
  contact_geom: wp.array[wp.vec2i],
  contact_world: wp.array[int],
  flagged: wp.array[int],
  touched: wp.array[int],
):
  c = wp.tid()
  if c >= nacon[0]:
    return
  g = contact_geom[c]
  hit = 0
  if g[0] >= 0:
    hit = flagged[g[0]]
  if g[1] >= 0:
    hit = hit | flagged[g[1]]
  w = contact_world[c]
  if hit != 0 and w >= 0 and w < touched.shape[0]:
    touched[w] = 1


def launch_touch(sim):
  d = sim.d
  wp.launch(
    touch_kernel,
    dim=d.contact.geom.shape[0],
    inputs=[d.nacon, d.contact.geom, d.contact.worldid, sim._touch_geom],
    outputs=[sim._touched],
  )

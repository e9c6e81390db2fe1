#!/usr/bin/env python3
"""Offscreen rendering of one world of a task with a tracking camera (headless: OSMesa or EGL).

  python scripts/render.py --task car-leg-stairs --config expert --out car.mp4
  python scripts/render.py --task fly-walk-mount --subtask 1 --policy runs/.../subtask_1/onnx --out fly.mp4
  python scripts/render.py --task wheel-leg --still docs/wheel-leg.png   # one wide picture
  python scripts/render.py --task car-leg-stairs --config expert --out car.usd   # a USD stage, no OpenGL

--config expert: the sub-task's domain-expert configuration, actions from --action (constant);
free: no locks. --policy DIR: an exported primitive (mask/angle/control ONNX files, run with
onnxruntime, no torch model needed): its configuration and its control tail drive the robot.
Needs `pip install -e .[render]` (imageio, imageio-ffmpeg) and libOSMesa (apt: libosmesa6) or EGL.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "osmesa")
if os.environ["MUJOCO_GL"] == "osmesa":
  os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--task", required=True)
  p.add_argument("--subtask", type=int, default=0)
  p.add_argument("--policy", default=None, help="directory with mask.onnx, angle.onnx, control.onnx")
  p.add_argument("--config", choices=["expert", "free"], default="expert")
  p.add_argument("--action", type=float, default=0.0, help="constant action without --policy")
  p.add_argument("--seconds", type=float, default=None, help="default: the task's horizon")
  p.add_argument("--out", default=None, help="video file (.mp4), or a USD stage (.usd, .usda, .usdc; the [usd] "
                 "extra, no OpenGL)")
  p.add_argument("--still", default=None, help="write one wide PNG of the map and robot instead of a video")
  p.add_argument("--width", type=int, default=640)
  p.add_argument("--height", type=int, default=360)
  p.add_argument("--fps", type=int, default=25)
  args = p.parse_args(argv)
  if not args.out and not args.still:
    p.error("give --out FILE.mp4 (or FILE.usd) or --still FILE.png")
  if args.out:
    from l2r_warp.viz import check_recording_path

    try:
      check_recording_path(args.out)
    except ValueError as err:
      p.error(f"--out: {err}")
  return p, args


def main(argv=None) -> int:
  parser, args = parse_args(argv)
  import numpy as np
  import torch

  from l2r_warp.env import make_env
  from l2r_warp.viz import Recorder, open_recorder, robot_span
  from l2r_warp.cli import resolve_task

  task = resolve_task(parser, args)
  if not 0 <= args.subtask < len(task.subtasks):
    parser.error(f"--subtask must be in [0, {len(task.subtasks)})")
  env = make_env(task, 1, device="cpu", subtask=args.subtask)
  sim = env.sim
  mjm = sim.mjm
  J = sim.num_locks

  sessions = None
  if args.policy:
    import onnxruntime as ort

    sessions = {k: ort.InferenceSession(os.path.join(args.policy, f"{k}.onnx")) for k in ("mask", "angle", "control")}
    o_t = env.get_observations()["task"].numpy()
    mask = (sessions["mask"].run(None, {"task": o_t})[0] > 0.5).astype(np.float32)
    angles = sessions["angle"].run(None, {"task": o_t, "mask": mask})[0]
    env.set_configuration(torch.from_numpy(mask > 0.5), torch.from_numpy(angles))
  elif args.config == "expert":
    env.set_expert_configuration(args.subtask)
  size = float(mjm.stat.extent)
  robot_size = robot_span(sim.xpos[0].numpy())
  if args.still:
    import imageio.v2 as imageio

    for _ in range(5):
      env.step(torch.full((1, env.num_actions), args.action))
    rec = Recorder(mjm, None, width=args.width, height=args.height, distance=5 * robot_size, elevation=-35.0)
    img = rec.render(sim.qpos[0].numpy(), sim.qvel[0].numpy())
    rec.close()
    os.makedirs(os.path.dirname(os.path.abspath(args.still)), exist_ok=True)
    tmp = args.still + ".tmp.png"
    imageio.imwrite(tmp, img, format="png")
    os.replace(tmp, args.still)
    print(f"wrote {args.still} ({size:.0f} m extent)")
    return 0

  seconds = args.seconds or task.horizon
  steps = int(round(seconds / env.dt))
  every = max(1, int(round(1.0 / (args.fps * env.dt))))
  rec = open_recorder(mjm, args.out, 1.0 / (env.dt * every), args.width, args.height, distance=3 * robot_size)
  ok = False
  try:
    obs = env.get_observations()
    for i in range(steps):
      if sessions is not None:
        a = sessions["control"].run(None, {k: obs[k].numpy() for k in ("state", "task", "design")})[0]
        action = torch.from_numpy(np.clip(a, -1, 1))
      else:
        action = torch.full((1, env.num_actions), args.action)
      obs, _, dones, _ = env.step(action)
      if i % every == 0:
        rec.add(sim.qpos[0].numpy(), sim.qvel[0].numpy())
    ok = True
  finally:
    rec.close(keep=ok)
  print(f"wrote {args.out}: {steps} steps, S = {env.last_episode_S.item() if dones.item() else ((sim.qpos[0, 0].item() - env.x_map_start) / env.L_map):.3f}")
  return 0


if __name__ == "__main__":
  sys.exit(main())

"""Scripted controllers for the fly-walk robot: what its two expert configurations can do without
learning, as a bar for the primitives (RESULTS.md, 2026-12-16).

- `trot`: the walker configuration (blade chains folded into legs) under PD control of its free
  joints. The hubs swing their legs fore and aft (+-A rad at f Hz, diagonal hubs in phase) and each
  leg's first segment lifts it (B rad) while it swings forward. A 0.5, B 0.6, 2 Hz walks 2 m/s.
- `flight`: the drone configuration (blades flat and locked) under a PD hover controller: the
  collective rotor command from the altitude error, the rotor differences from the pitch and roll
  errors and rates. A pitch target tilts the thrust forward; the altitude target follows the
  highest ground `look` metres ahead. With pitch 0.15 rad it crosses the 15-m mountain.

  python examples/fly_walk_scripted.py trot --seconds 10
  python examples/fly_walk_scripted.py flight --seconds 24 --pitch 0.15

Both return actions in [-1, 1] for `ReconfigEnv.step` (motor gear 300 N m). `trot_feedback` (the
trot with its phase read from the hubs' state) and `flight_policy` are controllers (env, step) of
the state alone, which a primitive's warm start can clone (the clock-timed `trot` cannot be):

  python train/primitive.py --task fly-walk-mount --subtask 0 --configuration expert \
    --init-controller examples/fly_walk_scripted.py:trot_feedback
"""

import argparse
import math
import os
import sys

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from l2r_warp.env import ReconfigEnv, make_env, quat_roll_pitch, quat_yaw
from tasks.fly_walk import HUBS, SPIN

TASK = "fly-walk-mount"


def _joint_index(env: ReconfigEnv) -> tuple[list[str], torch.Tensor, torch.Tensor]:
  """The lockable joints (= actuators, in order) with their qpos and dof addresses (the
  simulator's lock tables)."""
  dev = env.sim.torch_device
  return (env.sim.lockable, torch.as_tensor(env.sim.lock_qadr, dtype=torch.long, device=dev),
          torch.as_tensor(env.sim.lock_dadr, dtype=torch.long, device=dev))


def trot(env: ReconfigEnv, t: float, amplitude: float = 0.5, lift: float = 0.6, freq: float = 2.0,
         kp: float = 300.0, kd: float = 20.0, gear: float = 300.0) -> torch.Tensor:
  """PD torques toward the trot's joint targets at time t (s), for every world."""
  names, qadr, dadr = _joint_index(env)
  target = torch.zeros(len(names), device=env.sim.torch_device)
  for h in HUBS:
    phase = 2 * math.pi * freq * t + (0.0 if h in ("h0", "h2") else math.pi)
    target[names.index(f"{h}_hub")] = amplitude * math.sin(phase)
    # a hub turning +theta swings its +y leg backward (stance) and its -y leg forward: the leg
    # that swings forward is lifted; the +y side lifts with negative angles (tasks/fly_walk.py)
    target[names.index(f"{h}_p0")] = -lift * max(0.0, math.cos(phase))
    target[names.index(f"{h}_n0")] = lift * max(0.0, -math.cos(phase))
  q, qd = env.sim.qpos[:, qadr], env.sim.qvel[:, dadr]
  return ((kp * (target - q) - kd * qd) / gear).clamp(-1.0, 1.0)


def flight(env: ReconfigEnv, pitch: float = 0.0, clearance: float = 3.0, look: float = 15.0,
           hover: float = 0.45, kz: float = 0.05, kvz: float = 0.1, ka: float = 1.0, kw: float = 0.3,
           headroom: float = 1.0, reach: float = 3.0, roof_kvz: float = 0.4, kyaw: float = 0.3,
           kyaw_rate: float = 0.3) -> torch.Tensor:
  """Rotor commands of the PD hover controller: altitude target `clearance` above the highest
  ground within `look` m ahead, but `headroom` below the lowest ceiling within `reach` m (the
  blade tips reach 2 m fore and aft: a take-off at a tunnel's exit skims out under its roof, with
  the climb rate damped by `roof_kvz` instead of `kvz` there), pitch target `pitch` (rad, > 0
  tilts the thrust forward), roll 0, heading 0 (+x): the same command added to every rotor
  speeds up one spin direction and slows the other, which turns the frame (+0.1 for 2 s in a hover:
  -1.4 rad/s), so the heading error and yaw rate feed back through it with `kyaw`, `kyaw_rate`."""
  names = env.sim.lockable
  dev = env.sim.torch_device
  hubs = [names.index(f"{h}_hub") for h in HUBS]
  spin = torch.tensor([SPIN[h] for h in HUBS], device=dev)
  # torque about +y comes from the rear rotors (x < 0), about +x from the left ones (y > 0)
  rear = torch.tensor([1.0 if HUBS[h][0] < 0 else -1.0 for h in HUBS], device=dev)
  left = torch.tensor([1.0 if HUBS[h][1] > 0 else -1.0 for h in HUBS], device=dev)
  q, v = env.sim.qpos, env.sim.qvel
  x, z = q[:, 0], q[:, 2]
  phi, theta = quat_roll_pitch(q[:, 3:7])
  ahead = torch.stack([env.ground(x + d) for d in range(int(look) + 1)]).amax(0)
  over = env.lowest_ceiling(x, reach)
  target = torch.minimum(ahead + clearance, over - headroom)
  roofed = over - env.ground(x) < 5.0  # under a roof the climb rate is damped harder (no overshoot into it)
  collective = hover + kz * (target - z) - torch.where(roofed, roof_kvz, kvz) * v[:, 2]
  tau_y = ka * (pitch - theta) - kw * v[:, 4]
  tau_x = -ka * phi - kw * v[:, 3]
  u = (collective[:, None] + tau_y[:, None] * rear + tau_x[:, None] * left).clamp(0.0, 1.0)
  turn = kyaw * quat_yaw(q[:, 3:7]) + kyaw_rate * v[:, 5]  # > 0 turns the frame towards -yaw
  act = torch.zeros(env.num_envs, env.num_actions, device=dev)
  act[:, hubs] = (u * spin + turn[:, None]).clamp(-1.0, 1.0)
  return act


def trot_feedback(env: ReconfigEnv, step: int = 0, amplitude: float = 0.5, lift: float = 0.6, freq: float = 2.0,
                  advance: float = 1.5, kp: float = 300.0, kd: float = 20.0, gear: float = 300.0) -> torch.Tensor:
  """The trot as state feedback, so that a policy (which sees the state, not the clock) can learn
  it: the gait's phase is read from the hubs' angles and rates (theta = +-A sin(phase), theta' =
  +-A w cos(phase); the diagonal pair h1, h3 runs half a cycle behind h0, h2, so its signs flip)
  and advanced by `advance` rad to give the joint targets. At rest the phase reads 0 and the hubs
  start the trot from there. `step` is unused (the controller signature of --init-controller)."""
  names, qadr, dadr = _joint_index(env)
  q, qd = env.sim.qpos[:, qadr], env.sim.qvel[:, dadr]
  w = 2 * math.pi * freq
  hubs = [names.index(f"{h}_hub") for h in HUBS]
  pair = torch.tensor([1.0 if h in ("h0", "h2") else -1.0 for h in HUBS], device=q.device)
  phase = torch.atan2((pair * q[:, hubs]).mean(1) / amplitude, (pair * qd[:, hubs]).mean(1) / (amplitude * w)) + advance
  target = torch.zeros_like(q)
  for k, h in enumerate(HUBS):
    ph = phase if pair[k] > 0 else phase + math.pi
    target[:, hubs[k]] = amplitude * torch.sin(ph)
    target[:, names.index(f"{h}_p0")] = -lift * torch.cos(ph).clamp(min=0.0)
    target[:, names.index(f"{h}_n0")] = lift * (-torch.cos(ph)).clamp(min=0.0)
  return ((kp * (target - q) - kd * qd) / gear).clamp(-1.0, 1.0)


def flight_policy(env: ReconfigEnv, step: int) -> torch.Tensor:
  """The flight over the mountain (pitch 0.15) as a controller for --init-controller (mount)."""
  return flight(env, pitch=0.15)


def run(controller: str, seconds: float, num_envs: int = 1, device: str = "cpu", **kw) -> dict:
  """Runs a controller from its sub-task's start (trot: the tunnel, flight: before the mountain)
  in the expert configuration; returns where the worlds end and whether they crashed."""
  subtask = {"trot": 0, "flight": 1}[controller]
  env = make_env(TASK, num_envs, device=device, subtask=subtask)
  env.set_expert_configuration(subtask)
  x0 = env.sim.qpos[:, 0].clone()
  crashed = torch.zeros(num_envs, dtype=torch.bool, device=env.sim.torch_device)
  x_end, z_end = x0.clone(), env.sim.qpos[:, 2].clone()
  for k in range(int(round(seconds / env.dt))):
    act = trot(env, k * env.dt, **kw) if controller == "trot" else flight(env, **kw)
    x_prev, z_prev = env.sim.qpos[:, 0].clone(), env.sim.qpos[:, 2].clone()
    _, _, dones, extras = env.step(act)
    new = dones.bool() & ~extras["time_outs"] & ~crashed  # a crashed world restarts: keep where it was
    x_end, z_end = torch.where(new, x_prev, x_end), torch.where(new, z_prev, z_end)
    crashed |= new
    if crashed.all():
      break
  x_end = torch.where(crashed, x_end, env.sim.qpos[:, 0])
  z_end = torch.where(crashed, z_end, env.sim.qpos[:, 2])
  return {"x_start": x0.tolist(), "x": x_end.tolist(), "z": z_end.tolist(), "crashed": crashed.tolist(),
          "speed": ((x_end - x0) / seconds).tolist()}


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("controller", choices=("trot", "flight"))
  p.add_argument("--seconds", type=float, default=10.0)
  p.add_argument("--device", default="cpu")
  p.add_argument("--pitch", type=float, default=0.15, help="flight: the pitch target (rad)")
  a = p.parse_args(argv)
  if a.seconds <= 0:
    p.error(f"--seconds must be positive, got {a.seconds}")
  kw = {"pitch": a.pitch} if a.controller == "flight" else {}
  print(run(a.controller, a.seconds, device=a.device, **kw))


if __name__ == "__main__":
  main()

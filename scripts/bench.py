#!/usr/bin/env python3
"""Throughput of the raw MJWarp step against `l2r_warp.Simulator.step` for the same model.

Prints one JSON line per figure:
  raw_mjwarp_step   mujoco_warp.step of the plain model, captured and replayed as the Simulator's
                    step is (a CUDA graph on GPU, Warp's C++-replayed capture on the CPU)
  simulator_step    Simulator.step with the fluid kernel (air, or air and a pool with --water)
                    and the lock kernels on (half the worlds lock four joints), decimation 1
with physics steps per second over all worlds and, for the simulator, its ratio to the raw
step measured in the same run. --eager launches every kernel from Python instead (both figures):
on the CPU that is what the capture saves (MJWarp's step is ~4,000 launches a control step).

  python scripts/bench.py --num-envs 4096 16384 --steps 300
  python scripts/bench.py --task car-leg-narrow --num-envs 4096             # task_env_step: ReconfigEnv.step
  python scripts/bench.py --task fly-walk-mount --scheduler --num-envs 4096 # scheduler_step: the hierarchy's loop
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from l2r_warp.cli import check_device, positive  # noqa: E402  (l2r_warp from the repository root, as above)


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--num-envs", type=positive, nargs="+", default=[4096])
  p.add_argument("--steps", type=positive, default=200, help="timed control steps per figure")
  p.add_argument("--warmup", type=positive, default=3)
  p.add_argument("--device", default=None, help="default: cuda:0 when available, else cpu")
  p.add_argument("--integrator", default="RK4", choices=["Euler", "RK4", "implicitfast"])
  p.add_argument("--timestep", type=float, default=0.004)
  p.add_argument("--water", action="store_true", help="add a pool the robot stands in")
  p.add_argument("--only", choices=["raw", "sim"], default=None)
  p.add_argument("--eager", action="store_true", help="no capture: launch every kernel from Python (raw and simulator)")
  p.add_argument("--task", default=None, help="benchmark a task: raw MJWarp step of its model vs ReconfigEnv.step "
                 "with random actions (also counts crashes and non-finite resets)")
  p.add_argument("--env-steps", type=positive, default=None, help="with --task: total env steps (all worlds) to run")
  p.add_argument("--subtask", type=int, default=None,
                 help="with --task: every world starts at this sub-task's start, locked in its expert configuration "
                 "(each reset places it there: the configured start); default: the map's start, no lock active")
  p.add_argument("--scheduler", action="store_true",
                 help="with --task: SchedulerEnv.step (the hierarchy's macro step) over one untrained primitive per "
                 "sub-task (Tab. 5 control tails, the expert configurations) with a random choice at every decision, "
                 "so worlds switch and run transitions; its physics steps/s against the raw step")
  p.add_argument("--njmax", type=positive, default=128, help="constraint rows per world (both figures)")
  p.add_argument("--nconmax", type=positive, default=None, help="contacts per world (both figures)")
  args = p.parse_args(argv)
  check_device(p, args.device)
  return args


def _sync(device: str):
  import torch
  import warp as wp

  if device.startswith("cuda"):
    wp.synchronize_device(device)
    torch.cuda.synchronize(device)


def bench_raw(xml: str, n: int, args, device: str) -> float:
  import mujoco
  import mujoco_warp as mjw
  import numpy as np
  import warp as wp

  mjm = mujoco.MjModel.from_xml_string(xml)
  mjd = mujoco.MjData(mjm)
  mujoco.mj_forward(mjm, mjd)
  with wp.ScopedDevice(device):
    m = mjw.put_model(mjm)
    d = mjw.put_data(mjm, mjd, nworld=n, nconmax=args.nconmax, njmax=args.njmax)
    rng = np.random.default_rng(0)
    d.ctrl.assign(rng.uniform(-1, 1, (n, mjm.nu)).astype(np.float32))
    if args.eager:
      run = lambda: mjw.step(m, d)  # noqa: E731
    else:
      mjw.step(m, d)
      with wp.ScopedCapture() as cap:
        mjw.step(m, d)
      run = lambda: wp.capture_launch(cap.graph)  # noqa: E731
    for _ in range(args.warmup):
      run()
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(args.steps):
      run()
    _sync(device)
    rate = n * args.steps / (time.perf_counter() - t0)
    overflow = int(np.bitwise_or.reduce(d.overflow.numpy()))
    if overflow & 0xFF:  # buffer overflows (not solver iteration limits)
      raise RuntimeError(f"raw MJWarp step overflowed (flags {overflow:#x}): raise --njmax / --nconmax")
    return rate


def bench_sim(xml: str, n: int, args, device: str) -> tuple[float, dict]:
  import torch

  from l2r_warp import Media, Simulator, WaterVolume

  media = Media(water=[WaterVolume(lo=(-50, -50, -1), hi=(50, 50, 0.2))] if args.water else [])
  sim = Simulator(xml, n, device=device, media=media, check_overflow_every=0, njmax=args.njmax, nconmax=args.nconmax,
                  graph=not args.eager)
  gen = torch.Generator(device="cpu").manual_seed(0)
  J = sim.num_locks
  mask = torch.zeros(n, J, dtype=torch.bool)
  mask[: n // 2, :4] = True  # half the worlds lock the yaw and pitch of two legs
  sim.set_configuration(mask, torch.zeros(n, J))
  sim.action[:] = (torch.rand(n, sim.nu, generator=gen) * 2 - 1).to(sim.action)
  for _ in range(args.warmup):
    sim.step()
  _sync(device)
  t0 = time.perf_counter()
  for _ in range(args.steps):
    sim.step()
  _sync(device)
  rate = n * args.steps * sim.decimation / (time.perf_counter() - t0)
  sim.check_overflow()
  finite = bool(torch.isfinite(sim.qpos).all())
  return rate, {"locks": J, "fluid_geoms": sim.fluid_geoms.ngeom_fluid, "finite": finite}


def bench_raw_of(env, args, device: str) -> float:
  """bench_raw of the env's own compiled model at its worlds and njmax (--nconmax as given)."""
  sim = env.sim
  cfg = argparse.Namespace(**{**vars(args), "njmax": sim.njmax, "nconmax": args.nconmax})
  return bench_raw(sim.spec.to_xml(), env.num_envs, cfg, device)


def bench_task(args, device: str, card: str):
  """Raw MJWarp step of the task's compiled model (locks declared, none active) against the
  env's step with random actions in [-1, 1], in physics steps/s; non-finite and crash counts."""
  import torch

  from l2r_warp.env import make_env
  from tasks import get_task

  task = get_task(args.task)
  k = args.subtask
  if k is not None and not 0 <= k < len(task.subtasks):
    raise SystemExit(f"bench.py: --subtask {k} is not a sub-task of {task.id} (0 to {len(task.subtasks) - 1}: "
                     + ", ".join(s.name for s in task.subtasks) + ")")
  for n in args.num_envs:
    env = make_env(task, n, device=device, subtask=k)
    if k is not None:
      env.set_expert_configuration(k)
    sim = env.sim
    sim._use_graph = not args.eager  # before its first step: the capture happens there
    raw = bench_raw_of(env, args, device)
    steps = max(1, (args.env_steps or args.steps * n) // n)
    gen = torch.Generator(device=sim.torch_device).manual_seed(0)
    for _ in range(args.warmup):
      env.step(torch.rand(n, env.num_actions, generator=gen, device=sim.torch_device) * 2 - 1)
    crashes = torch.zeros((), device=sim.torch_device)
    nonfinite0 = env.nonfinite_resets.clone()
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
      _, _, _, extras = env.step(torch.rand(n, env.num_actions, generator=gen, device=sim.torch_device) * 2 - 1)
      crashes += extras["log"]["/crashes"]
    _sync(device)
    dt = time.perf_counter() - t0
    rate = n * steps * sim.decimation / dt
    sim.check_overflow()
    finite = bool(torch.isfinite(sim.qpos).all())
    # the env's own Simulator.step alone (locks, fluid, touch flags; no observation, reward or
    # reset): splits the env's cost over raw into our kernels and the env's torch work
    sim_steps = min(steps, 50)  # a throughput figure: the 1 M-step robustness run is the env's above
    t0 = time.perf_counter()
    for _ in range(sim_steps):
      sim.step(torch.rand(n, env.num_actions, generator=gen, device=sim.torch_device) * 2 - 1)
    _sync(device)
    sim_rate = n * sim_steps * sim.decimation / (time.perf_counter() - t0)
    print(json.dumps({
      "figure": "task_env_step", "task": task.id, "subtask": k, "num_envs": n, "env_steps": n * steps,
      "env_steps_per_s": round(n * steps / dt), "physics_steps_per_s": round(rate),
      "raw_mjwarp_physics_steps_per_s": round(raw), "ratio_vs_raw": round(rate / raw, 3),
      "sim_step_physics_steps_per_s": round(sim_rate), "sim_ratio_vs_raw": round(sim_rate / raw, 3),
      "crashes": int(crashes.item()), "nonfinite_resets": int((env.nonfinite_resets - nonfinite0).item()),
      "finite": finite, "integrator": task.sim.integrator,
      "timestep": task.sim.timestep, "decimation": task.sim.decimation, "device": card, "captured": not args.eager,
    }), flush=True)


def bench_scheduler(args, device: str, card: str):
  """SchedulerEnv.step of the task's map (no curriculum) over K untrained primitives of the size
  the pipeline trains (its ControlActor config), each in its sub-task's expert configuration,
  choosing a configuration uniformly at random at every decision: the scheduler's whole control
  loop (every primitive's forward pass, the transitions, the restarts) against the raw step."""
  import torch

  from l2r_warp.env import make_env
  from l2r_warp.primitive import ControlActor
  from l2r_warp.runner import primitive_train_cfg
  from l2r_warp.scheduler import Primitive, SchedulerEnv
  from tasks import get_task

  task = get_task(args.task)
  cfg = primitive_train_cfg(task)
  a_cfg = {k: v for k, v in cfg["actor"].items() if k != "class_name"}
  for n in args.num_envs:
    env = make_env(task, n, device=device)
    sim = env.sim
    sim._use_graph = not args.eager  # before its first step: the capture happens there
    raw = bench_raw_of(env, args, device)
    obs = env.get_observations()
    prims = []
    for k, st in enumerate(task.subtasks):
      torch.manual_seed(k)
      actor = ControlActor(obs, cfg["obs_groups"], "actor", env.num_actions, act_joint=sim.act_lock.tolist(),
                           num_locks=sim.num_locks, **a_cfg).to(sim.torch_device)
      mask, angles = env.configuration_tensors(st.expert)
      prims.append(Primitive(actor, mask.float(), angles, k, f"untrained {st.name}"))
    senv = SchedulerEnv(env, prims)
    K, M = senv.K, senv.interval
    gen = torch.Generator(device=sim.torch_device).manual_seed(0)
    choose = lambda: torch.randint(0, K, (n, 1), generator=gen, device=sim.torch_device).float()  # noqa: E731
    for _ in range(args.warmup):
      senv.step(choose())
    decisions = max(1, (args.env_steps or args.steps * n) // (n * M))
    switches = torch.zeros((), device=sim.torch_device)
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(decisions):
      senv.step(choose())
      switches += senv.last_switched.sum()
    _sync(device)
    dt = time.perf_counter() - t0
    steps = decisions * M
    rate = n * steps * sim.decimation / dt
    print(json.dumps({
      "figure": "scheduler_step", "task": task.id, "num_envs": n, "primitives": K, "interval": M,
      "decisions": decisions, "env_steps": n * steps, "env_steps_per_s": round(n * steps / dt),
      "physics_steps_per_s": round(rate), "raw_mjwarp_physics_steps_per_s": round(raw),
      "ratio_vs_raw": round(rate / raw, 3), "switches_per_decision": round(float(switches) / (n * decisions), 3),
      "control_hidden": a_cfg["hidden_dims"], "finite": bool(torch.isfinite(sim.qpos).all()),
      "device": card, "captured": not args.eager,
    }), flush=True)


def main(argv=None):
  args = parse_args(argv)
  from l2r_warp.models import quadruped_xml
  from l2r_warp.sim import _init_warp, default_device

  _init_warp()
  device = args.device or default_device()
  import torch

  card = torch.cuda.get_device_name(torch.device(device)) if device.startswith("cuda") else "cpu"
  if args.subtask is not None and not args.task:
    raise SystemExit("bench.py: --subtask needs --task")
  if args.scheduler and (not args.task or args.subtask is not None):
    raise SystemExit("bench.py: --scheduler needs --task and runs the task's whole map (no --subtask)")
  if args.scheduler:
    return bench_scheduler(args, device, card)
  if args.task:
    return bench_task(args, device, card)
  xml = quadruped_xml(timestep=args.timestep, integrator=args.integrator)
  base = {"model": "quadruped-12-hinge", "integrator": args.integrator, "timestep": args.timestep, "device": card,
          "captured": not args.eager}
  for n in args.num_envs:
    raw = None
    if args.only in (None, "raw"):
      raw = bench_raw(xml, n, args, device)
      print(json.dumps({"figure": "raw_mjwarp_step", "num_envs": n, "physics_steps_per_s": round(raw), **base}), flush=True)
    if args.only in (None, "sim"):
      rate, extra = bench_sim(xml, n, args, device)
      row = {"figure": "simulator_step", "num_envs": n, "physics_steps_per_s": round(rate), **base, **extra,
             "water": args.water}
      if raw:
        row["ratio_vs_raw"] = round(rate / raw, 3)
      print(json.dumps(row), flush=True)


if __name__ == "__main__":
  main()

"""A small reference runner for an exported hierarchy (`export.export_hierarchy`): it drives
a ReconfigEnv from the ONNX files and hierarchy.json alone (onnxruntime; no torch model).

  python -m l2r_warp.onnx_runner RUN/hierarchy [--task T] [--num-envs 4] [--seconds S] [--seed 0] [--json OUT]

runs it from the map's start over the task's horizon (`scripts/export_onnx.py --run RUN --hierarchy`
writes RUN/hierarchy) and prints S per world as `scripts/evaluate.py --mode hierarchy` does: each
world's first episode, from the same seeded starts as that evaluation's seed group.

Every `interval` control steps: the scheduler picks configuration k from the global
observation; a new k starts the PD transition to configuration k's locks (and the scheduler
loop pays no other cost); then control_<k>.onnx maps (state, task, design) to the action, which
the simulator reads with configuration k's servos (hierarchy.json; l2r_warp.task.Servo).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

import numpy as np


class OnnxHierarchy:
  def __init__(self, directory: str):
    import onnxruntime as ort

    with open(os.path.join(directory, "hierarchy.json")) as f:
      self.meta = json.load(f)
    self.K, self.interval = self.meta["K"], self.meta["interval"]
    self.scheduler = ort.InferenceSession(os.path.join(directory, "scheduler.onnx"))
    self.controls = [ort.InferenceSession(os.path.join(directory, f"control_{k}.onnx")) for k in range(self.K)]
    self.masks = np.array([c["mask"] for c in self.meta["configurations"]], dtype=bool)
    self.angles = np.array([c["angles"] for c in self.meta["configurations"]], dtype=np.float32)
    # what each control tail's actions mean per actuator (kp, kd, scale); older files: motors
    self.servos = np.array([c.get("servo", [[0.0, 0.0, 1.0]] * len(self.meta["actuators"]))
                            for c in self.meta["configurations"]], dtype=np.float32)

  def global_obs(self, obs: dict, x: np.ndarray, current: np.ndarray, transition: np.ndarray) -> np.ndarray:
    progress = ((x - self.meta["x_map_start"]) / self.meta["L_map"])[:, None]
    onehot = np.eye(self.K, dtype=np.float32)[current]
    return np.concatenate([progress, obs["task"], obs["state"], onehot, transition[:, None]], axis=1).astype(np.float32)

  def choose(self, gobs: np.ndarray) -> np.ndarray:
    return self.scheduler.run(None, {"obs": gobs})[0].reshape(-1).astype(np.int64)

  def control(self, k: np.ndarray, obs: dict) -> np.ndarray:
    feeds = {n: obs[n].astype(np.float32) for n in ("state", "task", "design")}
    acts = np.stack([c.run(None, feeds)[0] for c in self.controls])  # [K, N, nu]
    return acts[k, np.arange(len(k))]

  def rollout(self, env, steps: int, record=None):
    """Drive `env` (a ReconfigEnv started at the map's start) for `steps` control steps.
    Returns the chosen configuration per decision and the final qpos."""
    import torch

    from l2r_warp.env import require_joint_angles, require_lateral

    require_joint_angles(env, self.meta.get("joint_angles", "raw"), "the hierarchy")  # older hierarchy.json: raw
    require_lateral(env, self.meta.get("lateral", False), "the hierarchy")
    n = env.num_envs
    init = int(self.meta["initial"])
    current = np.full(n, init, dtype=np.int64)
    env.set_configuration(torch.from_numpy(self.masks[current]), torch.from_numpy(self.angles[current]))
    env.sim.set_servo(torch.from_numpy(self.servos[current]))
    # a world that ends restarts in the initial configuration, as under SchedulerEnv: the env
    # stands it there before the observation step() returns
    restart = env.restart_configuration
    env.set_restart_configuration(torch.from_numpy(self.masks[init]), torch.from_numpy(self.angles[init]),
                                  torch.from_numpy(self.servos[init]))
    try:
      return self._rollout(env, steps, record, current)
    finally:
      env.restart_configuration = restart

  def _rollout(self, env, steps: int, record, current: np.ndarray):
    import torch

    obs = {k: v.cpu().numpy() for k, v in env.get_observations().items()}
    choices = []
    n = env.num_envs
    finished, S, switches = np.zeros(n, dtype=bool), np.zeros(n), np.zeros(n, dtype=np.int64)
    for t in range(steps):
      if t % self.interval == 0:
        x = env.sim.qpos[:, 0].cpu().numpy()
        trans = env.sim.transition_active.cpu().numpy().astype(np.float32)
        choice = np.clip(self.choose(self.global_obs(obs, x, current, trans)), 0, self.K - 1)
        switch = choice != current
        switches += switch & ~finished
        current = np.where(switch, choice, current)
        env.start_transition(torch.from_numpy(self.masks[current]), torch.from_numpy(self.angles[current]),
                             validate=False, env_mask=torch.from_numpy(switch).to(env.sim.torch_device))
        env.sim.set_servo(torch.from_numpy(self.servos[current]), env_mask=torch.from_numpy(switch))
        choices.append(current.copy())
      act = self.control(current, obs)
      o, _, dones, _ = env.step(torch.from_numpy(np.clip(act, -1, 1)).to(env.sim.torch_device))
      obs = {k: v.cpu().numpy() for k, v in o.items()}
      if record is not None:
        record.append(env.sim.qpos.cpu().numpy().copy())
      done = dones.cpu().numpy().astype(bool)
      S = np.where(done & ~finished, env.last_episode_S.cpu().numpy(), S)
      finished |= done
      current = np.where(done, self.meta["initial"], current)
    qpos = env.sim.qpos.cpu().numpy()
    # each world's first episode, as evaluate.py reports it: its S where it ended, else where it is
    self.episode_S = np.where(finished, S, (qpos[:, 0] - env.x_map_start) / env.L_map)
    self.episode_switches = switches
    return np.array(choices), qpos


def main(argv=None) -> int:
  from l2r_warp.cli import positive, positive_float, resolve_task

  p = argparse.ArgumentParser(prog="python -m l2r_warp.onnx_runner", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("directory", help="an exported hierarchy: hierarchy.json, scheduler.onnx, control_<k>.onnx")
  p.add_argument("--task", default=None, help="default: the task its hierarchy.json names")
  p.add_argument("--num-envs", type=positive, default=4, help="worlds, one episode each")
  p.add_argument("--seconds", type=positive_float, default=None, help="default: the task's horizon")
  p.add_argument("--seed", type=int, default=0, help="the starts: evaluate.py's seed group of the same seed")
  p.add_argument("--device", default=None, help="default: cuda:0 when available, else cpu")
  p.add_argument("--json", default=None, help="also write the results here")
  args = p.parse_args(argv)
  meta_path = os.path.join(args.directory, "hierarchy.json")
  if not os.path.isfile(meta_path):
    p.error(f"{args.directory!r} has no hierarchy.json: export one with scripts/export_onnx.py --run RUN --hierarchy")
  with open(meta_path) as f:
    meta = json.load(f)
  args.task = args.task or meta["task"]
  task = resolve_task(p, args)
  from l2r_warp.env import make_env
  from l2r_warp.task import with_joint_angles

  h = OnnxHierarchy(args.directory)
  # the state layout its primitives were trained in (older hierarchy.json: raw), as evaluate.py builds it
  env = make_env(with_joint_angles(task, meta.get("joint_angles", "raw")), args.num_envs, device=args.device,
                 seed=args.seed)
  sizes = {k: int(v.shape[-1]) for k, v in env.get_observations().items() if k in meta["control_inputs"]}
  if sizes != meta["control_inputs"]:
    p.error(f"{args.directory} was exported for task {meta['task']!r}, whose control inputs {meta['control_inputs']} "
            f"differ from task {task.id!r}'s {sizes}")
  env.reset_seeded([args.seed], args.num_envs)
  steps = task.max_episode_length if args.seconds is None else max(1, min(task.max_episode_length,
                                                                          int(round(args.seconds / env.dt))))
  try:
    choices, _ = h.rollout(env, steps)
  except ValueError as err:  # the env's state layout is not the hierarchy's
    p.error(str(err))
  S = [round(float(v), 4) for v in h.episode_S]
  results = {"task": task.id, "hierarchy": args.directory, "seed": args.seed, "horizon_s": steps * env.dt,
             "S": S, "median_S": statistics.median(S), "mean_S": statistics.mean(S),
             "switches": h.episode_switches.tolist(), "choices": choices.T.tolist()}
  print(f"[onnx_runner] {task.id}: median S {results['median_S']:.4f} over {len(S)} worlds, "
        f"{float(np.mean(h.episode_switches)):.2f} switches a world ({results['horizon_s']:.1f} s)")
  if args.json:
    from l2r_warp.evaluation import write_json

    write_json(results, args.json)
  return 0


if __name__ == "__main__":
  sys.exit(main())

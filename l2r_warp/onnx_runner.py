"""A small reference runner for an exported hierarchy (`export.export_hierarchy`): it drives
a ReconfigEnv from the ONNX files and hierarchy.json alone (onnxruntime; no torch model).

Every `interval` control steps: the scheduler picks configuration k from the global
observation; a new k starts the PD transition to configuration k's locks (and the scheduler
loop pays no other cost); then control_<k>.onnx maps (state, task, design) to the action, which
the simulator reads with configuration k's servos (hierarchy.json; l2r_warp.task.Servo).
"""

from __future__ import annotations

import json
import os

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
    for t in range(steps):
      if t % self.interval == 0:
        x = env.sim.qpos[:, 0].cpu().numpy()
        trans = env.sim.transition_active.cpu().numpy().astype(np.float32)
        choice = np.clip(self.choose(self.global_obs(obs, x, current, trans)), 0, self.K - 1)
        switch = choice != current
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
      current = np.where(dones.cpu().numpy().astype(bool), self.meta["initial"], current)
    return np.array(choices), env.sim.qpos.cpu().numpy()

"""The paper's seven tasks as rsl-rl environments: shapes, rewards, resets, configurations,
and physical sanity of the domain experts' configurations."""

import dataclasses
import json
import math
import os
import subprocess
import sys

import mujoco
import pytest
import torch

from l2r_warp import make_env
from l2r_warp.env import ReconfigEnv, quat_yaw
from l2r_warp.task import without_start_spreads
from tasks import get_task, list_tasks
from tests.conftest import car_before_first_riser, climber_before_first_riser

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ALL = ["fly-walk-mount", "fly-walk-pit", "car-leg-stairs", "car-leg-narrow", "wheel-leg", "wheel-fly-mount",
       "wheel-fly-swim"]
ROLL_LOCKED = os.path.join(ROOT, "examples", "car_leg_stairs_roll_locked.py")  # a task file of one's own
LEGGED = os.path.join(ROOT, "examples", "car_leg_stairs_legged_walker.py")


def test_registry():
  assert list_tasks() == ALL
  with pytest.raises(ValueError, match="unknown task 'nope'"):
    get_task("nope")
  with pytest.raises(ValueError, match="subtask must be in"):
    make_env("car-leg-stairs", 1, device="cpu", subtask=5)
  with pytest.raises(ValueError, match="num_envs"):
    make_env("car-leg-stairs", 0, device="cpu")


def test_the_task_registry_loads_without_the_simulator():
  """`import tasks` and a task's spec pull in neither MJWarp, Warp nor torch (l2r_warp's names
  are imported on first use): the command lines check their arguments and PRIM_COPY in well
  under a second instead of ~6 s, and a task file is read without a simulator."""
  code = ("import sys; from tasks import get_task; from l2r_warp.cli import parse_copies; "
          "t = get_task('fly-walk-mount'); print(parse_copies(['2=0'], len(t.subtasks), t.id)); "
          "print(sorted(m for m in ('mujoco_warp', 'warp', 'torch') if m in sys.modules))")
  res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHONPATH=os.path.join(os.path.dirname(__file__), "..")))
  assert res.returncode == 0 and res.stdout.split("\n")[:2] == ["{2: 0}", "[]"], res.stdout + res.stderr
  import l2r_warp

  assert l2r_warp.Simulator.__module__ == "l2r_warp.sim" and "Simulator" in l2r_warp.__all__
  with pytest.raises(AttributeError, match="has no attribute 'nope'"):
    l2r_warp.nope


def test_a_task_file_of_ones_own(tmp_path):
  """--task PATH.py[:NAME] takes a TaskSpec declared in a file outside the registry; it is known
  by its id afterwards (list_tasks() stays the seven). The example also locks the stairs walker's
  hip roll (at -30 deg, legs down) and changes nothing else: a primitive trained on it (CLI, 2
  worlds, 1 iteration) exports a configuration with the rolls, steering and wheels locked."""
  t = get_task(ROLL_LOCKED)
  assert t.id == "car-leg-stairs-roll-locked" and get_task(t.id) is t and get_task(ROLL_LOCKED + ":TASK") is t
  assert list_tasks() == ALL
  # the registered stair climber locks only the steering; the legged walker (the other example)
  # the wheels too, and this one the hip rolls on top of that
  legs = ("fl", "fr", "rl", "rr")
  assert get_task("car-leg-stairs").subtasks[1].expert.locks == {f"{leg}_steer": 0.0 for leg in legs}
  legged = get_task(LEGGED)
  assert legged.id == "car-leg-stairs-legged-walker" and list_tasks() == ALL
  assert legged.subtasks[1].expert.locks == {f"{leg}_{j}": 0.0 for leg in legs for j in ("steer", "wheel")}
  assert legged.subtasks[0] == t.subtasks[0] and legged.map == t.map and legged.subtasks[1].curriculum == t.subtasks[1].curriculum
  base, mine = legged.subtasks[1].expert.locks, t.subtasks[1].expert.locks
  rolls = {f"{leg}_roll": math.radians(-30 if leg.endswith("l") else 30) for leg in legs}
  assert set(mine) - set(base) == set(rolls) and all(mine[k] == pytest.approx(a) for k, a in rolls.items())
  assert all(mine[k] == base[k] for k in base) and t.subtasks[0] == get_task("car-leg-stairs").subtasks[0]
  (tmp_path / "two.py").write_text("from tasks.car_leg import NARROW, STAIRS\n")
  assert get_task(f"{tmp_path / 'two.py'}:STAIRS") is get_task("car-leg-stairs")  # a registered task by file
  (tmp_path / "clash.py").write_text("import dataclasses\nfrom tasks.car_leg import STAIRS\n"
                                     "TASK = dataclasses.replace(STAIRS, horizon=5.0)\n")
  (tmp_path / "typo.py").write_text("from tasks.car_leg import STAIRS\nTASK = 'car-leg-stairs'\n")
  for ref, msg in [(str(tmp_path / "two.py"), "not exactly one TaskSpec; its TaskSpecs are \\['NARROW', 'STAIRS'\\]"),
                   (str(tmp_path / "typo.py"), "TASK is of type str, not a TaskSpec"),  # not STAIRS, its only one
                   (f"{tmp_path / 'two.py'}:WALKER", "no TaskSpec named 'WALKER'"),
                   (str(tmp_path / "clash.py"), "'car-leg-stairs' is already the id of another task"),
                   (str(tmp_path / "missing.py"), "does not exist")]:
    with pytest.raises(ValueError, match=msg):
      get_task(ref)
  res = subprocess.run([sys.executable, os.path.join(ROOT, "train", "primitive.py"), "--task", ROLL_LOCKED, "--subtask", "1",
                        "--configuration", "expert", "--num-envs", "2", "--max-iterations", "1", "--num-steps-per-env",
                        "2", "--small", "--device", "cpu", "--log-dir", str(tmp_path), "--run-name", "w"],
                       capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=ROOT), timeout=600)
  assert res.returncode == 0, res.stderr[-2000:]
  meta = json.loads((tmp_path / t.id / "w" / "subtask_1" / "onnx" / "primitive.json").read_text())
  locked = {j for j, m in zip(meta["lockable_joints"], meta["deterministic_configuration"]["mask"]) if m}
  assert locked == set(mine) == {f"{leg}_{j}" for leg in ("fl", "fr", "rl", "rr") for j in ("roll", "steer", "wheel")}


@pytest.mark.parametrize("task_id", ALL)
def test_env_contract(task_id):
  """Observation groups and shapes, finite rewards, time-out and crash resets, and that a
  configuration changes the dynamics (same actions, world 0 all locked, world 1 free)."""
  task = get_task(task_id)
  env = make_env(task_id, 2, device="cpu", seed=1)
  sim = env.sim
  J, K = sim.num_locks, task.obs.count
  obs = env.get_observations()
  assert set(obs.keys()) == {"task", "design", "state"}
  assert obs["task"].shape == (2, (3 + task.obs.lateral) * K)  # and the free half-width, where lateral
  assert obs["design"].shape == (2, 2 * J)
  assert env.obs_joint_angles == task.obs.joint_angles  # the task's (default raw: every hinge angle as it is)
  n_unl = sum(1 for j in range(1, sim.mjm.njnt) if not sim.mjm.jnt_limited[j])  # hinges without limits
  n_angles = (sim.mjm.nq - 7) + {"raw": 0, "sincos": n_unl, "omit": -n_unl}[env.obs_joint_angles]
  assert env.obs_lateral == task.obs.lateral  # y last where the map has lateral structure (narrow, wheel-leg)
  assert obs["state"].shape == (2, 1 + 4 + 3 + 3 + n_angles + (sim.mjm.nv - 6) + task.obs.lateral)
  assert env.num_actions == sim.nu and env.max_episode_length == round(task.horizon / env.dt)
  assert J == len(task.robot.lockable)

  mask = torch.tensor([[True] * J, [False] * J])
  env.set_configuration(mask, torch.zeros(2, J))
  assert torch.equal(env.get_observations()["design"][:, :J], mask.float())
  gen = torch.Generator().manual_seed(0)
  for _ in range(3):
    a = (torch.rand(1, env.num_actions, generator=gen) * 2 - 1).expand(2, -1)
    obs, rew, dones, extras = env.step(a)
    assert torch.isfinite(rew).all() and all(torch.isfinite(v).all() for v in obs.values())
    assert {"time_outs", "log"} <= set(extras) and "/S" in extras["log"]
  hinge_q = sim.qpos[:, 7:]
  assert (hinge_q[0] - hinge_q[1]).abs().max().item() > 1e-3  # locked vs free differ

  # time-out: the horizon is reported as a time-out and the world restarts
  env.episode_length_buf[0] = env.max_episode_length - 1
  _, _, dones, extras = env.step(torch.zeros(2, env.num_actions))
  assert dones[0].item() == 1 and extras["time_outs"][0].item()
  assert env.episode_length_buf[0].item() == 0
  # crash: a base below min_height ends the episode, is not a time-out, gets the penalty. The
  # bound is raised above the robots (rather than the robot pushed into the ground, whose
  # contact impulse would make the locomotion term arbitrary); both worlds are at rest.
  env.task = dataclasses.replace(task, termination=dataclasses.replace(task.termination, min_height=5.0))
  _, rew, dones, extras = env.step(torch.zeros(2, env.num_actions))
  env.task = task
  assert dones.tolist() == [1, 1] and not extras["time_outs"].any()
  assert (rew < -task.reward.crash_penalty / 2).all(), rew
  assert (rew > -task.reward.crash_penalty * 1.5).all(), rew  # the penalty once, not more
  assert sim.qpos[1, 0].item() == pytest.approx(env.start_x[1].item(), abs=1e-4)  # back at its start


def test_the_lateral_position_is_observed_where_the_map_has_lateral_structure():
  """ObsParams.lateral: car-leg-narrow's state ends with the base's y (its lane is |y| < 0.6, which
  the terrain profile, a function of x, cannot show), clipped to +-obs.clip; a world left of the
  lane and one right of it, otherwise alike, differ in that entry alone. The stairs, whose map has
  no lateral structure, observe no y."""
  narrow, stairs = get_task("car-leg-narrow"), get_task("car-leg-stairs")
  assert narrow.obs.lateral and get_task("wheel-leg").obs.lateral and not stairs.obs.lateral
  env = make_env(narrow, 3, device="cpu")
  q = env.sim.qpos[:1].clone().expand(3, -1).clone()  # world 0's start (yaw and all) in every world
  q[:, 1] = torch.tensor([0.45, -0.45, 25.0])
  env.sim.reset(qpos=q, qvel=torch.zeros(3, env.sim.mjm.nv), validate=False)
  state = env.get_observations()["state"]
  assert state[:, -1].tolist() == pytest.approx([0.45, -0.45, narrow.obs.clip])
  assert torch.equal(state[0, :-1], state[1, :-1])  # only y tells the two sides apart
  flat = make_env(stairs, 2, device="cpu")
  assert not flat.obs_lateral
  q = flat.sim.qpos[:1].clone().expand(2, -1).clone()
  q[1, 1] += 0.45
  flat.sim.reset(qpos=q, qvel=torch.zeros(2, flat.sim.mjm.nv), validate=False)
  state = flat.get_observations()["state"]
  assert torch.equal(state[0], state[1])  # no y in the stairs' state


def test_hinges_without_limits_are_observed_by_their_angle_mod_2pi():
  """ObsParams.joint_angles "sincos": a wheel's angle q enters the state as
  (sin q, cos q) in its place among the hinge angles, so q + 2 pi k reads as q, and q + pi does
  not; a hinge with limits, and every hinge under "raw" (the default), is q as is. Under "omit"
  the wheels are left out, the hinges with limits keep their order, and no turn shows."""
  from l2r_warp.task import ObsParams, with_joint_angles

  task = get_task("car-leg-narrow")
  env, raw = make_env(with_joint_angles(task, "sincos"), 2, device="cpu"), make_env(with_joint_angles(task, "raw"), 2, device="cpu")
  omit = make_env(with_joint_angles(task, "omit"), 2, device="cpu")
  mjm = env.sim.mjm
  wheels = [int(mjm.jnt_qposadr[j]) for j in range(1, mjm.njnt) if not mjm.jnt_limited[j]]
  assert len(wheels) == 4 and env.obs_joint_angles == "sincos" and raw.obs_joint_angles == "raw"
  gen = torch.Generator().manual_seed(0)
  q = env.sim.qpos.clone()
  q[:, 7:] += ((torch.rand(mjm.nq - 7, generator=gen) - 0.5) * 0.4)[None]  # both worlds alike
  turns = torch.tensor([1.0, -3.0, 2.0, 5.0]) * 2 * math.pi
  q[1, wheels] += turns  # world 1: each wheel some whole turns on
  qvel = torch.zeros(2, mjm.nv)
  for e in (env, raw, omit):
    e.sim.reset(qpos=q, qvel=qvel, validate=False)
  state, state_raw = env.get_observations()["state"], raw.get_observations()["state"]
  state_omit = omit.get_observations()["state"]
  limited = [a for a in range(7, mjm.nq) if a not in wheels]
  assert state_omit.shape[-1] == state_raw.shape[-1] - 4
  assert torch.equal(state_omit[:, 11:11 + len(limited)], q[:, limited])
  assert torch.equal(state_omit[1, 11:11 + len(limited)], state_omit[0, 11:11 + len(limited)])  # no turn shows
  assert state.shape[-1] == state_raw.shape[-1] + 4
  expect = []
  for a in range(7, mjm.nq):
    expect += [math.sin(q[0, a]), math.cos(q[0, a])] if a in wheels else [float(q[0, a])]
  angles = state[:, 11:11 + len(expect)]  # after height, quat, base-frame linear and angular velocity
  assert torch.allclose(angles[0], torch.tensor(expect), atol=1e-6)
  assert torch.allclose(angles[1], angles[0], atol=1e-5)  # whole turns do not show
  assert torch.equal(state_raw[:, 11:11 + mjm.nq - 7], q[:, 7:])
  assert torch.allclose((state_raw[1] - state_raw[0])[11 + torch.tensor(wheels) - 7], turns, atol=1e-5)
  q[1, wheels] = q[0, wheels] + math.pi  # half a turn does
  env.sim.reset(qpos=q, qvel=qvel, validate=False)
  s = env.get_observations()["state"]
  assert ((s[1] - s[0]).abs() > 1.0).sum() >= 4
  with pytest.raises(ValueError, match="joint_angles must be one of \\['raw', 'sincos', 'omit'\\], got 'deg'"):
    ObsParams(joint_angles="deg")


def _expert(task_id, subtask, command):
  env = make_env(task_id, 1, device="cpu", subtask=subtask)
  env.set_expert_configuration(subtask)
  env.reset()
  names = [env.sim.mjm.actuator(i).name.split("/", 1)[1] for i in range(env.num_actions)]
  return env, torch.tensor([[command(n) for n in names]])


@pytest.mark.parametrize("task_id,spin_module,suffix,level", [
  ("fly-walk-mount", "tasks.fly_walk", "_hub", 0.6),
  ("wheel-fly-mount", "tasks.wheel_fly", "_prop", 0.5),
])
def test_flying_configuration_climbs(task_id, spin_module, suffix, level):
  """The expert drone configuration climbs >= 1 m within 5 s under a constant rotor command:
  thrust comes only from the fluid kernel's lift on the spinning blades."""
  import importlib

  spin = importlib.import_module(spin_module).SPIN
  env, a = _expert(task_id, 1, lambda n: spin[n.split("_")[0]] * level if n.endswith(suffix) else 0.0)
  z0 = env.sim.qpos[0, 2].item()
  steps = int(5.0 / env.dt)
  for i in range(steps):
    _, _, dones, _ = env.step(a)
    assert not dones[0], f"episode ended at step {i}"
    if env.sim.qpos[0, 2].item() > z0 + 1.0:
      break
  assert env.sim.qpos[0, 2].item() > z0 + 1.0
  # with the rotors still, the same robot does not leave the ground
  env2, _ = _expert(task_id, 1, lambda n: 0.0)
  for _ in range(20):
    env2.step(torch.zeros(1, env2.num_actions))
  assert env2.sim.qpos[0, 2].item() < z0 + 0.2


def test_the_narrow_lane_is_the_only_way_past_its_walls():
  """car-leg-narrow: rays 1 m before the lane's mouth, 0.3 m up, along +x. Inside the lane's
  1.2 m (|y| < 0.6) they pass; anywhere else across the map's 40-m width they meet a wall face
  at exactly 1.0 m (the walls reach the map's edges: with 1-m walls a trained car drove around
  them), and above the walls' 2 m they pass. From the lane's middle, rays along +-y meet the
  walls at 0.6 m. Beyond the map's width (where the plane floor goes on) the episode ends."""
  import mujoco
  import numpy as np

  from l2r_warp.env import build_spec

  task = get_task("car-leg-narrow")
  m = build_spec(task)[0].compile()
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)  # the geoms' world poses, which mj_ray reads
  x_lane = task.map.segment_starts()[1][0]
  half = task.map.width / 2

  def ray(pnt, vec):
    gid = np.array([-1], dtype=np.int32)
    dist = mujoco.mj_ray(m, d, np.array(pnt, float), np.array(vec, float), None, 1, -1, gid)
    return dist, (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(gid[0])) or "") if gid[0] >= 0 else None

  for y in (0.0, 0.5, -0.5):
    assert ray((x_lane - 1.0, y, 0.3), (1, 0, 0))[0] == -1, y
  for y in (0.65, 1.0, 3.0, 10.0, half - 0.1, -0.65, -3.0, -(half - 0.1)):
    dist, name = ray((x_lane - 1.0, y, 0.3), (1, 0, 0))
    assert abs(dist - 1.0) < 1e-6 and name.startswith("wall"), (y, dist, name)
  assert ray((x_lane - 1.0, 3.0, 2.1), (1, 0, 0))[0] == -1
  for side in (1, -1):
    dist, name = ray((x_lane + 50.0, 0.0, 0.3), (0, side, 0))
    assert abs(dist - 0.6) < 1e-6 and name.startswith("wall"), (side, dist, name)
  # the floor plane has no edge: leaving the map's width ends the episode, touching a wall does not
  assert task.termination.max_lateral == half and not task.termination.contact


def test_the_profile_shows_the_walls_where_the_rays_meet_them():
  """ObsParams.lateral's profile row, the free half-width, against MuJoCo rays along +-y from the
  centre line: at every point the policy samples, half of them before car-leg-narrow's lane (x 5)
  and half in it, the row is the distance to the wall the rays meet, 0.6 m inside the lane; before it the
  rays meet nothing and the row is the map's 20-m half-width clipped to obs.clip (10). The same
  for wheel-leg's walled tunnel (its walls at 0.125 m). A task without `lateral` has three rows."""
  import mujoco
  import numpy as np

  from l2r_warp.env import build_spec

  for task_id, z_probe in (("car-leg-narrow", 0.3), ("wheel-leg", 0.1)):  # below each one's wall tops
    task = get_task(task_id)
    env = make_env(task, 1, device="cpu")
    m = build_spec(task)[0].compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    K = task.obs.count
    x_seg = task.map.segment_starts()[1][0]  # segment 1: the lane, the tunnel
    o = task.obs  # half the samples before the walls, half between them, each half a spacing off their start
    x0 = x_seg - (K // 2) * o.spacing + o.behind + o.spacing / 2
    q = env.sim.qpos.clone()
    q[0, 0], q[0, 1] = x0, 0.0
    env.sim.reset(qpos=q, qvel=torch.zeros_like(env.sim.qvel), validate=False)
    row = env.get_observations()["task"][0, 3 * K:]
    assert row.numel() == K
    xs = x0 + env._obs_offsets
    inside = 0
    for x, w in zip(xs.tolist(), row.tolist()):
      z = env.ground(torch.tensor([x])).item() + z_probe
      gid = np.array([-1], dtype=np.int32)
      hits = [mujoco.mj_ray(m, d, np.array([x, 0.0, z]), np.array([0.0, side, 0.0]), None, 1, -1, gid) for side in (1, -1)]
      if hits[0] < 0:  # no wall on this side: the map's half-width, clipped
        assert hits[1] < 0 and w == pytest.approx(min(task.map.width / 2, task.obs.clip)), (task_id, x, w)
      else:
        inside += 1
        assert hits == pytest.approx([w, w], abs=1e-5), (task_id, x, w, hits)
    assert 0 < inside < K, (task_id, inside)  # some samples before the walls, some between them
  assert get_task("car-leg-stairs").obs.lateral is False
  stairs = make_env("car-leg-stairs", 1, device="cpu")
  assert stairs.get_observations()["task"].shape[-1] == 3 * stairs.task.obs.count


def test_the_lane_primitive_starts_spread_back_and_sideways():
  """car-leg-narrow's lane sub-task (SubTask start_spread 97, start_y 6): its primitive's episodes
  start between x -95 (the map's start) and 2 (3 to 100 m before the lane), within 6 m of the centre line, both
  spread; a hierarchy's start on the centre line at the map's start. A negative start_y is
  refused by name."""
  task = get_task("car-leg-narrow")
  q = make_env(task, 32, device="cpu", seed=0, subtask=1).sim.qpos
  x, y = q[:, 0], q[:, 1]
  assert ((x >= -95.0 - 1e-5) & (x <= 2.0 + 1e-5)).all() and x.max() - x.min() > 50.0, x
  assert (x < -40.0).any() and (x > -35.0).any(), x  # further back than the old 3-40 m, and within it
  assert (y.abs() <= 6.0 + 1e-5).all() and y.max() - y.min() > 6.0, y
  q = make_env(task, 4, device="cpu", seed=0).sim.qpos
  assert torch.equal(q[:, 1], torch.zeros(4)) and torch.allclose(q[:, 0], torch.full((4,), task.map.x_start)), q[:, :2]
  with pytest.raises(ValueError, match="sub-task lane start_y must be >= 0 m, got -1.0"):
    dataclasses.replace(task, subtasks=[task.subtasks[0], dataclasses.replace(task.subtasks[1], start_y=-1.0)])


def _drive_centred(env, seconds: float, **kw) -> torch.Tensor:
  """Steps `env` for `seconds` under examples/car_leg_narrow_scripted.py:drive_centred(**kw);
  returns which worlds' episodes ended (bool [N])."""
  from car_leg_narrow_scripted import drive_centred

  ended = torch.zeros(env.num_envs, dtype=torch.bool)
  for k in range(int(round(seconds / env.dt))):
    _, _, dones, _ = env.step(drive_centred(env, k, **kw))
    ended |= dones.bool()
  return ended


def test_a_driver_that_sees_the_walls_ahead_enters_the_narrow_lane():
  """car-leg-narrow's folded car (1.11 m wide in the 1.2-m lane) from its sub-task's own start,
  at rest 3 m before the lane with a heading within 18 deg, for 5 s under
  examples/car_leg_narrow_scripted.py:drive_centred. It reads only the observation. It slows for
  the lane it sees ahead in the profile's half-width row (0.5 m/s + 0.3 m/s per metre away),
  straightens, and speeds up once inside. Every one of 8 worlds is then past x 15 (10 m in),
  centred within 5 cm, at 7 m/s or more, and none ended. The same 8 starts driven at the
  inside speed all the way (v_mouth 8, k_d 0; the lane not used) mostly stay against the wall
  beside the mouth, as session 35's trained folded car did: at most 2 get in (none did when
  this was written)."""
  # the lane's own start without its spread back and sideways
  env = make_env(without_start_spreads(get_task("car-leg-narrow"), 1), 16, device="cpu", seed=0, subtask=1)
  env.set_expert_configuration(1)
  q = env.sim.qpos.clone()
  q[8:] = q[:8]  # worlds 8-15 start as 0-7 do
  env.sim.reset(qpos=q, qvel=torch.zeros_like(env.sim.qvel), validate=False)
  blind = torch.arange(16) >= 8
  v_mouth = torch.where(blind, 8.0, 0.5)
  k_d = torch.where(blind, 0.0, 0.3)
  ended = _drive_centred(env, 5.0, v_mouth=v_mouth, k_d=k_d)
  x, y, vx = env.sim.qpos[:, 0], env.sim.qpos[:, 1], env.sim.qvel[:, 0]
  lane = env.task.map.segment_starts()[1][0]
  assert not ended[:8].any(), ended
  assert (x[:8] > lane + 10.0).all() and (y[:8].abs() < 0.05).all() and (vx[:8] > 7.0).all(), (x, y, vx)
  assert ((x[8:] > lane + 2.0) & ~ended[8:]).sum().item() <= 2, (x[8:], ended[8:])


def test_the_lane_driver_turns_in_from_far_back_by_slowing_for_the_turn():
  """drive_centred from where a scheduler that folds early hands over: 8 folded cars at rest,
  heading straight, 30-45 m before the lane and 4-7 m off its line, for 14 s. Four skidding wheels
  hardly turn the car at 8 m/s, so the driver slows towards 3 m/s while its heading is off by up
  to 0.3 rad, and aims 0.8 s of travel along the line. Every one is then past x_lane + 5 and none
  ended. The same starts without either (v_turn 8, tau 0: the driver of session 35) overshoot or
  keep their heading and meet the wall beside the mouth: at most 2 get in without ending (none
  did when this was written; they flip climbing the wall's face)."""
  env = make_env(without_start_spreads(get_task("car-leg-narrow"), 1), 16, device="cpu", seed=0, subtask=1)
  env.set_expert_configuration(1)
  lane = env.task.map.segment_starts()[1][0]
  q = env.sim.qpos.clone()
  q[:, 0] = lane - torch.tensor([30.0, 35.0, 40.0, 45.0]).repeat_interleave(2).repeat(2)
  q[:, 1] = torch.tensor([4.0, -7.0, -4.0, 7.0, 7.0, -4.0, -7.0, 4.0]).repeat(2)
  q[:, 3:7] = torch.tensor([1.0, 0.0, 0.0, 0.0])
  env.sim.reset(qpos=q, qvel=torch.zeros_like(env.sim.qvel), validate=False)
  before = torch.arange(16) >= 8
  v_turn, tau = torch.where(before, 8.0, 3.0), torch.where(before, 0.0, 0.8)
  ended = _drive_centred(env, 14.0, v_turn=v_turn, tau=tau)
  inside = (env.sim.qpos[:, 0] > lane + 5.0) & ~ended
  assert inside[:8].all(), (env.sim.qpos[:8, :2], ended[:8])
  assert inside[8:].sum().item() <= 2, (env.sim.qpos[8:, :2], ended[8:])


def test_the_lane_driver_from_the_maps_start_keeps_its_speed_once_on_the_line():
  """drive_centred in the folded car from car-leg-narrow's start (100 m of plane before the lane,
  on the line, heading straight), 19.2 s of the 20-s horizon. The slow approach (0.5 m/s + 0.3 m/s
  per metre) takes ~7 s from 20 m, so a car that keeps it all the way is at most 8 m into the lane
  by then (5.9 m when this was written). Once on the line within 2 cm and 0.01 rad the driver
  approaches at 7 m/s instead (v_aligned): every one of 4 worlds is then past x_lane + 15 (21-47 m
  in), and none ended."""
  env = make_env("car-leg-narrow", 8, device="cpu", seed=0)
  env.set_expert_configuration(1)
  env.reset()
  lane = env.task.map.segment_starts()[1][0]
  v_aligned = torch.where(torch.arange(8) >= 4, 0.0, 7.0)
  ended = _drive_centred(env, 19.2, v_aligned=v_aligned)
  x = env.sim.qpos[:, 0] - lane
  assert not ended.any(), ended
  assert (x[:4] > 15.0).all() and (x[4:] < 8.0).all(), x


def test_leaving_the_narrow_map_ends_the_episode_and_touching_a_wall_does_not():
  """car-leg-narrow, three worlds of the car at rest for one control step: at y 19.5 (inside the
  map's 20-m half-width) and against the lane's wall face (y 3, the front tyres' leading edge
  0.05 m into it, at the base's x + 0.7) they go on; at y 20.5 the episode ends, and not as a
  time-out."""
  env = make_env("car-leg-narrow", 3, device="cpu", subtask=0)
  env.set_expert_configuration(0)
  env.reset()
  x_lane = env.task.map.segment_starts()[1][0]
  q = env.sim.qpos.clone()
  q[:, 0] = torch.tensor([0.0, 0.0, x_lane + 0.05 - 0.7])
  q[:, 1] = torch.tensor([19.5, 20.5, 3.0])
  env.sim.reset(qpos=q, qvel=torch.zeros_like(env.sim.qvel))
  _, _, dones, extras = env.step(torch.zeros(3, env.num_actions))
  assert dones.tolist() == [0, 1, 0] and not extras["time_outs"].any(), dones


def _lowest_above_ground(env):
  return env.sim.lowest_points(env.sim.qpos) - env.ground(env.sim.qpos[:, 0])


def test_an_episode_starts_standing_in_its_configuration():
  """car-leg-narrow's folded car (hip roll -75 deg, knee 75 deg) after a reset: every locked
  joint at its lock angle, and the lowest point 0.02 m above the ground (as in the model's pose:
  start_height 0.22 minus the tyre's radius 0.2), within 0.1 mm. Then 1 s at rest with zero
  actions: the base rises less than 1 cm and moves slower than 0.7 m/s (a free fall from 0.02 m
  ends at sqrt(2 g 0.02) = 0.63 m/s). Started from the model's pose instead, the locks swung the
  legs through the floor and threw the robot 6 m up."""
  env = make_env("car-leg-narrow", 2, device="cpu", subtask=1)
  env.set_expert_configuration(1)
  env.reset()
  sim = env.sim
  locked = sim.lock_mask > 0.5
  q = sim.qpos[:, env._lock_qadr]
  assert (q - sim.lock_angle)[locked].abs().max().item() < 1e-5
  assert sim.lock_angle[locked].abs().max().item() > 1.3  # the folded legs: far from qpos0
  assert (_lowest_above_ground(env) - 0.02).abs().max().item() < 1e-4
  z0 = sim.qpos[:, 2].clone()
  rise, speed = 0.0, 0.0
  for _ in range(25):
    _, _, dones, _ = env.step(torch.zeros(2, env.num_actions))
    assert not dones.any()
    rise = max(rise, (sim.qpos[:, 2] - z0).max().item())
    speed = max(speed, sim.qvel[:, :3].norm(dim=1).max().item())
  assert rise < 0.01 and speed < 0.7, (rise, speed)


def test_a_configuration_chosen_before_the_first_step_is_started_in():
  """env.set_configuration on a world that has not stepped since its reset places it in the new
  configuration at once (a scheduler's restarted world, a primitive's new design); on one that
  has stepped it only locks, and the joints keep their angles until the locks pull them. A task
  with start_pose "model" (fly-walk-mount, for its committed checkpoints) keeps the model's pose."""
  from tasks.car_leg import FOLDED

  env = make_env("car-leg-narrow", 2, device="cpu", subtask=0)
  env.set_expert_configuration(0)
  env.reset()
  env.step(torch.zeros(2, env.num_actions))
  env.reset_idx(torch.tensor([0]))  # world 0 restarts, world 1 has stepped
  mask, angles = env.configuration_tensors(FOLDED)
  knee = env.sim.lockable.index("fl_knee")
  env.set_configuration(mask.expand(2, -1), angles.expand(2, -1))
  q = env.sim.qpos[:, env._lock_qadr[knee]]
  assert abs(q[0].item() - angles[knee].item()) < 1e-5 and abs(q[1].item()) < 0.05, q
  assert abs(_lowest_above_ground(env)[0].item() - 0.02) < 1e-4

  fw = make_env("fly-walk-mount", 1, device="cpu", subtask=0)
  fw.set_expert_configuration(0)
  fw.reset()
  assert fw.task.start_pose == "model"
  assert fw.sim.qpos[0, fw._lock_qadr].abs().max().item() == 0.0  # the blades flat: qpos0
  with pytest.raises(ValueError, match="start_pose must be one of"):
    dataclasses.replace(fw.task, start_pose="folded")


def test_car_configuration_drives_forward():
  """Car-leg's car: limbs locked straight, wheels driven: > 5 m forward in 2 s on the plane."""
  env, a = _expert("car-leg-stairs", 0, lambda n: 0.3 if n.endswith("_wheel") else 0.0)
  x0 = env.sim.qpos[0, 0].item()
  for _ in range(50):
    env.step(a)
  assert env.sim.qpos[0, 0].item() - x0 > 5.0


def test_stairs_primitive_starts_where_the_car_hands_over():
  """Car-leg-stairs: the car, driven at full power from rest 2.5 m before the first riser
  (x 100), hits it at ~6 m/s and is stopped with its front tires against the riser's face, at
  x 99.25-99.45 (its front tire reaches 0.5 + 0.2 m ahead of x; pushed on, it wheelies up the
  face and flips back, so the trained car stops there, at x 99.47). The stair climber's
  episodes start at rest from there back over 1.8 m: x in [97.5, 99.3], spread over the whole
  range, and the front-most start sits against the riser without penetrating it (at rest with no
  command it stays within 1 cm and below 0.05 m/s; a start 0.2 m further on is kicked back by
  the contact)."""
  from tasks.car_leg import STAIRS_OFFSET, STAIRS_SPREAD

  task = get_task("car-leg-stairs")
  x_riser = task.map.segment_starts()[1][0]
  assert x_riser == pytest.approx(100.0)  # the x of the numbers below
  front_x = x_riser + STAIRS_OFFSET
  env = make_env(task, 64, device="cpu", subtask=1, seed=1)
  env.reset()
  x = env.sim.qpos[:, 0]
  assert x.min().item() >= front_x - STAIRS_SPREAD - 1e-4 and x.max().item() <= front_x + 1e-4
  assert x.min().item() < front_x - STAIRS_SPREAD + 0.2 and x.max().item() > front_x - 0.2

  front = make_env(without_start_spreads(dataclasses.replace(task, start_yaw=0.0), 1), 1, device="cpu", subtask=1)
  front.reset()
  front.set_expert_configuration(1)
  assert front.sim.qpos[0, 0].item() == pytest.approx(front_x, abs=1e-4)
  for _ in range(5):
    front.step(torch.zeros(1, front.num_actions))
  assert abs(front.sim.qpos[0, 0].item() - front_x) < 0.01 and abs(front.sim.qvel[0, 0].item()) < 0.05

  car = car_before_first_riser(-2.5)
  a = torch.tensor([[1.0 if n.endswith("_wheel") else 0.0 for n in car.sim.lockable]])
  fastest = 0.0
  for _ in range(20):
    car.step(a)
    vx = car.sim.qvel[0, 0].item()
    fastest = max(fastest, vx)
    if fastest > 3.0 and vx < 1.0:  # the riser's blow
      break
  assert fastest > 3.0 and vx < 1.0
  assert 99.25 <= car.sim.qpos[0, 0].item() <= 99.45
  assert 99.25 <= front_x <= car.sim.qpos[0, 0].item() + 0.05


def test_scripted_car_stops_at_rest_against_the_first_riser():
  """examples/car_leg_scripted.py's car, from rest 25 m before the first riser (x 100) at a
  heading of 0.1 rad: it reaches its cruise speed (v_max 13.5 m/s, from which the power-limited
  brakes stop within the profile's 19-m sight), plans its stop from the observed profile and ends
  at rest, upright, heading straight, with its front tyres (0.7 m ahead of x) at most 0.3 m
  short of the riser and not through it: x in [99.0, 99.35] (the stair climber starts in [97.5,
  99.3]), where the full-power car hits the riser at ~16 m/s and flips (RESULTS.md, session 23)."""
  sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "examples"))
  from car_leg_scripted import drive_to_riser

  x_riser = get_task("car-leg-stairs").map.segment_starts()[1][0]
  env = car_before_first_riser(-25.0)
  q = env.sim.qpos.clone()
  q[0, 3:7] = torch.tensor([math.cos(0.05), 0.0, 0.0, math.sin(0.05)])  # yaw 0.1 rad
  env.sim.reset(qpos=q, qvel=torch.zeros_like(env.sim.qvel))
  fastest = 0.0
  for i in range(int(5.0 / env.dt)):
    _, _, dones, _ = env.step(drive_to_riser(env, i))
    assert not dones[0], f"the episode ended at step {i}"
    fastest = max(fastest, env.sim.qvel[0, 0].item())
  q, v = env.sim.qpos[0], env.sim.qvel[0]
  assert 12.0 < fastest < 14.0
  assert x_riser - 1.0 <= q[0].item() <= x_riser - 0.65
  assert v[:3].norm().item() < 0.3
  up_z = 1 - 2 * (q[4] ** 2 + q[5] ** 2)
  assert up_z.item() > math.cos(math.radians(10))
  assert abs(quat_yaw(q[None, 3:7]).item()) < 0.05


def test_scripted_climber_climbs_the_stairs_on_its_servos():
  """examples/car_leg_scripted.py's stair climber (climb_stairs) on the climber's servos, from
  rest with its front tyres against the first riser (x 99.3, the car's hand-over): one wheel at
  a time climbs a riser's face by friction while its leg lifts it, the others hold the torso.
  In 8 s the base has gone up 1.2 m (3 treads of 0.4) and 1.3 m along, every wheel is up at
  least two treads (centre above 0.8 + tyre 0.2 - 0.1), upright (tilt < 45 deg), and the episode
  has not ended. The session-13 PPO climber (motor commands) got one tread up (RESULTS.md); a leg
  PD on the motors at the 25-Hz control rate bounces the torso even standing (session 25)."""
  sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "examples"))
  from car_leg_scripted import climb_stairs

  env = climber_before_first_riser(-0.7)
  x0, z0 = env.sim.qpos[0, 0].item(), env.sim.qpos[0, 2].item()
  for i in range(int(8.0 / env.dt)):
    _, _, dones, _ = env.step(climb_stairs(env, i))
    assert not dones[0], f"the episode ended at step {i}"
  q = env.sim.qpos[0]
  assert q[0].item() - x0 > 1.3 and q[2].item() - z0 > 1.2, (q[0].item(), q[2].item())
  wheels = env.sim.xpos[0, env._climb_bodies[0], 2]
  assert wheels.min().item() > 0.9, wheels.tolist()
  up_z = 1 - 2 * (q[4] ** 2 + q[5] ** 2)
  assert up_z.item() > math.cos(math.radians(45))


def test_scripted_climber_takes_per_world_parameters():
  """climb_stairs' parameters take a per-world tensor as well as a number: with spin [4.5, 8]
  and e0 [0.38, 0.3] over two worlds in the same state (at rest, front tyres against the first
  riser, where the front-left wheel climbs first), each world's servo targets equal those of a call
  with that world's numbers, and the two worlds' targets differ (the climbing wheel spins at 4.5
  and 8 rad/s: targets 0.45 and 0.8 of the 10-rad/s scale)."""
  sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "examples"))
  from car_leg_scripted import climb_stairs, climber_env

  env = climber_env(2, "cpu", -0.7)
  both = climb_stairs(env, 0, spin=torch.tensor([4.5, 8.0]), e0=torch.tensor([0.38, 0.3]))
  first, second = climb_stairs(env, 0, spin=4.5, e0=0.38), climb_stairs(env, 0, spin=8.0, e0=0.3)
  assert torch.allclose(both[0], first[0], atol=1e-6) and torch.allclose(both[1], second[1], atol=1e-6)
  wheel = env.sim.lockable.index("fl_wheel")
  assert both[0, wheel].item() == pytest.approx(0.45) and both[1, wheel].item() == pytest.approx(0.8)
  assert (both[0] - both[1]).abs().max().item() > 0.05


def test_climber_leg_kinematics_closed_form():
  """climb_stairs' leg model against MuJoCo's kinematics of the car-leg robot: with hip roll r and
  knee knee_ratio r (mirrored on the right legs), the wheel sits 0.4 (sin r + sin((1 + knee_ratio) r))
  above its hip, and the tyre's axis leans (1 + knee_ratio) r out of level (its camber), to 1e-5 m
  and 1e-3 deg; _leg_angle inverts the lift to 1e-5 m over the reachable range for knee_ratio 1
  (the default: stance tyres at ~39 deg), 0.2, 0 (a straight leg) and -1 (an upright tyre)."""
  sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "examples"))
  from car_leg_scripted import _leg_angle, _leg_lift

  env = make_env("car-leg-stairs", 1, device="cpu", subtask=1)
  m = env.sim.mjm
  d = mujoco.MjData(m)
  for k in (1.0, 0.2, 0.0, -1.0):
    for r in (-0.6, -0.3, 0.4):
      for leg, side in (("fl", 1), ("rr", -1)):
        d.qpos[:] = m.qpos0
        d.qpos[2] = 1.0
        d.qpos[m.jnt_qposadr[m.joint(f"{leg}_roll").id]] = side * r
        d.qpos[m.jnt_qposadr[m.joint(f"{leg}_knee").id]] = side * k * r
        mujoco.mj_kinematics(m, d)
        wheel, hip = m.body(f"{leg}/wheel").id, m.body(f"{leg}/hip").id
        lift = 0.4 * (math.sin(r) + math.sin((1 + k) * r))
        assert d.xpos[wheel, 2] - d.xpos[hip, 2] == pytest.approx(lift, abs=1e-5)
        assert _leg_lift(torch.tensor(r), k).item() == pytest.approx(lift, abs=1e-5)
        lean = math.degrees(math.asin(d.xmat[wheel].reshape(3, 3)[2, 1]))
        assert side * lean == pytest.approx(math.degrees((1 + k) * r), abs=1e-3)
    top = 0.4 * (math.sin(math.pi / 4) + math.sin((1 + k) * math.pi / 4))
    z = torch.linspace(-0.99 * top, 0.99 * top, 41)
    assert (_leg_lift(_leg_angle(z, k), k) - z).abs().max().item() < 1e-5


def test_climber_sweep_cli_refuses_a_bad_setting(capsys):
  """examples/car_leg_scripted.py --climb refuses, before it builds anything, a --set naming a
  parameter that climb_stairs does not take (listing those it takes), one whose values are not
  numbers, a parameter set twice and a knee_ratio outside [-1, 1] (argparse's exit status 2, the
  reason on stderr)."""
  sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "examples"))
  from car_leg_scripted import main

  for args, says in ((["bogus=1"], "has no parameter 'bogus'; allowed: e0, speed, spin"),
                     (["spin=4.5,fast"], "must be numbers"), (["spin=4.5", "e0=0.3", "spin=8"], "spin is set twice"),
                     (["knee_ratio=1,2"], "knee_ratio must be in [-1, 1]")):
    with pytest.raises(SystemExit) as exit_:
      main(["--climb", "--seconds", "0.04"] + [a for arg in args for a in ("--set", arg)])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and says in err, err


def test_legged_configuration_stands():
  """Car-leg's locked-leg walker (the example task file's: wheels locked, legs rolled 30 deg
  down) starts standing in its configuration: the wheel 0.8 sin 30 = 0.4 m below the hip, the
  tilted tyre reaching 0.05 sin 30 + 0.2 cos 30 = 0.198 m below its centre, 0.02 m of clearance:
  the base 0.6182 m up (within 1 mm). Over the next 2 s without command its locked legs keep it
  there (within 10%: the free knees sag a little), level (tilt < 10 deg), its episode running."""
  env, a = _expert(ROLL_LOCKED, 1, lambda n: 0.0)

  def height():
    q = env.sim.qpos[0]
    return q[2].item() - env.ground(q[None, 0]).item()

  h_start = height()
  assert abs(h_start - (0.8 * 0.5 + 0.05 * 0.5 + 0.2 * math.cos(math.radians(30)) + 0.02)) < 1e-3, h_start
  for _ in range(50):
    _, _, dones, _ = env.step(a)
    assert not dones[0]
  q = env.sim.qpos[0]
  up_z = 1 - 2 * (q[4] ** 2 + q[5] ** 2).item()
  assert abs(height() - h_start) < 0.1 * h_start
  assert math.degrees(math.acos(min(1.0, up_z))) < 10


def _settle_on_relief(env, x: torch.Tensor, steps: int = 30):
  """Sets every world's robot down at x on its own (curriculum-scaled) ground, runs `steps`
  unpowered control steps (none may end its episode) and returns the base heights z and the
  heights above the observed ground."""
  sim, n = env.sim, env.num_envs
  qpos = env._qpos0.expand(n, -1).clone()
  qpos[:, 0], qpos[:, 2] = x, env.ground(x) + env.task.robot.start_height
  sim.reset(qpos=qpos, qvel=torch.zeros(n, sim.mjm.nv))
  env.start_x.copy_(x)
  for _ in range(steps):
    _, _, dones, _ = env.step(torch.zeros(n, env.num_actions))
    assert not dones.any()
  z = sim.qpos[:, 2]
  return z, z - env.ground(sim.qpos[:, 0])


def test_terrain_curriculum_scales_the_relief_in_physics_and_observation():
  """The stairs primitive's curriculum, two worlds at relief scales 0.25 and 1. The 5th stair's
  box top is at 5 * 0.4 * s (0.5 m, 2 m); the locked-leg walker (the example's) set down on the
  landing (12 m up at scale 1) stands 12 * (1 - 0.25) = 9 m higher in the second world (within
  2 cm) after 1.2 s, at the same height above its observed ground in both; the observed stairs
  are scaled by s exactly."""
  from l2r_warp.task import TerrainCurriculum

  env = make_env("car-leg-stairs", 2, device="cpu", subtask=1, curriculum=True)
  sim, c = env.sim, env.curriculum
  assert c is not None and (env.terrain_scale >= c.min_scale).all() and (env.terrain_scale <= c.start).all()
  assert make_env("car-leg-stairs", 1, device="cpu", subtask=1).terrain_scale is None  # off unless asked
  env.restore_terrain_scale(torch.tensor([0.7, 0.7, 0.7]))  # a checkpoint of 3 worlds: each draws from them
  assert env.terrain_scale.tolist() == pytest.approx([0.7, 0.7])
  for bad in ([], [0.5, 1.2], [float("nan")], [-0.1]):
    with pytest.raises(ValueError, match=r"saved terrain scales .* each in \[0.0, 1\]"):
      env.restore_terrain_scale(torch.tensor(bad))
  env.restore_terrain_scale(torch.tensor([0.25, 1.0]))  # as many as there are worlds: as they are
  x_stairs = env.task.map.segment_starts()[1][0]
  fifth = [g for g in range(sim.mjm.ngeom) if abs(sim.mjm.geom_pos[g, 0] - (x_stairs + 2.25)) < 1e-6
           and sim.mjm.geom(g).name.startswith("floor/")]
  assert len(fifth) == 1
  top = sim.geom_xpos[:, fifth[0], 2] + float(sim.mjm.geom_size[fifth[0], 2])
  assert top.tolist() == pytest.approx([0.5, 2.0], abs=1e-5)
  xs = x_stairs + torch.linspace(0.1, 14.9, 30).expand(2, -1)
  g = env.ground(xs)
  assert g[0].tolist() == pytest.approx((0.25 * g[1]).tolist(), abs=1e-5)
  assert g[1, -1].item() == pytest.approx(12.0, abs=1e-5)

  mask, angles = env.configuration_tensors(get_task(ROLL_LOCKED).subtasks[1].expert)  # legs locked: it stands unpowered
  env.set_configuration(mask.expand(2, -1), angles.expand(2, -1))
  z, h = _settle_on_relief(env, torch.full((2,), x_stairs + 25.0))
  assert (z[1] - z[0]).item() == pytest.approx(9.0, abs=0.02)
  assert h[0].item() == pytest.approx(h[1].item(), abs=0.02) and h[0].item() > 0.2  # standing, not sunk in

  # a world that got `promote` metres ends its episode as a time-out, one level up, and restarts
  # at the sub-task's start on its new relief
  env.start_x[0] = sim.qpos[0, 0] - c.promote - 0.05
  _, _, dones, extras = env.step(torch.zeros(2, env.num_actions))
  assert dones.tolist() == [1, 0] and extras["time_outs"].tolist() == [True, False]
  assert env.terrain_scale.tolist() == pytest.approx([0.25 + c.step, 1.0])
  st = env.task.subtasks[1]  # its starts: x_stairs + offset - U(0, start_spread)
  assert x_stairs + st.offset - st.start_spread - 1e-4 <= sim.qpos[0, 0].item() <= x_stairs + st.offset + 1e-4
  env.terrain_scale[0] = 0.25
  # levels: >= promote metres raise the scale by one step, < demote lower it; clamped to [min_scale, 1]
  env.start_x.copy_(sim.qpos[:, 0])
  env._update_curriculum(torch.tensor([True, True]), env.start_x + torch.tensor([c.promote, c.promote]))
  assert env.terrain_scale.tolist() == pytest.approx([0.25 + c.step, 1.0])
  env._update_curriculum(torch.tensor([False, True]), env.start_x + torch.tensor([0.0, c.demote - 0.1]))
  assert env.terrain_scale.tolist() == pytest.approx([0.25 + c.step, 1.0 - c.step])
  top = sim.geom_xpos[:, fifth[0], 2] + float(sim.mjm.geom_size[fifth[0], 2])
  assert top.tolist() == pytest.approx([2.0 * (0.25 + c.step), 2.0 * (1.0 - c.step)], abs=1e-5)
  with pytest.raises(ValueError, match="demote < promote"):
    TerrainCurriculum(promote=1.0, demote=2.0)


def test_swimming_configuration_propels_itself():
  """Wheel-fly (swim)'s boat: in the pool, the propellers drive it > 1 m forward in 2 s."""
  from tasks.wheel_fly import SPIN

  env, a = _expert("wheel-fly-swim", 1, lambda n: SPIN[n.split("_")[0]] * 1.0 if n.endswith("_prop") else 0.0)
  x0 = env.sim.qpos[0, 0].item()
  assert env.surface(env.sim.qpos[:1, 0]).item() == pytest.approx(0.0)  # it starts in the pool
  for _ in range(50):
    env.step(a)
  assert env.sim.qpos[0, 0].item() - x0 > 1.0


def test_bench_task_mode_reports_env_against_raw(tmp_path):
  """scripts/bench.py --task: the raw MJWarp step of the task's own compiled model against the
  env step, as a JSON line with crash and non-finite counts (CPU, tiny)."""
  import json
  import os
  import subprocess
  import sys

  root = os.path.join(os.path.dirname(__file__), "..")
  res = subprocess.run([sys.executable, os.path.join(root, "scripts", "bench.py"), "--task", "car-leg-narrow",
                        "--num-envs", "2", "--steps", "3", "--warmup", "1", "--device", "cpu"], capture_output=True,
                       text=True, env=dict(os.environ, PYTHONPATH=root), timeout=600)
  assert res.returncode == 0, res.stderr[-2000:]
  row = json.loads([l for l in res.stdout.splitlines() if l.startswith("{")][-1])
  assert row["figure"] == "task_env_step" and row["env_steps"] == 6 and row["finite"]
  assert row["raw_mjwarp_physics_steps_per_s"] > 0 and row["ratio_vs_raw"] > 0 and row["sim_ratio_vs_raw"] > 0


def test_bench_scheduler_mode_reports_the_hierarchys_loop_against_raw():
  """scripts/bench.py --task T --scheduler: SchedulerEnv.step over one untrained primitive per
  sub-task with random choices, against the raw MJWarp step, as a JSON line (CPU, tiny: one
  decision of the task's 25 control steps); without --task it says what it needs."""
  import json
  import os
  import subprocess
  import sys

  root = os.path.join(os.path.dirname(__file__), "..")
  bench = [sys.executable, os.path.join(root, "scripts", "bench.py")]
  env = dict(os.environ, PYTHONPATH=root)
  res = subprocess.run(bench + ["--task", "car-leg-narrow", "--scheduler", "--num-envs", "2", "--steps", "25",
                                "--warmup", "1", "--device", "cpu"],
                       capture_output=True, text=True, env=env, timeout=600)
  assert res.returncode == 0, res.stderr[-2000:]
  row = json.loads([l for l in res.stdout.splitlines() if l.startswith("{")][-1])
  assert row["figure"] == "scheduler_step" and row["primitives"] == 2 and row["interval"] == 25
  assert row["decisions"] == 1 and row["env_steps"] == 50 and row["finite"]
  assert 0.0 <= row["switches_per_decision"] <= 1.0 and row["control_hidden"] == [1024, 1024, 1024]
  assert row["raw_mjwarp_physics_steps_per_s"] > 0 and row["ratio_vs_raw"] > 0
  bad = subprocess.run(bench + ["--scheduler", "--device", "cpu"], capture_output=True, text=True, env=env, timeout=300)
  assert bad.returncode != 0 and "--scheduler needs --task" in bad.stderr


def test_updown_term_is_capped_above_the_terrain_ahead():
  """fly-walk-mount's up/down term with the clearance cap: in front of the mountain (x = 54,
  15 m high 11 m ahead) the cap is 15 + 2 = 17 m. Falling freely from 30 m (above the cap)
  costs nothing (|r| < 1e-3: no up term, no forward motion); falling from 6 m (below it)
  pays the paper's 0.8 dz/dt (within 2%), more negative every step."""
  import dataclasses

  from l2r_warp.env import ReconfigEnv
  from tasks import get_task

  task = get_task("fly-walk-mount")
  assert task.reward.updown_clearance == 2.0
  env = ReconfigEnv(task, 2, device="cpu", subtask=1)
  env.set_expert_configuration(1)
  q = env.sim.qpos.clone()
  q[:, 0] = 54.0
  q[0, 2], q[1, 2] = 30.0, 6.0
  env.sim.reset(qpos=q)
  env._last_z.copy_(q[:, 2])
  env._last_x.copy_(q[:, 0])
  for i in range(8):
    z_prev = env.sim.qpos[:, 2].clone()
    _, r, dones, _ = env.step(torch.zeros(2, env.num_actions))
    assert not dones.any()
    assert abs(r[0].item()) < 1e-3
    expect = 0.8 * (env.sim.qpos[1, 2].item() - z_prev[1].item()) / env.dt
    assert r[1].item() == pytest.approx(expect, rel=0.02, abs=1e-3)
    assert expect < -0.1 * (i + 1)
  # the paper's uncapped term charges the same fall from 30 m
  paper = ReconfigEnv(dataclasses.replace(task, reward=dataclasses.replace(task.reward, updown_clearance=None)), 1,
                      device="cpu", subtask=1)
  paper.set_expert_configuration(1)
  paper.sim.reset(qpos=q[:1])
  paper._last_z.copy_(q[:1, 2])
  paper._last_x.copy_(q[:1, 0])
  for _ in range(4):
    _, r, _, _ = paper.step(torch.zeros(1, paper.num_actions))
  assert r[0].item() < -0.5
  # updown_reach 2.5: at x 51.5 the robot's centre has left the tunnel (its roof ends at x 50) but
  # its rear has not, so forward motion (1 m/s, 0.6 m up) still pays dx/dt (within 5 %); gated at
  # x alone (reach 0) the mountain 15 m high 25 m ahead zeroes it (the climb case): what is left
  # is the up term of the free fall, 0.8 dz/dt (within 2 %; in the tunnel there is none)
  assert task.reward.updown_reach == 2.5
  q2 = q.clone()
  q2[:, 0], q2[:, 2] = 51.5, 0.6
  v = torch.zeros(2, env.sim.mjm.nv)
  v[:, 0] = 1.0
  at_x = ReconfigEnv(dataclasses.replace(task, reward=dataclasses.replace(task.reward, updown_reach=0.0)), 2,
                     device="cpu", subtask=1)
  for e in (env, at_x):
    e.set_expert_configuration(1)
    e.sim.reset(qpos=q2, qvel=v)
    e._last_z.copy_(q2[:, 2]), e._last_x.copy_(q2[:, 0])
  x_prev, z_prev = q2[0, 0].item(), q2[0, 2].item()
  _, r_reach, _, _ = env.step(torch.zeros(2, env.num_actions))
  _, r_at_x, _, _ = at_x.step(torch.zeros(2, at_x.num_actions))
  vx = (env.sim.qpos[0, 0].item() - x_prev) / env.dt
  vz = (at_x.sim.qpos[0, 2].item() - z_prev) / at_x.dt
  assert vx > 0.9 and r_reach[0].item() == pytest.approx(vx, rel=0.05), (vx, r_reach)
  assert vz < -0.1 and r_at_x[0].item() == pytest.approx(0.8 * vz, rel=0.02), (vz, r_at_x)
  with pytest.raises(ValueError, match="updown_reach must be >= 0 m, got -1.0"):
    dataclasses.replace(task, reward=dataclasses.replace(task.reward, updown_reach=-1.0))


def test_wheel_leg_five_bar_loops_hold_the_locked_height():
  """Wheel-leg's legs are closed five-bar loops (two servo cranks, two passive arms, a connect
  at the axle). With both servos locked 30 deg apart from vertical the axle's depth below the
  pivots is fixed by the loop: crank tips at x_a - c sin30 and x_b + c sin30, depth c cos30,
  arms of length l meet sqrt(l^2 - (gap/2)^2) lower. The car then rests at that depth plus the
  wheel radius (contact penetration < 2 mm), level, in every world, without locking a passive joint."""
  from tasks import wheel_leg as wl

  env, a = _expert("wheel-leg", 0, lambda n: 0.0)
  assert not any(n.endswith("_passive") for n in env.sim.lockable) and env.sim.mjm.neq >= 4
  s = math.radians(30)
  xa, xb = wl.PIVOT_A[0] - wl.CRANK * math.sin(s), wl.PIVOT_B[0] + wl.CRANK * math.sin(s)
  depth = wl.CRANK * math.cos(s) + math.sqrt(wl.ARM ** 2 - ((xb - xa) / 2) ** 2)
  expect = depth + 0.03
  for _ in range(30):
    _, _, dones, _ = env.step(a)
    assert not dones[0]
  q = env.sim.qpos[0]
  h = q[2].item() - env.ground(q[None, 0]).item()
  assert expect - 0.002 < h < expect + 0.0005, (h, expect)
  assert 1 - 2 * (q[4] ** 2 + q[5] ** 2).item() > math.cos(math.radians(3))


def test_in_step_resets_skip_the_forward_without_changing_trajectories():
  """ReconfigEnv.step resets finished worlds without an MJWarp forward (the next step recomputes
  kinematics from qpos/qvel): with the same seed and actions, the trajectories equal those with
  the forward, through a time-out reset of world 0 and a crash reset of world 1."""
  import dataclasses

  task = get_task("car-leg-narrow")
  envs = [make_env(task, 2, device="cpu", seed=3) for _ in range(2)]
  with_forward = envs[1]
  plain = with_forward._reset_mask
  with_forward._reset_mask = lambda mask, forward=True: plain(mask, forward=True)
  gen = torch.Generator().manual_seed(0)
  for e in envs:
    e.episode_length_buf[0] = e.max_episode_length - 3
  resets = 0
  for k in range(8):
    a = torch.rand(2, envs[0].num_actions, generator=gen) * 2 - 1
    if k == 4:  # world 1 crashes: its height bound is raised above it for one step
      for e in envs:
        e.task = dataclasses.replace(task, termination=dataclasses.replace(task.termination, min_height=5.0))
    out = [e.step(a) for e in envs]
    for e in envs:
      e.task = task
    assert torch.equal(out[0][2], out[1][2])
    resets += int(out[0][2].sum())
    assert torch.equal(envs[0].sim.qpos, envs[1].sim.qpos) and torch.equal(envs[0].sim.qvel, envs[1].sim.qvel)
    assert torch.equal(out[0][1], out[1][1])
  assert resets >= 3  # world 0's time-out, both worlds at the crash step


def test_seeded_resets_start_each_group_from_its_own_seed():
  """reset_seeded: worlds in groups, one per seed; a group's start states (yaw here) depend on its
  seed only, not on the env's own seed or the other groups; a count that does not add up is
  an error naming it."""
  env = make_env("car-leg-narrow", 4, device="cpu", seed=9)
  env.reset_seeded([0, 1], 2)
  q = env.sim.qpos.clone()
  other = make_env("car-leg-narrow", 2, device="cpu", seed=3)
  other.reset_seeded([1], 2)
  assert torch.equal(other.sim.qpos, q[2:])
  assert not torch.allclose(q[:2, 6], q[2:, 6])  # yaw ~ U(-18, 18) deg per seed: qpos[6] = sin(yaw / 2)
  assert (env.start_x == q[:, 0]).all() and (env.episode_length_buf == 0).all()
  with pytest.raises(ValueError, match="3 seeds x 2 worlds per seed must be the env's 4 worlds"):
    env.reset_seeded([0, 1, 2], 2)


def test_mount_curriculum_scales_the_mountain_and_runs_on_at_full_height():
  """fly-walk-mount's drone primitive, two worlds at relief scales 0.4 and 1. The mountain's front
  face (wall) and top sit at 15 * s (6 m, 15 m), in the boxes and in the observed profile, and the
  up term's cap (2 m above the highest ground 25 m ahead) follows them. The drone set down on the
  top stands 15 * (1 - 0.4) = 9 m higher in the second world (within 2 cm) after 1.2 s, at the same
  height above its observed ground. A world below full relief that got `promote` metres ends as a
  time-out one level up; at full relief it runs on."""
  env = make_env("fly-walk-mount", 2, device="cpu", subtask=1, curriculum=True)
  sim, c = env.sim, env.curriculum
  assert c is not None and c.promote > c.demote
  env.restore_terrain_scale(torch.tensor([0.4, 1.0]))
  x_mount = env.task.map.segment_starts()[2][0]
  walls = [g for g in range(sim.mjm.ngeom) if sim.mjm.geom(g).name.startswith("wall/")]
  assert len(walls) == 1
  top = sim.geom_xpos[:, walls[0], 2] + float(sim.mjm.geom_size[walls[0], 2])
  assert top.tolist() == pytest.approx([6.0, 15.0], abs=1e-5)
  x = torch.full((2,), x_mount + 30.0)
  assert env.ground(x).tolist() == pytest.approx([6.0, 15.0], abs=1e-5)
  cap = env._relief(env._profile(env._ground_ahead_max, x - 30.0 - 5.0)) + env.task.reward.updown_clearance
  assert cap.tolist() == pytest.approx([8.0, 17.0], abs=1e-5)  # 5 m before the face, the top is within 25 m

  env.set_expert_configuration(1)
  z, h = _settle_on_relief(env, x)
  assert (z[1] - z[0]).item() == pytest.approx(9.0, abs=0.02)
  assert h[0].item() == pytest.approx(h[1].item(), abs=0.02) and -0.1 < h[0].item() < 0.2  # resting on the top

  env.start_x.copy_(sim.qpos[:, 0] - c.promote - 0.05)
  _, _, dones, extras = env.step(torch.zeros(2, env.num_actions))
  assert dones.tolist() == [1, 0] and extras["time_outs"].tolist() == [True, False]
  assert env.terrain_scale.tolist() == pytest.approx([0.4 + c.step, 1.0])


def test_the_fly_walk_robot_walks_and_hovers_under_scripted_control():
  """What the two expert configurations can do without learning (examples/fly_walk_scripted.py):
  the walker's trot covers more than 1.2 m/s over its first 3 s in the tunnel, start-up included
  (2.0 m/s over 10 s), and the drone's PD controller, asked to hover 3 m above the plane, lifts off
  and settles: after 5 s it is level (tilt < 0.05 rad), its climb slowed from 2 m/s to under
  0.5 m/s, between 3 and 7 m up (a P altitude loop settles above its target by (hover command -
  true hover command) / kz: 5.4 m after 8 s), and within 0.5 m of where it took off along x."""
  import importlib.util

  path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "examples", "fly_walk_scripted.py")
  spec = importlib.util.spec_from_file_location("fly_walk_scripted", path)
  scripted = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(scripted)

  walk = scripted.run("trot", 3.0)
  assert not walk["crashed"][0] and walk["speed"][0] > 1.2, walk

  # one batch of three drones for 5 s, all from the sub-task's own start (x 54, heading 0, rotors
  # at phase 0), not the spread of starts that training uses: from under the tunnel's roof at x 50
  # the hover climbs more slowly and is at 1 m after 5 s. World 0 hovers; worlds 1 and 2 get the
  # heading test. A 1-s kick (every rotor command -0.1, which turns the frame) leaves the flight's
  # heading within 0.05 rad of +x 3 s later (world 1; 0.0007 when written); without the hold
  # (kyaw = kyaw_rate = 0, world 2) nothing turns it back and it is past 0.5 rad (2.16)
  env = ReconfigEnv(without_start_spreads(get_task("fly-walk-mount"), 1), 3, device="cpu", subtask=1)
  env.set_expert_configuration(1)
  hubs = [env.sim.lockable.index(f"{h}_hub") for h in scripted.HUBS]
  x0 = env.sim.qpos[0, 0].item()
  for k in range(125):
    act = torch.cat([scripted.flight(env, look=0.0)[:2], scripted.flight(env, look=0.0, kyaw=0.0, kyaw_rate=0.0)[2:]])
    if 25 <= k < 50:
      act[1:, hubs] -= 0.1
    _, _, dones, _ = env.step(act)
    assert not dones.any()
  q, v = env.sim.qpos[0], env.sim.qvel[0]
  tilt = math.acos(min(1.0, 1 - 2 * (q[4] ** 2 + q[5] ** 2).item()))
  assert tilt < 0.05 and abs(v[2].item()) < 0.5 and 3.0 < q[2].item() < 7.0, (tilt, v[2].item(), q[2].item())
  assert abs(q[0].item() - x0) < 0.5
  yaw = quat_yaw(env.sim.qpos[1:, 3:7])
  print("heading 3 s after the kick, with and without the hold:", yaw.tolist())
  assert abs(yaw[0].item()) < 0.05 and abs(yaw[1].item()) > 0.5, yaw

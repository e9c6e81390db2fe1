"""Roll a policy out over a task's full horizon from the map's start and measure the paper's
S = (x - x_map_start) / L_map at each episode's end (crash or horizon).

Policies, over the K primitives of a run directory (subtask_<i>/ and, for the hierarchy,
scheduler/): `hierarchy` (the learned scheduler), `heuristic` (the rule that picks the
primitive of the sub-terrain ahead) and `primitive` (one primitive for the whole map, no
switching). Used by scripts/evaluate.py and scripts/compare.py.
"""

from __future__ import annotations

import os
import statistics
import time

import torch

MODES = ("hierarchy", "primitive", "heuristic")


class EvaluationError(ValueError):
  """Bad evaluation input (the message names the value and what is allowed)."""


def evaluate(task, policy_dir: str, mode: str = "hierarchy", subtask: int = 0, episodes: int = 64, seeds=(0,),
             device=None, interval=None, seconds: float | None = None, video: str | None = None, fps: int = 25,
             start_subtask: int | None = None, lookahead: float | None = None,
             controllers: dict[int, str] | None = None, scheduler_checkpoint: int | None = None,
             primitive_checkpoints: dict[int, int] | None = None) -> dict:
  """S per episode for each seed (one episode per world, `episodes` worlds per seed), per-seed
  medians, their median and standard deviation across seeds, the mean S (per seed and over every
  episode), the switches made and where (x).
  All seeds run in one batch, each seed's group of worlds started from that seed
  (ReconfigEnv.reset_seeded): a seed's episodes do not depend on which other seeds run.
  `video`: record world 0's episode of the first seed to this .mp4 (needs MUJOCO_GL set) or USD
  stage (.usd, .usda, .usdc: the [usd] extra, no OpenGL).
  `start_subtask`: start where that sub-task starts (e.g. a primitive on its own sub-terrain,
  at full height); S is still measured from the map's start. `lookahead`: the heuristic's, in
  metres (default: the task's SchedulerParams.lookahead), for a sweep of the ablation's rule.
  `controllers` {subtask: "PATH.py:NAME"}: scripted controllers in place of (or, where the run
  has none, as) those sub-tasks' primitives, in their expert configurations (modes primitive and
  heuristic: a learned scheduler knows only its run's primitives). `scheduler_checkpoint` (mode
  hierarchy): the scheduler's model_<it>.pt to load instead of the latest, e.g. an earlier
  iteration of a longer training. `primitive_checkpoints` {subtask: it} (modes primitive and
  heuristic): those primitives' model_<it>.pt instead of their latest, e.g. {1: 0}, a warm-started
  clone as PPO's first iteration left it (a learned scheduler was trained over the latest ones)."""
  from l2r_warp.cli import checkpoint_iterations, repeated
  from l2r_warp.runner import WEIGHTS_ONLY, SchedulerRunner, _card, checkpoint_infos, latest_checkpoint
  from l2r_warp.scheduler import HeuristicScheduler, make_scheduler_env, primitive_index

  t0 = time.monotonic()

  if mode not in MODES:
    raise EvaluationError(f"mode must be one of {MODES}, got {mode!r}")
  if not os.path.isdir(policy_dir):
    raise EvaluationError(f"policy {policy_dir!r} is not a directory")
  if video is not None:  # before anything is built: the suffix picks the recorder
    from l2r_warp.viz import check_recording_path

    try:
      check_recording_path(video)
    except ValueError as err:
      raise EvaluationError(f"video: {err}") from None
  sched_dir = os.path.join(policy_dir, "scheduler")
  if mode == "hierarchy" and latest_checkpoint(sched_dir) is None:
    raise EvaluationError(f"mode hierarchy needs a scheduler checkpoint in {sched_dir} (train it with train/scheduler.py)")
  if scheduler_checkpoint is not None:
    if mode != "hierarchy":
      raise EvaluationError(f"scheduler_checkpoint {scheduler_checkpoint} is the learned scheduler's: it needs mode "
                            f"hierarchy, got {mode!r}")
    ckpt = os.path.join(sched_dir, f"model_{scheduler_checkpoint}.pt")
    if not os.path.isfile(ckpt):
      raise EvaluationError(f"scheduler_checkpoint {scheduler_checkpoint}: {ckpt} does not exist; {sched_dir} holds the "
                            f"iterations {checkpoint_iterations(sched_dir)}")
  if seconds is not None and seconds <= 0:
    raise EvaluationError(f"seconds must be > 0, got {seconds}")
  if episodes < 1:
    raise EvaluationError(f"episodes must be >= 1, got {episodes}")
  twice = repeated(seeds)
  if twice:  # results are filed by seed: a repeated one would merge two groups' episodes
    raise EvaluationError(f"seeds must be distinct, got {list(seeds)} ({twice} given twice)")
  if lookahead is not None and mode != "heuristic":
    raise EvaluationError(f"lookahead {lookahead} is the heuristic's: it needs mode heuristic, got {mode!r}")
  if start_subtask is not None:
    from tasks import get_task

    n_sub = len((get_task(task) if isinstance(task, str) else task).subtasks)
    if not 0 <= start_subtask < n_sub:
      raise EvaluationError(f"start_subtask must be in [0, {n_sub}), got {start_subtask}")
  controllers = dict(controllers or {})
  if controllers and mode == "hierarchy":
    raise EvaluationError(f"controllers {controllers} replace primitives: they need mode primitive or heuristic "
                          "(a learned scheduler was trained over its run's own primitives)")
  primitive_checkpoints = dict(primitive_checkpoints or {})
  if primitive_checkpoints and mode == "hierarchy":
    raise EvaluationError(f"primitive_checkpoints {primitive_checkpoints} replace primitives: they need mode primitive "
                          "or heuristic (a learned scheduler was trained over its run's latest primitives)")
  seeds = list(seeds)
  if not seeds:
    raise EvaluationError("seeds must name at least one seed, got none")
  results = {"task": getattr(task, "id", task), "mode": mode, "policy": policy_dir, "L_map": None, "seeds": {}}
  if mode == "primitive":
    results["subtask"] = subtask
  if start_subtask is not None:
    results["start_subtask"] = start_subtask
  if controllers:
    results["controllers"] = {str(k): v for k, v in sorted(controllers.items())}
  if primitive_checkpoints:
    results["primitive_checkpoints"] = {str(k): f"model_{v}.pt" for k, v in sorted(primitive_checkpoints.items())}
  E = episodes
  try:  # every seed in one batch: a group of `episodes` worlds per seed, started from that seed
    senv = make_scheduler_env(task, policy_dir, E * len(seeds), device, seeds[0], interval, start_subtask=start_subtask,
                              controllers=controllers, checkpoints=primitive_checkpoints)
  except ValueError as err:  # a run without that sub-task's primitive, a bad controller or checkpoint
    raise EvaluationError(str(err)) from None
  e = senv.env
  if mode == "primitive":
    k = primitive_index(senv.primitives, subtask)
    if k is None:
      raise EvaluationError(f"subtask {subtask}: no such primitive in {policy_dir} "
                            f"(it has {sorted(p.subtask for p in senv.primitives)})")
    senv.initial = k
    act = lambda obs, k=k: torch.full((senv.num_envs, 1), float(k), device=e.sim.torch_device)  # noqa: E731
  elif mode == "heuristic":
    act = HeuristicScheduler(senv, lookahead=lookahead)
    results["lookahead"] = act.lookahead
  else:
    if scheduler_checkpoint is None:
      ckpt = latest_checkpoint(sched_dir)
    results["scheduler_checkpoint"] = os.path.basename(ckpt)
    cfg = checkpoint_infos(ckpt)["train_cfg"]
    runner = SchedulerRunner(senv, cfg, log_dir=None, device=e.sim.device)
    runner.load(ckpt, load_cfg=WEIGHTS_ONLY)  # also a compact checkpoint (no optimizer state)
    act = runner.get_inference_policy(device=e.sim.device)
  obs, _ = senv.reset_seeded(seeds, E)
  results["L_map"] = e.L_map
  N = senv.num_envs
  finished = torch.zeros(N, dtype=torch.bool)
  S = torch.zeros(N)
  switches = [[] for _ in range(N)]
  transitions = [[] for _ in range(N)]  # per world: (converged 0/1, seconds) of each transition that ended
  h = float(e.sim.mjm.opt.timestep)  # transition_steps counts physics steps
  rec = _record_world0(senv, video, fps, finished) if video else None  # world 0: the first seed's
  macro = senv.max_episode_length
  if seconds is not None:
    macro = max(1, min(macro, int(round(seconds / (e.dt * senv.interval)))))
  results["horizon_s"] = macro * senv.interval * e.dt
  ok = False
  try:
    with torch.inference_mode():
      for _ in range(macro):
        obs, _, dones, _ = senv.step(act(obs))
        # where each switch was decided (select's x, before the interval ran; a host copy of qpos
        # taken before the step would alias the live state on the CPU and give the x after it)
        x_switch = senv.last_switch_x.cpu()
        for i in torch.nonzero(senv.last_switched.cpu() & ~finished).flatten().tolist():
          switches[i].append(round(float(x_switch[i]), 3))
        ended = torch.nonzero(senv.transition_ended.cpu() & ~finished).flatten().tolist()
        if ended:
          t_ok, t_steps = e.sim.transition_ok.cpu(), e.sim.transition_steps.cpu()
          for i in ended:
            transitions[i].append([int(t_ok[i]), round(float(t_steps[i]) * h, 3)])
        d = dones.bool().cpu() & ~finished
        S = torch.where(d, e.last_episode_S.cpu(), S)
        finished |= d
        if bool(finished.all()):
          break
    ok = True
  finally:
    if rec is not None:  # the video appears only for a finished rollout
      senv.observer = None
      rec.close(keep=ok)
  if rec is not None:
    results["video"] = video
    results["video_frames"] = rec.frames
  S = torch.where(finished, S, (e.sim.qpos[:, 0].cpu() - e.x_map_start) / e.L_map)
  for g, seed in enumerate(seeds):
    s_list = [round(float(v), 4) for v in S[g * E:(g + 1) * E]]
    results["seeds"][str(seed)] = {"S": s_list, "median_S": statistics.median(s_list), "mean_S": statistics.mean(s_list),
                                   "switches": [len(s) for s in switches[g * E:(g + 1) * E]],
                                   "switch_x": switches[g * E:(g + 1) * E],
                                   "transitions": transitions[g * E:(g + 1) * E]}
  results["device"] = _card(e.sim.device)
  results["worlds"] = N
  results["wall_clock_s"] = round(time.monotonic() - t0, 1)  # env build, policy load and rollout
  return summarize(results)


def summarize(results: dict) -> dict:
  """Fills an evaluation's summary from its per-seed episodes (results["seeds"]): the median of
  the per-seed medians, their std across seeds, the mean S and the mean switches over every episode."""
  medians = [v["median_S"] for v in results["seeds"].values()]
  results["median_S"] = statistics.median(medians)
  results["std_S_across_seeds"] = statistics.pstdev(medians) if len(medians) > 1 else 0.0
  # the mean over every episode (each seed has as many): unlike the median, it sees a minority of
  # episodes that end far from the rest, e.g. a quarter in which a rule never switches
  results["mean_S"] = statistics.mean(episodes(results))
  results["mean_switches"] = statistics.mean(n for v in results["seeds"].values() for n in v["switches"])
  # each transition that ended: converged, or at the time limit, its locks engaged with the joints
  # still off their angles (evaluations saved before session 41 recorded none)
  ended = [t for v in results["seeds"].values() for ep in v.get("transitions", []) for t in ep]
  if any("transitions" in v for v in results["seeds"].values()):
    results["transitions"] = len(ended)
    results["transition_timeouts"] = sum(1 for ok, _ in ended if not ok)
    results["transition_s_median"] = statistics.median(s for _, s in ended) if ended else None
  return results


def transition_warning(results: dict) -> str | None:
  """A line for the user when transitions timed out: their locks engaged far from the new
  configuration's angles, which flipped car-leg's robot for 30 sessions unnoticed (RESULTS.md,
  session 40). None when every transition converged (or none was recorded)."""
  n, bad = results.get("transitions", 0), results.get("transition_timeouts", 0)
  if not bad:
    return None
  return (f"warning: {bad} of {n} transitions hit the time limit and engaged their locks unconverged; "
          "the task's transition gains (SchedulerParams kp, kd, tol_q, max_steps) may be too weak for the "
          "robot's weight (README, 'Using the simulator')")


def repeated_episode_warning(results: dict) -> str | None:
  """A line for the user when every episode of an evaluation ended at the same S: where the task
  starts every world alike (fly-walk-mount has no start randomisation) and the device's rollouts are
  deterministic (the CPU), N episodes are one, repeated, and their spread says nothing (RESULTS.md,
  session 41). None when the episodes differ, or there is only one."""
  S = episodes(results)
  if len(S) < 2 or max(S) - min(S) > 1e-9:
    return None
  return (f"warning: all {len(S)} episodes ended at the same S ({S[0]:.4f}): if the task starts every world alike "
          "and the rollouts are deterministic (the CPU), they are one episode repeated; spread the start with a task "
          "file (e.g. start_yaw, as docs/evaluations/fly-walk-mount/2026-12-24-cpu-s41/fwm_yaw.py)")


def evaluation_warnings(results: dict) -> list[str]:
  """What an evaluation should tell its user (evaluate.py prints them, compare.py's table lists
  them): timed-out transitions, and episodes that all ended alike."""
  return [w for w in (transition_warning(results), repeated_episode_warning(results)) if w]


# what makes two evaluations the same policy measured the same way (seeds aside)
POOL_KEYS = ("task", "mode", "policy", "subtask", "start_subtask", "controllers", "lookahead", "scheduler_checkpoint",
             "primitive_checkpoints", "L_map", "horizon_s", "device")


def pool(evaluations: list[dict], names: list[str] | None = None) -> dict:
  """One evaluation from several of the same policy on disjoint seeds (e.g. run in parallel on a
  GPU machine): their seeds together and the summary recomputed over all of them. Refused, naming
  the value: a different task, mode, policy, horizon, card (...: POOL_KEYS), a seed in two of them,
  or a different number of episodes a seed."""
  names = names or [f"evaluation {i}" for i in range(len(evaluations))]
  if not evaluations:
    raise EvaluationError("pool: no evaluations given")
  if len(names) != len(evaluations):
    raise EvaluationError(f"pool: {len(names)} names for {len(evaluations)} evaluations")
  first, out = evaluations[0], {k: v for k, v in evaluations[0].items() if k in POOL_KEYS}
  out["seeds"], out["worlds"], out["wall_clock_s"], out["pooled_from"] = {}, 0, 0.0, list(names)
  n_ep = len(next(iter(first["seeds"].values()))["S"])
  for name, ev in zip(names, evaluations):
    for k in POOL_KEYS:
      if ev.get(k) != first.get(k):
        raise EvaluationError(f"pool: {name} has {k} {ev.get(k)!r}, {names[0]} has {first.get(k)!r}: "
                              "only evaluations of one policy, measured the same way, pool")
    for seed, v in ev["seeds"].items():
      if seed in out["seeds"]:
        raise EvaluationError(f"pool: seed {seed} is in {name} and in an earlier one: pooled seeds must be disjoint")
      if len(v["S"]) != n_ep:
        raise EvaluationError(f"pool: {name} has {len(v['S'])} episodes at seed {seed}, {names[0]} has {n_ep}: "
                              "every seed must have as many")
      out["seeds"][seed] = v
    out["worlds"] += ev["worlds"]
    out["wall_clock_s"] += ev.get("wall_clock_s", 0.0)
  return summarize(out)


def episodes(results: dict) -> list[float]:
  """S of every episode of an evaluation, seed by seed."""
  return [x for v in results["seeds"].values() for x in v["S"]]


def lead(a: dict, b: dict) -> dict | None:
  """Evaluation a minus evaluation b over every episode: the median's and the mean's difference,
  each with its 95% bootstrap interval (difference_interval), and the episodes on each side; with
  "paired" (paired_difference_interval) where the two cover the same starts. None where a side has
  fewer than 2 episodes (no interval)."""
  ea, eb = episodes(a), episodes(b)
  if min(len(ea), len(eb)) < 2:
    return None
  out = {"median": difference_interval(ea, eb, "median"), "mean": difference_interval(ea, eb, "mean"),
         "episodes": [len(ea), len(eb)]}
  if (pairs := paired_episodes(a, b)) is not None:
    out["paired"] = paired_difference_interval(*pairs)
  return out


def paired_episodes(a: dict, b: dict) -> tuple[list[float], list[float]] | None:
  """The two evaluations' S in the same episode order, when every episode of one has its twin in
  the other: the same seeds with as many episodes each. A seed's world i starts from the same state
  in both (ReconfigEnv.reset_seeded), so episode i of a seed is the same start for either policy.
  None where the seeds or a seed's episode count differ."""
  sa, sb = a["seeds"], b["seeds"]
  if set(sa) != set(sb) or any(len(sa[k]["S"]) != len(sb[k]["S"]) for k in sa):
    return None
  return [x for k in sa for x in sa[k]["S"]], [x for k in sa for x in sb[k]["S"]]


def paired_difference_interval(a, b, level: float = 0.95, resamples: int = 10000, seed: int = 0) -> dict:
  """mean(a - b) over episodes paired by their start, with a percentile bootstrap interval that
  resamples the pairs, and the correlation of the two sides' S. Where the same start gives both
  policies alike episodes (the CPU, whose rollouts are deterministic: 115 of 144 fly-walk-mount
  starts ended alike, RESULTS.md session 42) the pairs' differences spread far less than the
  episodes do, and this interval is the narrower; where they are uncorrelated (a GPU: 0.03 on 640
  episodes, session 33) it is difference_interval's. Returns {"diff", "low", "high", "level",
  "resamples", "correlation", "pairs"}; correlation is None where a side is constant."""
  import numpy as np

  if not 0.0 < level < 1.0:
    raise EvaluationError(f"level must be in (0, 1), got {level!r}")
  a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
  if a.size != b.size:
    raise EvaluationError(f"paired_difference_interval needs as many episodes on each side, got {a.size} and {b.size}")
  if a.size < 2:
    raise EvaluationError(f"paired_difference_interval needs at least 2 pairs, got {a.size}")
  d = a - b
  low, high = _percentile_interval(lambda rng, n: d[rng.integers(0, d.size, (n, d.size))].mean(axis=1),
                                   resamples, level, seed)
  corr = float(np.corrcoef(a, b)[0, 1]) if a.std() > 0 and b.std() > 0 else None
  return {"diff": float(d.mean()), "low": float(low), "high": float(high), "level": level, "resamples": resamples,
          "correlation": corr, "pairs": int(d.size)}


def format_difference(r: dict) -> str:
  """A difference_interval as text: '+0.0170 [+0.0036, +0.0308]'."""
  return f"{r['diff']:+.4f} [{r['low']:+.4f}, {r['high']:+.4f}]"


def format_lead(d: dict) -> str:
  """A lead() as text: 'L% bootstrap intervals over N and M episodes: median ..., mean ...', and the
  paired interval where the episodes pair up."""
  text = (f"{d['median']['level']:.0%} bootstrap intervals over {d['episodes'][0]} and {d['episodes'][1]} episodes: "
          f"median {format_difference(d['median'])}, mean {format_difference(d['mean'])}")
  if p := d.get("paired"):
    r = "n/a" if p["correlation"] is None else f"{p['correlation']:.2f}"
    text += f"; paired by start ({p['pairs']} pairs, correlation {r}): mean {format_difference(p)}"
  return text


def difference_interval(a, b, statistic: str = "median", level: float = 0.95, resamples: int = 10000,
                        seed: int = 0) -> dict:
  """statistic(a) - statistic(b) for two sets of episodes' S, with a percentile bootstrap interval
  at `level`, each set resampled on its own. On a GPU two policies' episodes from the same start
  states were found uncorrelated (0.03 on 640 fly-walk-mount episodes), so this is the interval that
  always applies; paired_difference_interval is the tighter one where episodes pair up.
  statistic: "median" or "mean". Returns {"diff", "low", "high", "level", "resamples"}."""
  import numpy as np

  stats = {"median": np.median, "mean": np.mean}
  if statistic not in stats:
    raise EvaluationError(f"statistic must be one of {tuple(stats)}, got {statistic!r}")
  if not 0.0 < level < 1.0:
    raise EvaluationError(f"level must be in (0, 1), got {level!r}")
  a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
  if a.size < 2 or b.size < 2:
    raise EvaluationError(f"difference_interval needs at least 2 episodes on each side, got {a.size} and {b.size}")
  f = stats[statistic]
  low, high = _percentile_interval(
    lambda rng, n: f(a[rng.integers(0, a.size, (n, a.size))], axis=1) - f(b[rng.integers(0, b.size, (n, b.size))], axis=1),
    resamples, level, seed)
  return {"diff": float(f(a) - f(b)), "low": float(low), "high": float(high), "level": level, "resamples": resamples}


def _percentile_interval(draw, resamples: int, level: float, seed: int) -> tuple[float, float]:
  """The `level` percentile interval of `resamples` bootstrap statistics; draw(rng, n) returns n of
  them. They are drawn in blocks of 1000 (1000 x episodes at a time), from one generator seeded
  with `seed`, so an interval is reproducible."""
  import numpy as np

  rng, stats = np.random.default_rng(seed), np.empty(resamples)
  for lo in range(0, resamples, 1000):
    n = min(1000, resamples - lo)
    stats[lo:lo + n] = draw(rng, n)
  q = (1.0 - level) / 2.0
  low, high = np.quantile(stats, [q, 1.0 - q])
  return float(low), float(high)


def _record_world0(senv, path: str, fps: int, finished: torch.Tensor):
  """Hooks a Recorder on the scheduler env's control steps: world 0 until its episode ends."""
  from l2r_warp.viz import open_recorder, robot_span

  e = senv.env
  every = max(1, int(round(1.0 / (fps * e.dt))))
  rec = open_recorder(e.sim.mjm, path, 1.0 / (e.dt * every), distance=3 * robot_span(e.sim.xpos[0].cpu().numpy()))
  count = [0]

  def observe(dones):
    if finished[0] or count[0] < 0:
      return
    if count[0] % every == 0:
      rec.add(e.sim.qpos[0].cpu().numpy(), e.sim.qvel[0].cpu().numpy())
    count[0] = -1 if bool(dones[0]) else count[0] + 1  # world 0's episode is over: stop

  senv.observer = observe
  return rec


def write_json(results: dict, path: str) -> None:
  """Atomic: a temporary file renamed into place."""
  import json

  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  tmp = f"{path}.tmp-{os.getpid()}"
  with open(tmp, "w") as f:
    json.dump(results, f, indent=1)
  os.replace(tmp, path)

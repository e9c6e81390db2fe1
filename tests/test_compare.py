"""Comparing evaluations without a simulator: pooling saved evaluate.py JSONs over seeds, and
bootstrap intervals of the difference between two policies' S (scripts/compare.py)."""

import json
import math
import os
import statistics
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "scripts"))

from l2r_warp.evaluation import (EvaluationError, difference_interval, format_difference, format_lead, lead,  # noqa: E402
                                 paired_difference_interval, paired_episodes, pool, repeated_episode_warning,
                                 summarize)


def fake_eval(mode, seeds: dict, policy="run", device="cpu", horizon=40.0, switches=1):
  """An evaluate.py JSON from given S per seed (each seed's median and mean as evaluate writes them)."""
  r = {"task": "fly-walk-mount", "mode": mode, "policy": policy, "L_map": 245.0, "horizon_s": horizon, "device": device,
       "worlds": sum(len(s) for s in seeds.values()), "wall_clock_s": 10.0, "seeds": {}}
  for seed, S in seeds.items():
    S = [round(float(x), 4) for x in S]
    r["seeds"][str(seed)] = {"S": S, "median_S": statistics.median(S), "mean_S": statistics.mean(S),
                             "switches": [switches] * len(S), "switch_x": [[50.0] * switches] * len(S)}
  return summarize(r)


def test_difference_interval_matches_the_normal_closed_form():
  rng = np.random.default_rng(1)
  n, sigma = 4000, 0.1
  a, b = rng.normal(0.50, sigma, n), rng.normal(0.48, sigma, n)
  m = difference_interval(a, b, "mean", resamples=4000)
  assert abs(m["diff"] - (a.mean() - b.mean())) < 1e-12
  # the mean's standard error: sqrt(var_a / n_a + var_b / n_b); the 95% half-width is 1.96 of it
  se = math.sqrt(a.var(ddof=1) / n + b.var(ddof=1) / n)
  half = (m["high"] - m["low"]) / 2
  assert abs(half / (1.96 * se) - 1) < 0.1, (half, 1.96 * se)
  assert abs((m["high"] + m["low"]) / 2 - m["diff"]) < 0.2 * se  # centred on the difference
  assert m["low"] > 0  # a 0.02 gap at 4000 episodes a side: se 0.0022, the interval clears 0
  # the median's standard error for a normal: sqrt(pi / 2) sigma / sqrt(n) a side
  md = difference_interval(a, b, "median", resamples=4000)
  assert abs(md["diff"] - (np.median(a) - np.median(b))) < 1e-12
  se_med = math.sqrt(math.pi / 2) * sigma * math.sqrt(2 / n)
  assert abs((md["high"] - md["low"]) / 2 / (1.96 * se_med) - 1) < 0.15
  # the same episodes on both sides: a difference of 0 and an interval around it
  same = difference_interval(a, a, "mean", resamples=2000)
  assert same["diff"] == 0 and same["low"] < 0 < same["high"]
  # the interval is a 95% one: at 99% it is wider
  wide = difference_interval(a, b, "mean", level=0.99, resamples=4000)
  assert wide["high"] - wide["low"] > m["high"] - m["low"]


def test_difference_interval_refuses_bad_input():
  with pytest.raises(EvaluationError, match="statistic must be one of"):
    difference_interval([0.1, 0.2], [0.1, 0.2], "mode")
  with pytest.raises(EvaluationError, match=r"level must be in \(0, 1\), got 95"):
    difference_interval([0.1, 0.2], [0.1, 0.2], level=95)
  with pytest.raises(EvaluationError, match="at least 2 episodes on each side, got 1 and 2"):
    difference_interval([0.1], [0.1, 0.2])


def test_paired_interval_matches_the_closed_form_and_sees_what_the_unpaired_cannot():
  """Two policies whose episodes from the same start end alike (the CPU's deterministic rollouts),
  the first 0.004 ahead: the pairs' differences have sd 0.02, so the paired mean's 95% half-width is
  1.96 x 0.02 / sqrt(n); the unpaired interval sees the episodes' spread of 0.1 and includes 0."""
  rng = np.random.default_rng(2)
  n = 2000
  b = rng.normal(0.45, 0.1, n)
  a = b + 0.004 + rng.normal(0.0, 0.02, n)
  p = paired_difference_interval(a, b, resamples=4000)
  assert p["diff"] == pytest.approx(float((a - b).mean()), abs=1e-12) and p["pairs"] == n
  half = (p["high"] - p["low"]) / 2
  closed = 1.96 * float((a - b).std(ddof=1)) / math.sqrt(n)
  assert abs(half / closed - 1) < 0.1, (half, closed)
  assert p["low"] > 0
  # correlation: var(b) / sqrt(var(b) (var(b) + 0.02^2)) = 0.1 / sqrt(0.0104) = 0.981
  assert p["correlation"] == pytest.approx(0.1 / math.sqrt(0.0104), abs=0.01)
  u = difference_interval(a, b, "mean", resamples=4000)
  assert u["low"] < 0 < u["high"]
  # the same through lead(): evaluations over the same seeds and episode counts pair up
  ea = fake_eval("hierarchy", {0: a[:1000], 1: a[1000:]})
  eb = fake_eval("heuristic", {0: b[:1000], 1: b[1000:]})
  d = lead(ea, eb)
  assert d["paired"]["low"] > 0 and d["mean"]["low"] < 0
  assert "paired by start (2000 pairs, correlation 0.98): mean +0.00" in format_lead(d)
  # other seeds or another episode count: no pairs, no paired interval
  assert paired_episodes(ea, fake_eval("heuristic", {0: b[:1000], 2: b[1000:]})) is None
  assert "paired" not in lead(ea, fake_eval("heuristic", {0: b[:1000], 1: b[1000:1999]}))
  with pytest.raises(EvaluationError, match="as many episodes on each side, got 3 and 2"):
    paired_difference_interval([0.1, 0.2, 0.3], [0.1, 0.2])
  with pytest.raises(EvaluationError, match="at least 2 pairs, got 1"):
    paired_difference_interval([0.1], [0.2])
  with pytest.raises(EvaluationError, match=r"level must be in \(0, 1\), got 95"):
    paired_difference_interval([0.1, 0.2], [0.1, 0.2], level=95)
  # a constant side has no correlation
  assert paired_difference_interval([0.5, 0.5, 0.5], [0.1, 0.2, 0.3], resamples=100)["correlation"] is None


def test_episodes_that_all_ended_alike_are_flagged():
  """On the CPU fly-walk-mount's episodes from the map's start are one episode repeated: every world
  of every seed ends at the same S. The evaluation says so; varied episodes, or a single one, do not."""
  same = fake_eval("hierarchy", {0: [0.4368, 0.4368], 1: [0.4368, 0.4368]})
  assert "all 4 episodes ended at the same S (0.4368)" in repeated_episode_warning(same)
  assert repeated_episode_warning(fake_eval("hierarchy", {0: [0.4368, 0.4368], 1: [0.4368, 0.4369]})) is None
  assert repeated_episode_warning(fake_eval("hierarchy", {0: [0.4368]})) is None


def test_pool_joins_seeds_and_recomputes_the_summary():
  a = fake_eval("heuristic", {0: [0.1, 0.2, 0.9], 1: [0.3, 0.4, 0.5]})
  b = fake_eval("heuristic", {2: [0.6, 0.7, 0.8]})
  p = pool([a, b], ["a.json", "b.json"])
  assert sorted(p["seeds"], key=int) == ["0", "1", "2"] and p["worlds"] == 9 and p["pooled_from"] == ["a.json", "b.json"]
  assert p["median_S"] == pytest.approx(0.4)  # per-seed medians 0.2, 0.4, 0.7
  assert p["mean_S"] == pytest.approx(4.5 / 9)
  assert p["std_S_across_seeds"] == pytest.approx(statistics.pstdev([0.2, 0.4, 0.7]))
  with pytest.raises(EvaluationError, match="seed 0 is in b.json and in an earlier one"):
    pool([a, fake_eval("heuristic", {0: [0.1, 0.2, 0.3]})], ["a.json", "b.json"])
  with pytest.raises(EvaluationError, match="b.json has device 'NVIDIA H200', a.json has 'cpu'"):
    pool([a, fake_eval("heuristic", {2: [0.1, 0.2, 0.3]}, device="NVIDIA H200")], ["a.json", "b.json"])
  with pytest.raises(EvaluationError, match="b.json has mode 'hierarchy'"):
    pool([a, fake_eval("hierarchy", {2: [0.1, 0.2, 0.3]})], ["a.json", "b.json"])
  with pytest.raises(EvaluationError, match="1 names for 2 evaluations"):
    pool([a, b], ["a.json"])
  with pytest.raises(EvaluationError, match="no evaluations given"):
    pool([])
  with pytest.raises(EvaluationError, match="b.json has 2 episodes at seed 2, a.json has 3"):
    pool([a, fake_eval("heuristic", {2: [0.1, 0.2]})], ["a.json", "b.json"])


def test_lead_is_the_intervals_over_every_episode():
  a = fake_eval("hierarchy", {0: [0.5, 0.6, 0.7], 1: [0.4, 0.5, 0.9]})
  b = fake_eval("heuristic", {0: [0.3, 0.4, 0.5], 1: [0.2, 0.4, 0.6]})
  d = lead(a, b)
  assert d["episodes"] == [6, 6]
  assert d["median"] == difference_interval([0.5, 0.6, 0.7, 0.4, 0.5, 0.9], [0.3, 0.4, 0.5, 0.2, 0.4, 0.6], "median")
  assert d["mean"]["diff"] == pytest.approx(3.6 / 6 - 2.4 / 6)
  assert format_difference({"diff": 0.017, "low": -0.0036, "high": 0.0308}) == "+0.0170 [-0.0036, +0.0308]"
  assert lead(fake_eval("hierarchy", {0: [0.5]}), b) is None  # one episode: no interval


def test_compare_saved_evaluations(tmp_path, capsys):
  from compare import main as compare_main

  rng = np.random.default_rng(0)
  files = {}
  # the hierarchy 0.03 ahead of the rule, which is 0.2 ahead of the primitive; 400 episodes each, 2 files each
  for name, mode, mu in (("h", "hierarchy", 0.46), ("r", "heuristic", 0.43), ("p", "primitive", 0.23)):
    for part, seeds in (("a", (0, 1)), ("b", (2, 3))):
      f = tmp_path / f"{name}_{part}.json"
      f.write_text(json.dumps(fake_eval(mode, {s: rng.normal(mu, 0.05, 100) for s in seeds})))
      files[name, part] = str(f)
  pair = lambda n: f"{files[n, 'a']},{files[n, 'b']}"  # noqa: E731
  out = tmp_path / "c.json"
  assert compare_main(["--evaluations", f"hierarchy={pair('h')}", f"heuristic={pair('r')}",
                       f"primitive 0 (plane)={pair('p')}", "--json", str(out), "--markdown", str(tmp_path / "c.md")]) == 0
  c = json.loads(out.read_text())
  assert c["task"] == "fly-walk-mount" and list(c["runs"]) == ["hierarchy", "heuristic", "primitive 0 (plane)"]
  assert len(c["runs"]["hierarchy"]["seeds"]) == 4 and c["best_primitive"] == "primitive 0 (plane)"
  assert c["hierarchy_beats"] == {"best_primitive": True, "heuristic": True}
  d = c["hierarchy_minus"]["heuristic"]
  assert d["episodes"] == [400, 400] and 0 < d["mean"]["low"] < 0.03 < d["mean"]["high"] < 0.04
  # the rows cover the same starts, so the paired interval is there too (independent draws here: it
  # agrees with the unpaired one)
  assert abs(d["paired"]["correlation"]) < 0.15 and d["paired"]["diff"] == pytest.approx(d["mean"]["diff"])
  assert c["hierarchy_beats_at_95"] == {"best_primitive": {"median": True, "mean": True, "paired": True},
                                        "heuristic": {"median": True, "mean": True, "paired": True}}
  assert "Hierarchy minus heuristic, 95% bootstrap intervals over 400 and 400 episodes" in (tmp_path / "c.md").read_text()
  # one episode a side gives no interval, and no verdict at 95%, but the table still comes out
  one = {n: tmp_path / f"{n}_1.json" for n in ("h", "r")}
  one["h"].write_text(json.dumps(fake_eval("hierarchy", {0: [0.5]})))
  one["r"].write_text(json.dumps(fake_eval("heuristic", {0: [0.4]})))
  assert compare_main(["--evaluations", f"hierarchy={one['h']}", f"heuristic={one['r']}", "--json", str(out)]) == 0
  c1 = json.loads(out.read_text())
  assert c1["hierarchy_minus"] == {} and c1["hierarchy_beats_at_95"]["heuristic"] == {"median": None, "mean": None,
                                                                                               "paired": None}
  assert c1["hierarchy_beats"] == {"best_primitive": None, "heuristic": True}
  # a row whose episodes all ended alike is flagged under the table
  one["r"].write_text(json.dumps(fake_eval("heuristic", {0: [0.4, 0.4]})))
  one["h"].write_text(json.dumps(fake_eval("hierarchy", {0: [0.5, 0.6]})))
  assert compare_main(["--evaluations", f"hierarchy={one['h']}", f"heuristic={one['r']}", "--json", str(out)]) == 0
  assert "heuristic: warning: all 2 episodes ended at the same S (0.4000)" in capsys.readouterr().out
  # refusals, by name: a name that is not a row kind, a mode the name does not say, seeds that differ,
  # a rollout flag that would do nothing, a task file's evaluations without the task file
  filed = tmp_path / "filed.json"
  filed.write_text(json.dumps({**fake_eval("hierarchy", {0: [0.5, 0.6]}), "task": "fly-walk-mount-yaw"}))
  for argv, msg in (([f"best={pair('h')}"], "the name must be 'hierarchy', or start with"),
                    ([f"hierarchy={pair('r')}"], "is a 'heuristic' evaluation, the name says 'hierarchy'"),
                    ([f"hierarchy={pair('h')}", f"heuristic={files['r', 'a']}"], "heuristic has seeds [0, 1], hierarchy has [0, 1, 2, 3]"),
                    ([f"hierarchy={pair('h')}", "--seeds", "5"], "--seeds has no effect with --evaluations"),
                    ([f"hierarchy={pair('h')}", "--task", "car-leg-stairs"], "but the evaluations are of 'fly-walk-mount'"),
                    ([f"hierarchy={tmp_path / 'none.json'}"], "cannot read"),
                    ([f"hierarchy={filed}"], "task 'fly-walk-mount-yaw', which is not registered (registered: fly-walk-mount, "),
                    ([f"hierarchy={pair('h')}", f"heuristic={pair('r')}", f"heuristic={pair('r')}"], "the name 'heuristic' is given twice")):
    capsys.readouterr()
    with pytest.raises(SystemExit):
      compare_main(["--evaluations", *argv, "--json", str(out)])
    assert msg in capsys.readouterr().err, msg
  with pytest.raises(SystemExit):  # neither a run to roll out nor saved evaluations
    compare_main(["--json", str(out)])
  assert "--policy is required (or --evaluations)" in capsys.readouterr().err

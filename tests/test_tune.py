"""spreadlab tune: the same search for every learner, on seeds the comparison never uses."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from spreadlab import compare, tune
from spreadlab.algos import ALGOS
from spreadlab.analysis.tables import markdown
from spreadlab.config import ConfigError

TINY = ["env.compile=false", "train.eval_episodes=10"]
RESULTS = Path(__file__).resolve().parents[1] / "results"
TUNED = sorted(RESULTS.glob("tune_*.json"))
"""The published searches that chose each learner's defaults (results/tune_ALGO.json)."""


def spreadlab(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "spreadlab.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)


@pytest.mark.parametrize("algo", list(tune.SPACES))
def test_every_space_holds_its_start_and_defaults_and_every_point_is_a_valid_run(algo, tmp_path):
    defaults = ALGOS[algo].config()
    assert set(tune.BASE[algo]) == set(tune.SPACES[algo])
    for key, values in tune.SPACES[algo].items():
        assert hasattr(defaults, key), key  # a key of the algorithm
        assert tune.BASE[algo][key] in values and getattr(defaults, key) in values, key
    points = tune.sample_points(algo, 8)
    assert points[0] == tune.BASE[algo] and len(points) == 8
    drawn = [tuple(p.values()) for p in points[1:]]
    assert len(set(drawn)) == 7  # no point twice
    assert tuple(tune.BASE[algo].values()) not in drawn  # the start is point c0 only
    assert tune.sample_points(algo, 8) == points  # the same draw every time
    jobs = tune.plan(tmp_path, algo, points, (100, 101), 6400, 20, [])  # every point resolves
    assert [j.run_dir.relative_to(tmp_path).as_posix() for j in jobs[:3]] == [
        "c0/s100", "c0/s101", "c1/s100"]  # fmt: skip
    assert {j.cfg.seed for j in jobs} == {100, 101}
    assert {j.cfg.train.final_eval_episodes for j in jobs} == {20}


@pytest.mark.parametrize("algo", list(tune.DRAWN_AS))
def test_a_family_tries_the_same_changes_from_each_learner_s_own_start(algo):
    # QMIX's search once drew its own points (its start and space differed from VDN's and
    # IQL's) and never tried the schedule that moved both of them from 0.0 to 0.3-0.5.
    lead = tune.DRAWN_AS[algo]
    assert tune.SPACES[algo] == tune.SPACES[lead]
    own, start = tune.BASE[algo], tune.BASE[lead]
    theirs = tune.sample_points(lead, 8)
    expected = [{**own, **{k: v for k, v in p.items() if v != start[k]}} for p in theirs]
    assert tune.sample_points(algo, 8) == expected


def test_a_longer_family_draw_skips_what_would_repeat_a_point():
    # Far enough into IQL's draw that some of its points map onto one QMIX point (a change of
    # tau to 0.001, QMIX's own start, and the same point without it).
    points = tune.sample_points("qmix", 300)
    drawn = [tuple(p.values()) for p in points]
    assert len(points) == 300 and len(set(drawn)) == 300
    assert all(list(p) == list(tune.SPACES["qmix"]) for p in points)  # every key, in order
    assert {p["target_tau"] for p in points} == {0.001, 0.005, 0.05}  # never IQL's start, 0.01


def test_a_learner_drawn_as_another_must_share_its_space(monkeypatch):
    monkeypatch.setitem(tune.SPACES, "qmix", {**tune.SPACES["iql"], "mixing_embed": (32, 64)})
    with pytest.raises(ValueError, match="qmix is drawn as iql but their spaces differ"):
        tune.sample_points("qmix", 3)


def test_qmix_tries_vdn_s_chosen_changes_at_its_own_target_step():
    vdn = json.loads((RESULTS / "tune_vdn.json").read_text())
    changes = {k: v for k, v in vdn["chosen_settings"].items() if v != tune.BASE["vdn"][k]}
    assert changes and "target_tau" not in changes
    assert {**tune.BASE["qmix"], **changes} in tune.sample_points("qmix", 8)


@pytest.mark.parametrize("path", TUNED, ids=[p.stem for p in TUNED])
def test_each_published_search_is_the_one_the_same_command_draws_now(path):
    data = json.loads(path.read_text())
    assert [p["settings"] for p in data["points"]] == tune.sample_points(
        data["algo"], data["configs"]
    )
    assert data["base"] == tune.BASE[data["algo"]]


def test_a_space_smaller_than_the_count_gives_every_point_once(monkeypatch):
    monkeypatch.setitem(tune.SPACES, "ippo", {"lr": (3e-4, 1e-3, 2e-3)})
    monkeypatch.setitem(tune.BASE, "ippo", {"lr": 1e-3})
    points = tune.sample_points("ippo", 10)
    assert points[0] == {"lr": 1e-3} and sorted(p["lr"] for p in points[1:]) == [3e-4, 2e-3]


def test_more_configs_extend_the_same_search():
    assert tune.sample_points("qmix", 12)[:5] == tune.sample_points("qmix", 5)


def test_tune_chooses_by_success_and_a_failing_point_scores_nothing(tmp_path, monkeypatch):
    # Two points: the start (lr 1e-3), and lr 1e30 (diverges: the run fails as non-finite).
    monkeypatch.setitem(tune.SPACES, "ippo", {"lr": (1e-3, 1e30)})
    monkeypatch.setitem(tune.BASE, "ippo", {"lr": 1e-3})
    messages: list[str] = []
    result = tune.tune(tmp_path, "ippo", 2, (100,), 3200, 20, TINY, say=messages.append)
    c0, c1 = result["points"]
    assert c1["settings"] == {"lr": 1e30} and math.isnan(c1["success"])
    assert result["chosen"] == "c0" and result["chosen_settings"] == {"lr": 1e-3}
    assert len(result["failures"]) == 1 and "non-finite" in result["failures"][0]
    saved = json.loads((tmp_path / "tune.json").read_text())
    assert saved["chosen"] == "c0" and saved["budget"] == 3200 and saved["seeds"] == [100]
    for key in ("command", "commit", "date", "machine"):
        assert key in saved  # a results file says where its figures come from
    assert math.isfinite(c0["success"]) and c0["per_seed"]["100"]["coverage"] >= 0
    # Its docs table: the chosen start in bold, the diverged point failed.
    lines = markdown(saved["tables"]["tune"])
    assert lines[2].startswith("| **c0** | the starting point | ")
    assert lines[3:] == ["| c1 | `lr=1e+30` | failed | - | - |"]


def test_tune_end_to_end_writes_its_results_and_a_rerun_trains_nothing(tmp_path):
    out = tmp_path / "tune"
    args = ["tune", "iql", "--configs", "2", "--seeds", "100,101", "--budget", "1600",
            "--episodes", "20", "--out", str(out), "--json", *TINY]  # fmt: skip
    done = spreadlab(*args)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert [p["point"] for p in result["points"]] == ["c0", "c1"]
    assert result["chosen"] in ("c0", "c1") and result["command"].startswith("spreadlab tune iql")
    for point in ("c0", "c1"):
        for seed in ("s100", "s101"):
            final = json.loads((out / point / seed / "eval" / "final_greedy.json").read_text())
            assert final["episodes"] == 20
    again = spreadlab(*args)
    assert again.returncode == 0 and again.stderr.count("finished earlier, kept") == 4
    assert json.loads(again.stdout)["points"] == result["points"]


def test_the_tune_table_marks_the_chosen_point_and_a_failed_one():
    points = [
        {"point": "c0", "settings": {"lr": 0.001, "n_step": 3}, "success": 0.5, "coverage": 0.71,
         "env_steps_per_s": 9e3},
        {"point": "c1", "settings": {"lr": 0.002, "n_step": 5}, "success": 0.6234,
         "coverage": 0.8, "env_steps_per_s": 12345.6},
        {"point": "c2", "settings": {"lr": 1e30}, "success": None, "coverage": None,
         "env_steps_per_s": None},
    ]  # fmt: skip
    data = {"seeds": [100, 101], "points": points, "chosen": "c1",
            "base": {"lr": 0.001, "n_step": 3}}  # fmt: skip
    assert markdown(tune.result_tables(data)["tune"]) == [
        "| point | settings | success (seeds 100, 101) | coverage | env steps/s |",
        "|---|---|---:|---:|---:|",
        "| c0 | the starting point | 0.500 | 0.710 | 9,000 |",
        "| **c1** | `lr=0.002`, `n_step=5` | 0.623 | 0.800 | 12,346 |",
        "| c2 | `lr=1e+30` | failed | - | - |",
    ]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["random"], "no search space for 'random'"),
        (["ippo", "algo.lr=1"], "algo.lr: tune takes env.*, train.* and log.* settings"),
        (["ippo", "--seeds", "x"], "expected integers separated by commas"),
        (["ippo", "env.n_agents=0"], "env.n_agents"),
        (["ippo", "--seeds", "100,100"], "--seeds: each seed once"),
        (["ippo", "train.final_eval_episodes=9"], "set by tune itself"),
    ],
)
def test_bad_tune_input_is_one_line_and_writes_nothing(tmp_path, args, message):
    out = tmp_path / "t"
    done = spreadlab("tune", *args, "--out", str(out))
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert message in done.stderr
    assert not out.exists()


def test_sample_points_refuses_what_it_cannot_search():
    with pytest.raises(ConfigError, match="no search space"):
        tune.sample_points("scripted", 3)
    with pytest.raises(ConfigError, match="--configs must be >= 1"):
        tune.sample_points("ippo", 0)


@pytest.mark.parametrize("path", TUNED, ids=[p.stem for p in TUNED])
def test_each_learner_s_defaults_are_the_settings_its_search_chose(path):
    data = json.loads(path.read_text())
    assert data["chosen"] is not None, f"{path.name}: the search chose nothing"
    chosen = data["chosen_settings"]  # every key of the space
    assert set(chosen) == set(tune.SPACES[data["algo"]])
    defaults = ALGOS[data["algo"]].config()
    assert {key: getattr(defaults, key) for key in chosen} == chosen


def test_the_searches_and_the_comparison_train_for_the_published_budget():
    # The comparison is held at the budget the defaults were chosen at: a change to either
    # default leaves the published searches (and so the defaults) measured at another one.
    budgets = {json.loads(p.read_text())["budget"] for p in TUNED}
    assert budgets == {tune.DEFAULT_BUDGET} == {compare.DEFAULT_BUDGET}

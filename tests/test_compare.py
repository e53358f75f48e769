"""spreadlab compare: the plan, the table from the runs, the JSON, reruns and bad input."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from spreadlab.analysis.runs import Run
from spreadlab.analysis.tables import markdown
from spreadlab.compare import (
    COLUMNS,
    DOCS_COLUMNS,
    DOCS_DETAIL_COLUMNS,
    FINAL_METRICS,
    MPE2_METRICS,
    TRAINING_METRICS,
    critic_loss,
    curve,
    curve_bounds,
    curves,
    parse_algos,
    plan,
    reached,
    result_tables,
    table,
)
from spreadlab.config import ConfigError

TINY = ["env.compile=false", "train.eval_episodes=20", "train.final_eval_episodes=50"]


def spreadlab(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "spreadlab.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)


def fake_run(successes: list[float | None], final: dict[str, float], seconds: float = 2.0) -> Run:
    rows = []
    for i, value in enumerate(successes, start=1):
        row = {"iteration": i, "train/env_steps": 1000 * i, "time/rollout_s": seconds / 2,
               "time/update_s": seconds / 2, "time/elapsed_s": 99.0 * i}  # fmt: skip
        if value is not None:
            row["eval/success"] = value
        rows.append(row)
    run = Run(Path("/nonexistent"), {"algo": {"name": "ippo"}}, rows, {"status": "finished"})
    run.__dict__["final_eval"] = final  # the cached property, as if read from eval/
    return run


def test_the_critic_loss_is_where_training_ended():
    run = fake_run([None] * 20, {})
    for i, row in enumerate(run.rows):  # a TD loss that grows 1, 2, ..., 20
        row["loss/td"] = float(i + 1)
    assert critic_loss(run) == pytest.approx((19 + 20) / 2)  # the last 10%: 2 of 20 rows
    assert math.isnan(critic_loss(fake_run([0.5], {})))  # nothing logged: n/a, not 0


def test_time_to_a_level_is_the_first_evaluation_that_reached_it():
    run = fake_run([None, 0.5, None, 0.85, 0.95], {})
    # Seconds are training seconds (rollout + update: 2 per row), not time/elapsed_s.
    assert reached(run, 0.8) == (4000.0, 8.0)
    assert reached(run, 0.9) == (5000.0, 10.0)
    assert all(math.isnan(v) for v in reached(run, 0.99))


def test_the_learning_curve_averages_the_evaluations_in_each_fifth_of_the_budget():
    assert curve_bounds(10_000) == [(0, 2000), (2000, 4000), (4000, 6000), (6000, 8000),
                                    (8000, 10_000)]  # fmt: skip
    # Evaluations at 1k, 2k, ..., 11k env steps (the last iteration one past the budget).
    run = fake_run([0.1, 0.3, None, 0.4, 0.5, 0.5, 0.6, 0.8, 0.7, 0.9, 1.0], {})
    assert curve(run, 10_000) == pytest.approx([0.2, 0.4, 0.5, 0.7, (0.7 + 0.9 + 1.0) / 3])
    # A budget not a multiple of 5: each evaluation in the share whose rounded bounds hold it.
    assert curve_bounds(7) == [(0, 1), (1, 3), (3, 4), (4, 6), (6, 7)]
    odd = fake_run([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7], {})
    for steps, row in enumerate(odd.rows, start=1):
        row["train/env_steps"] = steps
    assert curve(odd, 7) == pytest.approx([0.1, 0.25, 0.4, 0.55, 0.7])
    early = fake_run([0.5, 0.7], {})  # a run that evaluated only in the first fifth
    assert curve(early, 10_000)[0] == pytest.approx(0.6)
    assert all(math.isnan(v) for v in curve(early, 10_000)[1:])
    late = fake_run([None] * 9 + [0.9], {})
    scripted = fake_run([0.9], {})  # a reference: evaluated once, having trained nothing
    scripted.rows[0]["train/env_steps"] = 0
    silent = fake_run([None] * 3, {})  # trained, never evaluated
    found = curves({"ippo": [run, late], "scripted": [scripted], "mappo": [silent]}, 10_000)
    assert list(found["algos"]) == ["ippo"]  # no curve where nothing trained or evaluated
    last = found["algos"]["ippo"][-1]
    assert last["mean"] == pytest.approx((2.6 / 3 + 0.9) / 2) and last["n"] == 2
    assert found["algos"]["ippo"][0]["n"] == 1  # the late run has nothing there
    # The change over the last fifth, per seed, over the seeds that have both fifths.
    assert found["last_change"]["ippo"]["mean"] == pytest.approx(2.6 / 3 - 0.7)
    assert found["last_change"]["ippo"]["n"] == 1


def test_table_aggregates_the_final_evaluations_over_seeds():
    runs = [
        fake_run([0.9], {"success": 0.8, "agent_return": -10.0}),
        fake_run([0.1], {"success": 0.6, "agent_return": -12.0}),
    ]
    stats = table({"ippo": runs})["ippo"]
    assert set(stats) == {*FINAL_METRICS, *MPE2_METRICS, *TRAINING_METRICS}
    assert stats["success"].mean == pytest.approx(0.7)
    assert stats["success"].std == pytest.approx(math.sqrt(0.02))  # sample std (ddof 1)
    assert stats["agent_return"].mean == pytest.approx(-11.0)
    # Only one seed reached 0.8; the other is left out, and n says so.
    assert stats["env_steps_to_0.8"].n == 1 and stats["env_steps_to_0.8"].mean == 1000.0
    assert stats["entropy"].n == 0  # no seed has it: n/a, not 0
    assert stats["env_steps_per_s"].mean == pytest.approx(1000 / 2.0)
    assert stats["train_minutes"].mean == pytest.approx(2.0 / 60)  # the budget in wall-clock


def test_the_docs_tables_from_a_compare_results_file():
    def stats(mean, std, n=2, iqm=None):
        return {"mean": mean, "std": std, "iqm": mean if iqm is None else iqm,
                "ci_low": mean - 0.1, "ci_high": mean + 0.1, "n": n}  # fmt: skip

    none = {"mean": None, "std": None, "iqm": None, "ci_low": None, "ci_high": None, "n": 0}
    ippo = {"success": stats(0.8554, 0.011), "success_mpe2": stats(0.85, 0.01),
            "coverage": stats(0.937, 0.005), "agent_return": stats(-7.861, 0.16),
            "env_steps_to_0.8": stats(614400, 102400, n=1.0), "seconds_to_0.8": stats(55, 8, n=1),
            "env_steps_per_s": stats(11516.4, 502), "train_minutes": stats(4.34, 0.2)}  # fmt: skip
    rand = {**{k: stats(0.0, 0.0) for k in ippo}, "env_steps_to_0.8": none}
    p = {"p": 1.0, "ci_low": 0.75, "ci_high": 1.0}
    data = {"seeds": 2, "table": {"ippo": ippo, "random": rand},
            "improvement": {"reference": "ippo", "rows": {"random": {"success": p}}}}  # fmt: skip
    main = markdown(result_tables(data)["compare"])
    assert main[0] == (
        "| algo | success | success on mpe2 | coverage | agent return | env steps to 0.8 | "
        "s to 0.8 | train env steps/s | train min | success IQM [95% CI] |"
    )
    assert main[1] == "|---|" + "---:|" * 9
    # Fewer seeds than run (k/n) are said; a metric no seed has is n/a.
    assert main[2] == (
        "| ippo | 0.855 ± 0.011 | 0.850 ± 0.010 | 0.937 ± 0.005 | -7.86 ± 0.16 | "
        "614,400 ± 102,400 (1/2) | 55 ± 8 (1/2) | 11,516 ± 502 | 4.3 ± 0.2 | "
        "0.855 [0.755, 0.955] |"
    )
    assert main[3].startswith("| random | 0.000 ± 0.000 |") and "| n/a |" in main[3]
    data["table"]["ippo"]["success_any"] = stats(0.884, 0.001)
    data["table"]["ippo"]["failure/far"] = stats(0.04, 0.012)
    detail = markdown(result_tables(data)["compare-detail"])
    assert detail[2] == "| ippo | 0.884 ± 0.001 | n/a | n/a | 0.04 ± 0.01 | n/a | n/a | n/a |"
    assert markdown(result_tables(data)["compare-improvement"]) == [
        "| algorithm | P(ippo > it): success |",
        "|---|---:|",
        "| random | 1.00 [0.75, 1.00] |",
    ]
    # Before the file is written: NaN is unmeasured; one seed on a side has no interval.
    p.update(p=0.5, ci_low=math.nan, ci_high=math.nan)
    assert markdown(result_tables(data)["compare-improvement"])[2] == "| random | 0.50 |"
    p["p"] = math.nan
    assert markdown(result_tables(data)["compare-improvement"])[2] == "| random | n/a |"
    # One algorithm: nothing to compare it with, so no improvement table.
    data["improvement"]["rows"] = {}
    assert set(result_tables(data)) == {"compare", "compare-detail"}
    data["curve"] = {"bounds": [[0, 1_200_000], [1_200_000, 2_000_000]],
                     "algos": {"ippo": [stats(0.4, 0.05), stats(0.8123, 0.02, n=1)]},
                     "last_change": {"ippo": stats(0.4123, 0.0, n=1)}}  # fmt: skip
    assert markdown(result_tables(data)["compare-curve"]) == [
        "| algo | success 0-1.2M | success 1.2M-2M | last share - the one before |",
        "|---|---:|---:|---:|",
        "| ippo | 0.400 ± 0.050 | 0.812 ± 0.020 (1/2) | +0.412 ± 0.000 (1/2) |",
    ]


def test_the_docs_compare_columns_are_compare_s_own():
    digits = {key: d for key, _, d in COLUMNS}
    assert {key for key, _ in (*DOCS_COLUMNS, *DOCS_DETAIL_COLUMNS)} <= set(digits)
    data = {"seeds": 1, "table": {}, "improvement": {"reference": "ippo", "rows": {}}}
    drawn = result_tables(data)
    for name, columns in (("compare", DOCS_COLUMNS), ("compare-detail", DOCS_DETAIL_COLUMNS)):
        formats = {key: fmt for _, key, fmt in drawn[name]["columns"]}
        for key, _ in columns:
            d = digits[key]
            assert formats[key] == f"{{mean:,.{d}f}} ± {{std:,.{d}f}}{{over}}", key


def test_algorithm_names_and_settings_are_checked():
    assert parse_algos("ippo, qmix,ippo-ns") == ["ippo", "qmix", "ippo-ns"]
    with pytest.raises(ValueError, match="unknown algorithm 'dqn'"):
        parse_algos("ippo,dqn")
    with pytest.raises(ValueError, match="listed twice"):
        parse_algos("vdn,vdn")
    for bad in ("algo.lr=1e-3", "seed=3", "train.env_steps=5"):
        with pytest.raises(ConfigError, match="compare takes env"):
            plan(Path("x"), ["ippo"], 1, 6400, [bad])


def test_every_algorithm_gets_the_same_env_and_budget_and_an_eval_every_100k_steps(tmp_path):
    jobs = plan(tmp_path, ["ippo", "qmix", "ippo-ns", "scripted"], 2, 400_000, ["env.n_agents=2"])
    assert [j.label for j in jobs][:3] == ["ippo seed 0", "ippo seed 1", "qmix seed 0"]
    assert {j.cfg.env.n_agents for j in jobs} == {2}
    assert {j.cfg.train.env_steps for j in jobs} == {400_000}
    every = {j.group: j.cfg.train.eval_every for j in jobs}
    assert every["ippo"] == 16 and every["qmix"] == 62  # 6,400 and 1,600 env steps per iteration
    ns = next(j for j in jobs if j.group == "ippo-ns")
    assert ns.cfg.algo_name == "ippo" and not ns.cfg.algo.share_parameters
    assert jobs[-1].run_dir == tmp_path / "scripted" / "s1"


def test_compare_end_to_end_json_report_and_rerun(tmp_path):
    out = tmp_path / "cmp"
    args = ["compare", "--algos", "ippo,random", "--seeds", "2", "--budget", "6400",
            "--out", str(out), "--json", *TINY]  # fmt: skip
    done = spreadlab(*args)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert list(result) == ["ippo", "random"]
    for metrics in result.values():
        assert set(metrics["success"]) == {"mean", "std", "iqm", "ci_low", "ci_high", "n"}
    assert result["random"]["success"]["mean"] == 0.0
    assert result["random"]["entropy"]["mean"] == pytest.approx(math.log(5))
    assert result["ippo"]["env_steps_per_s"]["n"] == 2
    assert json.loads((out / "compare.json").read_text()) == result
    results = json.loads((out / "results.json").read_text())  # what docs tables come from
    assert results["table"] == result and results["budget"] == 6400 and results["seeds"] == 2
    assert results["command"].startswith("spreadlab compare --algos ippo,random")
    assert {"commit", "date", "machine"} <= set(results)
    better = results["improvement"]
    assert better["reference"] == "ippo" and list(better["rows"]) == ["random"]
    assert set(better["rows"]["random"]) == {"success", "coverage", "agent_return"}
    assert 0.0 <= better["rows"]["random"]["success"]["p"] <= 1.0
    assert set(results["tables"]) == {"compare", "compare-detail", "compare-improvement",
                                      "compare-curve"}  # fmt: skip
    # The curve: IPPO's evaluations by fifth of the budget; random evaluates nothing on the way.
    assert results["curve"]["bounds"][-1] == [5120, 6400] and list(results["curve"]["algos"]) == [
        "ippo"
    ]
    assert all(0.0 <= s["mean"] <= 1.0 for s in results["curve"]["algos"]["ippo"] if s["n"])
    assert results["tables"] == result_tables(results)  # the docs tables, drawn from its figures
    assert markdown(results["tables"]["compare"])[3].startswith("| random | 0.000 ± 0.000 | ")
    page = (out / "report.html").read_text()
    assert "Comparison" in page and "6,400 env steps" in page and "learning run" in page
    for algo in ("ippo", "random"):
        final = json.loads((out / algo / "s1" / "eval" / "final_greedy.json").read_text())
        assert final["episodes"] == 50
        # Every run is scored on mpe2 too, on as many episodes, and the table carries it.
        mpe2 = json.loads(
            (out / algo / "s1" / "eval" / "greedy_50_env.backend=pettingzoo.json").read_text()
        )
        assert mpe2["episodes"] == 50 and result[algo]["success_mpe2"]["n"] == 2
    assert result["random"]["success_mpe2"]["mean"] == 0.0
    assert "success on mpe2" in page and done.stderr.count("on mpe2 (50 episodes)") == 4
    assert "<th>P(ippo &gt; algorithm): success</th>" in page and "<td>random</td>" in page
    # A rerun trains nothing and gives the same table; other settings are refused untouched.
    again = spreadlab(*args)
    assert again.returncode == 0 and again.stderr.count("finished earlier, kept") == 4
    assert "on mpe2 (" not in again.stderr  # scored once, kept on disk
    assert json.loads(again.stdout) == result
    before = (out / "ippo" / "s0" / "metrics.jsonl").read_text()
    other = spreadlab(*[a if a != "6400" else "12800" for a in args])
    assert other.returncode == 2 and other.stderr.count("\n") == 1
    assert "holds a run with other settings (train.env_steps)" in other.stderr
    assert (out / "ippo" / "s0" / "metrics.jsonl").read_text() == before


def test_bad_compare_input_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "cmp"
    for args in (["--algos", "ippo,nope"], ["--seeds", "0"], ["--budget", "x"], ["algo.lr=1"]):
        done = spreadlab("compare", "--out", str(out), *args)
        assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
        assert "Traceback" not in done.stderr
    assert not out.exists()

"""Each benchmark's tables, written into its results file as data, drawn from hand-made
figures (the scaling benchmark's: tests/test_scaling_tables.py)."""

from __future__ import annotations

import json
from typing import Any

from spreadlab.analysis.tables import markdown
from spreadlab.rundir import to_json
from tests.benchmark_scripts import BENCHMARKS, load_benchmark


def drawn(benchmark: str, figures: dict[str, Any], name: str) -> list[str]:
    """Table ``name`` of ``benchmarks/<benchmark>.py``'s results file with ``figures``, drawn as
    the file holds it (through JSON)."""
    specs = json.loads(to_json(load_benchmark(benchmark).result_tables(figures)))
    return markdown(specs[name])


def test_the_training_benchmark_tables():
    figures = {
        "throughput": [{"configuration": "fast preset", "steps_per_s": 19553.2,
                        "steps_timed": 301_056}],
        "to_success": {"preset": "fast", "reached": [
            {"level": 0.8, "seconds": 31.9, "env_steps": 563_200},
            {"level": 0.5, "seconds": 23.0, "env_steps": 409_600}],
            "curve": [{"env_steps": 409_600, "seconds": 23.0, "success": 0.777},
                      {"env_steps": 563_200, "seconds": 31.9, "success": 0.801},
                      {"env_steps": 1_000_000, "seconds": 57.2, "success": 0.881},
                      {"env_steps": 2_000_000, "seconds": 110.0, "success": 0.864}]},
    }  # fmt: skip
    assert drawn("train_throughput", figures, "train-throughput") == [
        "| configuration | training env steps/s | env steps timed |",
        "|---|---:|---:|",
        "| fast preset | 19,553 | 301,056 |",
    ]
    # Levels in order, whatever order the file lists them; then the best and the last check.
    assert drawn("train_throughput", figures, "train-to-success")[2:] == [
        "| first >= 0.5 | 409,600 | 23 | 0.777 |",
        "| first >= 0.8 | 563,200 | 32 | 0.801 |",
        "| best | 1,000,000 | 57 | 0.881 |",
        "| last | 2,000,000 | 110 | 0.864 |",
    ]
    # A run measured in part has the tables of that part only.
    assert list(load_benchmark("train_throughput").result_tables({"seconds": 1.0})) == []


def test_the_algorithm_benchmark_tables(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))  # algos.py imports its sibling script
    figures = {
        "throughput": [{"algo": "ippo", "steps_per_s": 18678.4}],
        "to_success": [{"algo": "ippo", "final_success": 0.8123, "train_s": 107.4,
                        "reached": [{"level": 0.5, "seconds": 40.2, "env_steps": 500_000}]}],
    }  # fmt: skip
    assert drawn("algos", figures, "algos-throughput")[2:] == ["| ippo | 18,678 |"]
    assert drawn("algos", figures, "algos-success") == [
        "| algo | to 0.5: s / env steps | to 0.8: s / env steps | to 0.9: s / env steps "
        "| final success | training s |",
        "|---|---:|---:|---:|---:|---:|",
        "| ippo | 40 / 500,000 | - | - | 0.812 | 107 |",
    ]


def test_the_benchmarl_table_averages_each_run_over_its_seeds():
    def row(run, system, env, seed, seconds, success):
        return {"run": run, "system": system, "algo": "mappo", "env": env, "seed": seed,
                "env_steps": 6400, "train_seconds": seconds, "env_steps_per_s": 6400 / seconds,
                "success": success, "coverage": success + 0.1, "agent_return": -20.04}  # fmt: skip

    rows = [row("b", "benchmarl", "vmas", 0, 4.0, 0.2), row("s", "spreadlab", "spreadlab", 0,
            1.0, 0.5), row("b", "benchmarl", "vmas", 1, 2.0, 0.4)]  # fmt: skip
    assert drawn("benchmarl_side_by_side", {"rows": rows}, "benchmarl")[2:] == [
        "| benchmarl | mappo | vmas | 2 | 6,400 | 3 | 2,400 | 0.300 ± 0.141 | 0.400 ± 0.141 "
        "| -20.0 |",
        "| spreadlab | mappo | spreadlab | 1 | 6,400 | 1 | 6,400 | 0.500 | 0.600 | -20.0 |",
    ]


def test_the_benchmarl_table_lists_runs_in_their_order_whatever_order_they_ended_in():
    bench = load_benchmark("benchmarl_side_by_side")

    def row(run, seed):
        return {"run": run, "system": "s", "algo": run, "env": "e", "seed": seed,
                "env_steps": 10, "train_seconds": 1.0, "env_steps_per_s": 10.0, "success": 0.5,
                "coverage": 0.5, "agent_return": -1.0}  # fmt: skip

    ended = [row("spreadlab-qmix", 1), row("benchmarl-qmix-spreadlab", 0),
             row("spreadlab-qmix", 0)]  # fmt: skip
    rows = bench.result_tables({"rows": ended})["benchmarl"]["rows"]
    assert [r["algo"] for r in rows] == ["benchmarl-qmix-spreadlab", "spreadlab-qmix"]
    assert rows[1]["seeds"] == 2


def test_the_parity_table():
    drift = [{"dtype": "float32", "n_agents": 10, "steps": 100, "episode_gap": 0.0421,
              "transition_gap": 3.6e-06}]  # fmt: skip
    assert drawn("parity_drift", {"drift": drift}, "parity-drift") == [
        "| dtype | N | steps | whole episode, max gap | one transition, max gap |",
        "|---|---:|---:|---:|---:|",
        "| float32 | 10 | 100 | 4.2e-02 | 3.6e-06 |",
    ]


def test_the_jaxmarl_table_gives_each_system_its_ratio_to_the_peer_on_its_schedule():
    peer = {"system": "JaxMARL IPPO-FF", "env_steps": 4_096_000, "steps_per_s": 128_000.0,
            "rounds_steps_per_s": [128_000.0]}  # fmt: skip
    ours = {"system": "spreadlab preset=wide", "env_steps": 4_096_000, "steps_per_s": 172_480.0,
            "rounds_steps_per_s": [172_480.0]}  # fmt: skip
    slow = {"system": "spreadlab", "env_steps": 20_480, "steps_per_s": 5_000.0,
            "rounds_steps_per_s": [5_000.0]}  # fmt: skip
    rows = [
        {"schedule": "wide", "num_envs": 4096, "rollout_steps": 25, "epochs": 1,
         "minibatches": 4, "lr": 0.002, "systems": [peer, ours]},
        {"schedule": "jaxmarl", "num_envs": 16, "rollout_steps": 128, "epochs": 4,
         "minibatches": 4, "lr": 0.00025,
         "systems": [{**peer, "steps_per_s": 40_000.0, "env_steps": 20_480,
                      "rounds_steps_per_s": [40_000.0]}, slow]},
    ]  # fmt: skip
    assert drawn("jaxmarl_side_by_side", {"rows": rows}, "jaxmarl")[2:] == [
        "| wide | 4,096 x 25, 1 x 4, 0.002 | JaxMARL IPPO-FF | 4,096,000 | 128,000 | 1.00 |",
        "| wide | 4,096 x 25, 1 x 4, 0.002 | spreadlab preset=wide | 4,096,000 | 172,480 | 1.35 |",
        "| jaxmarl | 16 x 128, 4 x 4, 0.00025 | JaxMARL IPPO-FF | 20,480 | 40,000 | 1.00 |",
        "| jaxmarl | 16 x 128, 4 x 4, 0.00025 | spreadlab | 20,480 | 5,000 | 0.12 |",
    ]


def test_the_profile_table_gives_every_part_of_every_case():
    def case(name, ms, parts):
        return {"case": name, "n_agents": 3, "num_envs": 256, "rollout_steps": 25, "epochs": 10,
                "minibatches": 4, "ms_per_iteration": ms, "steps_per_s": 6400 / ms * 1e3,
                "parts": [{"part": k, "phase": "update", "ms_per_iteration": v, "share": v / ms}
                          for k, v in parts.items()]}  # fmt: skip

    cases = [
        case("fast", 320.0, {"env step": 20.4, "forward + loss": 299.6}),
        case("fast, compiled", 200.0, {"env step": 20.0, "forward + loss": 180.0}),
    ]
    lines = drawn("profile_iteration", {"cases": cases}, "profile-iteration")
    assert lines == [
        "| case | N | envs x steps, epochs x minibatches | ms / iteration | env steps/s | "
        "env step | forward + loss |",
        "|---|---:|---|---:|---:|---:|---:|",
        "| fast | 3 | 256 x 25, 10 x 4 | 320 | 20,000 | 20 | 300 |",
        "| fast, compiled | 3 | 256 x 25, 10 x 4 | 200 | 32,000 | 20 | 180 |",
    ]
    for row, faults, products in zip(cases, (52_556.4, 0.0), (151.6, 120.2), strict=True):
        row["page_faults_per_iteration"] = faults  # columns a later version of the file has
        row["products_ms_per_iteration"] = products
    lines = drawn("profile_iteration", {"cases": cases}, "profile-iteration")
    assert lines[0].endswith(
        "| page faults / iteration | matrix products alone, ms | env step | forward + loss |"
    )
    assert lines[2:] == [
        "| fast | 3 | 256 x 25, 10 x 4 | 320 | 20,000 | 52,556 | 152 | 20 | 300 |",
        "| fast, compiled | 3 | 256 x 25, 10 x 4 | 200 | 32,000 | 0 | 120 | 20 | 180 |",
    ]


def test_the_learning_ab_table_reads_each_curve_at_shares_of_its_budget():
    curve = [
        {"env_steps": s, "seconds": s / 1e4, "success": v}
        for s, v in ((250_000, 0.1), (500_000, 0.79), (750_000, 0.81), (1_000_000, 0.85))
    ]
    runs = [
        {"preset": "fast", "seed": 0, "variant": "before (ab12)", "env_steps": 1_000_000,
         "train_s": 100.0, "steps_per_s": 10_000.0, "final_success": 0.85, "curve": curve},
        # A check that scored nothing (NaN, saved as null) and a curve that never reaches 0.8.
        {"preset": "fast", "seed": 0, "variant": "now", "env_steps": 1_000_000,
         "train_s": 80.0, "steps_per_s": 12_500.0, "final_success": 0.5,
         "curve": [{"env_steps": 300_000, "seconds": 24.0, "success": None},
                   {"env_steps": 1_000_000, "seconds": 80.0, "success": 0.5}]},
    ]  # fmt: skip
    assert drawn("learning_ab", {"runs": runs}, "learning-ab")[2:] == [
        "| fast | 0 | before (ab12) | 1,000,000 | 0.100 | 0.790 | 0.850 | 750,000 | 100 | 10,000 |",
        "| fast | 0 | now | 1,000,000 | - | - | 0.500 | not reached | 80 | 12,500 |",
    ]


def test_the_speed_table_gives_the_ratio_within_each_round_and_its_median():
    def run(variant, round_, rate):
        return {"preset": "fast", "variant": variant, "round": round_, "steps_per_s": rate}

    runs = [run("before", 1, 100.0), run("now", 1, 90.0), run("before", 2, 200.0),
            run("now", 2, 220.0), run("before", 3, 100.0), run("now", 3, 130.0)]  # fmt: skip
    figures = {"speed_s": 20.0, "runs": runs}
    assert list(load_benchmark("learning_ab").result_tables(figures)) == ["speed-ab"]
    assert drawn("learning_ab", figures, "speed-ab")[2:] == [
        "| fast | before | 100, 200, 100 | 1.00, 1.00, 1.00 | 1.00 |",
        "| fast | now | 90, 220, 130 | 0.90, 1.10, 1.30 | 1.10 |",
    ]

"""The scaling and matched-in-view benchmarks write their docs tables as data: each table drawn
from its spec gives the hand-computed rows."""

from __future__ import annotations

import json

from spreadlab.analysis.plots import learning_method
from spreadlab.analysis.tables import markdown

from .benchmark_scripts import load_benchmark

CASE = {
    "label": "N = 6", "n_agents": 6, "commit": "fedcba9876", "env_steps": 4_000_000,
    "train_s": 1_152.0, "limit_s": 1_200.0, "steps_per_s": 3_465.4, "peak_rss_mb": None,
    "success": 0.372, "coverage": 0.7931, "scripted_success": 0.622, "scripted_coverage": 0.866,
    "random_success": 0.0, "random_coverage": 0.0204,
}  # fmt: skip


def drawn(data: dict, name: str, bench: str = "scaling") -> list[str]:
    """Table ``name`` of ``data`` as Markdown, after the round trip through a results file."""
    specs = json.loads(json.dumps(load_benchmark(bench).result_tables(data)))
    return markdown(specs[name])


def test_the_targets_table_has_a_row_per_case():
    lines = drawn({"learning": [CASE]}, "scaling-targets")
    assert lines[:2] == [
        "| case | trained at | env steps | training | limit | env steps/s | peak RSS "
        "| success / coverage | scripted | scripted, same view | random |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    # The hand-computed row: 1,152 s is 19.2 min; no RSS recorded shows as "-".
    assert lines[2:] == [
        "| N = 6 | fedcba9 | 4,000,000 | 19.2 min | 20 min | 3,465 | - | 0.372 / 0.793 "
        "| 0.622 / 0.866 | - | 0.000 / 0.020 |"
    ]
    seen = {"view": "6/5", "scripted_view_success": 0.2, "scripted_view_coverage": 0.8}
    row = drawn({"learning": [{**CASE, "commit": None, "peak_rss_mb": 812.4, **seen}]},
                "scaling-targets")[2]  # fmt: skip
    assert row.startswith("| N = 6 | - | 4,000,000 |")
    assert "| 812 MB | 0.372 / 0.793 | 0.622 / 0.866 | 0.200 / 0.800 (6/5) |" in row


def test_the_stage_table_has_a_row_per_stage_of_each_case():
    stages = [
        {"n_agents": 6, "first_steps": 128_000, "last_steps": 384_000, "evaluations": 3,
         "first": 0.2, "best": 0.495, "last": 0.495},
        {"n_agents": 12, "first_steps": 512_000, "last_steps": 896_000, "evaluations": 4,
         "first": 0.492, "best": 0.4921, "last": 0.425},
    ]  # fmt: skip
    data = {"learning": [{**CASE, "stages": stages}]}
    tables = load_benchmark("scaling").result_tables(data)
    assert "scaling-failures" not in tables  # no case recorded its failures
    assert drawn(data, "scaling-stages") == [
        "| case | N | evaluated from - to (env steps) | coverage: first | best | last |",
        "|---|---:|---:|---:|---:|---:|",
        "| N = 6 | 6 | 128,000 - 384,000 | 0.200 | 0.495 | 0.495 |",
        "| N = 6 | 12 | 512,000 - 896,000 | 0.492 | 0.492 | 0.425 |",
    ]
    failures = {"far": 0.544, "contention": 0.338, "indecision": 0.1175}
    data["learning"].append({**CASE, "label": "N = 3"})  # no failures: no row
    data["learning"][0]["failures"] = failures
    assert drawn(data, "scaling-failures") == [
        "| case | success | far | contention | indecision |",
        "|---|---:|---:|---:|---:|",
        "| N = 6 | 0.372 | 0.54 | 0.34 | 0.12 |",
    ]


def test_the_scaling_env_training_and_workers_tables():
    def env(variant, n, e, us):
        return {"variant": variant, "n_agents": n, "num_envs": e, "us_per_step": us}

    figures = {
        "env": [env("full view", 3, 256, 0.5912), env("full view", 3, 1024, 0.24),
                env("full view", 3, 4096, 0.16), env("3 nearest", 3, 1024, 0.56),
                env("full view", 100, 256, 191.4), env("full view", 100, 1024, 1387.6)],
        "env_growth": {"full view, E=256": 2.064},
        "training": [
            {"algo": "ippo", "n_agents": 3, "steps_per_s": 20224.1, "success": 0.816,
             "coverage": 0.914, "at": {"6": {"success": 0.0, "coverage": 0.046}}},
            {"algo": "ippo", "n_agents": 6, "steps_per_s": 12886.0, "success": 0.011,
             "coverage": 0.492, "at": {}}],
        "workers": [{"workers": 1, "runs": 4, "env_steps": 100_000, "wall_s": 32.9},
                    {"workers": 2, "runs": 4, "env_steps": 100_000, "wall_s": 29.8}],
    }  # fmt: skip
    assert drawn(figures, "scaling-env") == [
        "| N | E = 256 | E = 1,024 | E = 4,096 | 3 nearest, E = 1,024 |",
        "|---:|---:|---:|---:|---:|",
        "| 3 | 0.591 | 0.24 | 0.16 | 0.56 |",
        "| 100 | 191 | 1,388 | - | - |",  # a cell not measured is "-"
        "",
        "Time per joint step grows over N >= 10 as: full view, E=256 N^2.06.",
    ]
    assert drawn(figures, "scaling-training") == [
        "| N | IPPO env steps/s | IPPO success | IPPO coverage |",
        "|---:|---:|---:|---:|",
        "| 3 | 20,224 | 0.816 | 0.914 |",
        "| 6 | 12,886 | 0.011 | 0.492 |",
    ]
    assert drawn(figures, "scaling-transfer") == [
        "| trained at | at N = 3 | at N = 6 |",
        "|---|---|---|",
        "| IPPO N = 3 | **0.816 / 0.914** | 0.000 / 0.046 |",
        "| IPPO N = 6 | - | **0.011 / 0.492** |",
    ]
    assert drawn(figures, "scaling-workers")[2:] == [
        "| 1 | 4 | 100,000 | 32.9 | 1.00x |",
        "| 2 | 4 | 100,000 | 29.8 | 1.10x |",  # 32.9 / 29.8
    ]
    tables = load_benchmark("scaling").result_tables(figures)
    assert set(tables) == {"scaling-env", "scaling-training", "scaling-transfer", "scaling-workers"}


def test_the_methods_table_puts_each_method_beside_the_references_at_each_n():
    def case(n, args, success, **extra):
        return {"n_agents": n, "args": args, "success": success, "coverage": 0.9,
                "scripted_success": 0.6, "scripted_coverage": 0.87, "random_success": 0.0,
                "random_coverage": 0.02, **extra}  # fmt: skip

    seen = {"view": "6/5", "scripted_view_success": 0.2, "scripted_view_coverage": 0.8}
    data = {"learning": [
        case(6, [], 0.372), case(6, ["algo=imitate"], 0.559), case(12, ["preset=many"], 0.004,
        scale_world=True, **seen), case(3, ["preset=taught", "env.landmark_speed=0.5"], 0.7),
        case(6, ["preset=many", "algo.imitation_steps=2000000"], 0.648),
    ]}  # fmt: skip
    assert learning_method(data["learning"][4]) == "imitation + PPO"
    whole = ["preset=many", "algo.imitation_steps=1900000", "train.env_steps=1900000"]
    assert learning_method({"args": whole}) == "DAgger"  # imitation for the whole budget

    def lines() -> list[str]:  # CASE's figures for the targets table, drawn beside this one
        return drawn({"learning": [{**CASE, **r} for r in data["learning"]]}, "scaling-methods")

    assert lines()[:2] == [
        "| world | N | PPO alone | DAgger | imitation + PPO | scripted, full view "
        "| scripted, same view | random |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    assert lines()[2] == ("| static targets | 6 | 0.372 / 0.900 | 0.559 / 0.900 | 0.648 / 0.900 "
                          "| 0.600 / 0.870 | - | 0.000 / 0.020 |")  # fmt: skip
    assert lines()[3].startswith("| static targets, scale_world | 12 | 0.004 / 0.900 | - | - |")
    assert "0.200 / 0.800 (6/5)" in lines()[3]
    assert lines()[4].startswith("| moving targets | 3 | - | - | 0.700 / 0.900 |")
    assert len(lines()) == 5
    # Two cases of one method at one N: the cell is the better one (both are in scaling-targets).
    data["learning"].append(case(6, ["algo=imitate", "algo.hidden=512"], 0.6))
    assert "| 0.372 / 0.900 | 0.600 / 0.900 | 0.648 / 0.900 |" in lines()[2]
    # ... unless it took longer than its limit: a case within its limit comes first.
    data["learning"][-1].update(train_s=1500.0, limit_s=1200.0)
    assert "| 0.372 / 0.900 | 0.559 / 0.900 | 0.648 / 0.900 |" in lines()[2]


def test_the_zero_shot_and_network_tables():
    zero = {"policy": "n24", "n_agents": 48, "success": 0.0, "coverage": 0.4,
            "scripted_success": 0.1, "scripted_coverage": 0.89, "random_success": 0.0,
            "random_coverage": 0.02, "view": "6/5", "scripted_view_success": 0.05,
            "scripted_view_coverage": 0.7}  # fmt: skip
    assert drawn({"zero_shot": [zero]}, "scaling-zero-shot") == [
        "| N (scale_world) | policy | success / coverage | scripted | scripted, same view "
        "| random |",
        "|---:|---|---:|---:|---:|---:|",
        "| 48 | n24 | 0.000 / 0.400 | 0.100 / 0.890 | 0.050 / 0.700 (6/5) | 0.000 / 0.020 |",
    ]
    nets = [{"n_agents": 3, "view": "full view", "net": "mlp", "step_s": 0.0123, "saved_mb": 4.2},
            {"n_agents": 48, "view": "6/5 nearest", "net": "attention", "step_s": 1.5,
             "saved_mb": 1234.4}]  # fmt: skip
    assert drawn({"networks": nets}, "scaling-networks") == [
        "| N | MLP, full view | attention, 6/5 nearest |",
        "|---:|---:|---:|",
        "| 3 | 12 ms, 4 MB | - |",
        "| 48 | - | 1,500 ms, 1,234 MB |",
    ]


def test_the_matched_in_view_table():
    row = {"n_agents": 24, "policy": "scripted", "k": 6, "envs": 200, "outside_first": 0.1234,
           "outside_middle": 0.05, "outside_last": 0.0321, "outside_mean": 0.0612,
           "mean_rank": 1.256}  # fmt: skip
    assert drawn({"matched": [row]}, "matched-in-view", "matched_in_view") == [
        "| N (scale_world) | played by | outside the k nearest: first step | middle | last "
        "| episode mean | mean rank of the matched landmark |",
        "|---:|---|---:|---:|---:|---:|---:|",
        "| 24 | scripted (k = 6) | 0.123 | 0.050 | 0.032 | 0.061 | 1.26 |",
    ]


def test_table_prints_the_file_s_own_tables_under_their_names(tmp_path, capsys):
    bench = load_benchmark("scaling")
    data = {"command": "python benchmarks/scaling.py", "commit": "abc1234", "learning": [CASE]}
    spec = {"columns": [["N", "n", "{:d}"]], "rows": [{"n": 7}], "notes": []}
    (tmp_path / "scaling.json").write_text(json.dumps({**data, "tables": {"only-this": spec}}))
    assert bench.print_tables(tmp_path / "scaling.json") == 0
    out = capsys.readouterr().out
    assert out.startswith(f"From `{tmp_path / 'scaling.json'}`, written by")
    assert out.endswith("\nonly-this:\n\n| N |\n|---:|\n| 7 |\n")
    # A file saved before the benchmark wrote its tables: drawn from its figures.
    (tmp_path / "scaling.json").write_text(json.dumps(data))
    bench.print_tables(tmp_path / "scaling.json")
    out = capsys.readouterr().out
    assert "\nscaling-targets:\n\n| case |" in out and "\nscaling-methods:\n\n" in out

"""Generated tables: the repository's docs match their results files, and a stale or broken
region is found, named and never half-written."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from spreadlab.analysis import tables
from spreadlab.analysis.tables import TableError, render, short, stale, write_all

ROOT = Path(__file__).resolve().parents[2]
RESULTS = {
    "command": "python benchmarks/scaling.py --cases n6",
    "commit": "0123456789abcdef",
    "date": "2026-12-17T10:00:00+0000",
    "machine": {"cpus": 2, "torch_threads": 2, "torch": "2.13.0+cpu"},
    "learning": [
        {"label": "N = 6", "commit": "fedcba9876", "env_steps": 4_000_000, "train_s": 1_152.0,
         "limit_s": 1_200.0, "steps_per_s": 3_465.4, "peak_rss_mb": None, "success": 0.372,
         "coverage": 0.7931,
         "scripted_success": 0.622, "scripted_coverage": 0.866, "random_success": 0.0,
         "random_coverage": 0.0204},
    ],
}  # fmt: skip


def repo(tmp_path: Path, doc: str) -> Path:
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "t.json").write_text(json.dumps(RESULTS))
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text(doc)
    return tmp_path


def test_the_repository_docs_match_their_results_files():
    assert stale(ROOT) == []
    # Every region names a table this module knows and a results file in the repository.
    regions = [p for p in (ROOT / "docs").glob("*.md") if "<!-- table: " in p.read_text()]
    assert regions, "no generated table in docs/"


def test_every_results_file_names_a_command_a_reader_can_rerun_from_the_repository():
    # An absolute path is of the machine that measured (its scratch folders), not the reader's.
    absolute = {}
    for path in sorted((ROOT / "results").glob("*.json")):
        command = json.loads(path.read_text()).get("command", "")
        if any(word.startswith("/") for word in command.split()):
            absolute[path.name] = command
    assert absolute == {}


MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:tmp|work|home|root|Users|mnt|var|opt|srv)/[^\s`'\")]*")
"""A path of the machine that measured (a scratch folder, a home): no reader has it."""


def test_no_path_of_a_machine_in_the_readme_docs_or_results():
    found = []
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    files += sorted(p for p in (ROOT / "results").rglob("*") if p.is_file())
    for path in files:
        text = path.read_text(errors="replace")
        found += [f"{path.relative_to(ROOT)}: {m.group(0)}" for m in MACHINE_PATH.finditer(text)]
    assert found == []
    assert MACHINE_PATH.search("python x.py --out /tmp/scratch/a")  # the pattern finds one
    assert not MACHINE_PATH.search("see docs/training.md and runs/tmp/a")


def test_a_region_is_rendered_with_its_source_line(tmp_path):
    root = repo(
        tmp_path, "x\n<!-- table: scaling-targets results/t.json -->\nold\n<!-- /table -->\ny\n"
    )
    assert stale(root) == ["docs/a.md: table scaling-targets (results/t.json)"]
    assert write_all(root) == ["docs/a.md"]
    text = (root / "docs" / "a.md").read_text()
    assert text.startswith(
        "x\n<!-- table: scaling-targets results/t.json -->\nFrom `results/t.json`"
    )
    assert "at commit 0123456 on 2026-12-17 (2 CPU cores, torch 2.13.0+cpu)." in text
    # The hand-computed row: 1,152 s is 19.2 min; no RSS recorded shows as "-".
    row = ("| N = 6 | fedcba9 | 4,000,000 | 19.2 min | 20 min | 3,465 | - | 0.372 / 0.793 "
           "| 0.622 / 0.866 | - | 0.000 / 0.020 |")  # fmt: skip
    assert f"{row}\n<!-- /table -->\ny\n" in text
    assert stale(root) == [] and write_all(root) == []


def test_a_bad_region_is_named_and_nothing_is_written(tmp_path):
    good = "<!-- table: scaling-targets results/t.json -->\nold\n<!-- /table -->\n"
    root = repo(tmp_path, good)
    (root / "docs" / "b.md").write_text("<!-- table: nope results/t.json -->\n<!-- /table -->\n")
    with pytest.raises(TableError, match=r"docs/b.md: unknown table 'nope'"):
        write_all(root)
    assert (root / "docs" / "a.md").read_text() == good
    with pytest.raises(TableError, match=r"results/missing\.json: no such results file"):
        render("scaling-targets", "results/missing.json", root)
    # A results file of another kind is refused, not drawn as an empty table.
    with pytest.raises(TableError, match="no 'zero_shot' figures for table scaling-zero-shot"):
        render("scaling-zero-shot", "results/t.json", root)


@pytest.mark.parametrize(
    "doc",
    [
        "<!-- table: scaling-targets results/t.json -->\nkeep me\n",  # never closed
        "<!-- table: scaling-targets results/t.json -->\na\n<!-- table: scaling-targets "
        "results/t.json -->\nb\n<!-- /table -->\n",  # a rewrite would swallow "a"
        "text\n<!-- /table -->\n",
    ],
)
def test_unmatched_markers_are_refused_before_anything_is_rewritten(tmp_path, doc):
    root = repo(tmp_path, doc)
    with pytest.raises(TableError, match=r"docs/a\.md"):
        write_all(root)
    with pytest.raises(TableError, match=r"docs/a\.md"):
        stale(root)
    assert (root / "docs" / "a.md").read_text() == doc


def test_the_stage_table_has_a_row_per_stage_of_each_case(tmp_path):
    stages = [
        {"n_agents": 6, "first_steps": 128_000, "last_steps": 384_000, "evaluations": 3,
         "first": 0.2, "best": 0.495, "last": 0.495},
        {"n_agents": 12, "first_steps": 512_000, "last_steps": 896_000, "evaluations": 4,
         "first": 0.492, "best": 0.4921, "last": 0.425},
    ]  # fmt: skip
    data = {**RESULTS, "learning": [{**RESULTS["learning"][0], "stages": stages}]}
    (tmp_path / "s.json").write_text(json.dumps(data))
    body = render("scaling-stages", "s.json", tmp_path)
    assert body.endswith(
        "| N = 6 | 6 | 128,000 - 384,000 | 0.200 | 0.495 | 0.495 |\n"
        "| N = 6 | 12 | 512,000 - 896,000 | 0.492 | 0.492 | 0.425 |\n"
    )
    failures = {"far": 0.544, "contention": 0.338, "indecision": 0.1175}
    data["learning"][0]["failures"] = failures
    (tmp_path / "s.json").write_text(json.dumps(data))
    body = render("scaling-failures", "s.json", tmp_path)
    assert body.endswith("| N = 6 | 0.372 | 0.54 | 0.34 | 0.12 |\n")


def test_a_dirty_tree_keeps_its_mark():
    assert short("0123456789abcdef+dirty") == "0123456+dirty" and short(None) == ""


def test_the_script_checks_then_rewrites(tmp_path):
    root = repo(tmp_path, "<!-- table: scaling-targets results/t.json -->\n<!-- /table -->\n")

    def script(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, str(ROOT / "scripts" / "tables.py"), "--root", str(root), *args],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip

    check = script("--check")
    assert check.returncode == 1 and "stale: docs/a.md: table scaling-targets" in check.stdout
    assert script().stdout == "rewrote docs/a.md\n"
    assert script("--check").returncode == 0
    (root / "results" / "t.json").write_text("{")
    broken = script()
    assert broken.returncode == 2 and broken.stderr.startswith(
        "tables: error: docs/a.md: results/t.json: not JSON"
    )
    assert broken.stderr.count("\n") == 1


def test_the_tune_table_marks_the_chosen_point_and_a_failed_one(tmp_path):
    points = [
        {"point": "c0", "settings": {"lr": 0.001, "n_step": 3}, "success": 0.5, "coverage": 0.71,
         "env_steps_per_s": 9e3},
        {"point": "c1", "settings": {"lr": 0.002, "n_step": 5}, "success": 0.6234,
         "coverage": 0.8, "env_steps_per_s": 12345.6},
        {"point": "c2", "settings": {"lr": 1e30}, "success": None, "coverage": None,
         "env_steps_per_s": None},
    ]  # fmt: skip
    data = {**RESULTS, "seeds": [100, 101], "points": points, "chosen": "c1",
            "base": {"lr": 0.001, "n_step": 3}}  # fmt: skip
    (tmp_path / "t.json").write_text(json.dumps(data))
    body = render("tune", "t.json", tmp_path)
    assert body.endswith(
        "| point | settings | success (seeds 100, 101) | coverage | env steps/s |\n"
        "|---|---|---:|---:|---:|\n"
        "| c0 | the starting point | 0.500 | 0.710 | 9,000 |\n"
        "| **c1** | `lr=0.002`, `n_step=5` | 0.623 | 0.800 | 12,346 |\n"
        "| c2 | `lr=1e+30` | failed | - | - |\n"
    )


def test_the_compare_tables_from_a_compare_results_file(tmp_path):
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
    data = {**RESULTS, "seeds": 2, "table": {"ippo": ippo, "random": rand},
            "improvement": {"reference": "ippo", "rows": {"random": {"success": p}}}}  # fmt: skip
    (tmp_path / "c.json").write_text(json.dumps(data))
    body = render("compare", "c.json", tmp_path)
    assert (
        "| ippo | 0.855 ± 0.011 | 0.850 ± 0.010 | 0.937 ± 0.005 | -7.86 ± 0.16 | "
        "614,400 ± 102,400 (1/2) | 55 ± 8 (1/2) | 11,516 ± 502 | 4.3 ± 0.2 | "
        "0.855 [0.755, 0.955] |\n"
    ) in body
    assert "| random | 0.000 ± 0.000 |" in body and "| n/a |" in body
    detail = {"success_any": stats(0.884, 0.001), "failure/far": stats(0.04, 0.012)}
    data["table"]["ippo"].update(detail)
    (tmp_path / "c.json").write_text(json.dumps(data))
    body = render("compare-detail", "c.json", tmp_path)
    assert "| ippo | 0.884 ± 0.001 | n/a | n/a | 0.04 ± 0.01 | n/a | n/a | n/a |\n" in body
    body = render("compare-improvement", "c.json", tmp_path)
    assert body.endswith("| algorithm | P(ippo > it): success |\n|---|---:|\n"
                         "| random | 1.00 [0.75, 1.00] |\n")  # fmt: skip


def test_the_docs_compare_columns_are_compare_s_own():
    from spreadlab.analysis.tables import COMPARE_COLUMNS, COMPARE_DETAIL_COLUMNS
    from spreadlab.compare import COLUMNS

    digits = {key: d for key, _, d in COLUMNS}
    assert all(digits[key] == d for key, _, d in (*COMPARE_COLUMNS, *COMPARE_DETAIL_COLUMNS))


def body_of(tmp_path: Path, name: str, figures: dict) -> list[str]:
    """Region ``name``'s table lines (after the source line and the blank line)."""
    (tmp_path / "r.json").write_text(json.dumps({**RESULTS, **figures}))
    return render(name, "r.json", tmp_path).splitlines()[2:]


def test_the_env_throughput_table_and_its_targets(tmp_path):
    rows = [{"system": "mpe2 parallel_env", "n_agents": 3, "num_envs": 1, "steps_per_s": 3981.2,
             "warmup_s": 0.0, "ratio_to_mpe2": 1.0},
            {"system": "spreadlab SpreadEnv, compiled", "n_agents": 3, "num_envs": 16384,
             "steps_per_s": 8970817.4, "warmup_s": 0.24, "ratio_to_mpe2": 2253.3}]  # fmt: skip
    lines = body_of(tmp_path, "env-throughput", {"rows": rows, "targets": ["met    N=3: x"]})
    assert lines[2:] == [
        "| mpe2 parallel_env | 3 | 1 | 3,981 | 1.0 | 0.0 |",
        "| spreadlab SpreadEnv, compiled | 3 | 16,384 | 8,970,817 | 2,253.3 | 0.2 |",
        "",
        "- met    N=3: x",
    ]


def test_the_training_benchmark_tables(tmp_path):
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
    assert body_of(tmp_path, "train-throughput", figures)[2:] == [
        "| fast preset | 19,553 | 301,056 |"
    ]
    # Levels in order, whatever order the file lists them; then the best and the last check.
    assert body_of(tmp_path, "train-to-success", figures)[2:] == [
        "| first >= 0.5 | 409,600 | 23 | 0.777 |",
        "| first >= 0.8 | 563,200 | 32 | 0.801 |",
        "| best | 1,000,000 | 57 | 0.881 |",
        "| last | 2,000,000 | 110 | 0.864 |",
    ]


def test_the_algorithm_benchmark_tables(tmp_path):
    figures = {
        "throughput": [{"algo": "ippo", "steps_per_s": 18678.4}],
        "to_success": [{"algo": "ippo", "final_success": 0.8123, "train_s": 107.4,
                        "reached": [{"level": 0.5, "seconds": 40.2, "env_steps": 500_000}]}],
    }  # fmt: skip
    assert body_of(tmp_path, "algos-throughput", figures)[2:] == ["| ippo | 18,678 |"]
    assert body_of(tmp_path, "algos-success", figures)[2:] == [
        "| ippo | 40 / 500,000 | - | - | 0.812 | 107 |"
    ]


def test_the_benchmarl_table_averages_each_run_over_its_seeds(tmp_path):
    def row(run, system, env, seed, seconds, success):
        return {"run": run, "system": system, "algo": "mappo", "env": env, "seed": seed,
                "env_steps": 6400, "train_seconds": seconds, "env_steps_per_s": 6400 / seconds,
                "success": success, "coverage": success + 0.1, "agent_return": -20.04}  # fmt: skip

    rows = [row("b", "benchmarl", "vmas", 0, 4.0, 0.2), row("s", "spreadlab", "spreadlab", 0,
            1.0, 0.5), row("b", "benchmarl", "vmas", 1, 2.0, 0.4)]  # fmt: skip
    assert body_of(tmp_path, "benchmarl", {"rows": rows})[2:] == [
        "| benchmarl | mappo | vmas | 2 | 6,400 | 3 | 2,400 | 0.300 ± 0.141 | 0.400 ± 0.141 "
        "| -20.0 |",
        "| spreadlab | mappo | spreadlab | 1 | 6,400 | 1 | 6,400 | 0.500 | 0.600 | -20.0 |",
    ]


def test_the_parity_and_reproduce_tables(tmp_path):
    drift = [{"dtype": "float32", "n_agents": 10, "steps": 100, "episode_gap": 0.0421,
              "transition_gap": 3.6e-06}]  # fmt: skip
    assert body_of(tmp_path, "parity-drift", {"drift": drift})[2:] == [
        "| float32 | 10 | 100 | 4.2e-02 | 3.6e-06 |"
    ]
    claims = {"success rate": {"paper": "91%", "fast": "85.5%", "random": ""}}
    lines = body_of(tmp_path, "reproduce", {"claims": claims, "columns": {"fast": "fast (5)"}})
    assert lines == ["| claim | paper says | fast (5) | random policy |", "|---|---|---|---|",
                     "| success rate | 91% | 85.5% |  |"]  # fmt: skip


def test_the_scaling_env_training_and_workers_tables(tmp_path):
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
    assert body_of(tmp_path, "scaling-env", figures) == [
        "| N | E = 256 | E = 1,024 | E = 4,096 | 3 nearest, E = 1,024 |",
        "|---:|---:|---:|---:|---:|",
        "| 3 | 0.591 | 0.24 | 0.16 | 0.56 |",
        "| 100 | 191 | 1,388 | - | - |",  # a cell not measured is "-"
        "",
        "Time per joint step grows over N >= 10 as: full view, E=256 N^2.06.",
    ]
    assert body_of(tmp_path, "scaling-training", figures)[2:] == [
        "| 3 | 20,224 | 0.816 | 0.914 |",
        "| 6 | 12,886 | 0.011 | 0.492 |",
    ]
    assert body_of(tmp_path, "scaling-transfer", figures) == [
        "| trained at | at N = 3 | at N = 6 |",
        "|---|---|---|",
        "| IPPO N = 3 | **0.816 / 0.914** | 0.000 / 0.046 |",
        "| IPPO N = 6 | - | **0.011 / 0.492** |",
    ]
    assert body_of(tmp_path, "scaling-workers", figures)[2:] == [
        "| 1 | 4 | 100,000 | 32.9 | 1.00x |",
        "| 2 | 4 | 100,000 | 29.8 | 1.10x |",  # 32.9 / 29.8
    ]


def test_the_jaxmarl_table_gives_each_system_its_ratio_to_the_peer_on_its_schedule(tmp_path):
    peer = {"system": "JaxMARL IPPO-FF", "env_steps": 4_096_000, "steps_per_s": 128_000.0}
    ours = {"system": "spreadlab preset=wide", "env_steps": 4_096_000, "steps_per_s": 172_480.0}
    slow = {"system": "spreadlab", "env_steps": 20_480, "steps_per_s": 5_000.0}
    rows = [
        {"schedule": "wide", "num_envs": 4096, "rollout_steps": 25, "epochs": 1,
         "minibatches": 4, "lr": 0.002, "systems": [peer, ours]},
        {"schedule": "jaxmarl", "num_envs": 16, "rollout_steps": 128, "epochs": 4,
         "minibatches": 4, "lr": 0.00025,
         "systems": [{**peer, "steps_per_s": 40_000.0, "env_steps": 20_480}, slow]},
    ]  # fmt: skip
    assert body_of(tmp_path, "jaxmarl", {"rows": rows})[2:] == [
        "| wide | 4,096 x 25, 1 x 4, 0.002 | JaxMARL IPPO-FF | 4,096,000 | 128,000 | 1.00 |",
        "| wide | 4,096 x 25, 1 x 4, 0.002 | spreadlab preset=wide | 4,096,000 | 172,480 | 1.35 |",
        "| jaxmarl | 16 x 128, 4 x 4, 0.00025 | JaxMARL IPPO-FF | 20,480 | 40,000 | 1.00 |",
        "| jaxmarl | 16 x 128, 4 x 4, 0.00025 | spreadlab | 20,480 | 5,000 | 0.12 |",
    ]


def test_the_profile_table_gives_every_part_of_every_case(tmp_path):
    def case(name, ms, parts):
        return {"case": name, "n_agents": 3, "num_envs": 256, "rollout_steps": 25, "epochs": 10,
                "minibatches": 4, "ms_per_iteration": ms, "steps_per_s": 6400 / ms * 1e3,
                "parts": [{"part": k, "phase": "update", "ms_per_iteration": v, "share": v / ms}
                          for k, v in parts.items()]}  # fmt: skip

    cases = [
        case("fast", 320.0, {"env step": 20.4, "forward + loss": 299.6}),
        case("fast, compiled", 200.0, {"env step": 20.0, "forward + loss": 180.0}),
    ]
    lines = body_of(tmp_path, "profile-iteration", {"cases": cases})
    assert lines[:2] == [
        "| case | N | envs x steps, epochs x minibatches | ms / iteration | env steps/s | "
        "env step | forward + loss |",
        "|---|---:|---|---:|---:|---:|---:|",
    ]
    assert lines[2:] == [
        "| fast | 3 | 256 x 25, 10 x 4 | 320 | 20,000 | 20 | 300 |",
        "| fast, compiled | 3 | 256 x 25, 10 x 4 | 200 | 32,000 | 20 | 180 |",
    ]
    for row, faults in zip(cases, (52_556.4, 0.0), strict=True):  # a file that counts them
        row["page_faults_per_iteration"] = faults
    lines = body_of(tmp_path, "profile-iteration", {"cases": cases})
    assert lines[0].endswith(
        "| env steps/s | page faults / iteration | env step | forward + loss |"
    )
    assert lines[1] == "|---|---:|---|---:|---:|---:|---:|---:|"
    assert lines[2:] == [
        "| fast | 3 | 256 x 25, 10 x 4 | 320 | 20,000 | 52,556 | 20 | 300 |",
        "| fast, compiled | 3 | 256 x 25, 10 x 4 | 200 | 32,000 | 0 | 20 | 180 |",
    ]
    for row, products in zip(cases, (151.6, 120.2), strict=True):  # and the products' floor
        row["products_ms_per_iteration"] = products
    lines = body_of(tmp_path, "profile-iteration", {"cases": cases})
    assert lines[0].endswith(
        "| page faults / iteration | matrix products alone, ms | env step | forward + loss |"
    )
    assert lines[2:] == [
        "| fast | 3 | 256 x 25, 10 x 4 | 320 | 20,000 | 52,556 | 152 | 20 | 300 |",
        "| fast, compiled | 3 | 256 x 25, 10 x 4 | 200 | 32,000 | 0 | 120 | 20 | 180 |",
    ]


def test_the_learning_ab_table_reads_each_curve_at_shares_of_its_budget(tmp_path):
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
    assert body_of(tmp_path, "learning-ab", {"runs": runs})[2:] == [
        "| fast | 0 | before (ab12) | 1,000,000 | 0.100 | 0.790 | 0.850 | 750,000 | 100 | 10,000 |",
        "| fast | 0 | now | 1,000,000 | n/a | n/a | 0.500 | not reached | 80 | 12,500 |",
    ]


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
    assert tables.learning_method(data["learning"][4]) == "imitation + PPO"
    whole = ["preset=many", "algo.imitation_steps=1900000", "train.env_steps=1900000"]
    assert tables.learning_method({"args": whole}) == "DAgger"  # imitation for the whole budget
    lines = tables.scaling_methods(data)
    assert lines[0].startswith("| world | N | PPO alone | DAgger | imitation + PPO | scripted")
    assert lines[2] == ("| static targets | 6 | 0.372 / 0.900 | 0.559 / 0.900 | 0.648 / 0.900 "
                        "| 0.600 / 0.870 | - | 0.000 / 0.020 |")  # fmt: skip
    assert lines[3].startswith("| static targets, scale_world | 12 | 0.004 / 0.900 | - | - |")
    assert "0.200 / 0.800 (6/5)" in lines[3]
    assert lines[4].startswith("| moving targets | 3 | - | - | 0.700 / 0.900 |")
    assert len(lines) == 5
    # Two cases of one method at one N: the cell is the better one (both are in scaling-targets).
    data["learning"].append(case(6, ["algo=imitate", "algo.hidden=512"], 0.6))
    assert "| 0.372 / 0.900 | 0.600 / 0.900 | 0.648 / 0.900 |" in tables.scaling_methods(data)[2]
    # ... unless it took longer than its limit: a case within its limit comes first.
    data["learning"][-1].update(train_s=1500.0, limit_s=1200.0)
    assert "| 0.372 / 0.900 | 0.559 / 0.900 | 0.648 / 0.900 |" in tables.scaling_methods(data)[2]

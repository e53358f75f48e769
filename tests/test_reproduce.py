"""reproduce on a tiny budget: every run made, the claims table computed from them, reruns keep
finished runs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spreadlab.analysis.aggregate import summarize
from spreadlab.analysis.runs import load_run
from spreadlab.analysis.tables import markdown
from spreadlab.cli import main
from spreadlab.reproduce import CLAIMS, _half_improvement_episodes, reproduce, result_tables


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    messages: list[str] = []
    reproduce(out, seeds=2, paper_steps=75, fast_steps=6400, say=messages.append, episodes=100,
              long_paper_steps=150)  # fmt: skip
    return out, messages


def test_every_seed_of_every_column_is_a_finished_run(tiny):
    out, messages = tiny
    for arm in ("paper", "paper-long", "fast"):
        for seed in (0, 1):
            run = load_run(out / f"{arm}-s{seed}")
            assert run.status["status"] == "finished"
            assert run.final_eval["episodes"] == 100
    assert load_run(out / "paper-s0").env_steps == 75  # 3 episodes of 25 steps
    # The paper's IPPO, unchanged, on the batched env for its own (here 2x) budget.
    long = load_run(out / "paper-long-s0")
    assert long.env_steps == 150 and long.config["env"]["backend"] == "torch"
    assert long.config["algo"] == load_run(out / "paper-s0").config["algo"]
    assert any("left plus the fast, paper-long runs" in m for m in messages)  # an ETA


def test_claims_are_computed_from_the_runs(tiny):
    out, _ = tiny
    claims = json.loads((out / "claims.json").read_text())
    assert list(claims) == [c.name for c in CLAIMS]
    success = [load_run(out / f"paper-s{s}").final_eval["success"] for s in (0, 1)]
    mean = 100 * sum(success) / 2
    assert claims["success rate"]["paper_preset"].startswith(f"{mean:.1f}%")
    assert claims["success rate"]["paper"] == "91% ± 3.5% (5 seeds)"
    # Scored on mpe2: the paper preset's own final evaluation (it trained and was scored there),
    # the fast preset's from the extra mpe2 evaluation written beside its batched one.
    on_mpe2 = claims["success rate, scored on mpe2"]
    assert on_mpe2["paper_preset"] == claims["success rate"]["paper_preset"]
    scored = [
        json.loads(
            (out / f"fast-s{s}" / "eval" / "greedy_100_env.backend=pettingzoo.json").read_text()
        )
        for s in (0, 1)
    ]
    assert on_mpe2["fast_preset"].startswith(f"{100 * sum(x['success'] for x in scored) / 2:.1f}%")
    # A random policy's team return over 25 steps is about -81 (-27 per agent; see docs/metrics.md).
    assert -90 < float(claims["reward plateau (team return per episode)"]["random"]) < -72
    runs = [load_run(out / f"fast-s{s}") for s in (0, 1)]
    distance = [r.final_eval["inter_agent_distance"] for r in runs]
    assert claims["inter-agent distance"]["fast_preset"].startswith(f"{sum(distance) / 2:.3f} ± ")
    last = [r.series("loss/entropy")[1][-1] for r in runs]
    assert claims["final policy entropy (nats)"]["fast_preset"].startswith(f"{sum(last) / 2:.3f}")
    plateau = [float(np.mean(r.series("train/team_return")[1][-1:])) for r in runs]  # 1 row each
    assert claims["reward plateau (team return per episode)"]["fast_preset"].startswith(
        f"{sum(plateau) / 2:.1f} ± "
    )
    # The emergence claim is the tested _half_improvement_episodes over the seeds, formatted.
    half = [_half_improvement_episodes(load_run(out / f"paper-s{s}")) for s in (0, 1)]
    expected = summarize(half).mean_std(0) + " episodes"
    assert claims["coordination emerges within"]["paper_preset"] == expected
    # The other readings of the claims, from the same runs.
    any_step = [r.final_eval["success_any"] for r in runs]
    assert claims["success rate, any step"]["fast_preset"].startswith(
        f"{100 * sum(any_step) / 2:.1f}%"
    )
    cover = [r.final_eval["coverage"] for r in runs]
    assert claims["coverage"]["fast_preset"].startswith(f"{100 * sum(cover) / 2:.1f}%")
    per_agent = claims["reward plateau, per agent"]
    assert per_agent["fast_preset"].startswith(f"{sum(plateau) / 2 / 3:.1f} ± ")
    team = float(claims["reward plateau (team return per episode)"]["random"])
    assert float(claims["reward plateau, N x team return"]["random"]) == pytest.approx(
        3 * team, abs=0.2
    )
    assert set(claims["success rate"]) == {"paper", "paper_preset", "paper_preset_long",
                                           "fast_preset", "random"}  # fmt: skip
    results = json.loads((out / "results.json").read_text())
    assert results["claims"] == claims and {"command", "commit", "date"} <= set(results)
    assert "150 env steps" in results["columns"]["paper_preset_long"]
    lines = markdown(results["tables"]["reproduce"])  # its docs table: a row per claim
    columns = " | ".join(results["columns"].values())
    assert lines[0] == f"| claim | paper says | {columns} | random policy |"
    assert len(lines) == 2 + len(CLAIMS) and lines[2].startswith("| success rate | 91% ± 3.5% ")
    page = (out / "report.html").read_text()
    assert page.index("claims beside what we measured") < page.index("Final evaluation, aggregated")
    assert "<th>claim</th><th>paper says</th>" in page and "<td>success rate</td>" in page


def test_the_reproduce_table_has_each_claim_beside_each_column():
    claims = {"success rate": {"paper": "91%", "fast": "85.5%", "random": ""}}
    data = {"claims": claims, "columns": {"fast": "fast (5)"}}
    assert markdown(result_tables(data)["reproduce"]) == [
        "| claim | paper says | fast (5) | random policy |",
        "|---|---|---|---|",
        "| success rate | 91% | 85.5% |  |",
    ]


def test_the_paper_long_column_can_have_fewer_seeds():
    from spreadlab.reproduce import plan

    arms = [arm.name for arm, _ in plan(3, 75, 6400, long_paper_steps=150, long_paper_seeds=1)]
    assert arms == ["paper"] * 3 + ["paper-long"] + ["fast"] * 3
    long = [c.seed for a, c in plan(2, 75, 6400, long_paper_steps=150) if a.name == "paper-long"]
    assert long == [0, 1]  # every seed by default


def test_half_improvement_is_counted_in_episodes(tmp_path):
    from tests.analysis.conftest import write_run

    rows = []
    for i in range(1, 101):  # team return steps from -100 to -50 at iteration 60
        rows.append({"iteration": i, "train/env_steps": 25 * i,
                     "train/team_return": -100.0 if i < 60 else -50.0})  # fmt: skip
    run = write_run(tmp_path / "r", 0)
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    # The 20-row trailing mean starts at -100, ends at -50 and first reaches -75 at row 69
    # (10 of its 20 rows at -50), i.e. after 69 episodes of 25 steps.
    assert _half_improvement_episodes(load_run(run)) == 69.0


def test_rerun_with_other_budgets_is_refused_and_keeps_the_runs(tiny, capsys):
    out, _ = tiny
    before = (out / "fast-s0" / "metrics.jsonl").read_text()
    code = main(["reproduce", "--out", str(out), "--seeds", "2", "--paper-env-steps", "75",
                 "--long-paper-env-steps", "150", "--episodes", "100"])  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err
    assert "holds a run with other settings (train.env_steps)" in err
    assert (out / "fast-s0" / "metrics.jsonl").read_text() == before


def test_rerun_keeps_finished_runs(tiny, capsys):
    out, _ = tiny
    before = (out / "fast-s0" / "metrics.jsonl").read_text()
    assert main(["reproduce", "--out", str(out), "--seeds", "2", "--paper-env-steps", "75",
                 "--long-paper-env-steps", "150", "--fast-env-steps", "6400",
                 "--episodes", "100"]) == 0  # fmt: skip
    err = capsys.readouterr().err
    assert err.count("finished earlier, kept") == 6
    assert (out / "fast-s0" / "metrics.jsonl").read_text() == before

"""Each figure plots what the run directories hold (values checked, not only files)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spreadlab.analysis import plots
from spreadlab.analysis.aggregate import moving_average
from spreadlab.analysis.figure import save, to_matplotlib, to_plotly
from spreadlab.analysis.runs import AnalysisError, load_run, load_runs

from .conftest import N, T, episodes


def lines(spec, panel=0):
    return [t for t in spec.panels[panel].traces if t.kind == "line"]


def test_training_curve_is_the_logged_return_and_its_moving_averages(run_dirs):
    runs = load_runs(run_dirs)
    spec = plots.training_curve(runs, windows=(20, 100))
    raw, ma20, ma100 = lines(spec)
    expected = -20.0 + np.arange(1, 31)  # seed 0's train/agent_return
    np.testing.assert_allclose(raw.y, expected)
    np.testing.assert_allclose(raw.x, np.arange(1, 31) * 1000 / 1e6)
    # Trailing mean of the last 20 of 1..30 at the end: mean(11..30) - 20 = 0.5.
    assert ma20.y[-1] == pytest.approx(0.5)
    assert ma100.y[-1] == pytest.approx(np.mean(expected))
    # The drawn matplotlib line holds the same numbers.
    ax = to_matplotlib(spec).axes[0]
    np.testing.assert_allclose(ax.lines[0].get_ydata(), expected)


def test_agent_rewards_average_the_seeds_per_agent(run_dirs):
    spec = plots.agent_rewards(load_runs(run_dirs))
    means = lines(spec)
    assert [t.name for t in means] == [f"agent {i}" for i in range(N)]
    for i, trace in enumerate(means):
        # Seeds differ by +1 everywhere, so the mean is seed 0's smoothed curve + 0.5.
        seed0 = moving_average(-20.0 + np.arange(1, 31) + i, 20)
        np.testing.assert_allclose(np.interp(0.03, trace.x, trace.y), seed0[-1] + 0.5)
    bands = [t for t in spec.panels[0].traces if t.kind == "band"]
    # std over two seeds 1 apart (ddof 1) is sqrt(0.5) everywhere.
    np.testing.assert_allclose(bands[0].y_high - bands[0].y, 2 * np.sqrt(0.5), rtol=1e-6)


def test_success_and_coverage_over_training(run_dirs):
    spec = plots.success_and_coverage(load_runs(run_dirs))
    success = lines(spec, 0)[0]
    np.testing.assert_allclose(success.x, [0.01, 0.02, 0.03])
    np.testing.assert_allclose(success.y, np.array([0.1, 0.2, 0.3]) + 0.5)  # seeds +0 and +1
    coverage = lines(spec, 1)[0]
    np.testing.assert_allclose(coverage.y, [0.2, 0.4, 0.6])
    assert "2 seeds" in success.name


def test_trajectories_draw_the_saved_positions_and_landmarks(run_dirs):
    run = load_run(run_dirs[0])
    ep = run.episodes()
    spec = plots.trajectories(run, ep, count=3, cols=3)
    assert len(spec.panels) == 3
    first = spec.panels[0]
    path = [t for t in first.traces if t.kind == "line"][1]  # agent 1
    np.testing.assert_allclose(path.x, ep.agent_pos[0, :, 1, 0])
    np.testing.assert_allclose(path.y, ep.agent_pos[0, :, 1, 1])
    marks = next(t for t in first.traces if t.name == "landmark")
    assert marks.marker == "x"
    np.testing.assert_allclose(np.c_[marks.x, marks.y], ep.landmark_pos[0])
    assert first.title == "episode 0 (success)"
    assert spec.panels[1].title == "episode 1 (fail)"


def test_visitation_counts_every_agent_step(run_dirs):
    run = load_run(run_dirs[0])
    spec = plots.visitation_heatmap(run, run.episodes(), count=100)
    heat = spec.panels[0].traces[0]
    assert heat.z.sum() == 4 * T * N  # all 4 saved episodes, every step and agent, in range
    # The final positions of episodes 1-3 (all agents at (1.4, 1.4)) fall in one bin.
    col = np.searchsorted(heat.x, 1.4, side="right") - 1
    assert heat.z[col, col] == 3 * N


def test_action_distribution_per_agent(run_dirs):
    run = load_run(run_dirs[0])
    spec = plots.action_distribution(run, run.episodes())
    bars = spec.panels[0].traces
    np.testing.assert_allclose(bars[0].y, [0, 1, 0, 0, 0])  # agent 0 always -x
    np.testing.assert_allclose(bars[1].y, [3 / 5, 0, 0, 0, 2 / 5])  # +y twice in 5 steps
    np.testing.assert_allclose(bars[2].y, [1, 0, 0, 0, 0])


def test_failure_classes_pool_the_failed_episodes_of_all_seeds(run_dirs):
    spec = plots.failure_classes(load_runs(run_dirs))
    (bars,) = spec.panels[0].traces
    # Seed 0 failed 3 episodes (far), seed 1 failed 1 (contention): 3/4 far, 1/4 contention.
    np.testing.assert_allclose(bars.y, [0.75, 0.25, 0.0])


def test_device_and_logging_do_not_split_a_group(run_dirs):
    config = run_dirs[1] / "config.yaml"
    config.write_text(config.read_text() + "log:\n  progress: off\n")
    config.write_text(
        config.read_text().replace("local_ratio: 0.5", "local_ratio: 0.5\n  device: cuda")
    )
    assert list(plots.by_group(load_runs(run_dirs))) == ["ippo (fast)"]


def test_different_configs_are_different_groups(run_dirs, tmp_path):
    from .conftest import write_run

    other = write_run(tmp_path / "other", 0, offset=5.0)
    text = (other / "config.yaml").read_text().replace("max_cycles: 25", "max_cycles: 50")
    (other / "config.yaml").write_text(text)
    groups = plots.by_group(load_runs([*run_dirs, other]))
    assert list(groups) == ["ippo (fast)", "ippo (fast) #2"]
    assert [len(g) for g in groups.values()] == [2, 1]


def test_every_figure_saves_a_png_and_an_offline_page(run_dirs, tmp_path):
    specs = plots.all_figures(load_runs(run_dirs))
    names = {s.name for s in specs}
    assert {"training_curve", "agent_rewards", "inter_agent_distance", "success_coverage",
            "failures", "trajectories", "visitation", "actions"} <= names  # fmt: skip
    out = tmp_path / "figures"
    for spec in specs:
        png, html = save(spec, out)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        page = html.read_text()
        assert 'src="plotly.min.js"' in page and "https://" not in page
    assert (out / "plotly.min.js").stat().st_size > 1_000_000
    # The interactive figure carries the same data as the spec.
    spec = plots.training_curve(load_runs(run_dirs))
    np.testing.assert_allclose(to_plotly(spec).data[0].y, lines(spec)[0].y)


def test_unreadable_run_directories_are_named(tmp_path, run_dirs):
    with pytest.raises(AnalysisError, match="not a run directory"):
        load_run(tmp_path / "missing")
    metrics = run_dirs[0] / "metrics.jsonl"
    good = metrics.read_text()
    metrics.write_text(good + '{"iteration": 31, "train/env')  # killed mid-write: dropped
    assert len(load_run(run_dirs[0]).rows) == 30
    metrics.write_text("{broken\n" + good)
    with pytest.raises(AnalysisError, match="line 1 is not JSON"):
        load_run(run_dirs[0])
    config = run_dirs[1] / "config.yaml"
    config.write_text(config.read_text().replace("env:", "env: 5\nold_env:"))
    with pytest.raises(AnalysisError, match="env must be a mapping"):
        load_run(run_dirs[1])
    with pytest.raises(AnalysisError, match="no run directories"):
        load_runs([])


def test_episodes_fixture_is_what_the_docstring_says():
    from spreadlab.eval.metrics import compute_metrics

    m = compute_metrics(episodes())
    assert m.success.tolist() == [True, False, False, False]
    assert m.failure.tolist() == ["", "far", "far", "far"]


def test_episode_figures_come_once_per_group(run_dirs, tmp_path):
    from .conftest import write_run

    other = write_run(tmp_path / "other", 0)
    text = (other / "config.yaml").read_text().replace("preset: fast", "preset: paper")
    (other / "config.yaml").write_text(text)
    names = [s.name for s in plots.all_figures(load_runs([*run_dirs, other]))]
    assert names.count("trajectories-1") == names.count("trajectories-2") == 1
    assert "visitation-2" in names and "actions-1" in names


def test_transfer_figure_reads_the_evaluations_at_other_n(run_dirs):
    import json

    for run, offset in zip(run_dirs, (0.0, 0.2), strict=True):
        final = json.loads((run / "eval" / "final_greedy.json").read_text())
        final["coverage"] = 0.9
        (run / "eval" / "final_greedy.json").write_text(json.dumps(final))
        for n, success in ((5, 0.4), (10, 0.1)):
            name = f"greedy_1000_env.n_agents={n}.json"
            body = {"success": success + offset, "coverage": 0.5, "episodes": 1000.0}
            (run / "eval" / name).write_text(json.dumps(body))
        # A smaller evaluation at N = 5 is ignored: the one with more episodes counts.
        (run / "eval" / "greedy_10_env.n_agents=5.json").write_text('{"success": 1.0}')
        (run / "eval" / "greedy_1000_env.n_agents=5_env.local_ratio=0.json").write_text("{}")
    runs = load_runs(run_dirs)
    assert list(runs[0].transfer_evals()) == [3, 5, 10]
    assert runs[1].transfer_evals()[5]["success"] == pytest.approx(0.6)
    spec = plots.transfer(runs)
    line = spec.panels[0].traces[0]
    assert line.x.tolist() == [3.0, 5.0, 10.0]
    # Mean over the two seeds: N = 3 from final_greedy.json (0.25, 0.75), then 0.5 and 0.2.
    assert line.y.tolist() == pytest.approx([0.5, 0.5, 0.2])
    assert "transfer" in [s.name for s in plots.all_figures(runs)]


SCALING = {
    "machine": {"cpus": 2},
    "env": [
        {"variant": "full view", "n_agents": n, "num_envs": 1024, "us_per_step": us}
        for n, us in ((3, 0.5), (10, 2.0), (30, 18.0))
    ]
    + [{"variant": "3 nearest", "n_agents": 10, "num_envs": 1024, "us_per_step": 3.0}],
    "env_growth": {"full view, E=1024": 2.0},
    "training": [
        {
            "algo": algo,
            "n_agents": n,
            "env_steps": 1000,
            "steps_per_s": 100.0 / n,
            "success": s,
            "coverage": 0.5,
        }
        for algo, n, s in (("mappo", 6, 0.1), ("ippo", 6, 0.3), ("ippo", 3, 0.6))
    ],
    "training_neighbors": 3,
    "workers": [
        {"workers": 1, "runs": 4, "env_steps": 10, "wall_s": 40.0},
        {"workers": 2, "runs": 4, "env_steps": 10, "wall_s": 25.0},
    ],
}


def test_scaling_figures_draw_what_the_benchmark_measured():
    env, training, workers = plots.scaling(SCALING)
    full = env.panels[0].traces[0]
    assert env.panels[0].log and full.name == "full view, E = 1,024"
    assert full.x.tolist() == [3.0, 10.0, 30.0] and full.y.tolist() == [0.5, 2.0, 18.0]
    assert "full view, E=1024: N^2.00" in env.caption
    success = training.panels[1].traces
    assert success[0].name == "ippo" and success[0].x.tolist() == [3.0, 6.0]  # sorted by N
    assert success[0].y.tolist() == [0.6, 0.3] and success[2].y.tolist() == [0.1]
    assert workers.panels[0].traces[0].y.tolist() == [40.0, 25.0]
    assert "1: 40.0 s, 2: 25.0 s" in workers.caption
    # Parts the file lacks draw nothing (a run with --skip-train, say).
    assert [s.name for s in plots.scaling({"env": SCALING["env"]})] == ["scaling_env"]


LEARNING = {
    "learning": [
        {"case": "n12", "label": "N = 12", "n_agents": 12, "train_s": 1500.0, "limit_s": 1800.0,
         "steps_per_s": 900.0, "peak_rss_mb": 800.0, "success": 0.4, "coverage": 0.85,
         "scripted_success": 0.5, "scripted_coverage": 0.91, "random_success": 0.0,
         "random_coverage": 0.05, "view": "6/5", "scripted_view_success": 0.45,
         "scripted_view_coverage": 0.88},
        {"case": "n3", "label": "N = 3", "n_agents": 3, "train_s": 600.0, "limit_s": 600.0,
         "steps_per_s": 9000.0, "peak_rss_mb": None, "success": 0.9, "coverage": 0.95,
         "scripted_success": 0.91, "scripted_coverage": 0.95, "random_success": 0.0,
         "random_coverage": 0.1},
    ],
    "zero_shot": [
        {"policy": "n24", "n_agents": n, "success": 0.1, "coverage": c, "scripted_success": 0.2,
         "scripted_coverage": 0.9, "random_success": 0.0, "random_coverage": 0.05}
        for n, c in ((6, 0.8), (3, 0.7))
    ],
}  # fmt: skip


def test_learning_figures_put_the_learned_policy_beside_both_references():
    learning, zero_shot = plots.scaling(LEARNING)
    success, coverage = learning.panels
    names = [t.name for t in success.traces if t.legend]
    assert names == ["PPO alone", "scripted", "scripted, same view", "random"]
    assert success.traces[0].x.tolist() == [3.0, 12.0]  # sorted by N
    assert success.traces[0].y.tolist() == [0.9, 0.4]
    seen = success.traces[4].y  # the oracle with the policy's view: only where it was measured
    assert math.isnan(seen[0]) and seen[1] == 0.45
    zero_names = [t.name for t in zero_shot.panels[0].traces if t.legend]
    assert zero_names == ["learned", "scripted", "random"]
    assert len({t.color for t in success.traces if t.legend}) == 4
    assert coverage.traces[2].y.tolist() == [0.95, 0.91]  # scripted's coverage, by N
    assert "N = 12 (N = 12): 25.0 min of 30 allowed, 900 env steps/s, peak RSS 800 MB" in (
        learning.caption
    )
    assert zero_shot.panels[1].traces[0].y.tolist() == [0.7, 0.8]
    assert "the n24 run's" in zero_shot.caption


def test_learning_figures_draw_a_line_per_method_and_moving_targets_apart():
    def case(n, args, success, scripted=0.6):
        return {"case": f"n{n}", "label": f"N = {n}", "n_agents": n, "args": args,
                "train_s": 60.0, "limit_s": 600.0, "steps_per_s": 1e4, "success": success,
                "coverage": 0.9, "scripted_success": scripted, "scripted_coverage": 0.9,
                "random_success": 0.0, "random_coverage": 0.0}  # fmt: skip

    rows = [case(3, [], 0.8), case(3, ["algo=imitate"], 0.85), case(3, ["preset=taught"], 0.91),
            case(6, ["algo.imitation_steps=2000000"], 0.65), case(6, [], 0.37),
            case(3, ["env.landmark_speed=0.5"], 0.3, scripted=0.8)]  # fmt: skip
    learning, moving = plots.scaling({"learning": rows})
    assert (learning.name, moving.name) == ("scaling_learning", "scaling_moving")
    lines = {t.name: t for t in learning.panels[0].traces if t.kind == "line"}
    assert list(lines) == ["PPO alone", "DAgger", "imitation + PPO", "scripted", "random"]
    assert lines["PPO alone"].x.tolist() == [3.0, 6.0] and lines["PPO alone"].y.tolist() == [
        0.8,
        0.37,
    ]
    assert lines["imitation + PPO"].y.tolist() == [0.91, 0.65]
    assert lines["DAgger"].x.tolist() == [3.0] and lines["scripted"].y.tolist() == [0.6, 0.6]
    assert len({t.color for t in lines.values()}) == 5
    moved = {t.name: t for t in moving.panels[0].traces if t.kind == "line"}
    assert moved["PPO alone"].y.tolist() == [0.3] and moved["scripted"].y.tolist() == [0.8]

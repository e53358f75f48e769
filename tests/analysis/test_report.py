"""The report: right numbers, escaped text, and a page that a real browser renders offline."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from spreadlab.analysis.plots import by_group
from spreadlab.analysis.report import build_report, metrics_table
from spreadlab.analysis.runs import load_runs
from spreadlab.cli import main


def chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    if os.environ.get("SPREADLAB_NO_BROWSER"):
        pytest.skip("SPREADLAB_NO_BROWSER is set")
    pytest.fail("no Chromium: scripts/test.sh installs it (apt-get install chromium)")


def headless(page: Path, *args: str) -> subprocess.CompletedProcess[str]:
    command = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr",
               "--v=0", "--virtual-time-budget=10000", *args, page.resolve().as_uri()]  # fmt: skip
    return subprocess.run(command, capture_output=True, text=True, timeout=120, check=True)


def test_metrics_table_aggregates_the_final_evaluations(run_dirs):
    header, rows = metrics_table(by_group(load_runs(run_dirs)))
    assert header == ["metric", "ippo (fast): mean ± std (2 seeds)", "ippo (fast): IQM [95% CI]"]
    success = next(r for r in rows if r[0] == "success (final step)")
    # Seeds 0.25 and 0.75: mean 0.5, std (ddof 1) 0.354; with two seeds the IQM is the mean and
    # the bootstrap interval runs between them.
    assert success[1] == "0.500 ± 0.354"
    assert success[2] == "0.500 [0.250, 0.750]"
    # Metrics absent from every final evaluation get no row.
    assert not any(r[0].startswith("coverage") for r in rows)


def test_text_from_configs_is_escaped(run_dirs, tmp_path):
    for run in run_dirs:
        config = run / "config.yaml"
        config.write_text(config.read_text().replace("preset: fast", "preset: <img src=x>"))
    page = build_report(run_dirs, tmp_path / "out" / "report.html").read_text()
    assert "<img src=x>" not in page
    assert "ippo (&lt;img src=x&gt;)" in page


def test_report_renders_in_chromium_with_no_console_errors(run_dirs, tmp_path):
    out = tmp_path / "site" / "report.html"
    assert main(["report", *map(str, run_dirs), "-o", str(out)]) == 0
    assert (out.parent / "plotly.min.js").is_file()
    assert (out.parent / "figures" / "trajectories.png").is_file()
    page = out.read_text()
    assert "https://" not in page and "http://" not in page  # nothing from a network
    figures = len(re.findall(r'class="figure"', page))
    assert figures >= 8

    dom = headless(out, "--dump-dom")
    assert "CONSOLE" not in dom.stderr, [x for x in dom.stderr.splitlines() if "CONSOLE" in x]
    # Every figure became a plotly plot (one or more SVG roots each), with drawn traces.
    assert len(re.findall(r'class="plot-container plotly"', dom.stdout)) == figures
    assert dom.stdout.count('class="trace scatter') > figures

    shot = tmp_path / "shot.png"
    headless(out, f"--screenshot={shot}", "--window-size=1200,2400")
    from PIL import Image

    pixels = np.asarray(Image.open(shot).convert("L"), dtype=float)
    assert pixels.shape == (2400, 1200)
    assert pixels.std() > 10  # text, tables and plots, not a blank page


def test_report_command_rejects_bad_input(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "not a run directory" in capsys.readouterr().err
    assert main(["report", str(tmp_path), "-o", str(tmp_path / "r.pdf")]) == 2
    assert "--output must end in .html" in capsys.readouterr().err


def test_a_folder_with_a_scaling_benchmark_gets_its_figures(run_dirs, tmp_path):
    import json
    import shutil
    import subprocess
    import sys

    folder = tmp_path / "scaling"
    shutil.copytree(run_dirs[0], folder / "ippo" / "n3" / "s0")
    rows = [{"run_dir": "ippo/n3/s0", "algo": "ippo", "scenario": "n3", "seed": 0}]
    (folder / "sweep.json").write_text(
        json.dumps({"dimensions": ["algo", "scenario"], "runs": rows})
    )
    env = [{"variant": "full view", "n_agents": n, "num_envs": 64, "us_per_step": float(n)}
           for n in (3, 10)]  # fmt: skip
    (folder / "scaling.json").write_text(json.dumps({"env": env}))
    cmd = [sys.executable, "-m", "spreadlab.cli", "report", str(folder)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    page = (folder / "report.html").read_text()
    assert 'id="scaling_env"' in page and (folder / "figures" / "scaling_env.png").is_file()
    (folder / "scaling.json").write_text('{"env": [{"variant": 1}]}')
    bad = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "not a scaling benchmark's output" in bad.stderr
    assert bad.stderr.count("\n") == 1


def test_a_scaling_folder_with_only_learning_targets_reports_their_runs(run_dirs, tmp_path):
    import json
    import shutil

    folder = tmp_path / "scaling"
    shutil.copytree(run_dirs[0], folder / "learning" / "n3")
    (folder / "learning" / "notes").mkdir()  # not a run: left alone
    learned = {
        "case": "n3", "label": "N = 3", "n_agents": 3, "train_s": 60.0, "limit_s": 600.0,
        "steps_per_s": 1000.0, "success": 0.5, "coverage": 0.8, "scripted_success": 0.9,
        "scripted_coverage": 0.95, "random_success": 0.0, "random_coverage": 0.1,
    }  # fmt: skip
    (folder / "scaling.json").write_text(json.dumps({"learning": [learned]}))
    assert main(["report", str(folder)]) == 0
    page = (folder / "report.html").read_text()
    assert 'id="scaling_learning"' in page and "Training curve" in page

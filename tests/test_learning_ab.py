"""benchmarks/learning_ab.py trains each side in its own process with its own library."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "learning_ab.py"


def learning_ab(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=300
    )


def test_the_code_before_a_commit_and_now_train_side_by_side(tmp_path):
    out = tmp_path / "ab.json"
    small = [
        "--presets",
        "fast",
        "--seeds",
        "0",
        "--budgets",
        "12800",
        "--eval-every",
        "1",
        "--episodes",
        "4",
    ]
    done = learning_ab("--before", "HEAD", *small, "--out", str(out))
    assert done.returncode == 0, done.stderr
    data = json.loads(out.read_text())
    assert [r["variant"] for r in data["runs"]] == ["before (HEAD)", "now"]
    assert data["before"] == "HEAD" and data["episodes"] == 4
    # The before side ran the library exported from git, the other the working tree's.
    libraries = [line.split()[-1] for line in done.stderr.splitlines() if "library" in line]
    assert "learning_ab-" in libraries[0]
    assert libraries[1] == str(SCRIPT.parents[1] / "src" / "spreadlab")
    for run in data["runs"]:
        assert run["env_steps"] == 12_800 and run["overrides"][:2] == ["preset=fast", "seed=0"]
        assert [c["env_steps"] for c in run["curve"]] == [6_400, 12_800]
        assert run["final_success"] == run["curve"][-1]["success"]


def test_an_unknown_commit_or_key_is_a_one_line_error(tmp_path):
    for args, message in (
        (("--before", "no-such-commit"), "--before no-such-commit:"),
        (("--set", "algo.no_such_key=1"), "algo.no_such_key: unknown key"),
    ):
        done = learning_ab(*args, "--out", str(tmp_path / "ab.json"))
        assert done.returncode != 0
        assert message in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert not (tmp_path / "ab.json").exists()


def test_a_side_whose_library_cannot_run_a_setting_says_so_before_anything_trains():
    done = learning_ab("--worker", json.dumps({"check": [["preset=fast"], ["preset=no_such"]]}))
    assert done.returncode != 0 and "Traceback" not in done.stderr
    assert done.stderr.strip().startswith("preset=no_such: preset: unknown preset")

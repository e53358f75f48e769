"""benchmarks/jaxmarl_side_by_side.py hands JaxMARL the schedule it names and refuses what it cannot
run in one line (JAX itself is not installed here: the peer is stood in for by a script that
reports its arguments)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

from .benchmark_scripts import load_benchmark

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "jaxmarl_side_by_side.py"


def bench() -> ModuleType:
    return load_benchmark("jaxmarl_side_by_side")


def checkout(root: Path, yaml: str) -> Path:
    (root / "baselines" / "IPPO" / "config").mkdir(parents=True)
    (root / "baselines" / "IPPO" / "ippo_ff_mpe.py").write_text("")
    (root / "baselines" / "IPPO" / "config" / "ippo_ff_mpe.yaml").write_text(yaml)
    return root


DEFAULT_YAML = '"LR": 2.5e-4\n"NUM_ENVS": 16\n"NUM_STEPS": 128\n"TOTAL_TIMESTEPS": 1e7\n'
DEFAULT_YAML += '"UPDATE_EPOCHS": 4\n"NUM_MINIBATCHES": 4\n"GAMMA": 0.99\n'


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=120)  # fmt: skip


def test_no_checkout_is_a_one_line_error(tmp_path):
    done = run("--jaxmarl-src", str(tmp_path), "--out", str(tmp_path / "x.json"))
    assert done.returncode == 2
    assert (
        done.stderr.strip()
        .splitlines()[-1]
        .endswith(f"--jaxmarl-src {tmp_path}: no baselines/IPPO/ippo_ff_mpe.py there")
    )
    assert not (tmp_path / "x.json").exists()


def test_the_baseline_default_schedule_is_read_from_the_checkout(tmp_path):
    module = bench()
    module.check_default(checkout(tmp_path / "a", DEFAULT_YAML))  # the default: accepted
    other = checkout(tmp_path / "b", DEFAULT_YAML.replace('"NUM_ENVS": 16', '"NUM_ENVS": 64'))
    with pytest.raises(SystemExit, match="leave the 'jaxmarl' schedule out"):
        module.check_default(other)


def with_peer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, script: str) -> ModuleType:
    """The benchmark with JaxMARL's driver replaced by ``script`` (run by this Python)."""
    module = bench()
    peer = tmp_path / "peer.py"
    peer.write_text(script)
    monkeypatch.setattr(module, "PEER_PYTHON", Path(sys.executable))
    monkeypatch.setattr(module, "PEER_SCRIPT", peer)
    return module


def test_the_peer_gets_the_schedule_it_is_compared_on(tmp_path, monkeypatch):
    module = with_peer(
        tmp_path, monkeypatch,
        "import json, sys\nprint('compiling...')\n"
        "print(json.dumps({'argv': sys.argv[1:], 'steps_per_s': 1.0}))\n",
    )  # fmt: skip
    schedule = module.preset_schedule("wide")
    assert schedule == {"num_envs": 4096, "rollout_steps": 25, "epochs": 1, "minibatches": 4,
                        "lr": 2e-3}  # fmt: skip
    argv = module.jaxmarl_rate(tmp_path, schedule, 7)["argv"]
    flags = dict(zip(argv[::2], argv[1::2], strict=True))
    assert flags == {"--jaxmarl-src": str(tmp_path), "--num-envs": "4096", "--num-steps": "25",
                     "--epochs": "1", "--minibatches": "4", "--lr": "0.002",
                     "--updates": "7"}  # fmt: skip


def test_a_failing_peer_stops_the_run_with_its_last_error_line(tmp_path, monkeypatch):
    module = with_peer(
        tmp_path, monkeypatch,
        "import sys\nprint('Traceback ...', file=sys.stderr)\n"
        "print('ValueError: no jax here', file=sys.stderr)\nsys.exit(1)\n",
    )  # fmt: skip
    with pytest.raises(SystemExit, match="JaxMARL's run failed: ValueError: no jax here"):
        module.jaxmarl_rate(tmp_path, module.JAXMARL_DEFAULT, 1)


def test_spreadlab_times_the_updates_after_the_first(tmp_path):
    figures = bench().spreadlab_rate(
        [
            "preset=fast",
            "algo.num_envs=4",
            "algo.rollout_steps=5",
            "env.compile=false",
            "algo.compile=false",
        ],
        2,
    )
    assert figures["env_steps"] == 2 * 4 * 5  # the first update is not counted
    assert figures["steps_per_s"] == pytest.approx(figures["env_steps"] / figures["train_s"])
    json.dumps(figures)  # the results file takes it as it is


def test_by_time_spreadlab_reports_the_updates_the_others_then_train():
    figures = bench().spreadlab_rate(
        [
            "preset=fast",
            "algo.num_envs=4",
            "algo.rollout_steps=5",
            "env.compile=false",
            "algo.compile=false",
        ],
        seconds=0.05,
    )
    assert figures["updates"] >= 1
    assert figures["env_steps"] == figures["updates"] * 4 * 5


def test_rounds_measure_every_row_in_turn_and_report_each_systems_median(tmp_path, monkeypatch):
    """Three rounds: every system measured three times, JaxMARL right after spreadlab's first
    row each time, all on the first row's number of updates; the table shows the median round
    and the ratio of every round."""
    from spreadlab.analysis.tables import markdown

    module = bench()
    order: list[str] = []
    rates = iter([100.0, 90.0, 80.0, 50.0, 300.0, 60.0, 95.0, 85.0, 55.0])  # in call order

    def spreadlab(overrides, updates=None, seconds=None):
        order.append("eager" if "algo.compile=false" in overrides else "spreadlab")
        assert (updates is None) == (len(order) == 1) and updates in (None, 3)
        return {"env_steps": 30, "updates": 3, "steps_per_s": next(rates)}

    def peer(src, schedule, updates):
        order.append("jaxmarl")
        assert updates == 3
        return {"env_steps": 30, "updates": 3, "steps_per_s": next(rates)}

    monkeypatch.setattr(module, "spreadlab_rate", spreadlab)
    monkeypatch.setattr(module, "jaxmarl_rate", peer)
    monkeypatch.setattr(module, "VARIANTS", [("eager (algo.compile=false)",
                                              ["algo.compile=false"])])  # fmt: skip
    out = tmp_path / "jaxmarl.json"
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "x",
            "--jaxmarl-src",
            str(checkout(tmp_path, DEFAULT_YAML)),
            "--schedules",
            "fast",
            "--rounds",
            "3",
            "--out",
            str(out),
        ],
    )
    monkeypatch.setattr(module, "PEER_PYTHON", Path(sys.executable))
    module.main()
    assert order == ["spreadlab", "jaxmarl", "eager"] * 3
    (row,) = json.loads(out.read_text())["rows"]
    by_system = {s["system"]: s for s in row["systems"]}
    assert by_system["JaxMARL IPPO-FF"]["rounds_steps_per_s"] == [90.0, 300.0, 85.0]
    assert by_system["JaxMARL IPPO-FF"]["steps_per_s"] == 90.0  # the median round
    assert by_system["spreadlab preset=fast"]["steps_per_s"] == 95.0  # of 100, 50, 95
    lines = markdown(json.loads(out.read_text())["tables"]["jaxmarl"])
    assert lines[0].endswith("| x JaxMARL | x JaxMARL in each round |")
    assert lines[3].endswith(f"| {95 / 90:.2f} | {100 / 90:.2f}, {50 / 300:.2f}, {95 / 85:.2f} |")

"""Curricula over N (``train.curriculum``): the stage syntax, when a stage ends, and a run that
moves from one N to the next, checkpoints its stage and resumes there exactly."""

from __future__ import annotations

import json

import pytest

from spreadlab import curriculum
from spreadlab.cli import main
from spreadlab.common.checkpoint import load_checkpoint
from spreadlab.config import ConfigError, resolve
from spreadlab.curriculum import Stage
from spreadlab.training import Stages
from tests.test_training import TINY, killed_and_resumed, rows, spreadlab

ATTENTION = ["algo.net=attention", "algo.agent_ids=false", "algo.token_dim=4",
             "algo.attention_heads=2", "algo.hidden=16"]  # fmt: skip


def test_stages_are_parsed_with_their_budgets_and_thresholds():
    assert curriculum.stages("3:1e6@0.9, 6:2_000_000", 12, 10**7) == [
        Stage(3, 1_000_000, 0.9), Stage(6, 2_000_000, None), Stage(12)
    ]  # fmt: skip
    assert curriculum.stages("", 6, 100) == [Stage(6)]
    assert curriculum.stages("4@0.8", 6, 100) == [Stage(4, None, 0.8), Stage(6)]


def test_auto_doubles_from_three_and_gives_half_the_budget_to_the_earlier_stages():
    assert curriculum.stages("auto", 12, 8_000_000) == [
        Stage(3, 2_000_000, 0.9), Stage(6, 2_000_000, 0.9), Stage(12)
    ]  # fmt: skip
    assert curriculum.stages("auto", 3, 1000) == [Stage(3)]  # nothing below the run's N


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("0:100", "N must be an integer >= 1"),
        ("x:100", "N must be an integer >= 1"),
        ("3", r"needs a budget \(:STEPS\) or a coverage"),
        ("3:0", "STEPS must be an integer >= 1"),
        ("3:1.5", "STEPS must be an integer >= 1"),
        ("3@0", r"COVERAGE must be in \(0, 1\]"),
        ("3@high", r"COVERAGE must be in \(0, 1\]"),
        ("3:100,,6:100", "N must be an integer"),
    ],
)
def test_bad_stages_name_the_stage(text, message):
    with pytest.raises(ValueError, match=message):
        curriculum.parse(text)


def test_a_stage_ends_at_its_budget_or_its_coverage_and_the_last_never():
    cfg = resolve({}, [*ATTENTION, "env.n_agents=4", "train.curriculum=2:1000@0.5"])
    stages = Stages(cfg)
    assert [s.n_agents for s in stages.stages] == [2, 4]
    assert stages.config().env.n_agents == 2 and stages.config(1) is cfg
    assert not stages.done(999, None) and not stages.done(999, 0.49)
    assert stages.done(999, 0.5) and stages.done(1000, None)
    stages.index, stages.start_steps = 1, 1000
    assert not stages.done(10**9, 1.0)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train.curriculum=0:100"], "train.curriculum: stage '0:100': N must be an integer >= 1"),
        (["train.curriculum=3:100"], "train.curriculum: moving between N needs weights that fit"),
        ([*ATTENTION, "train.curriculum=2:12800"], "the run's own N (3) would get none"),
        (["env.world_size=0"], "env.world_size must be > 0"),
        (["algo.net=transformer"], "algo.net must be one of mlp, attention"),
        (["algo.net=attention"], "algo.net=attention runs one network for every agent"),
    ],
)
def test_bad_many_agent_settings_are_one_line_errors(tmp_path, capsys, args, message):
    assert main(["train", "--run-dir", str(tmp_path / "run"), *TINY, *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not (tmp_path / "run").exists()


def test_resolve_names_the_curriculum_key():
    with pytest.raises(ConfigError, match=r"^train\.curriculum: stage '3:x'"):
        resolve({}, [*ATTENTION, "train.curriculum=3:x"])


CURRICULUM = [*TINY, *ATTENTION, "train.curriculum=2:1600"]  # 2 iterations at N = 2, then N = 3


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    run = tmp_path_factory.mktemp("curriculum") / "run"
    done = spreadlab("train", "--run-dir", str(run), *CURRICULUM)
    assert done.returncode == 0, done.stderr
    assert "curriculum stage 2 of 2: N = 3 from 1,600 env steps" in done.stderr
    return run


def test_a_curriculum_run_trains_each_stage_at_its_n(whole):
    got = rows(whole)
    assert [r["train/n_agents"] for r in got] == [2.0] * 2 + [3.0] * 14
    assert [r["train/stage"] for r in got][:3] == [1.0, 1.0, 2.0]
    # The earlier stage holds lr and entropy at their starting values; the run's own N anneals
    # them over its 14 iterations (not over the whole budget's 16).
    algo = resolve({}, CURRICULUM).algo
    lr, entropy = algo.lr, algo.entropy_coef
    assert [r["train/lr"] for r in got] == pytest.approx(
        [lr, lr] + [lr * (1 - i / 14) for i in range(14)]
    )
    assert [r["train/entropy_coef"] for r in got] == pytest.approx(
        [entropy, entropy] + [entropy * (1 - i / 14) for i in range(14)]
    )
    final = json.loads((whole / "eval" / "final_greedy.json").read_text())
    assert final["episodes"] == 20
    payload = load_checkpoint(whole / "checkpoints" / "ckpt_00000016.pt")
    assert payload["curriculum"] == {"stage": 1, "start_steps": 1600}
    # The policy runs at any N: evaluated at 5 agents, zero-shot.
    moved = spreadlab("eval", str(whole), "--episodes", "10", "--json", "env.n_agents=5")
    assert moved.returncode == 0, moved.stderr
    assert 0.0 <= json.loads(moved.stdout)["coverage"] <= 1.0


@pytest.mark.parametrize("kill_after_rows", [1, 4])
def test_a_curriculum_run_resumes_exactly_in_its_stage(whole, tmp_path, kill_after_rows):
    run = tmp_path / "run"
    killed_and_resumed(run, CURRICULUM, kill_after_rows)
    assert rows(run) == rows(whole)


def test_an_n_free_mlp_moves_between_n_and_others_are_refused(tmp_path):
    # A k-nearest view fixes the observation size; without agent ids or a global-state critic
    # the MLP's weights fit every N.
    mlp = [
        *TINY,
        "algo.agent_ids=false",
        "algo.centralized_critic=false",
        "env.num_landmark_neighbors=2",
        "env.num_agent_neighbors=1",
        "train.curriculum=2:1600",
    ]
    run = tmp_path / "run"
    done = spreadlab("train", "--run-dir", str(run), *mlp)
    assert done.returncode == 0, done.stderr
    assert [r["train/n_agents"] for r in rows(run)] == [2.0] * 2 + [3.0] * 14
    with pytest.raises(ConfigError, match="needs weights that fit every N"):
        resolve({}, [*mlp[:-3], "train.curriculum=2:1600"])  # the full view: size follows N
    # A stage whose N leaves slots of the view empty (zeros, variance 0) is refused for an MLP;
    # auto starts at the least N that fills the view.
    with pytest.raises(ConfigError, match=r"stage N = 2 leaves slots of the 2/2-nearest view"):
        resolve({}, [*mlp[:-2], "env.num_agent_neighbors=2", "train.curriculum=2:1600"])
    many = resolve({}, ["preset=many", "env.n_agents=24"])
    assert [s.n_agents for s in Stages(many).stages] == [6, 12, 24]
    with pytest.raises(ConfigError, match="needs weights that fit every N"):
        resolve({}, [*mlp[:-4], *mlp[-3:]])  # a critic on the global state


def test_a_budget_that_ends_in_an_earlier_stage_is_scored_at_the_runs_n(tmp_path):
    run = tmp_path / "run"
    args = [*TINY, *ATTENTION, "train.env_steps=1600", "train.curriculum=2@0.99"]
    done = spreadlab("train", "--run-dir", str(run), *args)
    assert done.returncode == 0, done.stderr
    assert "the final evaluation at N = 3 is zero-shot" in done.stderr
    recorded = json.loads((run / "eval" / "final_greedy.json").read_text())
    assert recorded["episodes"] == 20

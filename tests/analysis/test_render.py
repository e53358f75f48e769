"""Rendering: one frame per step of each episode, success marked where it holds."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from spreadlab.analysis.render import render, success_steps
from spreadlab.cli import main

from .conftest import T, episodes


def test_success_is_marked_from_the_step_it_holds():
    ok = success_steps(episodes())
    # Episode 0 walks onto the landmarks, arriving at the last step; the others end far away.
    assert ok[0].tolist() == [False] * (T - 1) + [True]
    assert not ok[1:].any()


def test_gif_has_a_frame_per_step_and_the_agents_move(tmp_path):
    out = render(episodes(), tmp_path / "ep.gif", count=2)
    with Image.open(out) as gif:
        assert gif.n_frames == 2 * T
        gif.seek(0)
        first = np.asarray(gif.convert("RGB"), dtype=int)
        gif.seek(T - 1)
        last = np.asarray(gif.convert("RGB"), dtype=int)
    assert np.abs(first - last).sum() > 0
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        render(episodes(), tmp_path / "ep.avi")


def test_render_command_from_saved_episodes_and_from_a_checkpoint(run_dirs, tmp_path, capsys):
    assert main(["render", str(run_dirs[0]), "--episodes", "2"]) == 0
    saved = run_dirs[0] / "figures" / "episodes.gif"
    with Image.open(saved) as gif:
        assert gif.n_frames == 2 * T

    run = tmp_path / "trained"
    tiny = ["algo.num_envs=8", "train.env_steps=400", "train.final_eval_episodes=4",
            "train.eval_every=0", "env.compile=false", "log.progress=off"]  # fmt: skip
    assert main(["train", "--run-dir", str(run), *tiny]) == 0
    out = tmp_path / "rollout.gif"
    assert main(["render", str(run), "--rollout", "--episodes", "2", "-o", str(out)]) == 0
    with Image.open(out) as gif:
        assert gif.n_frames == 2 * 25  # two fresh 25-step episodes from the checkpoint
    capsys.readouterr()
    assert main(["render", str(run), "-o", str(tmp_path / "x.webm")]) == 2
    assert "--output must end in .gif or .mp4" in capsys.readouterr().err

"""A small synthetic run directory whose every plotted number is known in advance."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from spreadlab.eval.metrics import Episodes
from spreadlab.rundir import save_episodes

N, T, E = 3, 5, 4


def episodes() -> Episodes:
    """4 episodes of 5 steps: episode 0 ends with every agent on its landmark (a success);
    the others end with all three agents far away (failures of class ``far``)."""
    landmarks = np.tile(np.array([[0.5, 0.5], [-0.5, 0.5], [0.0, -0.5]]), (E, 1, 1))
    pos = np.zeros((E, T, N, 2))
    for t in range(T):
        pos[:, t] = landmarks * (t + 1) / T  # walk from near the origin to the landmarks
    pos[1:, -1] = 1.4  # episodes 1-3 end far from everything
    actions = np.zeros((E, T, N), dtype=np.int64)
    actions[:, :, 0] = 1  # agent 0 always -x
    actions[:, :2, 1] = 4  # agent 1: +y twice, then no-op
    rewards = -np.ones((E, T, N))
    return Episodes(pos, landmarks, rewards, actions)


def write_run(
    root: Path, seed: int, offset: float = 0.0, iterations: int = 30, success: float = 0.25
) -> Path:
    root.mkdir(parents=True)
    config = {"algo": {"name": "ippo"}, "preset": "fast", "seed": seed,
              "env": {"n_agents": N, "max_cycles": 25, "local_ratio": 0.5}}  # fmt: skip
    (root / "config.yaml").write_text(yaml.safe_dump(config))
    rows = []
    for i in range(1, iterations + 1):
        row = {"iteration": i, "train/env_steps": i * 1000,
               "train/agent_return": -20.0 + i + offset,
               "time/rollout_s": 0.5, "time/update_s": 1.5}  # fmt: skip
        for a in range(N):
            row[f"train/agent_return/{a}"] = -20.0 + i + a + offset
        if i % 10 == 0:
            row["eval/success"] = i / 100 + offset
            row["eval/coverage"] = i / 50
            row["eval/inter_agent_distance"] = 1.0 + offset
        rows.append(row)
    (root / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (root / "eval").mkdir()
    save_episodes(root / "eval" / "final_greedy.npz", episodes())
    far = 1.0 if success < 0.5 else 0.0  # seeds that fail often fail far; the others contend
    final = {"success": success, "episodes": 4.0, "failure/far": far,
             "failure/contention": 1.0 - far, "failure/indecision": 0.0}  # fmt: skip
    (root / "eval" / "final_greedy.json").write_text(json.dumps(final))
    (root / "status.json").write_text(json.dumps({"status": "finished"}))
    return root


@pytest.fixture
def run_dirs(tmp_path: Path) -> list[Path]:
    """Two seeds of one config: seed 1's curves are seed 0's plus 1.0; final success 0.25
    (3 of 4 episodes failed, all ``far``) and 0.75 (1 failed, ``contention``)."""
    return [
        write_run(tmp_path / "s0", 0),
        write_run(tmp_path / "s1", 1, offset=1.0, success=0.75),
    ]

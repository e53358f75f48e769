"""How often is an agent's own landmark under ``algo.credit=assignment`` outside what it sees?

``credit=assignment`` rewards each agent for its landmark in the one-to-one matching of agents to
landmarks of least total distance, over the whole env; a k-nearest view (``preset=many``: the 6
nearest landmarks) shows each agent only some of them. Where the matched landmark is not among
those, the agent's reward follows something it cannot see. This plays the scripted oracle (full
view: agents that do spread out) and random actions in worlds grown with N, and reports the
share of agent-steps whose matched landmark is outside the agent's K nearest, at the first,
middle and last step and over the episode, with the mean rank of the matched landmark among the
agent's landmarks by distance (0: its nearest).

Usage: python benchmarks/matched_in_view.py [--agents 6,12,24,48,96] [--envs 200] [--k 6]
                                            [--out runs/bench/matched_in_view.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from spreadlab.algos.references import RandomConfig, ReferenceTrainer, ScriptedConfig
from spreadlab.analysis.tables import TEXT, table
from spreadlab.common.provenance import provenance
from spreadlab.envs.spread import SpreadConfig, SpreadEnv


def matched_ranks(agent_pos: np.ndarray, landmark_pos: np.ndarray) -> np.ndarray:
    """``[E, N, 2]`` agents, ``[E, L, 2]`` landmarks -> ``[E, N]``: the rank of each agent's
    matched landmark among its landmarks by distance (0 = its nearest)."""
    dist = np.linalg.norm(agent_pos[:, :, None] - landmark_pos[:, None], axis=-1)  # [E, N, L]
    ranks = np.zeros(dist.shape[:2], dtype=np.int64)
    for e, cost in enumerate(dist):
        rows, cols = linear_sum_assignment(cost)
        ranks[e, rows] = (cost[rows] < cost[rows, cols][:, None]).sum(axis=1)
    return ranks


def measure(n: int, policy: str, envs: int, k: int, seed: int) -> dict:
    cfg = SpreadConfig(n_agents=n, scale_world=True)
    env = SpreadEnv(cfg, num_envs=envs, seed=seed)
    conf = ScriptedConfig() if policy == "scripted" else RandomConfig()
    act = ReferenceTrainer(SpreadEnv(cfg, 1), conf, seed=0).policy(greedy=True)
    obs = env.observations()
    outside, mean_rank = [], []
    for _ in range(cfg.max_cycles):
        state = env.state
        ranks = matched_ranks(state.agent_pos.double().numpy(), state.landmark_pos.double().numpy())
        outside.append(float((ranks >= k).mean()))
        mean_rank.append(float(ranks.mean()))
        actions, _ = act(obs)
        obs, *_ = env.step(actions)
    middle = len(outside) // 2
    return {"n_agents": n, "policy": policy, "k": k, "envs": envs,
            "outside_first": outside[0], "outside_middle": outside[middle],
            "outside_last": outside[-1], "outside_mean": float(np.mean(outside)),
            "mean_rank": float(np.mean(mean_rank))}  # fmt: skip


def result_tables(data: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs' ``matched-in-view`` table: per N and policy, the share of agent-steps whose
    matched landmark is outside the agent's k nearest (first, middle and last step, and the
    episode mean) and the mean rank of the matched landmark."""
    columns = [("N (scale_world)", "n_agents", "{:d}"), ("played by", "played_by", TEXT),
               ("outside the k nearest: first step", "outside_first", "{:.3f}"),
               ("middle", "outside_middle", "{:.3f}"), ("last", "outside_last", "{:.3f}"),
               ("episode mean", "outside_mean", "{:.3f}"),
               ("mean rank of the matched landmark", "mean_rank", "{:.2f}")]  # fmt: skip
    rows = [{**r, "played_by": f"{r['policy']} (k = {r['k']})"} for r in data["matched"]]
    return {"matched-in-view": table(columns, rows)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ints = lambda text: [int(x) for x in text.split(",")]  # noqa: E731
    parser.add_argument("--agents", type=ints, default=[6, 12, 24, 48, 96])
    parser.add_argument("--envs", type=int, default=200)
    parser.add_argument("--k", type=int, default=6, help="landmarks an agent sees (6)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("runs/bench/matched_in_view.json"))
    args = parser.parse_args()
    torch.set_grad_enabled(False)
    rows = []
    for n in args.agents:
        for policy in ("scripted", "random"):
            start = time.perf_counter()
            rows.append(measure(n, policy, args.envs, args.k, args.seed))
            r = rows[-1]
            print(f"N={n:<3} {policy:<8} outside the {args.k} nearest: first step "
                  f"{r['outside_first']:.3f}, middle {r['outside_middle']:.3f}, last "
                  f"{r['outside_last']:.3f}, mean {r['outside_mean']:.3f}; mean rank "
                  f"{r['mean_rank']:.2f} ({time.perf_counter() - start:.0f} s)",
                  file=sys.stderr, flush=True)  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    data = {**provenance(), "matched": rows}
    data["tables"] = result_tables(data)
    args.out.write_text(json.dumps(data, indent=2) + "\n")
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Environment throughput: random-action joint steps per second, ours beside the peers, one run.

A joint step is one step of one environment in which every agent acts once, so E batched envs
stepped once count E joint steps. Every figure is measured in the same process, one after the
other, and each ratio is taken against mpe2 measured in that same run. Episodes auto-reset in
every system measured (mpe2 and VMAS by an explicit reset when their episode ends), so reset
cost is included everywhere. Actions come from a small pool drawn before timing starts, so the
figures measure the env, not the random-number generator.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from spreadlab.analysis.tables import TEXT, table
from spreadlab.envs.pettingzoo import PettingZooSpreadEnv
from spreadlab.envs.spread import SpreadConfig, SpreadEnv, resolve_device

log = logging.getLogger(__name__)

ACTION_POOL = 8  # distinct action batches cycled through while timing


@dataclass(frozen=True)
class Measurement:
    """One row of the throughput table."""

    system: str
    n_agents: int
    num_envs: int
    steps_per_s: float
    warmup_s: float
    ratio_to_mpe2: float | None = None


def time_steps(step: Callable[[int], object], num_envs: int, seconds: float) -> float:
    """Joint steps per second of ``step(i)`` (one call = ``num_envs`` joint steps).

    Calls ``step`` until ``seconds`` have passed (at least 3 calls) and divides.
    """
    calls = 0
    start = time.perf_counter()
    elapsed = 0.0
    while calls < 3 or elapsed < seconds:
        step(calls)
        calls += 1
        elapsed = time.perf_counter() - start
    return calls * num_envs / elapsed


def bench_mpe2(n_agents: int, seconds: float, seed: int = 0) -> Measurement:
    """mpe2 ``simple_spread_v3.parallel_env``, as a user would run it (one env)."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    from mpe2 import simple_spread_v3

    env = simple_spread_v3.parallel_env(N=n_agents)
    env.reset(seed=seed)
    agents = list(env.possible_agents)
    rng = np.random.default_rng(seed)
    pool = rng.integers(0, 5, (64, n_agents))

    def step(i: int) -> None:
        act = pool[i % len(pool)]
        env.step({a: act[k] for k, a in enumerate(agents)})
        if not env.agents:
            env.reset()

    t0 = time.perf_counter()
    step(0)
    warm = time.perf_counter() - t0
    return Measurement("mpe2 parallel_env", n_agents, 1, time_steps(step, 1, seconds), warm)


def bench_reference_backend(
    n_agents: int, num_envs: int, seconds: float, seed: int = 0
) -> Measurement:
    """Our pettingzoo backend (mpe2 + SuperSuit behind the batched API)."""
    env = PettingZooSpreadEnv(SpreadConfig(n_agents=n_agents), num_envs=num_envs, seed=seed)
    pool = _action_pool(num_envs, n_agents, 5, torch.device("cpu"), seed)
    try:
        t0 = time.perf_counter()
        env.step(pool[0])
        warm = time.perf_counter() - t0
        rate = time_steps(lambda i: env.step(pool[i % ACTION_POOL]), num_envs, seconds)
    finally:
        env.close()
    return Measurement("spreadlab pettingzoo backend", n_agents, num_envs, rate, warm)


def bench_spread_env(
    n_agents: int,
    num_envs: int,
    seconds: float,
    compile: bool,
    device: torch.device,
    seed: int = 0,
    config: SpreadConfig | None = None,
) -> Measurement:
    """``SpreadEnv``, float32, with action checks on (as a user gets it by default); the task
    is simple_spread with ``n_agents``, or ``config`` (its own N) where given."""
    t0 = time.perf_counter()
    config = config if config is not None else SpreadConfig(n_agents=n_agents)
    n_agents = config.n_agents  # the actions follow the env's own N
    env = SpreadEnv(
        config,
        num_envs=num_envs,
        device=device,
        seed=seed,
        compile=compile,
    )
    pool = _action_pool(num_envs, n_agents, 5, device, seed)
    for i in range(3):  # compile (if asked) and warm the allocator
        env.step(pool[i])
    _sync(device)
    warm = time.perf_counter() - t0
    compiled = env.compiled

    def step(i: int) -> None:
        env.step(pool[i % ACTION_POOL])
        if i % 16 == 15:
            _sync(device)

    rate = time_steps(step, num_envs, seconds)
    _sync(device)
    if compile and not compiled:
        name = "spreadlab SpreadEnv (compile failed: eager)"
    else:
        name = "spreadlab SpreadEnv, compiled" if compiled else "spreadlab SpreadEnv, eager"
    return Measurement(name, n_agents, num_envs, rate, warm)


def bench_vmas(
    n_agents: int, num_envs: int, seconds: float, device: torch.device, seed: int = 0
) -> Measurement:
    """VMAS ``simple_spread`` (a different env: 9 actions, other physics: docs/performance.md)."""
    import vmas

    t0 = time.perf_counter()
    env = vmas.make_env(
        "simple_spread",
        num_envs=num_envs,
        device=device,
        continuous_actions=False,
        max_steps=25,
        seed=seed,
        n_agents=n_agents,
    )
    env.reset()
    pool = _action_pool(num_envs, n_agents, 9, device, seed)

    def step(i: int) -> None:
        actions = pool[i % ACTION_POOL]
        _, _, done, _ = env.step([actions[:, k] for k in range(n_agents)])
        if bool(done.any()):
            env.reset()

    step(0)
    warm = time.perf_counter() - t0
    return Measurement(
        "VMAS simple_spread", n_agents, num_envs, time_steps(step, num_envs, seconds), warm
    )


def run_env_throughput(
    agent_counts: Sequence[int] = (3, 10),
    env_counts: Sequence[int] = (1, 1024, 4096, 16384, 65536),
    seconds: float = 2.0,
    compile_modes: Sequence[bool] = (False, True),
    device: str = "cpu",
    reference_envs: int = 8,
    with_vmas: bool | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[Measurement]:
    """Measure every system at every size; VMAS only when installed (``with_vmas=None``)."""
    dev = resolve_device(device)
    if with_vmas is None:
        with_vmas = importlib.util.find_spec("vmas") is not None
    say = progress or (lambda _msg: None)
    rows: list[Measurement] = []
    for n in agent_counts:
        say(f"N={n}: mpe2 parallel_env")
        base = bench_mpe2(n, seconds)
        rows.append(base)
        say(f"N={n}: pettingzoo backend, E={reference_envs}")
        rows.append(bench_reference_backend(n, reference_envs, seconds))
        for e in env_counts:
            for mode in compile_modes:
                say(f"N={n}: SpreadEnv E={e} {'compiled' if mode else 'eager'}")
                rows.append(bench_spread_env(n, e, seconds, mode, dev))
            if with_vmas and e > 1:
                say(f"N={n}: VMAS E={e}")
                rows.append(bench_vmas(n, e, seconds, dev))
        rows = [
            Measurement(**{**asdict(r), "ratio_to_mpe2": r.steps_per_s / base.steps_per_s})
            if r.n_agents == n
            else r
            for r in rows
        ]
    return rows


def check_targets(rows: Sequence[Measurement]) -> list[str]:
    """The issue's targets, each as a line saying met or missed (with the figures)."""

    def best(n: int, e: int, prefix: str) -> Measurement | None:
        found = [
            r for r in rows if r.n_agents == n and r.num_envs == e and r.system.startswith(prefix)
        ]
        return max(found, key=lambda r: r.steps_per_s) if found else None

    out = []
    ours3 = best(3, 16384, "spreadlab SpreadEnv")
    mpe3 = best(3, 1, "mpe2")
    if ours3 and mpe3:
        ratio = ours3.steps_per_s / mpe3.steps_per_s
        out.append(_verdict(ratio >= 1000, f"N=3, E=16,384: {ratio:,.0f}x mpe2 (target 1,000x)"))
    vmas3 = best(3, 16384, "VMAS")
    if ours3 and vmas3:
        ratio = ours3.steps_per_s / vmas3.steps_per_s
        out.append(_verdict(ratio >= 3, f"N=3, E=16,384: {ratio:.1f}x VMAS (target 3x)"))
    ours10 = best(10, 4096, "spreadlab SpreadEnv")
    if ours10:
        rate = ours10.steps_per_s
        out.append(_verdict(rate >= 500_000, f"N=10, E=4,096: {rate:,.0f} steps/s (target 500k)"))
    return out


def result_tables(data: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs table of a ``spreadlab bench env`` results file (``spreadlab.analysis.tables``),
    ``env-throughput``: joint steps/s of each system, N and batch size E, with its ratio to mpe2
    measured in the same run (blank where there is none); the targets, met or missed, under it."""
    columns = [
        ("system", "system", TEXT),
        ("N", "n_agents", "{:d}"),
        ("E", "num_envs", "{:,d}"),
        ("joint steps/s", "steps_per_s", "{:,.0f}"),
        ("x mpe2", "ratio_to_mpe2", "{:,.1f}"),
        ("warm-up s", "warmup_s", "{:.1f}"),
    ]
    rows = [{**r, "ratio_to_mpe2": "" if r["ratio_to_mpe2"] is None else r["ratio_to_mpe2"]}
            for r in data["rows"]]  # fmt: skip
    return {"env-throughput": table(columns, rows, [f"- {t}" for t in data.get("targets") or []])}


def _verdict(ok: bool, text: str) -> str:
    return f"{'met   ' if ok else 'MISSED'} {text}"


def _action_pool(
    num_envs: int, n_agents: int, n_actions: int, device: torch.device, seed: int
) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, n_actions, (ACTION_POOL, num_envs, n_agents), generator=g).to(device)


def _sync(device: torch.device) -> None:
    """Wait for queued device work, so that timings cover it."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    elif device.type == "mps":
        torch.mps.synchronize()

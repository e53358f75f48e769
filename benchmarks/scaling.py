"""Scaling, in one run: what more agents cost, and what the policies do with them.

    python benchmarks/scaling.py [--out runs/scaling] [--agents 3,10,30,100] [--envs 256,1024,4096]
        [--train-agents 3,6,12] [--budget 1000000] [--neighbors 3] [--seconds 1.0]
        [--skip-env] [--skip-nets] [--net-agents 3,6,12,24,48,96] [--skip-train] [--skip-workers]
        [--cases n3,n3-imitate,n3-taught,n6,n6-imitate,n6-taught,n12,n12-imitate,
                 n12-imitate-long,n12-imitate-512,n12-taught,n24-imitate,m3,m3-imitate,m3-taught-64,
                 m3-taught,m6-imitate,m6-taught,n24,n100]
        [--steps-scale 1.0] [--zero-shot n24] [--zero-shot-agents 3,6,12,24,48,96]
    python benchmarks/scaling.py --out runs/scaling --table   # its tables, Markdown
    spreadlab report runs/scaling        # the figures below, and the transfer figure

Measures here, one part after the other (so no part slows another):

1. env cost: random-action joint steps/s of SpreadEnv (compiled, and eager at the middle E) at
   every N x E, plus the k-nearest view (``--neighbors``) and all scenarios on at once at that
   E, and the growth exponent of the time per joint step in N (a least-squares slope over
   N >= 10 on log-log axes; the pairwise contact force alone would make it 2);
2. training: IPPO and MAPPO (fast preset, ``algo.agent_ids=false`` so one shared network runs at
   any N) with the k nearest landmarks and agents in view, one run per N (seed 0, ``--budget``
   env steps each, trained one at a time): env steps/s of training and the final greedy success
   and coverage on 1,000 episodes. The runs are an ordinary sweep in ``OUT`` (resumable: a rerun
   keeps finished runs);
3. zero-shot transfer: each of those policies evaluated greedily at every other trained N
   (``eval/greedy_1000_env.n_agents=K.json`` in its run, the report's transfer figure);
4. network cost: seconds per PPO minibatch step (forward and backward of actor and critic) on
   1,600 env samples for the MLP and the attention networks, full view and 6/5-nearest view, at
   ``--net-agents``, and the activation bytes autograd keeps for the backward pass;
5. a sweep's wall-clock on 1 and on 2 workers: the same 4 short IPPO runs, from scratch each time;
6. with ``--cases``, the learning targets (``CASES``): each a ``spreadlab train`` command line
   (the fast preset at N = 3, and beside it DAgger alone and imitation then PPO
   (``preset=taught``); ``preset=many`` at N = 6 in mpe2's world and at N = 12, 24 and 100
   in worlds grown with N), trained alone in a child process (resumed if a previous benchmark
   was stopped), with its wall-clock against the target's limit, env steps/s of training, peak
   resident memory, and greedy success and coverage on 1,000 episodes beside the scripted
   oracle's and random's in the same world (and the oracle's from the policy's own view, where
   that is k-nearest); then the ``--zero-shot`` case's policy (a curriculum over N) at every N
   of ``--zero-shot-agents`` in grown worlds, beside the same references. ``--steps-scale
   0.01`` checks the whole part in minutes.

``OUT/scaling.json`` holds every figure; ``spreadlab report OUT`` draws them with the runs.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from spreadlab.analysis.plots import METHODS, learning_method, learning_world
from spreadlab.analysis.runs import load_runs
from spreadlab.analysis.tables import TEXT, cell, markdown, short, source_line, table
from spreadlab.bench import bench_spread_env
from spreadlab.common.provenance import git_commit, provenance
from spreadlab.envs.spread import SpreadConfig
from spreadlab.sweep import SweepSpec, run_sweep
from spreadlab.training import eval_path, evaluate_run

ALGOS = ("ippo", "mappo")
EVAL_EPISODES = 1000
WORKER_RUNS, WORKER_BUDGET = 4, 150_000


def say(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


def env_cost(agents: list[int], envs: list[int], seconds: float, k: int) -> list[dict]:
    cpu = torch.device("cpu")
    middle = envs[len(envs) // 2]
    rows = []

    def measure(label: str, n: int, e: int, compile: bool, cfg: SpreadConfig) -> None:
        m = bench_spread_env(n, e, seconds, compile=compile, device=cpu, config=cfg)
        rate = m.steps_per_s
        compiled = "compiled" in m.system
        rows.append({"variant": label, "n_agents": n, "num_envs": e, "steps_per_s": rate,
                     "us_per_step": 1e6 / rate, "compiled": compiled})  # fmt: skip
        say(f"env {label:<22} N={n:<4} E={e:<6} {m.steps_per_s:>12,.0f} joint steps/s")

    for n in agents:
        for e in envs:
            measure("full view", n, e, True, SpreadConfig(n_agents=n))
        measure("full view, eager", n, middle, False, SpreadConfig(n_agents=n))
        po = SpreadConfig(n_agents=n, num_landmark_neighbors=k, num_agent_neighbors=k)
        measure(f"{k} nearest", n, middle, True, po)
        every = SpreadConfig(n_agents=n, landmark_speed=0.5, delivery_hold=5, obs_noise=0.05,
                             action_delay=2, accel_spread=0.3, max_speed=1.5)  # fmt: skip
        measure("all scenarios", n, middle, True, every)
    return rows


def growth(rows: list[dict], variant: str, num_envs: int) -> float | None:
    """Slope of log(time per joint step) against log(N), over N >= 10."""
    points = [
        (r["n_agents"], r["us_per_step"])
        for r in rows
        if r["variant"] == variant and r["num_envs"] == num_envs and r["n_agents"] >= 10
    ]
    if len(points) < 2:
        return None
    n, t = np.log([p[0] for p in points]), np.log([p[1] for p in points])
    return float(np.polyfit(n, t, 1)[0])


def training(out: Path, agents: list[int], budget: int, k: int) -> list[dict]:
    scenarios = {
        f"n{n}": {"env.n_agents": n, "env.num_landmark_neighbors": k, "env.num_agent_neighbors": k}
        for n in agents
    }
    settings = {"algo.agent_ids": False, "train.final_eval_episodes": EVAL_EPISODES,
                "train.eval_every": 10**6}  # fmt: skip
    spec = SweepSpec(ALGOS, (0,), budget, scenarios, {}, settings)
    failures = run_sweep(spec, out, 1, say)
    if failures:
        raise SystemExit("training runs failed:\n" + "\n".join(failures))
    rows = []
    for algo in ALGOS:
        for n in agents:
            run_dir = out / algo / f"n{n}" / "s0"
            (run,) = load_runs([run_dir])
            final = run.final_eval
            rows.append({"algo": algo, "n_agents": n, "run_dir": str(run_dir.relative_to(out)),
                         "env_steps": run.env_steps, "train_s": run.wall_clock_s,
                         "steps_per_s": run.env_steps / run.wall_clock_s,
                         "success": final["success"], "coverage": final["coverage"]})  # fmt: skip
            say(f"{algo} N={n}: {rows[-1]['steps_per_s']:,.0f} env steps/s, success "
                f"{final['success']:.3f}, coverage {final['coverage']:.3f}")  # fmt: skip
            transfer: dict[str, dict[str, float]] = {}  # zero-shot: the same policy, other N
            rows[-1]["at"] = transfer
            for other in agents:
                if other == n:
                    continue
                at = [f"env.n_agents={other}"]
                file = eval_path(run_dir, EVAL_EPISODES, True, at)
                if file.is_file():
                    summary = json.loads(file.read_text())
                else:
                    summary = evaluate_run(run_dir, EVAL_EPISODES, True, at)
                    say(f"  at N={other}: success {summary['success']:.3f}, coverage "
                        f"{summary['coverage']:.3f}")  # fmt: skip
                transfer[str(other)] = {m: summary[m] for m in ("success", "coverage")}
    return rows


def forward(agent: Any, obs: torch.Tensor) -> torch.Tensor:
    """What a PPO minibatch step differentiates: the actor's and the critic's outputs."""
    return agent.logits(obs).sum() + agent.critic_output(obs).sum()


def kept_for_backward(agent: Any, obs: torch.Tensor) -> int:
    """Bytes of the tensors autograd saves for one ``forward`` (then runs its backward)."""
    sizes: list[int] = []

    def pack(t: torch.Tensor) -> torch.Tensor:
        sizes.append(t.numel() * t.element_size())
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        loss = forward(agent, obs)
    loss.backward()
    return sum(sizes)


def network_cost(agents: list[int], view: tuple[int, int], repeats: int = 5) -> list[dict]:
    """Seconds per PPO minibatch step (forward and backward of actor and critic, optimizer
    aside) on 1,600 env samples, for the MLP and the attention networks, under the full view
    and under the (landmarks, agents) nearest ``view``; and the bytes autograd keeps for the
    backward pass (the saved activations: what memory per sample grows with)."""
    from spreadlab.algos.ippo import IPPOAgent, IPPOConfig

    rows = []
    for n in agents:
        for label, k in (("full view", None), (f"{view[0]}/{view[1]} nearest", view)):
            if k is None and n > 24:
                continue  # N^2 per sample: 350 MB of observations alone at N = 96
            env_cfg = SpreadConfig(n_agents=n, num_landmark_neighbors=k and k[0],
                                   num_agent_neighbors=k and k[1])  # fmt: skip
            obs = torch.randn(1600, n, env_cfg.obs_dim)
            for net in ("mlp", "attention"):
                cfg = IPPOConfig(net=net, agent_ids=net == "mlp")
                agent = IPPOAgent(env_cfg, cfg)
                saved = kept_for_backward(agent, obs)
                start = time.perf_counter()
                for _ in range(repeats):
                    forward(agent, obs).backward()
                seconds = (time.perf_counter() - start) / repeats
                rows.append({"n_agents": n, "view": label, "net": net, "step_s": seconds,
                             "saved_mb": saved / 2**20})  # fmt: skip
                say(f"{net:<9} N={n:<3} {label:<14} {seconds * 1e3:8.1f} ms per minibatch, "
                    f"{saved / 2**20:8.1f} MB kept for backward")  # fmt: skip
    return rows


TAUGHT_PPO = ("algo.critic_warmup=5", "algo.lr=3e-4", "algo.excuse_matched_contacts=true",
              "algo.coverage_bonus=0.5", "algo.final_coverage_bonus=5")  # fmt: skip
"""preset=taught's PPO settings, for the cases that imitate first on other presets."""
VIEW_12 = ("env.num_landmark_neighbors=12", "env.num_agent_neighbors=11")
MOVING = ("env.landmark_speed=0.5", "env.observe_landmark_velocity=true")


class Case(NamedTuple):
    """One learning target: a ``spreadlab train`` command line and its wall-clock limit."""

    name: str
    label: str
    args: tuple[str, ...]
    limit_min: float
    """The wall-clock the target allows, in minutes (reported beside the measured one)."""


CASES = {
    c.name: c
    for c in (
        # Budgets in env steps that fit each limit on 2 CPU cores (the wall-clock is reported
        # beside the limit, so a slower or faster machine shows as such).
        Case("n3", "N = 3, default world, PPO alone (preset=fast, 4M steps)",
             ("preset=fast", "env.n_agents=3", "train.env_steps=4000000"), 10),
        Case("n3-imitate", "N = 3, default world, algo=imitate (1M steps)",
             ("algo=imitate", "env.n_agents=3", "train.env_steps=1000000"), 10),
        Case("n3-taught", "N = 3, default world, preset=taught (imitation, then PPO; 4M steps)",
             ("preset=taught", "env.n_agents=3"), 10),
        Case("n6", "N = 6, default world, preset=many", ("preset=many", "env.n_agents=6"), 20),
        Case("n6-imitate", "N = 6, default world, algo=imitate, 6/5 view, 2 x 128 (2M steps)",
             ("algo=imitate", "env.n_agents=6", "env.num_landmark_neighbors=6",
              "env.num_agent_neighbors=5", "algo.agent_ids=false", "algo.hidden=128",
              "train.env_steps=2000000"), 20),
        Case("n6-taught", "N = 6, default world, preset=many, 2 x 128, imitation 2M then PPO 2M "
             "with taught's PPO settings",
             ("preset=many", "env.n_agents=6", "algo.hidden=128", "algo.imitation_steps=2000000",
              *TAUGHT_PPO), 20),
        Case("n12", "N = 12, scale_world, preset=many",
             ("preset=many", "env.n_agents=12", "env.scale_world=true"), 30),
        Case("n12-imitate", "N = 12, scale_world, algo=imitate, 12/11 view, 2 x 256, own "
             "position scaled (1.2M steps)",
             ("algo=imitate", "env.n_agents=12", "env.scale_world=true", *VIEW_12,
              "algo.agent_ids=false", "algo.hidden=256", "algo.own_position=scaled",
              "train.env_steps=1200000"), 20),
        Case("n12-imitate-long", "N = 12, scale_world, algo=imitate, 12/11 view, 2 x 256, own "
             "position scaled (2.2M steps)",
             ("algo=imitate", "env.n_agents=12", "env.scale_world=true", *VIEW_12,
              "algo.agent_ids=false", "algo.hidden=256", "algo.own_position=scaled",
              "train.env_steps=2200000"), 20),
        Case("n12-imitate-512", "N = 12, scale_world, algo=imitate, 12/11 view, 2 x 512, own "
             "position scaled (1.2M steps)",
             ("algo=imitate", "env.n_agents=12", "env.scale_world=true", *VIEW_12,
              "algo.agent_ids=false", "algo.hidden=512", "algo.own_position=scaled",
              "train.env_steps=1200000"), 20),
        Case("n12-taught", "N = 12, scale_world, preset=many, 12/11 view, 2 x 256, own position "
             "scaled, imitation 1.2M then PPO 1.5M (3 epochs) with taught's PPO settings",
             ("preset=many", "env.n_agents=12", "env.scale_world=true", *VIEW_12,
              "algo.hidden=256", "algo.own_position=scaled", "algo.imitation_steps=1200000",
              "algo.epochs=3", *TAUGHT_PPO, "train.env_steps=2700000"), 20),
        Case("n24-imitate", "N = 24, scale_world, DAgger through IPPO (imitation_steps = "
             "env_steps), 12/11 view, 2 x 256, own position scaled, curriculum N = 12 for 0.8M "
             "steps, then N = 24 for 1.1M",
             ("preset=many", "env.n_agents=24", "env.scale_world=true", *VIEW_12,
              "algo.hidden=256", "algo.own_position=scaled", "algo.imitation_steps=1900000",
              "train.env_steps=1900000", "train.curriculum=12:800000"), 30),
        Case("m3", "N = 3, landmark_speed 0.5, velocities observed, PPO alone (preset=fast, 4M "
             "steps)", ("preset=fast", "env.n_agents=3", *MOVING, "train.env_steps=4000000"), 10),
        Case("m3-taught-64", "N = 3, landmark_speed 0.5, velocities observed, preset=taught "
             "(2 x 64)", ("preset=taught", "env.n_agents=3", *MOVING), 10),
        Case("m3-imitate", "N = 3, landmark_speed 0.5, velocities observed, algo=imitate, "
             "2 x 256 (2M steps)",
             ("algo=imitate", "env.n_agents=3", *MOVING, "algo.hidden=256",
              "train.env_steps=2000000"), 10),
        Case("m3-taught", "N = 3, landmark_speed 0.5, velocities observed, preset=taught, "
             "2 x 256, imitation 2M then PPO 2M",
             ("preset=taught", "env.n_agents=3", *MOVING, "algo.hidden=256",
              "algo.imitation_steps=2000000"), 15),
        Case("m6-imitate", "N = 6, landmark_speed 0.5, velocities observed, algo=imitate, 6/5 "
             "view, 2 x 128 (2M steps)",
             ("algo=imitate", "env.n_agents=6", *MOVING, "env.num_landmark_neighbors=6",
              "env.num_agent_neighbors=5", "algo.agent_ids=false", "algo.hidden=128",
              "train.env_steps=2000000"), 20),
        Case("m6-taught", "N = 6, landmark_speed 0.5, velocities observed, preset=many, 2 x 128, "
             "imitation 2M then PPO 2M with taught's PPO settings",
             ("preset=many", "env.n_agents=6", *MOVING, "algo.hidden=128",
              "algo.imitation_steps=2000000", *TAUGHT_PPO), 20),
        Case("n24", "N = 24, scale_world, preset=many (2M steps)",
             ("preset=many", "env.n_agents=24", "env.scale_world=true",
              "train.env_steps=2000000"), 30),
        Case("n100", "N = 100, scale_world, preset=many, 32 envs (400k steps)",
             ("preset=many", "env.n_agents=100", "env.scale_world=true", "algo.num_envs=32",
              "train.env_steps=400000"), 30),
    )
}  # fmt: skip
WORLD_KEYS = ("env.n_agents", "env.scale_world", "env.world_size", "env.landmark_speed",
              "env.observe_landmark_velocity")  # fmt: skip
"""The keys of a case's world, which its references play in too."""
TAGGED_BY_VALUE = WORLD_KEYS[:3]
"""World keys whose values alone name a reference's run directory (the names earlier
benchmarks wrote); the others are named by key and value."""


def spreadlab(args: list[str]) -> tuple[int, float, float]:
    """Run ``spreadlab ARGS`` in a child process alone; its exit status, wall-clock seconds and
    peak resident memory in MB (``wait4``'s own figure for that child)."""
    start = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-m", "spreadlab.cli", *args])
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    return child.returncode, time.perf_counter() - start, usage.ru_maxrss / 1024


def final(run_dir: Path) -> dict:
    return json.loads((run_dir / "eval" / "final_greedy.json").read_text())


def references(
    out: Path, world: list[str], algos: tuple[str, ...] = ("scripted", "random")
) -> dict[str, dict]:
    """Scripted and random, 1,000 episodes each, in the world of ``world`` (with no view keys:
    the full view, the oracle at its best)."""
    found = {}
    for algo in algos:
        # World keys by value (the names earlier benchmarks wrote), view keys by name too.
        tag = "_".join(value if key in TAGGED_BY_VALUE else f"{key.rsplit('.', 1)[1]}{value}"
                       for key, value in (a.split("=", 1) for a in world))  # fmt: skip
        run_dir = out / "references" / f"{algo}-{tag}"
        if not (run_dir / "eval" / "final_greedy.json").is_file():
            shutil.rmtree(run_dir, ignore_errors=True)
            args = ["train", f"algo={algo}", *world, "log.progress=off", "--run-dir", str(run_dir),
                    f"train.final_eval_episodes={EVAL_EPISODES}"]  # fmt: skip
            if spreadlab(args)[0] != 0:
                raise SystemExit(f"the {algo} reference failed in {' '.join(world)}")
        found[algo] = final(run_dir)
    return found


def view_reference(out: Path, world: list[str], env_cfg: dict, refs: dict[str, dict]) -> str:
    """Add the scripted oracle seeing what a policy of ``env_cfg`` sees (what its view allows a
    good planner) to ``refs`` as ``scripted_view``; the view as ``"K/M"``, or ``"full"``."""
    keys = ("num_landmark_neighbors", "num_agent_neighbors")
    view = [env_cfg.get(k) for k in keys]
    if view == [None, None]:
        return "full"
    seen = [f"env.{k}={v}" for k, v in zip(keys, view, strict=True) if v is not None]
    refs["scripted_view"] = references(out, [*world, *seen], ("scripted",))["scripted"]
    return "/".join("all" if v is None else str(v) for v in view)


def stage_curve(run: Any) -> list[dict]:
    """The greedy coverage of a run's training evaluations, stage by stage (N changes between
    stages of a curriculum): at each stage's first and last evaluation, and its best."""
    stages: list[dict] = []
    default_n = int(run.config["env"]["n_agents"])
    for row in run.rows:
        if row.get("eval/coverage") is None:
            continue
        n, steps = int(row.get("train/n_agents", default_n)), int(row["train/env_steps"])
        if not stages or stages[-1]["n_agents"] != n:
            stages.append({"n_agents": n, "first_steps": steps, "coverage": []})
        stages[-1]["last_steps"] = steps
        stages[-1]["coverage"].append(float(row["eval/coverage"]))
    return [{"n_agents": st["n_agents"], "first_steps": st["first_steps"],
             "last_steps": st["last_steps"], "evaluations": len(st["coverage"]),
             "first": st["coverage"][0], "best": max(st["coverage"]),
             "last": st["coverage"][-1]} for st in stages]  # fmt: skip


def flat(refs: dict[str, dict]) -> dict[str, float]:
    """``{"scripted": {"success": ...}}`` -> ``{"scripted_success": ...}`` (and coverage)."""
    return {f"{algo}_{k}": refs[algo][k] for algo in refs for k in ("success", "coverage")}


def learning(out: Path, cases: list[Case], steps_scale: float) -> Iterator[dict]:
    """Train each case alone (resuming a stopped one), then score it beside the references;
    each row as soon as it is measured (so a benchmark stopped later keeps it)."""
    for case in cases:
        run_dir = out / "learning" / case.name
        args = list(case.args)
        if steps_scale != 1.0:
            from spreadlab.config import resolve

            budget = resolve({}, args).train.env_steps
            args.append(f"train.env_steps={max(1, int(budget * steps_scale))}")
        status = json.loads((run_dir / "status.json").read_text()) if run_dir.is_dir() else {}
        wall = rss = None
        if status.get("status") != "finished":
            command = (["train", "--resume", str(run_dir)] if status
                       else ["train", "--run-dir", str(run_dir), *args, "log.progress=lines",
                             f"train.final_eval_episodes={EVAL_EPISODES}"])  # fmt: skip
            say(f"training {case.label}: spreadlab {' '.join(command)}")
            code, wall, rss = spreadlab(command)
            if code != 0:
                raise SystemExit(f"{case.name}: spreadlab train exited {code}")
        (run,) = load_runs([run_dir])
        measured = final(run_dir)
        world = [a for a in args if a.split("=", 1)[0] in WORLD_KEYS]
        refs = references(out, world)
        view = view_reference(out, world, run.config["env"], refs)
        row = {
            "case": case.name, "label": case.label, "args": args,
            "n_agents": int(run.config["env"]["n_agents"]),
            "scale_world": bool(run.config["env"].get("scale_world", False)),
            "env_steps": run.env_steps, "train_s": run.wall_clock_s,
            "limit_s": case.limit_min * 60, "steps_per_s": run.env_steps / run.wall_clock_s,
            "peak_rss_mb": rss, "process_s": wall, "commit": git_commit() if wall else None,
            "success": measured["success"], "coverage": measured["coverage"],
            "view": view, "stages": stage_curve(run),
            "failures": {k.split("/", 1)[1]: v for k, v in measured.items()
                         if k.startswith("failure/")},
            **flat(refs),
        }  # fmt: skip
        say(f"{case.label}: success {row['success']:.3f} / coverage {row['coverage']:.3f} in "
            f"{row['train_s'] / 60:.1f} min ({row['steps_per_s']:,.0f} env steps/s); scripted "
            f"{row['scripted_success']:.3f} / {row['scripted_coverage']:.3f}")  # fmt: skip
        yield row


def zero_shot(out: Path, case: Case, agents: list[int]) -> list[dict]:
    """The policy of ``case`` (a curriculum run) at every N of ``agents``, in grown worlds."""
    run_dir = out / "learning" / case.name
    (run,) = load_runs([run_dir])
    rows = []
    for n in agents:
        world = [f"env.n_agents={n}", "env.scale_world=true"]
        summary = evaluate_run(run_dir, EVAL_EPISODES, True, world)
        refs = references(out, world)
        view = view_reference(out, world, run.config["env"], refs)
        rows.append({"policy": case.name, "n_agents": n, "success": summary["success"],
                     "coverage": summary["coverage"], "view": view, **flat(refs)})  # fmt: skip
        say(f"zero-shot {case.name} at N={n}: coverage {summary['coverage']:.3f} (scripted "
            f"{refs['scripted']['coverage']:.3f})")  # fmt: skip
    return rows


def workers(out: Path) -> list[dict]:
    spec = SweepSpec(("ippo",), tuple(range(WORKER_RUNS)), WORKER_BUDGET, {"default": {}}, {},
                     {"train.final_eval_episodes": 200, "train.eval_every": 10**6})  # fmt: skip
    rows = []
    for count in (1, 2):
        folder = out / "workers" / str(count)
        shutil.rmtree(folder, ignore_errors=True)  # timed from scratch every time
        start = time.perf_counter()
        failures = run_sweep(spec, folder, count, lambda _: None)
        wall = time.perf_counter() - start
        if failures:
            raise SystemExit("worker runs failed:\n" + "\n".join(failures))
        rows.append({"workers": count, "runs": WORKER_RUNS, "env_steps": WORKER_BUDGET,
                     "wall_s": wall})  # fmt: skip
        say(f"sweep of {WORKER_RUNS} runs x {WORKER_BUDGET:,} steps on {count} worker(s): "
            f"{wall:.1f} s")  # fmt: skip
    return rows


PAIR = "{success:.3f} / {coverage:.3f}"
"""A success / coverage cell, from ``{"success": ..., "coverage": ...}``."""
SEEN = PAIR + " ({view})"
"""The scripted oracle planning from a policy's view, with that view (``"6/5"``)."""
FIG = "{us:{spec}}"
"""A time per step in µs by its own spec (``fig``): whole µs from 100 up, else 3 digits."""


def pair(row: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """A row's ``PREFIXsuccess`` and ``PREFIXcoverage``, as a ``PAIR`` cell."""
    return {"success": row[f"{prefix}success"], "coverage": row[f"{prefix}coverage"]}


def seen(row: dict[str, Any]) -> dict[str, Any] | None:
    """The scripted oracle from the row's view, as a ``SEEN`` cell; None for a full view, or a
    row measured before that reference was."""
    if "scripted_view_success" not in row:
        return None
    return {**pair(row, "scripted_view_"), "view": row["view"]}


def scores(row: dict[str, Any]) -> dict[str, Any]:
    """The learned policy's cell beside the references': scripted, scripted with the same
    view, random."""
    return {"learned": pair(row), "scripted": pair(row, "scripted_"), "scripted_view": seen(row),
            "random": pair(row, "random_")}  # fmt: skip


SCORE_COLUMNS = (
    ("success / coverage", "learned", PAIR),
    ("scripted", "scripted", PAIR),
    ("scripted, same view", "scripted_view", SEEN),
    ("random", "random", PAIR),
)
"""The columns of ``scores``."""


def in_time(row: dict[str, Any]) -> bool:
    """Whether a learning case trained within its wall-clock limit (unknown: yes)."""
    return row.get("train_s", 0.0) <= row.get("limit_s", float("inf"))


def fig(us: float) -> dict[str, Any]:
    """A ``FIG`` cell: whole µs (thousands separated) from 100 up, else 3 significant digits."""
    return {"us": us, "spec": ",.0f" if us >= 100 else ".3g"}


def targets_table(learning: list[dict]) -> dict[str, Any]:
    """One row per learning case, with the commit it was trained at (a case trained by an
    earlier invocation keeps its own), its wall-clock against its limit, env steps/s, peak
    resident memory, and its scores beside the references'."""
    columns = [("case", "label", TEXT), ("trained at", "commit", TEXT),
               ("env steps", "env_steps", "{:,}"), ("training", "train_min", "{:.1f} min"),
               ("limit", "limit_min", "{:.0f} min"), ("env steps/s", "steps_per_s", "{:,.0f}"),
               ("peak RSS", "peak_rss_mb", "{:,.0f} MB"), *SCORE_COLUMNS]  # fmt: skip
    rows = [{"label": r["label"], "commit": short(r.get("commit")) or None,
             "env_steps": r["env_steps"], "train_min": r["train_s"] / 60,
             "limit_min": r["limit_s"] / 60, "steps_per_s": r["steps_per_s"],
             "peak_rss_mb": r.get("peak_rss_mb"), **scores(r)} for r in learning]  # fmt: skip
    return table(columns, rows)


def methods_table(learning: list[dict]) -> dict[str, Any]:
    """The learning cases side by side, one row per world and N (static targets first, by N):
    each method's score (where several cases were measured, the best of those that kept to
    their wall-clock limit), the scripted oracle with the full view and with the students'
    views (each view measured there), random."""
    groups: dict[tuple[str, int, bool], list[dict]] = {}
    for r in learning:
        key = (learning_world(r), r["n_agents"], bool(r.get("scale_world")))
        groups.setdefault(key, []).append(r)
    rows = []
    for world, n, grown in sorted(groups, key=lambda g: (g[0] != "static targets", g[1])):
        members = groups[(world, n, grown)]
        best: dict[str, dict] = {}  # the best case of each method here
        for r in sorted(members, key=in_time, reverse=True):  # cases within their limit first
            method = learning_method(r)
            if method not in best or (
                in_time(r) == in_time(best[method]) and r["success"] > best[method]["success"]
            ):
                best[method] = r
        views = dict.fromkeys(cell(v, SEEN) for r in members if (v := seen(r)) is not None)
        first = members[0]
        rows.append({"world": world + (", scale_world" if grown else ""), "n_agents": n,
                     **{method: pair(r) for method, r in best.items()},
                     "scripted": pair(first, "scripted_"),
                     "scripted_view": "; ".join(views) or None,
                     "random": pair(first, "random_")})  # fmt: skip
    columns = [("world", "world", TEXT), ("N", "n_agents", "{:d}"),
               *((method, method, PAIR) for method in METHODS),
               ("scripted, full view", "scripted", PAIR),
               ("scripted, same view", "scripted_view", SEEN),
               ("random", "random", PAIR)]  # fmt: skip
    return table(columns, rows)


def stages_table(learning: list[dict]) -> dict[str, Any]:
    """Each learning case's training evaluations, stage by stage (greedy coverage on the
    training checks' episodes): at the stage's first and last evaluation, and its best."""
    columns = [("case", "label", TEXT), ("N", "n_agents", "{:d}"),
               ("evaluated from - to (env steps)", "steps", "{first:,} - {last:,}"),
               ("coverage: first", "first", "{:.3f}"), ("best", "best", "{:.3f}"),
               ("last", "last", "{:.3f}")]  # fmt: skip
    rows = [{"label": r["label"], "n_agents": st["n_agents"],
             "steps": {"first": st["first_steps"], "last": st["last_steps"]},
             "first": st["first"], "best": st["best"], "last": st["last"]}
            for r in learning for st in r.get("stages", [])]  # fmt: skip
    return table(columns, rows)


FAILURES = ("far", "contention", "indecision")
"""The failure classes of docs/metrics.md, in the failure table's order."""


def failures_table(learning: list[dict]) -> dict[str, Any]:
    """How each learning case's failed final evaluation episodes failed (shares of the failed
    episodes in each class), for the cases that recorded them."""
    columns = [("case", "label", TEXT), ("success", "success", "{:.3f}"),
               *((name, name, "{:.2f}") for name in FAILURES)]  # fmt: skip
    rows = [{"label": r["label"], "success": r["success"],
             **{name: r["failures"].get(name, 0.0) for name in FAILURES}}
            for r in learning if r.get("failures")]  # fmt: skip
    return table(columns, rows)


def zero_shot_table(rows: list[dict]) -> dict[str, Any]:
    """One curriculum policy scored at every N of ``--zero-shot-agents`` (grown worlds)."""
    columns = [("N (scale_world)", "n_agents", "{:d}"), ("policy", "policy", TEXT), *SCORE_COLUMNS]
    return table(columns, [{"n_agents": r["n_agents"], "policy": r["policy"], **scores(r)}
                           for r in rows])  # fmt: skip


def networks_table(rows: list[dict]) -> dict[str, Any]:
    """ms per PPO minibatch and the activation MB autograd keeps, one row per N and a column
    per network and view."""
    label = {"mlp": "MLP", "attention": "attention"}
    pairs = list(dict.fromkeys((r["net"], r["view"]) for r in rows))
    columns = [("N", "n_agents", "{:d}"),
               *((f"{label.get(net, net)}, {view}", f"{net}, {view}", "{ms:,.0f} ms, {mb:,.0f} MB")
                 for net, view in pairs)]  # fmt: skip
    by_n: dict[int, dict[str, Any]] = {}
    for r in rows:
        cells = by_n.setdefault(r["n_agents"], {"n_agents": r["n_agents"]})
        cells[f"{r['net']}, {r['view']}"] = {"ms": r["step_s"] * 1000, "mb": r["saved_mb"]}
    return table(columns, [by_n[n] for n in sorted(by_n)])


def env_table(rows: list[dict], growth: dict[str, float]) -> dict[str, Any]:
    """µs per joint step by N: the compiled full view at each E, then every other variant (eager,
    k-nearest, all scenarios) at the middle E; the fitted growth over N >= 10 as a note."""
    full = sorted({r["num_envs"] for r in rows if r["variant"] == "full view"})
    others = list(dict.fromkeys(r["variant"] for r in rows if r["variant"] != "full view"))
    middle = full[len(full) // 2]
    columns = [("N", "n_agents", "{:d}"),
               *((f"E = {e:,}", f"full view, E={e}", FIG) for e in full),
               *((f"{v}, E = {middle:,}", f"{v}, E={middle}", FIG) for v in others)]  # fmt: skip
    keys = {key for _, key, _ in columns[1:]}
    by_n: dict[int, dict[str, Any]] = {}
    for r in rows:
        cells = by_n.setdefault(r["n_agents"], {"n_agents": r["n_agents"]})
        key = f"{r['variant']}, E={r['num_envs']}"
        if key in keys:
            cells[key] = fig(r["us_per_step"])
    fitted = "; ".join(f"{name} N^{slope:.2f}" for name, slope in growth.items())
    notes = [f"Time per joint step grows over N >= 10 as: {fitted}."] if growth else []
    return table(columns, [by_n[n] for n in sorted(by_n)], notes)


def training_table(rows: list[dict]) -> dict[str, Any]:
    """Env steps/s, success and coverage of each learner, one row per N."""
    what = (("env steps/s", "steps_per_s", "{:,.0f}"), ("success", "success", "{:.3f}"),
            ("coverage", "coverage", "{:.3f}"))  # fmt: skip
    algos = list(dict.fromkeys(r["algo"] for r in rows))
    columns = [("N", "n_agents", "{:d}"),
               *((f"{a.upper()} {title}", f"{a} {key}", fmt) for a in algos
                 for title, key, fmt in what)]  # fmt: skip
    by_n: dict[int, dict[str, Any]] = {}
    for r in rows:
        cells = by_n.setdefault(r["n_agents"], {"n_agents": r["n_agents"]})
        cells.update({f"{r['algo']} {key}": r[key] for _, key, _ in what})
    return table(columns, [by_n[n] for n in sorted(by_n)])


def transfer_table(rows: list[dict]) -> dict[str, Any]:
    """Each training run's greedy success / coverage at every N of the training table, its own
    N in bold (text columns, as the table always had)."""
    ns = sorted({r["n_agents"] for r in rows})
    columns = [("trained at", "run", TEXT), *((f"at N = {n}", str(n), TEXT) for n in ns)]
    out = []
    for r in rows:
        cells = {"run": f"{r['algo'].upper()} N = {r['n_agents']}"}
        for n in ns:
            if n == r["n_agents"]:
                cells[str(n)] = f"**{PAIR.format(**pair(r))}**"
            elif str(n) in r.get("at", {}):
                cells[str(n)] = PAIR.format(**pair(r["at"][str(n)]))
        out.append(cells)
    return table(columns, out)


def workers_table(rows: list[dict]) -> dict[str, Any]:
    """The same sweep's wall-clock on 1 and 2 workers, and its speed-up over the first row."""
    columns = [("workers", "workers", "{:d}"), ("runs", "runs", "{:d}"),
               ("env steps each", "env_steps", "{:,}"), ("wall-clock s", "wall_s", "{:.1f}"),
               ("speed-up", "speed_up", "{:.2f}x")]  # fmt: skip
    base = rows[0]["wall_s"]
    return table(columns, [{**r, "speed_up": base / r["wall_s"]} for r in rows])


def result_tables(data: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs' tables of a ``scaling.json``, for the parts it holds: from the learning cases
    ``scaling-targets``, ``scaling-methods``, and ``scaling-stages`` and ``scaling-failures``
    where cases recorded those; ``scaling-zero-shot``, ``scaling-networks``, ``scaling-env``,
    ``scaling-training`` with ``scaling-transfer``, and ``scaling-workers``."""
    out = {}
    learning = data.get("learning") or []
    if learning:
        out["scaling-targets"] = targets_table(learning)
        out["scaling-methods"] = methods_table(learning)
        if any(r.get("stages") for r in learning):
            out["scaling-stages"] = stages_table(learning)
        if any(r.get("failures") for r in learning):
            out["scaling-failures"] = failures_table(learning)
    if data.get("zero_shot"):
        out["scaling-zero-shot"] = zero_shot_table(data["zero_shot"])
    if data.get("networks"):
        out["scaling-networks"] = networks_table(data["networks"])
    if data.get("env"):
        out["scaling-env"] = env_table(data["env"], data.get("env_growth") or {})
    if data.get("training"):
        out["scaling-training"] = training_table(data["training"])
        out["scaling-transfer"] = transfer_table(data["training"])
    if data.get("workers"):
        out["scaling-workers"] = workers_table(data["workers"])
    return out


def print_tables(path: Path) -> int:
    """Each table of a ``scaling.json`` as Markdown, under its name (what ``python
    scripts/tables.py`` writes into docs/scaling.md); a file saved before the benchmark wrote
    its tables has them drawn from its figures."""
    if not path.is_file():
        raise SystemExit(f"{path}: no such file (run the benchmark with --cases first)")
    data = json.loads(path.read_text())
    print(source_line(data, str(path)))
    for name, spec in (data.get("tables") or result_tables(data)).items():
        print(f"\n{name}:\n\n" + "\n".join(markdown(spec)))
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ints = lambda text: [int(x) for x in text.split(",")]  # noqa: E731
    parser.add_argument("--out", default="runs/scaling")
    parser.add_argument("--agents", type=ints, default=[3, 10, 30, 100])
    parser.add_argument("--envs", type=ints, default=[256, 1024, 4096])
    parser.add_argument("--train-agents", type=ints, default=[3, 6, 12])
    parser.add_argument("--budget", type=int, default=1_000_000)
    parser.add_argument("--neighbors", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--skip-env", action="store_true")
    parser.add_argument("--skip-nets", action="store_true")
    parser.add_argument("--net-agents", type=ints, default=[3, 6, 12, 24, 48, 96])
    parser.add_argument("--skip-train", action="store_true")
    parser.add_argument("--skip-workers", action="store_true")
    parser.add_argument(
        "--cases",
        type=lambda t: t.split(","),
        default=[],
        help=f"learning targets to train ({','.join(CASES)}); default none",
    )
    parser.add_argument(
        "--steps-scale",
        type=float,
        default=1.0,
        help="multiply each case's env-step budget (a short check: 0.01)",
    )
    parser.add_argument(
        "--zero-shot", default="n24", help="the case whose policy is scored at --zero-shot-agents"
    )
    parser.add_argument("--zero-shot-agents", type=ints, default=[3, 6, 12, 24, 48, 96])
    parser.add_argument(
        "--table", action="store_true", help="print OUT/scaling.json's tables and stop"
    )
    args = parser.parse_args()
    if args.table:
        return print_tables(Path(args.out) / "scaling.json")
    unknown = [c for c in args.cases if c not in CASES]
    if unknown:
        parser.error(f"unknown case {unknown[0]!r} (known: {', '.join(CASES)})")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "scaling.json"
    data = json.loads(path.read_text()) if path.is_file() else {}
    data.update(provenance())

    def save() -> None:
        data["tables"] = result_tables(data)
        path.write_text(json.dumps(data, indent=2) + "\n")

    if not args.skip_env:
        rows = env_cost(args.agents, args.envs, args.seconds, args.neighbors)
        data["env"] = rows
        data["env_growth"] = {
            f"{variant}, E={e}": slope
            for variant in (
                "full view",
                "full view, eager",
                f"{args.neighbors} nearest",
                "all scenarios",
            )
            for e in args.envs
            if (slope := growth(rows, variant, e)) is not None
        }
        for name, slope in data["env_growth"].items():
            say(f"time per joint step grows as N^{slope:.2f} ({name}, N >= 10)")
        save()
    if args.cases:
        done = {r["case"]: r for r in data.get("learning", [])}
        for row in learning(out, [CASES[c] for c in args.cases], args.steps_scale):
            before = done.get(row["case"], {})
            if row["process_s"] is None and before.get("train_s") == row["train_s"]:
                # Trained by an earlier invocation: keep what that one measured of the process.
                row.update({k: before.get(k) for k in ("process_s", "peak_rss_mb", "commit")})
            done[row["case"]] = row
            data["learning"] = [done[c] for c in CASES if c in done]
            save()
        if args.zero_shot in args.cases:
            others = [r for r in data.get("zero_shot", []) if r["policy"] != args.zero_shot]
            data["zero_shot"] = others + zero_shot(
                out, CASES[args.zero_shot], args.zero_shot_agents
            )
            save()
    if not args.skip_nets:
        data["networks"] = network_cost(args.net_agents, (6, 5))
        save()
    if not args.skip_train:
        data["training"] = training(out, args.train_agents, args.budget, args.neighbors)
        data["training_neighbors"] = args.neighbors
        save()
    if not args.skip_workers:
        data["workers"] = workers(out)
        save()
    say(f"wrote {path}; 'spreadlab report {out}' draws it")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

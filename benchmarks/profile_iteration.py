"""Where one IPPO/MAPPO training iteration spends its time, part by part.

    python benchmarks/profile_iteration.py [--case NAME=OVERRIDES ...] [--iterations 5]
        [--out runs/bench/profile_iteration.json]

Each case (default: the fast and wide presets at N = 3 as they run, compiled, and eager
(``algo.compile=false``), the wide preset with malloc as glibc has it (freed memory back to the
system: ``SPREADLAB_KEEP_FREED_MEMORY=0``), and the many preset's k-nearest view at N = 3, 12
and 48 in a grown world) builds its trainer, runs one untimed iteration (compilation,
allocation), then ``--iterations`` timed ones with a clock on each part: in the rollout the
observation preparation (sorting, normalisation), the policy's forward pass, sampling, the env
step, the critic, the observation statistics, and the rest (GAE, stacking); in the update,
eager, the forward pass and loss, the gradient clip, the optimizer step, and the rest (the
backward pass, the minibatch gathers, the stats read back), or, compiled, the compiled step (all
four in one graph) and the rest. A part's time excludes the parts it calls (the update's
forward pass calls the policy; that time is the forward's; compiled, the policy pass is the
policy's forward, observation preparation included). Then one more iteration records its
matrix products (every mm and bmm, the rollout's and the update's), which are replayed alone at
their shapes and layouts: about the least the iteration can take while its networks and
schedule stay, however lean the rest becomes (a floor). On CUDA every clock waits for the
device. Each case runs in a process of its own (Unix only: page faults from ``resource``).
Prints a table per case (ms per iteration, share of it, env steps/s and page faults of the
timed iterations, the products' floor) and writes the results file ``--out``. Nothing else
should run beside it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from spreadlab.algos import ippo
from spreadlab.analysis.tables import TEXT, table
from spreadlab.common import memory
from spreadlab.common.provenance import write_results
from spreadlab.config import resolve
from spreadlab.training import build_trainer

MANY = ["preset=many", "env.scale_world=true", "train.curriculum="]
"""The many preset (the k-nearest view) in a world grown with N, without its curriculum."""
CASES = {
    "fast": ["preset=fast"],
    "fast, eager": ["preset=fast", "algo.compile=false"],
    "wide": ["preset=wide"],
    "wide, eager": ["preset=wide", "algo.compile=false"],
    "wide, malloc as glibc has it": ["preset=wide"],
    **{f"many-n{n}": [*MANY, f"env.n_agents={n}"] for n in (3, 12, 48)},
}
CASE_ENV = {"wide, malloc as glibc has it": {memory.OPT_OUT: "0"}}
"""Environment variables of a case's process: here, freed memory goes back to the system."""
ROLLOUT = ("prepare obs", "policy forward", "sample", "env step", "critic", "obs statistics",
           "rollout rest")  # fmt: skip
UPDATE = ("forward + loss", "grad clip", "optimizer step", "compiled step", "update rest")


class Clock:
    """Exclusive wall time per named part: a part's clock stops while a part it calls runs."""

    def __init__(self, sync: Callable[[], None]) -> None:
        self.sync = sync
        self.total: dict[str, float] = defaultdict(float)
        self.stack: list[list[Any]] = []  # [name, start, time in called parts]

    def wrap(self, name: str, fn: Callable[..., Any], within: str = "") -> Callable[..., Any]:
        """``fn`` timed as ``name``; called from inside the part ``within``, it is that part's."""

        def timed(*args: Any, **kwargs: Any) -> Any:
            if within and any(frame[0] == within for frame in self.stack):
                return fn(*args, **kwargs)
            self.sync()
            self.stack.append([name, time.perf_counter(), 0.0])
            try:
                return fn(*args, **kwargs)
            finally:
                self.sync()
                _, start, inner = self.stack.pop()
                spent = time.perf_counter() - start
                self.total[name] += spent - inner
                if self.stack:
                    self.stack[-1][2] += spent

        return timed


PRODUCTS = {"mm": "mm", "addmm": "mm", "bmm": "bmm", "baddbmm": "bmm"}
"""The matrix products an iteration runs, and the product each one's two matrices replay with (a
bias added in the product is left out: what is replayed is the products alone)."""


class ProductLog(TorchDispatchMode):
    """Records the matrix products run under it: the product and its two matrices' shapes,
    layouts, dtype and device. A compiled graph already built runs as compiled under it (its
    products are the compiled graph's); one built under it would run its function eagerly, so
    record an iteration that compiles nothing new."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[str, list[tuple[Any, ...]]]] = []

    def __torch_dispatch__(self, func: Any, types: Any, args: Any = (), kwargs: Any = None) -> Any:
        name = func.overloadpacket.__name__
        if name in PRODUCTS:
            matrices = [a for a in args if isinstance(a, torch.Tensor)][-2:]
            self.calls.append((PRODUCTS[name], [(tuple(m.shape), m.stride(), m.dtype, m.device)
                                                for m in matrices]))  # fmt: skip
        return func(*args, **(kwargs or {}))


def products_alone(trainer: Any, sync: Callable[[], None], repeats: int = 3) -> tuple[int, float]:
    """The matrix products of one iteration (recorded while it runs), replayed by themselves at
    their shapes and layouts, one after the other: how many, and the least ms of ``repeats``
    replays. Operands of one shape and layout share a buffer (warm in the cache): about the
    least the iteration's products can take, whatever surrounds them (each replayed product also
    allocates its output, as eager code does)."""
    log = ProductLog()
    with log:
        trainer.iterate()
    buffers: dict[tuple[Any, ...], torch.Tensor] = {}
    replay = []
    for name, matrices in log.calls:
        operands = []
        for meta in matrices:
            if meta not in buffers:  # storage for the layout, broadcast (0) strides included
                shape, stride, dtype, device = meta
                size = 1 + sum((n - 1) * st for n, st in zip(shape, stride, strict=True) if n)
                storage = torch.randn(size if all(shape) else 0, dtype=dtype, device=device)
                buffers[meta] = storage.as_strided(shape, stride)
            operands.append(buffers[meta])
        replay.append((getattr(torch, name), operands))
    times = []
    for _ in range(repeats + 1):  # the first replay warms up
        sync()
        start = time.perf_counter()
        for product, (a, b) in replay:
            product(a, b)
        sync()
        times.append(time.perf_counter() - start)
    return len(replay), 1e3 * min(times[1:])


def profile(overrides: list[str], iterations: int) -> dict[str, Any]:
    cfg = resolve({}, [*overrides, "train.env_steps=1000000000000"])
    trainer = build_trainer(cfg)
    if not isinstance(trainer, ippo.IPPOTrainer):
        raise SystemExit(f"profile_iteration.py: {overrides}: not an IPPO/MAPPO trainer")
    cuda = trainer.env.device.type == "cuda" if hasattr(trainer.env, "device") else False
    clock = Clock(torch.cuda.synchronize if cuda else lambda: None)
    trainer.iterate()  # compile, allocate
    agent, env, optimizer = trainer.agent, trainer.env, trainer.optimizer
    patches = [
        (agent, "normalize", "prepare obs"), (agent, "prepare", "prepare obs"),
        (agent, "scale", "prepare obs"), (agent, "logits", "policy forward"),
        (agent, "value", "critic"), (env, "step", "env step"),
        (optimizer, "step", "optimizer step"),
        (agent, "update_obs_norm", "obs statistics"),
        (ippo, "sample", "sample"), (ippo, "sample_weights", "sample"),
        (ippo, "ppo_loss", "forward + loss"),
        (ippo, "clip_grad_norm", "grad clip"), (ippo, "collect", "rollout rest"),
        (ippo, "ppo_update", "update rest"),
    ]  # fmt: skip
    compiled = getattr(trainer, "compiled", getattr(cfg.algo, "compile", False) is True)
    if compiled:  # compiled code calls these: clock the compiled calls instead
        inside = ("ppo_loss", "clip_grad_norm")  # the compiled step's own parts, with Adam's
        patches = [
            p for p in patches
            if (p[0] is not agent or p[1] == "update_obs_norm")
            and not (p[0] is ippo and p[1] in inside) and p[0] is not optimizer
        ]  # fmt: skip
        patches += [(trainer, "loss_fn", "forward + loss"), (trainer, "compiled_step",
                                                              "compiled step"),
                    (trainer, "update_step", "compiled step")]  # fmt: skip
    patches = [p for p in patches if hasattr(p[0], p[1])]  # (an older trainer has fewer parts)
    saved = [(owner, attr, getattr(owner, attr)) for owner, attr, _ in patches]
    for owner, attr, name in patches:
        within = "forward + loss" if owner is agent else ""  # the update's passes are its own
        setattr(owner, attr, clock.wrap(name, getattr(owner, attr), within))
    passes = getattr(trainer, "passes", None)
    if compiled and passes is not None:
        trainer.passes = dataclasses.replace(
            passes, policy=clock.wrap("policy forward", passes.policy),
            values=clock.wrap("critic", passes.values),
        )  # fmt: skip
    try:
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        start, steps0 = time.perf_counter(), trainer.env_steps
        for _ in range(iterations):
            trainer.iterate()
        wall = time.perf_counter() - start
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
        timed_steps = trainer.env_steps - steps0
    finally:
        if passes is not None:
            trainer.passes = passes
        for owner, attr, fn in saved:
            if owner is ippo or owner is trainer:
                setattr(owner, attr, fn)
            else:
                delattr(owner, attr)  # back to the class's method
    products, products_ms = products_alone(trainer, clock.sync)
    parts = [{"part": name, "phase": "rollout" if name in ROLLOUT else "update",
              "ms_per_iteration": 1e3 * clock.total[name] / iterations,
              "share": clock.total[name] / wall} for name in (*ROLLOUT, *UPDATE)]  # fmt: skip
    counted = sum(clock.total.values())
    return {
        "overrides": overrides, "iterations": iterations, "n_agents": cfg.env.n_agents,
        "num_envs": cfg.algo.num_envs, "rollout_steps": cfg.algo.rollout_steps,
        "epochs": cfg.algo.epochs, "minibatches": cfg.algo.minibatches,
        "ms_per_iteration": 1e3 * wall / iterations,
        "other_ms_per_iteration": 1e3 * (wall - counted) / iterations,
        "steps_per_s": timed_steps / wall,
        "products_per_iteration": products, "products_ms_per_iteration": products_ms,
        "page_faults_per_iteration": faults / iterations, "parts": parts,
    }  # fmt: skip


def print_case(name: str, row: dict[str, Any]) -> None:
    print(f"\n{name}: N = {row['n_agents']}, {row['num_envs']:,} envs x {row['rollout_steps']} "
          f"steps, {row['epochs']} x {row['minibatches']}; {row['ms_per_iteration']:,.0f} ms per "
          f"iteration, {row['steps_per_s']:,.0f} env steps/s, "
          f"{row['page_faults_per_iteration']:,.0f} page faults per iteration")  # fmt: skip
    print("| phase | part | ms / iteration | share |\n|---|---|---:|---:|")
    for part in row["parts"]:
        print(f"| {part['phase']} | {part['part']} | {part['ms_per_iteration']:,.1f} | "
              f"{part['share']:.1%} |")  # fmt: skip
    print(f"| - | outside both (logging, schedules) | {row['other_ms_per_iteration']:,.1f} | - |")
    floor, count = row["products_ms_per_iteration"], row["products_per_iteration"]
    print(f"| (floor) | the iteration's {count:,} matrix products replayed alone | {floor:,.1f} | "
          f"{floor / row['ms_per_iteration']:.1%} |", flush=True)  # fmt: skip


def main() -> None:
    memory.keep_freed_memory()  # as `spreadlab train` does: the speed measured is its speed
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", action="append", default=[], metavar="NAME=OVERRIDES",
                        help="a case, e.g. 'mine=preset=fast algo.num_envs=512' (default: "
                        + ", ".join(CASES) + ")")  # fmt: skip
    parser.add_argument("--iterations", type=int, default=5, help="timed iterations per case")
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=Path("runs/bench/profile_iteration.json"),
                        help="the results file")  # fmt: skip
    args = parser.parse_args()
    if args.iterations < 1:
        parser.error("--iterations must be >= 1")
    if args.out.is_dir():
        parser.error(f"--out {args.out}: a folder; name the results file")
    cases = dict(CASES)
    if args.case:
        cases = {}
        for case in args.case:
            name, sep, overrides = case.partition("=")
            if not sep or not name or not overrides.strip():
                parser.error(f"--case {case!r}: expected NAME=OVERRIDES")
            cases[name] = overrides.split()
    if args.one:  # one case, in this process: its figures as one JSON line
        print(json.dumps(profile(cases[next(iter(cases))], args.iterations)))
        return
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, overrides in cases.items():
        # Each case in a fresh process: a case after a compiled one ran up to 1.8x slower here
        # in the same process (the compiler's worker processes and caches stay behind).
        done = subprocess.run(
            [sys.executable, __file__, "--one", "--iterations", str(args.iterations),
             "--case", f"{name}={' '.join(overrides)}"],
            capture_output=True, text=True, env={**os.environ, **CASE_ENV.get(name, {})},
        )  # fmt: skip
        lines = done.stdout.strip().splitlines()
        if done.returncode or not lines:
            tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
            raise SystemExit(f"profile_iteration.py: case {name}: {tail}")
        row = json.loads(lines[-1])
        print_case(name, row)
        rows.append({"case": name, "env": CASE_ENV.get(name, {}), **row})
    print(write_results(args.out, {"cases": rows, "tables": result_tables({"cases": rows})}))


EXTRAS = (
    ("page_faults_per_iteration", "page faults / iteration"),
    ("products_ms_per_iteration", "matrix products alone, ms"),
)
"""Columns of the profile table that results files of earlier versions of this script lack."""


def result_tables(figures: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The docs' ``profile-iteration`` table: per case, ms per iteration, env steps/s, page
    faults per iteration and the ms of the iteration's matrix products replayed alone (where
    every case has them), and the ms of each part (exclusive; the update's rest is mostly the
    backward pass)."""
    cases = figures["cases"]
    parts = [p["part"] for p in cases[0]["parts"]]
    extras = [(title, key, "{:,.0f}") for key, title in EXTRAS
              if all(key in case for case in cases)]  # fmt: skip
    rows = []
    for case in cases:
        shape = (f"{case['num_envs']:,} x {case['rollout_steps']}, {case['epochs']} x "
                 f"{case['minibatches']}")  # fmt: skip
        ms = {f"part {p['part']}": p["ms_per_iteration"] for p in case["parts"]}
        rows.append({**case, **ms, "shape": shape})
    columns = [("case", "case", TEXT), ("N", "n_agents", "{:d}"),
               ("envs x steps, epochs x minibatches", "shape", TEXT),
               ("ms / iteration", "ms_per_iteration", "{:,.0f}"),
               ("env steps/s", "steps_per_s", "{:,.0f}"), *extras,
               *((part, f"part {part}", "{:,.0f}") for part in parts)]  # fmt: skip
    return {"profile-iteration": table(columns, rows)}


if __name__ == "__main__":
    main()

"""Curricula over the number of agents: one policy trained at a sequence of N that ends at the
run's own ``env.n_agents`` (``train.curriculum``).

A stage ends after its budget of env steps, or once a training evaluation's greedy coverage
reaches its threshold, whichever comes first; the last stage is always the run's own N with the
rest of the budget. Only a policy whose weights do not depend on N can move between stages
(``algo.net=attention`` for ippo and mappo, or an MLP on a fixed k-nearest view without agent
ids or a global-state critic: ``config._check_curriculum``). The driver
(``spreadlab.training``) builds each stage's env, checkpoints which stage a run is in, and
resumes it there exactly.

Written as ``N[:STEPS][@COVERAGE]`` stages separated by commas, e.g. ``3:1e6@0.9,6:2e6``: three
agents until 1M env steps or coverage 0.9, then six for up to 2M, then the run's N. ``auto``:
N = 3, 6, 12, ... (doubling, below the run's N), each ending at coverage ``AUTO_COVERAGE`` or
after an equal share of half the run's budget (an MLP starts at the least N that fills its
k-nearest view: ``config.curriculum_start``). Torch-free (configs are checked with it).
"""

from __future__ import annotations

from dataclasses import dataclass

from spreadlab.common.validation import exact_int

AUTO = "auto"
AUTO_START = 3
AUTO_COVERAGE = 0.9


@dataclass(frozen=True)
class Stage:
    """One stage: N agents until ``env_steps`` more env steps (None: the end of the run's
    budget) or until a greedy evaluation's coverage reaches ``coverage`` (None: never)."""

    n_agents: int
    env_steps: int | None = None
    coverage: float | None = None

    def __str__(self) -> str:
        text = str(self.n_agents)
        if self.env_steps is not None:
            text += f":{self.env_steps}"
        if self.coverage is not None:
            text += f"@{self.coverage:g}"
        return text


def parse(text: str) -> list[Stage]:
    """The listed stages of a ``train.curriculum`` value ('' -> none; ``auto`` is resolved by
    ``stages``), or a ValueError naming the stage that is wrong."""
    text = text.strip()
    if text in ("", AUTO):
        return []
    return [_stage(part.strip()) for part in text.split(",")]


def _stage(part: str) -> Stage:
    where = f"stage {part!r}"
    rest, _, coverage_text = part.partition("@")
    n_text, _, steps_text = rest.partition(":")
    n = exact_int(n_text)
    if n is None or n < 1:
        raise ValueError(f"{where}: N must be an integer >= 1 (N[:STEPS][@COVERAGE])")
    steps = None
    if steps_text:
        steps = exact_int(steps_text)
        if steps is None or steps < 1:
            raise ValueError(f"{where}: STEPS must be an integer >= 1, got {steps_text!r}")
    coverage = None
    if coverage_text:
        try:
            coverage = float(coverage_text)
        except ValueError:
            coverage = -1.0
        if not 0.0 < coverage <= 1.0:
            raise ValueError(f"{where}: COVERAGE must be in (0, 1], got {coverage_text!r}")
    if steps is None and coverage is None:
        raise ValueError(f"{where}: needs a budget (:STEPS) or a coverage to end at (@COVERAGE)")
    return Stage(n, steps, coverage)


def stages(text: str, n_agents: int, env_steps: int, start: int = AUTO_START) -> list[Stage]:
    """Every stage of a run with ``n_agents`` agents and a budget of ``env_steps``: the listed
    ones (or ``auto``'s, doubling from ``start``), then the run's own N with the rest. A
    ValueError where the listed stages leave the run's own N no budget."""
    if text.strip() == AUTO:
        counts = []
        n = start
        while n < n_agents:
            counts.append(n)
            n *= 2
        share = env_steps // (2 * len(counts)) if counts else 0
        earlier = [Stage(n, max(share, 1), AUTO_COVERAGE) for n in counts]
    else:
        earlier = parse(text)
    budgets = sum(s.env_steps or 0 for s in earlier)
    if earlier and all(s.env_steps is not None for s in earlier) and budgets >= env_steps:
        raise ValueError(
            f"its stages take {budgets:,} env steps of the run's {env_steps:,} "
            f"(train.env_steps): the run's own N ({n_agents}) would get none"
        )
    return [*earlier, Stage(n_agents)]

"""DAgger (Ross, Gordon and Bagnell 2011, "A reduction of imitation learning and structured
prediction to no-regret online learning") on a PPO actor: the imitation phase of ``algo=imitate``
and of an IPPO run with ``algo.imitation_steps`` (imitation, then PPO, in one run).

Reads top to bottom: config -> label buffer -> rollout -> fit. Each iteration rolls out a
mixture of the teacher and the student (at each step each agent follows the teacher with
probability beta, which decays from ``teacher_share`` by ``beta_decay`` per iteration: DAgger's
beta_i), labels every observation the student saw with the teacher's choice from the env's state
(``algos/teachers.py``: the teacher may see everything; the student sees its own view), adds
them to a bounded buffer of the labelled observations so far (DAgger's aggregated data set; the
oldest go first once it is full) and fits the student to the buffer by cross-entropy. Labels are
the teacher's action (hard) or the softmax of its action scores (soft: how much better the best
action is than the others, where its argmax jumps between nearby states).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, cast

import torch
from torch import Tensor, nn
from torch.nn import functional

from spreadlab.algos.references import check_planner
from spreadlab.algos.teachers import ScoringTeacher, ScriptedTeacher, Teacher
from spreadlab.common import validation as check
from spreadlab.common.nets import clip_grad_norm, state_like_parameters
from spreadlab.common.returns import episode_rows
from spreadlab.common.sampling import sample
from spreadlab.envs.config import FULL_VIEW, N_ACTIONS, View
from spreadlab.envs.spread import BatchedEnv
from spreadlab.roles import Role


@dataclass(frozen=True)
class DaggerConfig:
    """The imitation keys (``algo=imitate``'s, and an IPPO run's imitation phase's)."""

    ROLES: ClassVar[dict[str, Role]] = dict.fromkeys(
        ("buffer_size", "labels", "teacher", "teacher_view", "horizon", "collision_weight"),
        Role.FIXED,
    )
    """What the buffer holds and who labelled it: a resumed run must keep them."""

    teacher: str = "scripted"
    """The teacher: scripted (the assignment-and-lookahead oracle, ``algo=scripted``)."""
    teacher_view: str = "full"
    """What the teacher plans from: full (the whole state: a privileged teacher) or own (each
    agent's own view, as the student sees it)."""
    horizon: int = 3
    """The scripted teacher's lookahead, 1-4 steps (``algo=scripted``'s)."""
    collision_weight: float = 0.5
    """The scripted teacher's collision penalty (``algo=scripted``'s)."""
    labels: str = "soft"
    """soft (softmax of the teacher's action scores divided by ``temperature``) or hard (the
    teacher's action)."""
    temperature: float = 0.05
    """Soft labels' temperature, in the scores' units (the scripted teacher's: distance summed
    over its lookahead)."""
    teacher_share: float = 1.0
    """Probability that an agent follows the teacher at each step of the first imitation
    iteration, in [0, 1] (DAgger's beta_1)."""
    beta_decay: float = 0.5
    """The teacher's share is multiplied by this each iteration, in [0, 1] (0: only the first
    iteration is the teacher's)."""
    buffer_size: int = 1_000_000
    """Labelled agent observations kept (all the data so far until full, then the newest)."""
    imitation_epochs: float = 4.0
    """Gradient steps per imitation iteration, in passes over the iteration's new data:
    imitation_epochs x num_envs x rollout_steps / imitation_minibatch minibatches, drawn
    uniformly from the whole buffer."""
    imitation_minibatch: int = 1024
    """Env steps (each with every agent's observation) per imitation gradient step."""
    imitation_lr: float = 2e-3
    """Adam learning rate of the imitation fit, annealed linearly to 0 over the imitation."""
    imitation_max_grad_norm: float | None = 1.0
    """Gradient-norm clip of the imitation fit; None for no clipping."""

    def __post_init__(self) -> None:
        check.at_least(self, ("buffer_size", "imitation_minibatch"), 1)
        check.one_of(self, "teacher", ("scripted",))
        check.one_of(self, "teacher_view", ("full", "own"))
        check.one_of(self, "labels", ("soft", "hard"))
        check.in_unit_interval(self, ("teacher_share", "beta_decay"))
        check_planner(self)
        check.positive(self, ("temperature", "imitation_epochs", "imitation_lr"))
        norm = self.imitation_max_grad_norm
        if norm is not None and not norm > 0:
            raise ValueError(f"imitation_max_grad_norm must be > 0 or none, got {norm}")


class Student(Protocol):
    """What DAgger needs of the networks it trains (``IPPOAgent`` is one)."""

    actor: nn.Module

    def prepare(self, obs: Tensor) -> Tensor: ...

    def scale(self, prepared: Tensor) -> Tensor: ...

    def logits(self, obs_n: Tensor) -> Tensor: ...

    def update_obs_norm(self, obs: Tensor, prepared: bool = False) -> None: ...


class LabelBuffer:
    """The labelled observations so far, a ring of ``capacity`` env steps: prepared (not
    normalised) observations ``[C, N, D]`` and labels ``[C, N]`` (actions) or ``[C, N, 5]``
    (distributions). Observations are normalised when fitted, with the statistics then."""

    def __init__(self, capacity: int, obs_shape: tuple[int, int], soft: bool, device: Any) -> None:
        n, d = obs_shape
        self.obs = torch.zeros((capacity, n, d), device=device)
        label_shape = (capacity, n, N_ACTIONS) if soft else (capacity, n)
        self.labels = torch.zeros(label_shape, dtype=torch.float32 if soft else torch.int64,
                                  device=device)  # fmt: skip
        self.size = 0
        self.position = 0

    @property
    def capacity(self) -> int:
        return self.obs.shape[0]

    def add(self, obs: Tensor, labels: Tensor) -> None:
        """Append ``[B, N, D]`` observations and their labels, over the oldest once full."""
        count = obs.shape[0]
        if count >= self.capacity:  # only the newest fit
            obs, labels, count = obs[-self.capacity :], labels[-self.capacity :], self.capacity
        rows = torch.arange(self.position, self.position + count, device=obs.device)
        rows = rows % self.capacity
        self.obs[rows] = obs
        self.labels[rows] = labels
        self.position = (self.position + count) % self.capacity
        self.size = min(self.size + count, self.capacity)

    def state_dict(self) -> dict[str, Any]:
        # A partly full buffer's rows as copies: torch.save writes a view's whole storage.
        full = self.size == self.capacity
        obs, labels = self.obs[: self.size], self.labels[: self.size]
        return {
            "obs": obs if full else obs.clone(),
            "labels": labels if full else labels.clone(),
            "position": self.position,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        size = state["obs"].shape[0]
        if size > self.capacity or state["obs"].shape[1:] != self.obs.shape[1:]:
            raise ValueError(
                f"the buffer holds {list(state['obs'].shape)}, this run's takes "
                f"{[self.capacity, *self.obs.shape[1:]]}"
            )
        if state["labels"].shape[1:] != self.labels.shape[1:]:
            raise ValueError("the buffer's labels are of another kind (algo.labels)")
        self.obs[:size] = state["obs"]
        self.labels[:size] = state["labels"]
        self.size = size
        self.position = int(state["position"])


class Dagger:
    """DAgger on ``student``'s actor in ``env``: ``iterate`` is one labelled rollout and one fit.
    It owns the label buffer and the fit's optimizer; the generators are the caller's (they go
    into the caller's checkpoints)."""

    def __init__(
        self,
        student: Student,
        env: BatchedEnv,
        cfg: DaggerConfig,
        rollout_steps: int,
        generators: tuple[torch.Generator, torch.Generator],
        teacher: Teacher | None = None,
    ) -> None:
        """``generators``: the minibatches' (CPU) and the actions' (the env's device).
        ``teacher``: a planner of one's own instead of ``cfg.teacher`` (soft labels need a
        ``ScoringTeacher``)."""
        if env.config.continuous_actions:
            raise ValueError("env.continuous_actions must be false to imitate (discrete actions)")
        self.student = student
        self.cfg = cfg
        self.rollout_steps = rollout_steps
        self.generator, self.action_generator = generators
        self.scripted = teacher is None
        """Whether the teacher is the scripted oracle of ``cfg`` (rebuilt for each env's walls)."""
        self.teacher = teacher if teacher is not None else self.scripted_teacher(env)
        self.scoring = isinstance(self.teacher, ScoringTeacher)
        if cfg.labels == "soft" and not self.scoring:
            raise ValueError("algo.labels=soft needs a teacher with scores (a ScoringTeacher)")
        self.optimizer = torch.optim.Adam(student.actor.parameters(), lr=cfg.imitation_lr, eps=1e-5)
        self.env = env
        self.buffer = self.new_buffer(env)

    def scripted_teacher(self, env: BatchedEnv) -> ScriptedTeacher:
        """The scripted oracle of the config, knowing the walls moving landmarks bounce off."""
        return ScriptedTeacher(self.cfg.horizon, self.cfg.collision_weight, env.config.arena)

    def new_buffer(self, env: BatchedEnv) -> LabelBuffer:
        rows = max(1, self.cfg.buffer_size // env.n_agents)
        return LabelBuffer(rows, (env.n_agents, env.obs_dim), self.cfg.labels == "soft", env.device)

    def set_env(self, env: BatchedEnv) -> None:
        """Imitate in ``env`` from now on, with a new, empty buffer if its observations have
        another shape (a curriculum's next N)."""
        self.env = env
        if self.scripted:
            self.teacher = self.scripted_teacher(env)
        if self.buffer.obs.shape[1:] != (env.n_agents, env.obs_dim):
            self.buffer = self.new_buffer(env)

    def teach(self, view: View) -> tuple[Tensor, Tensor]:
        """The teacher's actions ``[E, N]`` in the env's current state and their labels for the
        buffer: the actions, or the softmax of the scores ``[E, N, 5]`` (soft)."""
        state = self.env.state
        if not self.scoring:
            actions = self.teacher.act(state, view)
            return actions, actions
        scores = cast(ScoringTeacher, self.teacher).scores(state, view)
        actions = scores.argmax(-1)
        if self.cfg.labels == "soft":
            return actions, torch.softmax(scores / self.cfg.temperature, dim=-1)
        return actions, actions

    @torch.no_grad()
    def collect(self, beta: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """A rollout where each agent follows the teacher with probability ``beta`` at each
        step: prepared observations ``[T * E, N, D]``, their labels, whether the student's greedy
        action was the teacher's ``[T * E, N]``, the per-agent returns of the episodes that ended
        ``[K, N]``."""
        env, student, gen = self.env, self.student, self.action_generator
        view = FULL_VIEW if self.cfg.teacher_view == "full" else env.config.view
        obs_l, label_l, agree_l, return_l, ended_l = [], [], [], [], []
        for _ in range(self.rollout_steps):
            taught, labels = self.teach(view)
            prepared = student.prepare(env.observations())
            logits = student.logits(student.scale(prepared))
            follow = torch.rand(taught.shape, generator=gen, device=gen.device) < beta
            actions = torch.where(follow, taught, sample(logits, gen))
            obs_l.append(prepared)
            label_l.append(labels)
            agree_l.append(logits.argmax(-1) == taught)
            _, _, terminated, truncated, info = env.step(actions)
            return_l.append(info["episode_return"])
            ended_l.append(terminated | truncated)
        # The episodes that ended, selected once (a selection waits for the device).
        returns = torch.stack(return_l)[torch.stack(ended_l)]  # [K, N]
        return torch.cat(obs_l), torch.cat(label_l), torch.cat(agree_l), returns

    def fit(self, new_rows: int, lr: float) -> dict[str, float]:
        """Cross-entropy steps on minibatches drawn uniformly from the buffer."""
        cfg, student, buffer = self.cfg, self.student, self.buffer
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        updates = max(1, round(cfg.imitation_epochs * new_rows / cfg.imitation_minibatch))
        size = min(cfg.imitation_minibatch, buffer.size)
        losses = torch.zeros(2, device=buffer.obs.device)
        for _ in range(updates):
            rows = torch.randint(0, buffer.size, (size,), generator=self.generator)
            rows = rows.to(buffer.obs.device)
            logits = student.logits(student.scale(buffer.obs[rows]))  # [B, N, 5]
            labels = buffer.labels[rows]
            loss = functional.cross_entropy(logits.flatten(0, 1), labels.flatten(0, 1))
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            norm = clip_grad_norm(student.actor.parameters(), cfg.imitation_max_grad_norm)
            self.optimizer.step()
            losses += torch.stack((loss.detach(), norm.detach()))
        mean = (losses / updates).tolist()
        return {"loss/imitation": mean[0], "loss/imitation_grad_norm": mean[1]}

    def iterate(self, index: int, count: int) -> dict[str, float]:
        """Imitation iteration ``index`` of ``count`` (the teacher's share and the lr follow
        them): one labelled rollout and one fit; its train/, loss/, time/ values."""
        cfg = self.cfg
        beta = cfg.teacher_share * cfg.beta_decay**index
        lr = cfg.imitation_lr * (1.0 - index / count)
        t0 = time.perf_counter()
        obs, labels, agree, returns = self.collect(beta)
        self.student.update_obs_norm(obs, prepared=True)
        self.buffer.add(obs, labels)
        t1 = time.perf_counter()
        row = self.fit(obs.shape[0], lr)
        t2 = time.perf_counter()
        if returns.numel():
            row.update(episode_rows(returns))
        row["train/label_accuracy"] = agree.float().mean().item()
        row["train/teacher_share"] = beta
        row["train/buffer"] = float(self.buffer.size * self.env.n_agents)
        row["train/lr"] = lr
        row["time/rollout_s"] = t1 - t0
        row["time/update_s"] = t2 - t1
        return row

    def state_dict(self) -> dict[str, Any]:
        return {"optimizer": self.optimizer.state_dict(), "buffer": self.buffer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        state_like_parameters(self.optimizer)
        self.buffer.load_state_dict(state["buffer"])

"""Imitation of a teacher by DAgger (Ross, Gordon and Bagnell 2011, "A reduction of imitation
learning and structured prediction to no-regret online learning").

Reads top to bottom: config -> label buffer -> rollout -> fit -> training loop. Each iteration
rolls out a mixture of the teacher and the student (at each step each agent follows the teacher
with probability ``beta``, which decays from ``teacher_share`` by ``beta_decay`` per iteration:
DAgger's beta_i), labels every observation the student saw with the teacher's choice from the
env's state (``algos/teachers.py``: the teacher may see everything; the student sees its own
view), adds them to a bounded buffer of the labelled observations seen so far (DAgger's
aggregated data set; the oldest go first once it is full) and fits the student to the buffer
by cross-entropy. Labels are the teacher's action (hard) or the softmax of its action scores
(soft: how much better the best action is than the others, where its argmax jumps between
nearby states).

The student is the actor IPPO uses (``IPPOAgent``: ``net=mlp`` or ``attention``, the same
network keys), so a PPO run can start from it (``train.init_from``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from typing import Any, ClassVar, cast

import torch
from torch import Tensor
from torch.nn import functional

from spreadlab.algos.ippo import IPPOAgent, IPPOConfig, NetworkConfig, logits_policy, sample
from spreadlab.algos.teachers import ScoringTeacher, ScriptedTeacher, Teacher
from spreadlab.common import validation as check
from spreadlab.common.nets import all_finite, clip_grad_norm, load_parts, state_like_parameters
from spreadlab.common.returns import episode_rows
from spreadlab.envs.config import FULL_VIEW, N_ACTIONS, View
from spreadlab.envs.spread import BatchedEnv
from spreadlab.eval.rollout import Policy
from spreadlab.roles import Role


@dataclass(frozen=True)
class ImitateConfig(NetworkConfig):
    """DAgger's settings; the student's network keys are IPPO's (``NetworkConfig``)."""

    ROLES: ClassVar[dict[str, Role]] = dict.fromkeys(
        ("num_envs", "rollout_steps", "buffer_size", "labels", "teacher", "teacher_view",
         "horizon", "collision_weight"),
        Role.FIXED,
    )  # fmt: skip
    """Keys a resumed run must keep (the env, the samples per iteration, what the buffer holds
    and who labelled it)."""

    num_envs: int = 256
    """Parallel envs per rollout."""
    rollout_steps: int = 25
    """Steps per env per rollout (25 = one whole episode at max_cycles 25)."""
    teacher: str = "scripted"
    """The teacher: scripted (the assignment-and-lookahead oracle, ``algo=scripted``)."""
    teacher_view: str = "full"
    """What the teacher plans from: full (the whole state: a privileged teacher) or own (each
    agent's own view, as the student sees it)."""
    horizon: int = 3
    """The scripted teacher's lookahead, 1-4 steps (``algo=scripted``'s)."""
    collision_weight: float = 0.5
    """The scripted teacher's collision penalty (``algo=scripted``'s)."""
    labels: str = "hard"
    """hard (the teacher's action) or soft (softmax of the teacher's action scores divided by
    ``temperature``)."""
    temperature: float = 0.05
    """Soft labels' temperature, in the scores' units (the scripted teacher's: distance summed
    over its lookahead)."""
    teacher_share: float = 1.0
    """Probability that an agent follows the teacher at each step of the first iteration, in
    [0, 1] (DAgger's beta_1)."""
    beta_decay: float = 0.5
    """The teacher's share is multiplied by this each iteration, in [0, 1] (0: only the first
    iteration is the teacher's)."""
    buffer_size: int = 1_000_000
    """Labelled agent observations kept (all the data so far until full, then the newest)."""
    epochs: float = 4.0
    """Gradient steps per iteration, in passes over the iteration's new data: each iteration
    takes epochs x num_envs x rollout_steps / minibatch_size minibatches, drawn uniformly from
    the whole buffer."""
    minibatch_size: int = 1024
    """Env steps (each with every agent's observation) per gradient step."""
    lr: float = 2e-3
    """Adam learning rate (annealed linearly to 0 when ``anneal_lr``)."""
    anneal_lr: bool = True
    """Linear learning-rate decay to 0 over the budget."""
    max_grad_norm: float | None = 1.0
    """Gradient-norm clip; None for no clipping."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check.at_least(self, ("num_envs", "rollout_steps", "buffer_size", "minibatch_size"), 1)
        check.one_of(self, "teacher", ("scripted",))
        check.one_of(self, "teacher_view", ("full", "own"))
        check.one_of(self, "labels", ("hard", "soft"))
        check.in_unit_interval(self, ("teacher_share", "beta_decay"))
        check.at_least(self, ("horizon",), 1)
        if self.horizon > 4:
            raise ValueError(f"horizon must be <= 4 (5**horizon sequences), got {self.horizon}")
        check.at_least(self, ("collision_weight",), 0)
        check.positive(self, ("temperature", "epochs", "lr"))
        if self.max_grad_norm is not None and not self.max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be > 0 or none, got {self.max_grad_norm}")

    def student(self) -> IPPOConfig:
        """The IPPO config whose actor is the student (its critic, on the agent's own
        observation, is never trained)."""
        names = (f.name for f in fields(NetworkConfig))
        return IPPOConfig(**{n: getattr(self, n) for n in names}, centralized_critic=False)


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
        return {
            "obs": self.obs[: self.size],
            "labels": self.labels[: self.size],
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


class ImitateTrainer:
    """One DAgger run: ``iterate()`` does one mixed rollout, labels it and fits the student;
    everything it needs to continue exactly is in ``state_dict()``."""

    def __init__(
        self,
        env: BatchedEnv,
        cfg: ImitateConfig,
        env_steps: int,
        seed: int,
        teacher: Teacher | None = None,
    ) -> None:
        """``teacher``: a planner of one's own instead of ``algo.teacher`` (soft labels need a
        ``ScoringTeacher``)."""
        if env.config.continuous_actions:
            raise ValueError("env.continuous_actions must be false for imitate (discrete actions)")
        self.env = env
        self.cfg = cfg
        self.env_cfg = env.config
        self.teacher = teacher or ScriptedTeacher(cfg.horizon, cfg.collision_weight)
        self.scoring = isinstance(self.teacher, ScoringTeacher)
        if cfg.labels == "soft" and not self.scoring:
            raise ValueError("algo.labels=soft needs a teacher with scores (a ScoringTeacher)")
        torch.manual_seed(seed)  # network initialisation
        self.agent = IPPOAgent(env.config, cfg.student()).to(env.device)
        self.optimizer = torch.optim.Adam(self.agent.actor.parameters(), lr=cfg.lr, eps=1e-5)
        self.generator = torch.Generator().manual_seed(seed)  # minibatches (CPU)
        self.action_generator = torch.Generator(device=env.device).manual_seed(seed + 1)
        self.steps_per_iteration = env.num_envs * cfg.rollout_steps
        self.iterations = max(1, math.ceil(env_steps / self.steps_per_iteration))
        rows = max(1, cfg.buffer_size // env.n_agents)
        self.buffer = LabelBuffer(rows, (env.n_agents, env.obs_dim), cfg.labels == "soft",
                                  env.device)  # fmt: skip
        self.iteration = 0

    @property
    def env_steps(self) -> int:
        return self.iteration * self.steps_per_iteration

    @property
    def beta(self) -> float:
        """The teacher's share of actions in the current iteration."""
        return self.cfg.teacher_share * self.cfg.beta_decay**self.iteration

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
    def collect(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """A mixed rollout: prepared observations ``[T * E, N, D]``, their labels, whether the
        student's greedy action was the teacher's ``[T * E, N]``, and the per-agent returns of
        the episodes that ended ``[K, N]``."""
        env, agent, gen = self.env, self.agent, self.action_generator
        view = FULL_VIEW if self.cfg.teacher_view == "full" else self.env_cfg.view
        beta = self.beta
        obs_l, label_l, agree_l, return_l = [], [], [], []
        for _ in range(self.cfg.rollout_steps):
            taught, labels = self.teach(view)
            prepared = agent.prepare(env.observations())
            logits = agent.logits(agent.scale(prepared))
            follow = torch.rand(taught.shape, generator=gen, device=gen.device) < beta
            actions = torch.where(follow, taught, sample(logits, gen))
            obs_l.append(prepared)
            label_l.append(labels)
            agree_l.append(logits.argmax(-1) == taught)
            _, _, _, truncated, info = env.step(actions)
            return_l.append(info["episode_return"][truncated])
        return torch.cat(obs_l), torch.cat(label_l), torch.cat(agree_l), torch.cat(return_l)

    def fit(self, new_rows: int, lr: float) -> dict[str, float]:
        """Cross-entropy steps on minibatches drawn uniformly from the buffer."""
        cfg, agent, buffer = self.cfg, self.agent, self.buffer
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        updates = max(1, round(cfg.epochs * new_rows / cfg.minibatch_size))
        size = min(cfg.minibatch_size, buffer.size)
        losses = torch.zeros(2)
        for _ in range(updates):
            rows = torch.randint(0, buffer.size, (size,), generator=self.generator)
            rows = rows.to(buffer.obs.device)
            logits = agent.logits(agent.scale(buffer.obs[rows]))  # [B, N, 5]
            labels = buffer.labels[rows]
            loss = functional.cross_entropy(logits.flatten(0, 1), labels.flatten(0, 1))
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            norm = clip_grad_norm(agent.actor.parameters(), cfg.max_grad_norm)
            self.optimizer.step()
            losses += torch.stack((loss.detach(), norm.detach())).cpu()
        mean = (losses / updates).tolist()
        return {"loss/imitation": mean[0], "loss/grad_norm": mean[1]}

    def iterate(self) -> dict[str, float]:
        """One labelled rollout and one fit; that iteration's train/, loss/, time/ values."""
        cfg = self.cfg
        progress = self.iteration / self.iterations
        lr = cfg.lr * (1.0 - progress) if cfg.anneal_lr else cfg.lr
        beta = self.beta
        t0 = time.perf_counter()
        obs, labels, agree, returns = self.collect()
        self.agent.update_obs_norm(obs, prepared=True)
        self.buffer.add(obs, labels)
        t1 = time.perf_counter()
        row = self.fit(obs.shape[0], lr)
        t2 = time.perf_counter()
        self.iteration += 1
        if returns.numel():
            row.update(episode_rows(returns))
        row["train/label_accuracy"] = agree.float().mean().item()
        row["train/teacher_share"] = beta
        row["train/buffer"] = float(self.buffer.size * self.env.n_agents)
        row["train/lr"] = lr
        row["time/rollout_s"] = t1 - t0
        row["time/update_s"] = t2 - t1
        return row

    def policy(self, greedy: bool, generator: torch.Generator | None = None) -> Policy:
        """The student, decentralised: obs -> (actions, probabilities)."""
        agent = self.agent
        return logits_policy(lambda obs: agent.logits(agent.normalize(obs)), greedy, generator)

    def parameters_finite(self) -> bool:
        return all_finite(self.agent.parameters())

    def state_dict(self) -> dict[str, Any]:
        return {
            "agent": self.agent.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "action_generator": self.action_generator.get_state().cpu(),
            "env": self.env.state_dict(),
            "buffer": self.buffer.state_dict(),
            "iteration": self.iteration,
        }

    def load_policy_state(self, state: dict[str, Any]) -> None:
        """The student alone (its actor and observation statistics)."""
        load_parts(self.agent, state["agent"], ("actor.", "obs_norm."))

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state["agent"])
        self.optimizer.load_state_dict(state["optimizer"])
        state_like_parameters(self.optimizer)
        self.generator.set_state(state["generator"])
        self.action_generator.set_state(state["action_generator"])
        self.env.load_state_dict(state["env"])
        self.buffer.load_state_dict(state["buffer"])
        self.iteration = int(state["iteration"])


def make_trainer(env: BatchedEnv, cfg: ImitateConfig, env_steps: int, seed: int) -> ImitateTrainer:
    """The registry's entry point (see ``spreadlab.algos.ALGOS``)."""
    return ImitateTrainer(env, cfg, env_steps, seed)

"""Teachers: policies that act from the env's state, for a learner to imitate (``algo=imitate``).

A teacher may be privileged: it reads the whole physical state (``SpreadState``: every agent's
position and velocity, every landmark), while the student it teaches sees only its own
observation. ``Teacher`` is all a learner needs (an action per agent); a ``ScoringTeacher`` also
says how much it prefers each action, which soft labels are made of. Any object with these
methods is a teacher (a Protocol, nothing to inherit), so a planner of one's own can teach:

```python
import torch
from spreadlab.algos.teachers import ScriptedTeacher
from spreadlab.envs import SpreadConfig, SpreadEnv
from spreadlab.envs.config import View

env = SpreadEnv(SpreadConfig(n_agents=6), num_envs=512, seed=0)
teacher = ScriptedTeacher(horizon=3)
actions = teacher.act(env.state)                  # [512, 6] int64, planned on the full state
scores = teacher.scores(env.state, View(6, 5))    # [512, 6, 5], planned from a 6/5 view
labels = torch.softmax(scores / 0.05, dim=-1)     # soft labels
obs, reward, *_ = env.step(actions)
```
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch
from torch import Tensor

from spreadlab.algos.references import oracle_scores
from spreadlab.envs.config import FULL_VIEW, View
from spreadlab.envs.spread import SpreadState, observe_motion, observe_state, to_envs_last


@runtime_checkable
class Teacher(Protocol):
    """Maps the state of E worlds to every agent's action."""

    def act(self, state: SpreadState, view: View = FULL_VIEW) -> Tensor:
        """Actions ``[E, N]`` (int64, 0..4) for ``state`` (``[E, N, 2]`` agents, ``[E, L, 2]``
        landmarks), planned from what each agent would see through ``view`` (the full view:
        every entity)."""
        ...


@runtime_checkable
class ScoringTeacher(Teacher, Protocol):
    """A teacher that also scores every action (its ``act`` is the ``argmax`` of ``scores``)."""

    def scores(self, state: SpreadState, view: View = FULL_VIEW) -> Tensor:
        """Each agent's preference for each action ``[E, N, 5]`` (higher is better; differences
        are what count: soft labels are ``softmax(scores / temperature)``)."""
        ...


@dataclass(frozen=True)
class ScriptedTeacher:
    """The scripted oracle (``algo=scripted``: each agent's landmark of a minimum-cost assignment,
    then model-predictive control toward it) as a teacher. With the full view it plans on the
    whole state; with a k-nearest view it plans from each agent's own observation, exactly as
    ``algo=scripted`` does in an env of that view. A score is minus the cost of the best
    ``horizon``-step action sequence that starts with the action. Moving landmarks (a state
    with ``landmark_vel``) are intercepted, as ``algo=scripted`` does where it observes their
    velocities."""

    horizon: int = 3
    """Steps of lookahead, 1-4 (``algo=scripted``'s ``horizon``)."""
    collision_weight: float = 0.5
    """Penalty per unit of predicted overlap with another agent (``algo=scripted``'s)."""
    arena: float | None = None
    """Half-width of the walls moving landmarks bounce off (``SpreadConfig.arena``), so their
    reflections are planned for; None: they are predicted to move straight on."""

    @torch.no_grad()
    def scores(self, state: SpreadState, view: View = FULL_VIEW) -> Tensor:
        pos, landmarks = to_envs_last(state.agent_pos), to_envs_last(state.landmark_pos)
        obs = observe_state(pos, to_envs_last(state.agent_vel), landmarks, view)
        moving = state.landmark_vel is not None
        if state.landmark_vel is not None:  # the teacher sees the targets' motion, always
            motion = observe_motion(pos, landmarks, to_envs_last(state.landmark_vel), view)
            obs = torch.cat((obs, motion), dim=-1)
        n_landmarks = state.landmark_pos.shape[1]
        weight, horizon = self.collision_weight, self.horizon
        return oracle_scores(obs, n_landmarks, view, weight, horizon, moving, self.arena)

    def act(self, state: SpreadState, view: View = FULL_VIEW) -> Tensor:
        return self.scores(state, view).argmax(-1)


__all__ = ["ScoringTeacher", "ScriptedTeacher", "Teacher"]

"""``spreadlab render``: evaluation episodes as an animation (GIF, or MP4 when ffmpeg is present).

Agents are discs of their true radius (0.15 world units), landmarks small black discs, each agent
trails its last few positions (fading); the corner shows the episode, the step and, while the
success condition of docs/metrics.md holds, a success marker.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from spreadlab.analysis.figure import color
from spreadlab.common.errors import InputError
from spreadlab.envs.config import LANDMARK_SIZE, VIEW_MARGIN
from spreadlab.eval.metrics import AGENT_SIZE, DELTA, Episodes, landmark_distances

TRAIL = 8
"""Steps of fading trail behind each agent."""


def success_steps(episodes: Episodes, delta: float = DELTA) -> np.ndarray:
    """``[E, T]`` bool: whether the success condition holds after each step."""
    from spreadlab.eval.metrics import is_success

    dist = landmark_distances(episodes.agent_pos, episodes.landmark_track)  # [E, T, N, L]
    e_count, t_count = dist.shape[:2]
    return np.array(
        [[is_success(dist[e, t], delta) for t in range(t_count)] for e in range(e_count)]
    )


def render(
    episodes: Episodes,
    out: Path,
    count: int = 3,
    fps: int = 8,
    title: str = "",
    say: Callable[[str], None] | None = None,
    arena: float = 1.0,
) -> Path:
    """Write the first ``count`` episodes to ``out`` (.gif, or .mp4 when ffmpeg is installed),
    on axes that fit a world of half-width ``arena`` (``Run.arena``)."""
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
    from matplotlib.artist import Artist
    from matplotlib.colors import to_rgba_array
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise InputError(f"output must end in .gif or .mp4, got {str(out)!r}")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise InputError("an .mp4 needs ffmpeg on PATH (apt-get install ffmpeg); use .gif")
    count = min(count, episodes.num_episodes)
    if count < 1:
        raise InputError("no episodes to render")
    t_count, n = episodes.agent_pos.shape[1], episodes.n_agents
    ok = success_steps(episodes.first(count))
    frames = [(e, t) for e in range(count) for t in range(t_count)]

    fig = Figure(figsize=(4.8, 4.8), layout="constrained")
    ax = fig.subplots()
    edge = VIEW_MARGIN * arena
    ax.set_xlim(-edge, edge)
    ax.set_ylim(-edge, edge)
    ax.set_aspect("equal")
    ax.set_xlabel("x (world units)")
    ax.set_ylabel("y (world units)")
    ax.set_title(title, fontsize=9)
    landmarks = [
        Circle((0, 0), LANDMARK_SIZE, color="black", zorder=2) for _ in range(episodes.n_landmarks)
    ]
    agents = [Circle((0, 0), AGENT_SIZE, color=color(i), alpha=0.75, zorder=3) for i in range(n)]
    for patch in (*landmarks, *agents):
        ax.add_patch(patch)
    trails = [ax.scatter([], [], s=8, color=color(i), zorder=1) for i in range(n)]
    label = ax.text(-0.97 * edge, 0.9 * edge, "", fontsize=9, va="top")
    mark = ax.text(0.97 * edge, 0.9 * edge, "", fontsize=10, va="top", ha="right", color="#2ca02c")

    def draw(frame: int) -> list[Artist]:
        e, t = frames[frame]
        for patch, xy in zip(landmarks, episodes.landmark_track[e, t], strict=True):
            patch.set_center(tuple(xy))
        start = max(0, t - TRAIL)
        for i in range(n):
            agents[i].set_center(tuple(episodes.agent_pos[e, t, i]))
            trails[i].set_offsets(episodes.agent_pos[e, start : t + 1, i])
            trails[i].set_alpha(None)
            fade = np.linspace(0.1, 0.6, t + 1 - start)
            trails[i].set_facecolor(to_rgba_array(color(i), alpha=fade).tolist())
        label.set_text(f"episode {e + 1}/{count}   step {t + 1}/{t_count}")
        mark.set_text("success" if ok[e, t] else "")
        return [*agents, *trails, label, mark]

    animation = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = PillowWriter(fps=fps) if suffix == ".gif" else FFMpegWriter(fps=fps)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}{suffix}")
    if say:
        say(f"rendering {len(frames)} frames of {count} episodes to {out}")
    try:
        animation.save(str(tmp), writer=writer, dpi=90)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return out

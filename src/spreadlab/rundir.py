"""A run directory on disk: its paths, status, config, metrics rows and saved episodes.

Training writes through this module and analysis reads through it, without torch or any
algorithm (``import spreadlab.rundir`` loads numpy and yaml only), so a report can be rebuilt
from folders copied off another machine. The format is documented in ``docs/run-directory.md``.
"""

from __future__ import annotations

import errno
import fcntl
import io
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml

from spreadlab.common import yamls
from spreadlab.common.errors import UserError
from spreadlab.common.files import atomic_write, stale_temp_files
from spreadlab.eval.metrics import Episodes

STEP_KEY = "train/env_steps"
"""The x axis of every training curve: joint env steps over all parallel envs."""
STATUSES = ("running", "finished", "failed", "interrupted")


class RunDirError(UserError, ValueError):
    """A run directory that cannot be read or used as asked (one line, exit status 2)."""


class RunPaths:
    """The files of a run directory."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.config = self.root / "config.yaml"
        self.metrics = self.root / "metrics.jsonl"
        self.status = self.root / "status.json"
        self.checkpoints = self.root / "checkpoints"
        self.eval = self.root / "eval"
        self.lock = self.root / ".lock"

    def is_run(self) -> bool:
        """Whether the folder holds a run (its ``config.yaml``)."""
        return self.config.is_file()

    def remove_stale_temp_files(self) -> list[Path]:
        """Delete the temporaries a crashed writer left (``common.files.stale_temp_files``)."""
        found = [
            p
            for folder in (self.root, self.checkpoints, self.eval)
            for p in stale_temp_files(folder)
        ]
        for path in found:
            path.unlink(missing_ok=True)
        return found


# ----------------------------------------------------------------------------- JSON and status


def to_json(value: Any, indent: int | None = None) -> str:
    """Strict JSON: non-finite floats (a metric with no data, e.g. time_to_success) become null."""
    return json.dumps(_finite_or_none(value), indent=indent, allow_nan=False)


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    return value


def write_json(path: Path, value: Any) -> None:
    """``value`` as indented strict JSON, written atomically."""
    atomic_write(path, (to_json(value, indent=2) + "\n").encode())


def read_json(path: Path) -> dict[str, Any]:
    """A JSON object from a file, or a RunDirError naming the file."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        raise RunDirError(f"{path}: not valid JSON") from None
    if not isinstance(data, dict):
        raise RunDirError(f"{path}: expected a JSON object")
    return data


def write_status(paths: RunPaths, state: str, **extra: Any) -> None:
    """``status.json``: one of ``STATUSES``, the time, and what the caller adds (a reason, the
    iteration, the final evaluation). Written atomically; where that fails (a full disk has no
    room for the new file), written over the old file in place, which needs no new blocks for
    a file this small; the first error is raised only if both fail."""
    assert state in STATUSES, state
    body = {"status": state, "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **extra}
    data = (to_json(body, indent=2) + "\n").encode()
    try:
        atomic_write(paths.status, data)
    except OSError as first:
        try:
            with open(paths.status, "r+b") as handle:
                handle.write(data)
                handle.truncate()
                handle.flush()
                os.fsync(handle.fileno())
        except OSError:
            raise first from None


def read_status(paths: RunPaths) -> dict[str, Any]:
    """The run's status, or {} where there is none (or it cannot be read)."""
    try:
        return dict(json.loads(paths.status.read_text()))
    except (OSError, ValueError, TypeError):
        return {}


def read_config(paths: RunPaths) -> dict[str, Any]:
    """``config.yaml`` as a plain mapping (not resolved: no algorithm is imported)."""
    try:
        config = yamls.safe_load(paths.config.read_text())
    except OSError as err:
        raise RunDirError(f"{paths.config}: cannot read ({err.strerror or err})") from None
    except yamls.DuplicateKeyError as err:
        raise RunDirError(f"{paths.config}: {err}") from None
    except (yaml.YAMLError, UnicodeDecodeError):
        raise RunDirError(f"{paths.config}: not valid YAML") from None
    config = config or {}
    if not isinstance(config, dict):
        raise RunDirError(f"{paths.config}: expected a mapping at the top level")
    return config


def save_config(paths: RunPaths, config: dict[str, Any]) -> None:
    """``config.yaml``: the resolved config as nested mappings, written atomically."""
    atomic_write(paths.config, yaml.safe_dump(config, sort_keys=False).encode())


def check_written_with(
    paths: RunPaths, now: dict[str, Any], then: dict[str, Any], what: str
) -> None:
    """The run directory's one consistency check: ``config.yaml``'s settings ``now`` against
    those ``what`` (a checkpoint, saved episodes) was written with, ``then`` (flat dotted keys;
    only ``then``'s keys are compared). A RunDirError naming config.yaml and each key that
    differs: config.yaml was edited after the run wrote its files."""
    differ = [key for key, value in then.items() if now.get(key) != value]
    if not differ:
        return
    shown = "; ".join(f"{key} is {now.get(key)!r} there, {then[key]!r} in {what}"
                      for key in differ[:3])  # fmt: skip
    more = f" (and {len(differ) - 3} more)" if len(differ) > 3 else ""
    raise RunDirError(
        f"{paths.config} does not match {what}: {shown}{more}; config.yaml was edited after "
        "the run wrote it: put it back, or train a new run with the new settings"
    )


def episode_settings(config: dict[str, Any]) -> dict[str, Any]:
    """What a run's saved episodes show of ``config.yaml`` (a plain mapping): the numbers of
    agents and landmarks, flat (``check_written_with``'s form)."""
    section = config.get("env")
    env: dict[str, Any] = section if isinstance(section, dict) else {}
    n = env.get("n_agents", 3)
    landmarks = env.get("n_landmarks")
    return {"env.n_agents": n, "env.n_landmarks": n if landmarks is None else landmarks}


def check_episodes(paths: RunPaths, config: dict[str, Any], episodes: Episodes, name: str) -> None:
    """``config.yaml`` against the episodes the run saved in ``name`` (``check_written_with``)."""
    then = {"env.n_agents": episodes.agent_pos.shape[2],
            "env.n_landmarks": episodes.landmark_pos.shape[-2]}  # fmt: skip
    check_written_with(paths, episode_settings(config), then, name)


# ----------------------------------------------------------------------------- metrics rows


@dataclass(frozen=True)
class Rows:
    """``metrics.jsonl`` as read back."""

    rows: list[dict[str, Any]]
    """Every whole row, in file order."""
    torn: bool
    """Whether a torn last line (a run killed mid-write) was left out."""


def read_rows(path: Path) -> Rows:
    """Every whole row of a metrics log. Only the last line may be torn (a crash mid-write);
    a bad line before it, or a line that is not an object, is a RunDirError."""
    if not path.is_file():
        return Rows([], torn=False)
    lines = path.read_text(errors="replace").splitlines()
    rows: list[dict[str, Any]] = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError:
            if number == len(lines):
                return Rows(rows, torn=True)
            raise RunDirError(f"{path}: line {number} is not JSON") from None
        if not isinstance(row, dict):
            raise RunDirError(f"{path}: line {number} is not a JSON object")
        rows.append(row)
    return Rows(rows, torn=False)


def write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    """Replace the metrics log by ``rows`` (atomically)."""
    atomic_write(path, "".join(to_json(r) + "\n" for r in rows).encode())


def append_row(log: IO[str], row: dict[str, Any]) -> None:
    """One row at the end of an open metrics log, on disk before this returns."""
    log.write(to_json(row) + "\n")
    log.flush()
    os.fsync(log.fileno())


def keep_copy(path: Path, why: str) -> Path | None:
    """Copy a file beside itself as ``<name>.<why>-<time>`` (nothing is ever overwritten);
    returns the copy, or None where there was nothing to keep."""
    if not path.is_file() or path.stat().st_size == 0:
        return None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    copy = path.with_name(f"{path.name}.{why}-{stamp}")
    n = 1
    while copy.exists():
        n += 1
        copy = path.with_name(f"{path.name}.{why}-{stamp}-{n}")
    atomic_write(copy, path.read_bytes())
    return copy


# ----------------------------------------------------------------------------- episodes


def save_episodes(path: Path, episodes: Episodes) -> None:
    """Evaluation episodes as one compressed archive (positions, actions, rewards, probs)."""
    arrays: dict[str, Any] = {
        "agent_pos": episodes.agent_pos,
        "landmark_pos": episodes.landmark_pos,
        "rewards": episodes.rewards,
        "actions": episodes.actions,
    }
    for name in ("probs", "deliveries", "delivery_steps"):
        if getattr(episodes, name) is not None:
            arrays[name] = getattr(episodes, name)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    atomic_write(path, buffer.getvalue())


def load_episodes(path: Path) -> Episodes:
    """What ``save_episodes`` wrote (no pickled objects are loaded)."""
    with np.load(path, allow_pickle=False) as data:
        return Episodes(
            agent_pos=data["agent_pos"],
            landmark_pos=data["landmark_pos"],
            rewards=data["rewards"],
            actions=data["actions"],
            probs=data.get("probs"),
            deliveries=data.get("deliveries"),
            delivery_steps=data.get("delivery_steps"),
        )


# ----------------------------------------------------------------------------- the lock


NO_LOCKS = {errno.ENOLCK, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP}
"""What ``flock`` says on a file system that has no locks."""


class RunLock:
    """One writer per run directory: an exclusive ``flock`` on ``<run>/.lock`` for as long as a
    run trains. The kernel drops it when the holder exits however it exits (SIGKILL too), so a
    crashed run never leaves a lock behind. The file holds the holder's PID, for the message.
    Where the file system has no locks (Lustre without ``-o flock``, some NFS mounts) the run
    goes on unlocked and ``unsupported`` says why, for the caller to tell the user."""

    def __init__(self, paths: RunPaths) -> None:
        self.paths = paths
        self.unsupported: str | None = None
        self._handle: IO[str] | None = None

    def __enter__(self) -> RunLock:
        self.paths.root.mkdir(parents=True, exist_ok=True)
        handle = open(self.paths.lock, "a+")  # held until __exit__
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            handle.close()
            raise RunDirError(
                f"{self.paths.root} is in use: locked by process {holder} "
                "(one run may train in a directory at a time)"
            ) from None
        except OSError as err:
            handle.close()
            if err.errno not in NO_LOCKS:
                raise
            self.unsupported = err.strerror or str(err)
            return self
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        self._handle = handle
        return self

    def __exit__(self, *_: Any) -> None:
        if self._handle is not None:
            self._handle.close()  # closing drops the flock
            self._handle = None


__all__ = [
    "STATUSES",
    "STEP_KEY",
    "Rows",
    "RunDirError",
    "RunLock",
    "RunPaths",
    "append_row",
    "check_episodes",
    "check_written_with",
    "keep_copy",
    "load_episodes",
    "read_config",
    "read_json",
    "read_rows",
    "read_status",
    "save_config",
    "save_episodes",
    "to_json",
    "write_json",
    "write_rows",
    "write_status",
]

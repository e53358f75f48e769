"""Checkpoints that survive crashes: atomic writes, a checksum verified before loading, safe loads.

Layout inside a run's ``checkpoints/``: ``ckpt_<iteration:08d>.pt`` with a sidecar
``ckpt_<iteration:08d>.sha256`` holding the SHA-256 of the ``.pt`` bytes. A write goes to a
temporary file in the same folder, is fsynced, renamed into place, and the folder fsynced; the
sidecar is written last the same way, so a checkpoint without a matching sidecar was never
finished. Loading verifies the checksum and uses ``torch.load(weights_only=True)`` (no pickled
code runs). Old checkpoints are deleted only after the new one has been read back and verified.
"""

from __future__ import annotations

import hashlib
import io
import random
import re
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spreadlab.common.errors import UserError
from spreadlab.common.files import atomic_write

PATTERN = re.compile(r"^ckpt_(\d{8})\.pt$")


class CheckpointError(UserError, ValueError):
    """A checkpoint that cannot be used (missing, truncated, corrupted, or not ours)."""


def rng_states() -> dict[str, Any]:
    """torch, numpy and python generator states, in types ``weights_only`` loading accepts."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": str(kind),
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached": float(cached),
        },
        "python": {"version": int(version), "internal": list(internal), "gauss": gauss},
    }


def set_rng_states(states: dict[str, Any]) -> None:
    """Restore what ``rng_states`` captured."""
    torch.set_rng_state(states["torch"])
    n = states["numpy"]
    np.random.set_state(
        (n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"])
    )
    p = states["python"]
    random.setstate((p["version"], tuple(p["internal"]), p["gauss"]))


def checkpoint_path(folder: Path, iteration: int) -> Path:
    return folder / f"ckpt_{iteration:08d}.pt"


def save_checkpoint(folder: Path, iteration: int, payload: dict[str, Any], keep: int = 2) -> Path:
    """Write ``payload`` as the checkpoint of ``iteration``; then prune to the newest ``keep``.

    Refuses (``CheckpointError``) a payload with a non-finite floating-point tensor, so a
    diverged run never leaves a poisoned checkpoint behind.
    """
    bad = _first_non_finite(payload)
    if bad is not None:
        raise CheckpointError(f"not saving checkpoint {iteration}: {bad} is not finite")
    folder.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    path = checkpoint_path(folder, iteration)
    atomic_write(path, data)
    atomic_write(path.with_suffix(".sha256"), hashlib.sha256(data).hexdigest().encode() + b"\n")
    load_checkpoint(path)  # read back and verify before anything older goes
    for stale in prunable(folder, iteration, keep):
        stale.unlink(missing_ok=True)
        stale.with_suffix(".sha256").unlink(missing_ok=True)
    return path


def prunable(folder: Path, iteration: int, keep: int) -> list[Path]:
    """Checkpoints to delete once ``iteration``'s has verified: every one numbered above it (an
    abandoned timeline, e.g. a torn file from before a resume) and all but the newest ``keep``
    at or below it. The one just written is never among them."""
    found = list_checkpoints(folder)
    newer = [p for p in found if _number(p) > iteration]
    older = [p for p in found if _number(p) <= iteration]
    return newer + older[: max(len(older) - max(keep, 1), 0)]


def _number(path: Path) -> int:
    match = PATTERN.match(path.name)
    return int(match.group(1)) if match else -1


def load_checkpoint(path: Path) -> dict[str, Any]:
    """A verified checkpoint's payload, or ``CheckpointError`` saying why not."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise CheckpointError(f"{path.name}: cannot read ({err.strerror or err})") from None
    try:
        expected = path.with_suffix(".sha256").read_text().strip()
    except OSError:
        raise CheckpointError(f"{path.name}: no checksum file (the write never finished)") from None
    if hashlib.sha256(data).hexdigest() != expected:
        raise CheckpointError(f"{path.name}: checksum mismatch (truncated or corrupted)")
    try:
        with warnings.catch_warnings():  # torch's own notes on a file it refuses: said below
            warnings.simplefilter("ignore")
            payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:
        raise CheckpointError(f"{path.name}: unreadable ({type(err).__name__})") from None
    if not isinstance(payload, dict):
        raise CheckpointError(f"{path.name}: not a spreadlab checkpoint")
    return payload


def list_checkpoints(folder: Path) -> list[Path]:
    """Checkpoint files in ``folder``, oldest first (by iteration)."""
    if not folder.is_dir():
        return []
    return sorted((p for p in folder.iterdir() if PATTERN.match(p.name)), key=_number)


def newest_first(folder: Path) -> Iterator[tuple[Path, dict[str, Any] | CheckpointError]]:
    """Every checkpoint, newest first, each with its verified payload or why it failed to
    verify; each is read only when the caller asks for the next."""
    for path in reversed(list_checkpoints(folder)):
        try:
            yield path, load_checkpoint(path)
        except CheckpointError as err:
            yield path, err


def checkpoint_iteration(path: Path) -> int:
    """The iteration a checkpoint file is of, from its name."""
    return _number(path)


def latest_valid(
    folder: Path, refused: list[str] | None = None
) -> tuple[Path, dict[str, Any], list[str]] | None:
    """The newest checkpoint that verifies, its payload, and why newer ones were refused; None
    where none does. ``refused``, where given, receives each refusal as it is found (so a
    caller that finds none can say why without reading the files again)."""
    refused = [] if refused is None else refused
    for path, found in newest_first(folder):
        if not isinstance(found, CheckpointError):
            return path, found, refused
        refused.append(str(found))
    return None


def why_none_valid(refused: list[str]) -> str:
    """``latest_valid``'s refusals in one line (each file and its reason, newest first)."""
    return "; ".join(refused) if refused else "no checkpoint files"


def _first_non_finite(tree: Any, prefix: str = "") -> str | None:
    if isinstance(tree, torch.Tensor):
        if tree.is_floating_point() and not bool(torch.isfinite(tree).all()):
            return prefix or "a tensor"
        return None
    if isinstance(tree, dict):
        for key, value in tree.items():
            found = _first_non_finite(value, f"{prefix}.{key}" if prefix else str(key))
            if found:
                return found
    if isinstance(tree, (list, tuple)):
        for i, value in enumerate(tree):
            found = _first_non_finite(value, f"{prefix}[{i}]")
            if found:
                return found
    return None

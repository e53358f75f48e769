"""Checkpoint files: atomic, verified, pruned only after the new one verifies, never non-finite."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import torch

from spreadlab.common.checkpoint import (
    CheckpointError,
    latest_valid,
    list_checkpoints,
    load_checkpoint,
    rng_states,
    save_checkpoint,
    set_rng_states,
)


def payload(x: float = 1.0) -> dict:
    return {"weights": {"w": torch.full((3,), x)}, "iteration": 1, "note": "ok"}


def test_round_trip_and_pruning(tmp_path):
    for i in range(1, 5):
        save_checkpoint(tmp_path, i, payload(i), keep=2)
    names = [p.name for p in list_checkpoints(tmp_path)]
    assert names == ["ckpt_00000003.pt", "ckpt_00000004.pt"]
    path, loaded, refused = latest_valid(tmp_path)
    assert path.name == "ckpt_00000004.pt" and refused == []
    assert loaded["weights"]["w"].tolist() == [4.0] * 3
    assert not list(tmp_path.glob(".*tmp*")), "no temporary files left behind"


@pytest.mark.parametrize("damage", ["truncate", "flip", "no_checksum"])
def test_damaged_checkpoint_is_refused_and_the_previous_one_used(tmp_path, damage):
    save_checkpoint(tmp_path, 1, payload(1.0))
    newest = save_checkpoint(tmp_path, 2, payload(2.0))
    data = newest.read_bytes()
    if damage == "truncate":
        newest.write_bytes(data[: len(data) // 2])
    elif damage == "flip":
        newest.write_bytes(data[:100] + bytes([data[100] ^ 0xFF]) + data[101:])
    else:
        newest.with_suffix(".sha256").unlink()
    with pytest.raises(CheckpointError, match=r"ckpt_00000002\.pt: "):
        load_checkpoint(newest)
    path, loaded, refused = latest_valid(tmp_path)
    assert path.name == "ckpt_00000001.pt" and loaded["weights"]["w"][0] == 1.0
    assert len(refused) == 1 and "ckpt_00000002.pt" in refused[0]


def test_non_finite_payload_is_never_written(tmp_path):
    bad = payload()
    bad["weights"]["w"][1] = float("nan")
    with pytest.raises(CheckpointError, match=r"weights\.w is not finite"):
        save_checkpoint(tmp_path, 1, bad)
    assert list_checkpoints(tmp_path) == []


def test_code_in_a_checkpoint_is_not_run(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned > " + str(tmp_path / "pwned"),))

    import hashlib
    import io

    buffer = io.BytesIO()
    torch.save({"x": Evil()}, buffer)
    path = tmp_path / "ckpt_00000001.pt"
    path.write_bytes(buffer.getvalue())
    path.with_suffix(".sha256").write_text(hashlib.sha256(buffer.getvalue()).hexdigest())
    with pytest.raises(CheckpointError, match="unreadable"):
        load_checkpoint(path)
    assert not (tmp_path / "pwned").exists()


def test_rng_states_round_trip():
    states = rng_states()
    expected = (torch.rand(3), np.random.rand(3), random.random())
    torch.rand(5), np.random.rand(5), random.random()
    set_rng_states(states)
    assert torch.equal(torch.rand(3), expected[0])
    assert np.array_equal(np.random.rand(3), expected[1]) and random.random() == expected[2]


def test_kill_during_writes_leaves_a_valid_checkpoint(tmp_path):
    # A child writes ~8 MB checkpoints as fast as it can; we SIGKILL it at random moments.
    script = textwrap.dedent(f"""
        import torch, pathlib
        from spreadlab.common.checkpoint import save_checkpoint
        folder = pathlib.Path({str(tmp_path)!r})
        i = 0
        while True:
            i += 1
            save_checkpoint(folder, i, {{"w": torch.full((2_000_000,), float(i))}}, keep=2)
            print(i, flush=True)
    """)
    rng = random.Random(0)
    for _ in range(3):
        child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        assert child.stdout is not None
        child.stdout.readline()  # at least one checkpoint exists
        time.sleep(rng.uniform(0.0, 0.3))
        child.send_signal(signal.SIGKILL)
        child.wait()
        found = latest_valid(tmp_path)
        assert found is not None
        path, loaded, _ = found
        assert float(loaded["w"][0]) == int(path.stem.split("_")[1])


def test_pruning_never_deletes_the_checkpoint_just_written(tmp_path):
    save_checkpoint(tmp_path, 10, payload(10.0), keep=1)
    # A torn file from an abandoned timeline, numbered above what resume continues from.
    (tmp_path / "ckpt_00000020.pt").write_bytes(b"torn")
    save_checkpoint(tmp_path, 15, payload(15.0), keep=1)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["ckpt_00000015.pt"]
    path, loaded, _ = latest_valid(tmp_path)
    assert path.name == "ckpt_00000015.pt" and loaded["weights"]["w"][0] == 15.0

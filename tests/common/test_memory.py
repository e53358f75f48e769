"""Keeping freed memory: when the user has chosen malloc's behaviour, and the page faults saved.

``keep_freed_memory`` changes malloc for the whole process, once, so every test that calls it runs
in a fresh Python process, with none of the user's malloc settings in its environment.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

import spreadlab
from spreadlab.common.memory import OPT_OUT, USER_CHOICES, user_chose_malloc

glibc = pytest.mark.skipif(
    sys.platform != "linux" or platform.libc_ver()[0] != "glibc",
    reason="keep_freed_memory sets glibc's malloc thresholds: Linux with glibc only",
)


def run_python(code: str, **env: str) -> dict:
    """Run ``code`` in a fresh interpreter on this checkout and read the JSON it prints."""
    clean = {
        name: value
        for name, value in os.environ.items()
        if not name.startswith("MALLOC_") and name not in ("GLIBC_TUNABLES", "LD_PRELOAD")
    }
    clean["PYTHONPATH"] = str(Path(spreadlab.__file__).parents[1])  # this checkout's package
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        env={**clean, **env},
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.splitlines()[-1])


def test_the_users_own_malloc_settings_are_recognised():
    assert not user_chose_malloc({})
    for name in USER_CHOICES:
        assert user_chose_malloc({name: "0"}), name
    assert user_chose_malloc({"GLIBC_TUNABLES": "glibc.malloc.trim_threshold=1"})
    assert not user_chose_malloc({"GLIBC_TUNABLES": "glibc.pthread.rseq=0"})
    assert user_chose_malloc({"LD_PRELOAD": "/usr/lib/libjemalloc.so.2"})
    assert not user_chose_malloc({"LD_PRELOAD": "/usr/lib/libfoo.so"})
    assert user_chose_malloc({OPT_OUT: "0"})  # spreadlab told to leave malloc alone
    assert not user_chose_malloc({OPT_OUT: "1"})


BURSTS = """
import ctypes, json, resource
import torch
from spreadlab.common.memory import keep_freed_memory

ctypes.CDLL(None).prctl(41, 1, 0, 0, 0)  # PR_SET_THP_DISABLE: one fault a page, no huge pages
TENSORS, BYTES, GROWTH = 32, 5 * 2**20, 8 * 2**10
bursts = 0

def burst():
    # Minor page faults, and pages, while a burst's tensors are filled (freed on return).
    global bursts
    bursts += 1
    size = BYTES + bursts * GROWTH
    start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    tensors = [torch.ones(size // 4) for _ in range(TENSORS)]
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start
    return {"faults": faults, "pages": TENSORS * size // resource.getpagesize()}

for _ in range(3):
    burst()
before = burst()
kept = keep_freed_memory()
for _ in range(3):
    burst()
print(json.dumps({"kept": kept, "before": before, "after": burst()}))
"""


@glibc
def test_freed_tensors_pages_are_reused_without_page_faults():
    """Bursts of 32 tensors of 5 MiB (160 MiB, every page touched by ``torch.ones``), each made
    and freed, the same before and after ``keep_freed_memory``: the fourth burst is counted.

    Each burst's tensors are 8 KiB larger than the last's, as a training run's sizes vary. Before
    the call every page of every burst is a fresh one, faulted in on its first touch: glibc raises
    its mmap threshold to the size of the largest mapped block freed, so each new tensor is just
    over it, gets a mapping of its own, and is unmapped when freed. (A burst repeated exactly
    would come from the heap, and fault or not as the heap's free top was trimmed or not, which
    varies from run to run.)

    After the call the tensors come from the heap and stay in it when freed, so each burst reuses
    the last's pages, bar the 256 KiB it grew by. The first bursts may still grow the heap by a
    tensor or two, as small blocks between the tensors split the free space, so three go first.
    """
    found = run_python(BURSTS)
    before, after = found["before"], found["after"]
    assert found["kept"]
    assert before["faults"] > 0.5 * before["pages"], found
    assert after["faults"] < 0.1 * after["pages"], found


@glibc
def test_a_second_call_keeps_the_first_calls_answer():
    code = (
        "import json, os\n"
        "from spreadlab.common.memory import keep_freed_memory\n"
        "first = keep_freed_memory()\n"
        "os.environ['MALLOC_TRIM_THRESHOLD_'] = '0'  # a call that looked again would say False\n"
        "print(json.dumps([first, keep_freed_memory()]))\n"
    )
    assert run_python(code) == [True, True]


@glibc
@pytest.mark.parametrize(
    "env",
    [{"MALLOC_TRIM_THRESHOLD_": "134217728"}, {"GLIBC_TUNABLES": "glibc.malloc.trim_threshold=0"}],
)
def test_the_users_own_malloc_settings_are_left_alone(env):
    code = (
        "import json\n"
        "from spreadlab.common.memory import keep_freed_memory\n"
        "print(json.dumps(keep_freed_memory()))\n"
    )
    assert run_python(code, **env) is False

"""Where a results file's figures come from: the command as typed, the commit, the machine."""

from __future__ import annotations

import json
import re

from spreadlab.analysis.tables import source_line
from spreadlab.common.provenance import command_line, git_commit, machine, write_results


def test_the_command_reads_as_a_user_would_type_it():
    assert command_line(["/x/.venv/bin/spreadlab", "tune", "qmix", "--seeds", "100"]) == (
        "spreadlab tune qmix --seeds 100"
    )
    assert command_line(["/x/src/spreadlab/cli.py", "bench", "env"]) == "spreadlab bench env"
    assert command_line(["benchmarks/algos.py", "--out", "a b.json"]) == (
        "python benchmarks/algos.py --out 'a b.json'"  # quoted: it can be pasted back
    )
    # A variable for the reader to set stays a variable; other dollars are quoted.
    assert command_line(["b.py", "--src", "$JAXMARL_SRC", "--x", "$(rm)"]) == (
        "python b.py --src $JAXMARL_SRC --x '$(rm)'"
    )


def test_the_commit_and_the_machine():
    commit = git_commit()
    assert commit is None or re.fullmatch(r"[0-9a-f]{40}(\+dirty)?", commit)
    found = machine("cpu")
    assert found["cpus"] >= 1 and found["device"] == "cpu" and found["cpu_model"]


def test_the_commit_is_the_one_the_process_started_from(monkeypatch):
    from spreadlab.common import provenance

    monkeypatch.setattr(provenance, "COMMIT_AT_START", "a" * 40)
    monkeypatch.setattr(provenance, "git_commit", lambda: "b" * 40)  # the checkout moved on
    found = provenance.provenance(["spreadlab", "x"])
    assert found["commit"] == "a" * 40 and found["commit_at_write"] == "b" * 40
    monkeypatch.setattr(provenance, "git_commit", lambda: "a" * 40)
    assert "commit_at_write" not in provenance.provenance(["spreadlab", "x"])


def test_a_results_file_holds_the_figures_and_their_source(tmp_path):
    path = write_results(tmp_path / "new" / "r.json", {"rows": [1, 2]}, ["spreadlab", "x"])
    data = json.loads(path.read_text())
    assert data["rows"] == [1, 2] and data["command"] == "spreadlab x"
    assert {"commit", "date", "machine"} <= set(data)
    line = source_line(data, "r.json")
    assert line.startswith("From `r.json`, written by `spreadlab x`")
    assert f"{data['machine']['cpus']} CPU cores, {data['machine']['cpu_model']}, torch" in line

"""Generated tables: the repository's docs match their results files, and a stale or broken
region is found, named and never half-written."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from spreadlab.analysis.tables import (
    TEXT,
    TableError,
    cell,
    markdown,
    render,
    short,
    stale,
    table,
    write_all,
)

ROOT = Path(__file__).resolve().parents[2]
TABLE = table(
    [("case", "label", TEXT), ("env steps", "env_steps", "{:,}"), ("peak RSS", "rss", "{:,.0f} MB"),
     ("success / coverage", "score", "{success:.3f} / {coverage:.3f}")],
    [{"label": "N = 6", "env_steps": 4_000_000, "rss": None,
      "score": {"success": 0.372, "coverage": 0.7931}, "unused": [1, 2]}],
)  # fmt: skip
RESULTS = {
    "command": "python benchmarks/scaling.py --cases n6",
    "commit": "0123456789abcdef",
    "date": "2026-12-17T10:00:00+0000",
    "machine": {"cpus": 2, "torch_threads": 2, "torch": "2.13.0+cpu"},
    "tables": {"scaling-targets": TABLE},
}


def repo(tmp_path: Path, doc: str) -> Path:
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "t.json").write_text(json.dumps(RESULTS))
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text(doc)
    return tmp_path


def test_the_repository_docs_match_their_results_files():
    assert stale(ROOT) == []
    # The docs hold generated tables at all (the check above passes on none).
    regions = [p for p in (ROOT / "docs").glob("*.md") if "<!-- table: " in p.read_text()]
    assert regions, "no generated table in docs/"


def test_every_results_file_holds_the_tables_its_command_draws_from_its_figures():
    # A figure edited by hand, or a result_tables changed without its files measured again, is
    # caught here; the docs-match test then holds the docs to the stored tables.
    from tests.benchmark_scripts import SCRIPTS, load_benchmark

    script = load_benchmark("tables", SCRIPTS)
    differ = []
    for path in sorted((ROOT / "results").glob("*.json")):
        data = json.loads(path.read_text())
        if script.drawn(data) != data.get("tables"):
            differ.append(path.name)
    assert differ == []  # python scripts/tables.py --redraw draws them again
    with pytest.raises(TableError, match="not a command whose tables can be drawn again"):
        script.result_tables_of("python /elsewhere/x.py")


def test_every_results_file_names_a_command_a_reader_can_rerun_from_the_repository():
    # An absolute path is of the machine that measured (its scratch folders), not the reader's.
    absolute = {}
    for path in sorted((ROOT / "results").glob("*.json")):
        command = json.loads(path.read_text()).get("command", "")
        if any(word.startswith("/") for word in command.split()):
            absolute[path.name] = command
    assert absolute == {}


MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:tmp|work|home|root|Users|mnt|var|opt|srv)/[^\s`'\")]*")
"""A path of the machine that measured (a scratch folder, a home): no reader has it."""


def test_no_path_of_a_machine_in_the_readme_docs_or_results():
    found = []
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    files += sorted(p for p in (ROOT / "results").rglob("*") if p.is_file())
    for path in files:
        text = path.read_text(errors="replace")
        found += [f"{path.relative_to(ROOT)}: {m.group(0)}" for m in MACHINE_PATH.finditer(text)]
    assert found == []
    assert MACHINE_PATH.search("python x.py --out /tmp/scratch/a")  # the pattern finds one
    assert not MACHINE_PATH.search("see docs/training.md and runs/tmp/a")


def test_a_region_is_rendered_with_its_source_line(tmp_path):
    root = repo(
        tmp_path, "x\n<!-- table: scaling-targets results/t.json -->\nold\n<!-- /table -->\ny\n"
    )
    assert stale(root) == ["docs/a.md: table scaling-targets (results/t.json)"]
    assert write_all(root) == ["docs/a.md"]
    text = (root / "docs" / "a.md").read_text()
    assert text.startswith(
        "x\n<!-- table: scaling-targets results/t.json -->\nFrom `results/t.json`"
    )
    assert "at commit 0123456 on 2026-12-17 (2 CPU cores, torch 2.13.0+cpu)." in text
    # The hand-computed table: text left, figures right; no RSS recorded shows as "-".
    assert text.endswith(
        "\n\n| case | env steps | peak RSS | success / coverage |\n|---|---:|---:|---:|\n"
        "| N = 6 | 4,000,000 | - | 0.372 / 0.793 |\n<!-- /table -->\ny\n"
    )
    assert stale(root) == [] and write_all(root) == []


def test_a_bad_region_is_named_and_nothing_is_written(tmp_path):
    good = "<!-- table: scaling-targets results/t.json -->\nold\n<!-- /table -->\n"
    root = repo(tmp_path, good)
    (root / "docs" / "b.md").write_text("<!-- table: nope results/t.json -->\n<!-- /table -->\n")
    with pytest.raises(TableError, match=r"docs/b.md: results/t.json: no table 'nope' \(its "
                       r"tables: scaling-targets\)"):  # fmt: skip
        write_all(root)
    assert (root / "docs" / "a.md").read_text() == good
    with pytest.raises(TableError, match=r"results/missing\.json: no such results file"):
        render("scaling-targets", "results/missing.json", root)
    # A results file written before its command wrote tables has none to draw.
    (root / "results" / "old.json").write_text(json.dumps({"command": "x", "rows": []}))
    with pytest.raises(TableError, match=r"results/old\.json: no table 'a' \(its tables: none\)"):
        render("a", "results/old.json", root)
    # A table that cannot be drawn is named with its column.
    bad = {**TABLE, "columns": [["env steps", "env_steps", "{:.3q}"]]}
    (root / "results" / "bad.json").write_text(json.dumps({"tables": {"b": bad}}))
    with pytest.raises(TableError, match=r"results/bad\.json: table b cannot be drawn "
                       r"\(column 'env steps': 4000000 by '\{:\.3q\}'"):  # fmt: skip
        render("b", "results/bad.json", root)


@pytest.mark.parametrize(
    "doc",
    [
        "<!-- table: scaling-targets results/t.json -->\nkeep me\n",  # never closed
        "<!-- table: scaling-targets results/t.json -->\na\n<!-- table: scaling-targets "
        "results/t.json -->\nb\n<!-- /table -->\n",  # a rewrite would swallow "a"
        "text\n<!-- /table -->\n",
    ],
)
def test_unmatched_markers_are_refused_before_anything_is_rewritten(tmp_path, doc):
    root = repo(tmp_path, doc)
    with pytest.raises(TableError, match=r"docs/a\.md"):
        write_all(root)
    with pytest.raises(TableError, match=r"docs/a\.md"):
        stale(root)
    assert (root / "docs" / "a.md").read_text() == doc


def test_a_dirty_tree_keeps_its_mark():
    assert short("0123456789abcdef+dirty") == "0123456+dirty" and short(None) == ""


def test_the_script_checks_then_rewrites(tmp_path):
    root = repo(tmp_path, "<!-- table: scaling-targets results/t.json -->\n<!-- /table -->\n")

    def script(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, str(ROOT / "scripts" / "tables.py"), "--root", str(root), *args],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip

    check = script("--check")
    assert check.returncode == 1 and "stale: docs/a.md: table scaling-targets" in check.stdout
    assert script().stdout == "rewrote docs/a.md\n"
    assert script("--check").returncode == 0
    (root / "results" / "t.json").write_text("{")
    broken = script()
    assert broken.returncode == 2 and broken.stderr.startswith(
        "tables: error: docs/a.md: results/t.json: not JSON"
    )
    assert broken.stderr.count("\n") == 1


def test_a_table_keeps_only_its_columns_and_fails_where_it_is_written():
    assert TABLE["rows"] == [{"label": "N = 6", "env_steps": 4_000_000, "rss": None,
                              "score": {"success": 0.372, "coverage": 0.7931}}]  # fmt: skip
    assert TABLE["notes"] == []
    with pytest.raises(ValueError, match="column 'x'"):
        table([("x", "x", "{:,}")], [{"x": {"a": 1}}])  # an object needs its fields by name
    with pytest.raises(ValueError, match=r"\[header, key, format\]"):
        markdown({"columns": [["x", "x"]], "rows": []})


@pytest.mark.parametrize(
    ("value", "fmt", "drawn"),
    [
        (1234567.89, "{:,.0f}", "1,234,568"),
        (0.00042, "{:.1e}", "4.2e-04"),
        ({"mean": 0.8554, "std": 0.011}, "{mean:.3f} ± {std:.3f}", "0.855 ± 0.011"),
        ("**c1**", "{:.3f}", "**c1**"),  # a cell its command wrote whole
        ("fast", TEXT, "fast"),
        (None, "{:.3f}", "-"),
        (float("nan"), "{:.3f}", "-"),  # as a results file saves it: null
        (7, "{:d}", "7"),
    ],
)
def test_a_cell_is_drawn_by_its_columns_format(value, fmt, drawn):
    assert cell(value, fmt) == drawn


def test_notes_follow_the_table_after_a_blank_line():
    spec = table([("N", "n", "{:d}")], [{"n": 3}, {}], notes=["- met: x", "Grows as N^1.02."])
    assert markdown(spec) == ["| N |", "|---:|", "| 3 |", "| - |", "", "- met: x",
                              "Grows as N^1.02."]  # fmt: skip

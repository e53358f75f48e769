"""The README a newcomer reads: short, the two quick-start commands near the top (and CI's
command one of them), its picture committed and small, every link to a file that exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def test_the_readme_is_short_with_both_commands_near_the_top():
    lines = README.read_text().splitlines()
    assert len(lines) <= 160, len(lines)
    top = "\n".join(lines[:40])
    assert "bash scripts/run.sh" in top and "bash scripts/test.sh" in top
    ci = [x for x in (ROOT / ".ci" / "run").read_text().splitlines() if x and x[0] != "#"]
    assert ci == ["bash scripts/test.sh"]


def test_the_readme_s_links_and_picture_exist():
    text = README.read_text()
    targets = re.findall(r"\]\(([^)#]+)\)", text)
    assert targets, "no links"
    missing = [t for t in targets if not t.startswith("http") and not (ROOT / t).exists()]
    assert missing == []
    (gif,) = re.findall(r"!\[[^\]]*\]\(([^)]+\.gif)\)", text)
    assert (ROOT / gif).stat().st_size < 2 * 2**20  # small enough to commit
    assert (ROOT / gif).read_bytes()[:6] in (b"GIF87a", b"GIF89a")

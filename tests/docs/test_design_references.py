"""The repository carries its own design: code and docs cite docs/design.md sections that exist,
and nothing cites a specification the repository does not ship."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _tracked(*patterns: str) -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", *patterns], cwd=ROOT, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked files cannot be listed")
    return [ROOT / name for name in out.stdout.split() if (ROOT / name).is_file()]


def _sections() -> list[str]:
    text = (ROOT / "docs" / "design.md").read_text()
    return [m.group(1).strip() for m in re.finditer(r"^#{2,3} (.+)$", text, flags=re.M)]


def test_no_reference_to_an_unshipped_spec():
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in _tracked("*.py", "*.md", "Makefile", "*.sh")
            if p != Path(__file__).resolve()
            for i, line in enumerate(p.read_text().splitlines(), 1) if re.search(r"\bSPEC\b", line)]
    assert hits == [], f"SPEC references (cite docs/design.md sections instead): {hits}"


def test_every_design_reference_names_an_existing_section():
    sections = _sections()
    assert {"Network", "Losses", "Post-processing", "Evaluation", "Frames and the ACPA chain"} <= set(sections)
    cited, bad = 0, []
    for path in _tracked("*.py", "*.md"):
        for match in re.finditer(r"docs/design\.md,\s+([A-Za-z][^\n]*)", path.read_text()):
            cited += 1
            text = " ".join(match.group(1).split()).strip('"')
            if not any(text.startswith(title) for title in sections):
                bad.append(f"{path.relative_to(ROOT)}: {match.group(0)[:80]!r}")
    assert cited >= 40 and bad == [], bad

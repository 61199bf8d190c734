"""Every test file the documentation cites (``tests/....py`` in a tracked Markdown file) exists, so
the docs cannot point at a test that moved."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TEST_PATH = re.compile(r"(?<![\w/.])tests/[\w/.-]*?\w\.py\b")


def _tracked_markdown() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "*.md"], cwd=ROOT, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked Markdown files cannot be listed")
    return [ROOT / name for name in out.stdout.split() if (ROOT / name).is_file()]


def test_the_pattern_finds_test_paths_in_prose():
    text = "see `tests/lcps_model/nn/test_a.py::test_b`, tests/docs/test_c.py. Not mytests/x.py or a/tests/y.py"
    assert TEST_PATH.findall(text) == ["tests/lcps_model/nn/test_a.py", "tests/docs/test_c.py"]


def test_every_cited_test_file_exists():
    cited, missing = 0, []
    for doc in _tracked_markdown():
        for number, line in enumerate(doc.read_text().splitlines(), 1):
            for path in TEST_PATH.findall(line):
                cited += 1
                if not (ROOT / path).is_file():
                    missing.append(f"{doc.relative_to(ROOT)}:{number}: {path}")
    assert cited >= 5, f"only {cited} test paths cited in the docs; is the pattern still right?"
    assert missing == [], "docs cite test files that do not exist (moved or renamed?):\n" + "\n".join(missing)

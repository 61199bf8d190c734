"""The README's notebook example runs as written (pyarrow + pandas only) on shards the prep writes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.prep import app

REPO = Path(__file__).resolve().parents[1]


def _notebook_block() -> str:
    blocks = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), flags=re.S)
    matching = [b for b in blocks if "pairs.merge" in b]
    if len(matching) != 1:
        raise AssertionError(f"README.md should hold exactly one notebook example joining alignment to points, found {len(matching)}")
    return matching[0]


def test_readme_notebook_example_runs(tmp_path: Path, fake_nuscenes, capsys: pytest.CaptureFixture) -> None:
    root = fake_nuscenes(scenes=(("scene-0061", 2),))
    out = tmp_path / "shards"
    result = CliRunner().invoke(app, ["nuscenes", "--root", str(root), "--out", str(out), "--split", "mini_train", "--allow-partial-split",
                                      "--no-progress"])
    assert result.exit_code == 0, result.output
    code = _notebook_block().replace('Path("demo_out/shards/train")', f"Path({str(out)!r})")
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    joined, pairs = namespace["joined"], namespace["pairs"]
    assert len(joined) == len(pairs) > 0
    assert joined["x"].notna().all()  # every pair found its point
    assert joined["challenge"].between(0, 16).all()
    assert "CAM_FRONT" in capsys.readouterr().out

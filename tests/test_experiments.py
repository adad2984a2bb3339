"""`make experiments` keeps working: its fast section runs into a temporary folder."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]


def test_template_section_runs(tmp_path):
    # section 1 needs only data/samples (no ../shared), and runs in seconds
    out = subprocess.run(
        [sys.executable, str(REPO / "docs" / "experiments.py"), "--sections", "1",
         "--shared", str(tmp_path / "no-shared"), "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    md = (tmp_path / "experiments.md").read_text(encoding="utf-8")
    assert "## 1. Initial triangulation" in md
    assert "*Partial run: sections [1] only.*" in md
    # the paper's counts sit beside ours, and every figure the text links exists
    assert "272" in md and "158" in md
    pngs = sorted((tmp_path / "experiments").glob("*.png"))
    assert pngs
    for link in [w for w in md.split("(") if w.startswith("experiments/")]:
        assert (tmp_path / link.split(")")[0]).is_file(), link
    # docs/ itself is untouched
    assert not (tmp_path / "docs").exists()


SHARED = REPO.parent / "shared"


def test_selective_section_runs_on_crater_lake(tmp_path):
    import pytest

    if not (SHARED / "data" / "crater.pgm").exists():
        pytest.skip("../shared/data/crater.pgm not here (users cloning the repo lack it)")
    out = subprocess.run(
        [sys.executable, str(REPO / "docs" / "experiments.py"), "--sections", "6",
         "--shared", str(SHARED), "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    md = (tmp_path / "experiments.md").read_text(encoding="utf-8")
    assert "## 6. Selective triangulation" in md
    assert (tmp_path / "experiments" / "fig18_region.png").is_file()

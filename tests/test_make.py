"""The Makefile of docs/batch.md, run for real: a failed input is retried, nothing else.

The Makefile is read out of the docs (the first ```make block), so the page stays true.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from helpers import write_pgm

DOCS = Path(__file__).resolve().parents[1] / "docs" / "batch.md"
HEIGHTMESH = Path(sys.executable).parent / "heightmesh"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("make") is None, reason="make is not on PATH"),
    pytest.mark.skipif(not HEIGHTMESH.exists(), reason=f"no heightmesh command at {HEIGHTMESH}"),
]


def makefile_from_docs() -> str:
    text = DOCS.read_text(encoding="utf-8")
    blocks = re.findall(r"^```make\n(.*?)^```", text, flags=re.S | re.M)
    assert blocks, f"{DOCS} has no ```make block"
    mk = blocks[0]
    assert ".DELETE_ON_ERROR:" in mk
    assert re.search(r"^meshes/%\.glb: dems/%\.tif$", mk, flags=re.M)
    assert "\t" in mk, "recipe lines must start with a tab"
    return mk


def make_pgm(path: Path, rows: int, cols: int, seed: int) -> None:
    r, c = np.mgrid[0:rows, 0:cols]
    rng = np.random.default_rng(seed)
    write_pgm(path, 40 + 30 * np.sin(c / 3.0) * np.cos(r / 4.0) + rng.integers(0, 3, (rows, cols)))


def run_make(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("MAKEFLAGS", None)  # a parent make's -j/-k must not leak in
    env.pop("MFLAGS", None)
    return subprocess.run(
        ["make", f"HEIGHTMESH={HEIGHTMESH}", *args], cwd=cwd, env=env,
        capture_output=True, text=True, timeout=600)


def read_glb(path: Path):
    m = trimesh.load(path, force="mesh", process=False)
    assert len(m.vertices) >= 3 and len(m.faces) >= 1
    assert np.all(np.isfinite(m.vertices))
    return m


def test_makefile_from_docs_retries_only_the_failed_input(tmp_path):
    (tmp_path / "Makefile").write_text(makefile_from_docs())
    dems = tmp_path / "dems"
    dems.mkdir()
    make_pgm(dems / "alpha.pgm", 12, 17, seed=1)
    make_pgm(dems / "beta.pgm", 15, 9, seed=2)
    # bad: the header promises 6 x 5 samples, the raster holds 4
    (dems / "gamma.pgm").write_text("P2\n6 5\n255\n1 2 3 4\n")
    good = [tmp_path / "meshes" / "alpha.glb", tmp_path / "meshes" / "beta.glb"]
    bad = tmp_path / "meshes" / "gamma.glb"

    first = run_make(tmp_path, "-k", "-j2")
    log = first.stdout + first.stderr
    assert first.returncode != 0, log
    assert "gamma.pgm" in first.stderr, log
    for g in good:
        assert g.exists(), log
        read_glb(g)
        assert g.with_suffix(".json").exists() and g.with_suffix(".png").exists(), log
    assert not bad.exists(), log
    assert not bad.with_suffix(".json").exists(), log
    # nothing left behind by the atomic writes
    assert sorted(p.name for p in (tmp_path / "meshes").iterdir()) == sorted(
        f"{g.stem}{ext}" for g in good for ext in (".glb", ".json", ".png")), log

    mtimes = {g: g.stat().st_mtime_ns for g in good}
    make_pgm(dems / "gamma.pgm", 8, 6, seed=3)  # fix the bad input

    second = run_make(tmp_path, "-k", "-j2")
    log2 = second.stdout + second.stderr
    assert second.returncode == 0, log2
    assert bad.exists(), log2
    read_glb(bad)
    assert bad.with_suffix(".json").exists() and bad.with_suffix(".png").exists(), log2
    for g in good:
        assert g.stat().st_mtime_ns == mtimes[g], f"{g.name} was rebuilt:\n{log2}"
    # only gamma's recipe ran
    assert "gamma.pgm" in second.stdout and "alpha.pgm" not in second.stdout \
        and "beta.pgm" not in second.stdout, log2

    third = run_make(tmp_path)
    assert third.returncode == 0, third.stdout + third.stderr
    assert "heightmesh" not in third.stdout, third.stdout


def test_makefile_deletes_a_written_target_whose_check_failed(tmp_path):
    """Exit 1 writes the mesh and then fails; .DELETE_ON_ERROR must remove it."""
    (tmp_path / "Makefile").write_text(makefile_from_docs())
    (tmp_path / "dems").mkdir()
    make_pgm(tmp_path / "dems" / "alpha.pgm", 12, 17, seed=1)
    target = tmp_path / "meshes" / "alpha.glb"

    r = run_make(tmp_path, "MAX_ERROR=0", "MESH_FLAGS=--quiet --max-triangles 2")
    log = r.stdout + r.stderr
    assert r.returncode != 0, log
    assert "Error 1" in r.stderr, log
    assert not target.exists(), log
    # the report says why, and stays
    assert target.with_suffix(".json").exists(), log

    r = run_make(tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    read_glb(target)

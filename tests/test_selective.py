"""Selective triangulation (--region): the bound holds inside, and everything that judges
an error (--check, --max-triangles, --target-error, regress) judges it there."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

import heightmesh
from heightmesh.meshcheck import check_mesh
from heightmesh.cli import main
from helpers import write_pgm


def rugged(rows=56, cols=64, seed=7):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:rows, 0:cols].astype(float)
    z = 60 * np.sin(x / 6.0) * np.cos(y / 5.0) + np.cumsum(rng.normal(0, 2.0, (rows, cols)), 1)
    return np.round(z, 2)


@pytest.fixture
def dem(tmp_path):
    z = rugged()
    src = write_pgm(tmp_path / "dem.pgm", (z - z.min()) * 10)
    field = heightmesh.read(src)
    mask = np.zeros(field.shape, bool)
    mask[10:30, 12:40] = True
    mpath = tmp_path / "mask.pgm"
    mpath.write_text(f"P2 {mask.shape[1]} {mask.shape[0]} 1\n"
                     + "\n".join(" ".join(map(str, r)) for r in mask.astype(int)) + "\n")
    return src, field, mask, mpath


def test_bound_holds_inside_and_the_mesh_is_whole(dem):
    _, field, mask, _ = dem
    r = heightmesh.mesh(field, max_error=1.0, region=mask)
    # topology and coverage over the whole raster, the bound over the region only
    assert check_mesh(r.mesh, field, max_error=1.0, bound_mask=mask) == []
    assert r.summary["inside"]["max_error"] <= 1.0
    assert r.summary["outside"]["max_error"] > 1.0  # nothing is enforced out there
    assert check_mesh(r.mesh, field, max_error=1.0) != []  # ...so the whole-raster check fails


def test_cli_check_with_a_region_passes(dem, tmp_path):
    src, _, _, mpath = dem
    rep = tmp_path / "r.json"
    r = CliRunner().invoke(main, ["mesh", str(src), "--region", str(mpath), "--max-error", "1",
                                  "--check", "-o", str(tmp_path / "m.ply"), "--report", str(rep)])
    assert r.exit_code == 0, r.output
    report = json.loads(rep.read_text())
    assert report["inside"]["max_error"] <= 1.0 < report["max_error"]


def test_cap_is_judged_inside_the_region(dem, tmp_path):
    src, field, mask, mpath = dem
    free = heightmesh.mesh(field, max_error=1.0, region=mask)
    n = free.mesh.n_triangles
    # a cap the mesh already fits: not a failure, although the outside error is large
    r = heightmesh.mesh(field, max_error=1.0, region=mask, max_triangles=n)
    assert not r.capped and r.summary["inside"]["max_error"] <= 1.0
    # a cap that binds: the error reached is the one inside
    r = heightmesh.mesh(field, max_error=1.0, region=mask, max_triangles=n // 3)
    assert r.mesh.n_triangles <= n // 3
    inside = r.summary["inside"]["max_error"]
    assert r.capped == (inside > 1.0)
    warn = [w for w in r.warnings if w.startswith("--max-triangles")]
    assert warn and f"max error {inside:.6g} inside the region" in warn[0]
    assert check_mesh(r.mesh, field) == []  # still a whole, valid mesh


def test_target_error_is_judged_inside_the_region(dem):
    _, field, mask, _ = dem
    r = heightmesh.mesh(field, target_error=1e9, region=mask)
    # met at once inside: the level loop stops at the first refined level
    assert [lv["stage"] for lv in r.levels] == ["template", "refine"]
    assert not any("not met" in w for w in r.warnings)
    tight = heightmesh.mesh(field, target_error=1e-6, region=mask)
    said = [w for w in tight.warnings if "not met" in w]
    assert said and "inside the region" in said[0]
    assert f"{tight.summary['inside']['max_error']:.6g}" in said[0]


def test_regress_judges_the_bound_inside_the_region(dem, tmp_path):
    src, _, _, mpath = dem
    bl = tmp_path / "b.json"
    args = ["regress", str(src), "--baseline", str(bl), "--region", str(mpath), "--max-error", "1"]
    r = CliRunner().invoke(main, args + ["--update"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, args + ["--check"])
    assert r.exit_code == 0, r.output
    assert "broke its --max-error bound" not in r.output

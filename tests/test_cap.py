"""--max-triangles: a cap on the mesh that is written, with or without --max-error."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

import heightmesh
from heightmesh.cli import main
from heightmesh.heightfield import HeightField
from helpers import assert_mesh_ok


def terrain(rows=48, cols=61, seed=3):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:rows, 0:cols].astype(float)
    z = 40 * np.sin(x / 9.0) * np.cos(y / 7.0) + np.cumsum(rng.normal(0, 0.8, (rows, cols)), axis=1)
    return HeightField.from_array(z)


@pytest.fixture(scope="module")
def field():
    return terrain()


@pytest.fixture(scope="module")
def uncapped(field):
    return heightmesh.mesh(field, max_error=0.5)


def test_a_cap_above_the_mesh_changes_nothing(field, uncapped):
    n = uncapped.mesh.n_triangles
    # a cap just above what the bound needs: the same mesh, not a failure
    r = heightmesh.mesh(field, max_error=0.5, max_triangles=n + 1)
    assert not r.capped
    assert np.array_equal(r.mesh.faces, uncapped.mesh.faces)
    assert np.array_equal(r.mesh.vertices, uncapped.mesh.vertices)
    assert not [w for w in r.warnings if "max-triangles" in w]
    r = heightmesh.mesh(field, max_error=0.5, max_triangles=n)
    assert not r.capped and r.mesh.n_triangles == n
    assert_mesh_ok(r.mesh, field, max_error=0.5)


@pytest.mark.parametrize("share", [0.9, 0.5, 0.1])
def test_a_binding_cap_is_kept_and_reported(field, uncapped, share):
    cap = int(uncapped.mesh.n_triangles * share)
    r = heightmesh.mesh(field, max_error=0.5, max_triangles=cap)
    assert r.capped
    assert cap - 1 <= r.mesh.n_triangles <= cap  # a removal takes out one or two triangles
    assert_mesh_ok(r.mesh, field)  # topology and coverage; the bound is not kept
    assert r.summary["max_error"] > 0.5
    assert r.levels[-1]["stage"] == "cap"
    assert r.levels[-1]["triangles"] == r.mesh.n_triangles
    assert r.levels[-1]["max_error"] == r.summary["max_error"]
    warn = [w for w in r.warnings if "max-triangles" in w]
    assert warn and f"{r.summary['max_error']:.6g}" in warn[0]


def test_a_tighter_cap_gives_no_smaller_error(field, uncapped):
    n = uncapped.mesh.n_triangles
    errs = [heightmesh.mesh(field, max_error=0.5, max_triangles=int(n * s)).summary["max_error"]
            for s in (0.8, 0.4, 0.1)]
    assert errs == sorted(errs)


def test_the_cap_works_without_an_error_option(field):
    free = heightmesh.mesh(field)
    cap = free.mesh.n_triangles // 3
    r = heightmesh.mesh(field, max_triangles=cap)
    assert not r.capped  # no bound was asked for, so nothing fell short
    assert r.mesh.n_triangles <= cap
    assert_mesh_ok(r.mesh, field)
    assert any("max-triangles" in w for w in r.warnings)


def test_two_triangles_on_a_rectangle(field):
    r = heightmesh.mesh(field, max_error=0.5, max_triangles=2)
    assert r.mesh.n_triangles == 2
    assert_mesh_ok(r.mesh, field)


def test_a_domain_that_cannot_reach_the_cap_says_so():
    z = terrain().z.copy()
    z[10:20, 15:30] = np.nan  # a hole: its rim must stay
    f = HeightField(z=z, valid=np.isfinite(z))
    r = heightmesh.mesh(f, max_error=0.5, max_triangles=4)
    assert_mesh_ok(r.mesh, f)
    assert r.mesh.n_triangles > 4
    assert any("fewest" in w for w in r.warnings)


def test_cli_cap_exit_codes(field, uncapped, tmp_path):
    src = tmp_path / "t.tif"
    import rasterio

    with rasterio.open(src, "w", driver="GTiff", width=field.shape[1], height=field.shape[0],
                       count=1, dtype="float64") as ds:
        ds.write(field.z, 1)
    n = uncapped.mesh.n_triangles
    out, rep = tmp_path / "m.ply", tmp_path / "r.json"
    r = CliRunner().invoke(main, ["mesh", str(src), "--max-error", "0.5", "--max-triangles",
                                  str(n + 10), "-o", str(out), "--report", str(rep), "-q"])
    assert r.exit_code == 0, r.output
    assert len(trimesh.load(out, process=False).faces) == n
    cap = n // 2
    r = CliRunner().invoke(main, ["mesh", str(src), "--max-error", "0.5", "--max-triangles",
                                  str(cap), "-o", str(out), "--report", str(rep)])
    assert r.exit_code == 1
    assert "max-triangles" in r.output
    assert len(trimesh.load(out, process=False).faces) <= cap
    report = json.loads(rep.read_text())
    assert report["triangles"] <= cap and report["levels"][-1]["stage"] == "cap"
    assert report["max_error"] > 0.5

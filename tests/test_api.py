"""The public library API as the README shows it: read, mesh, write, evaluate."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

import heightmesh
from heightmesh.pipeline import MeshOptions
from helpers import assert_mesh_ok

SAMPLES = Path(__file__).resolve().parents[1] / "data" / "samples"


def test_top_level_names_are_the_functions():
    # a submodule must never shadow a public function (heightmesh.mesh once did)
    import heightmesh.pipeline  # noqa: F401  (importing it must not change the names)

    for name in ("read", "mesh", "write", "evaluate"):
        assert callable(getattr(heightmesh, name)), name
    assert heightmesh.mesh is heightmesh.pipeline.mesh
    assert heightmesh.write is heightmesh.pipeline.write


@pytest.mark.slow
def test_api_in_a_fresh_interpreter():
    # the lazy names resolve in a process that imported nothing else first
    code = ("import heightmesh, inspect; "
            "print(all(inspect.isfunction(getattr(heightmesh, n)) "
            "for n in ('read', 'mesh', 'write', 'evaluate')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"


def test_readme_example(tmp_path):
    field = heightmesh.read(SAMPLES / "island_utm.tif")
    result = heightmesh.mesh(field, MeshOptions(max_error=1.0))
    assert_mesh_ok(result.mesh, field, max_error=1.0)
    assert result.summary["max_error"] <= 1.0
    assert result.levels[0]["stage"] == "template"
    again = heightmesh.evaluate(result.mesh, field)
    assert again["max_error"] == result.summary["max_error"]

    for suffix in ("glb", "gltf", "ply", "obj"):
        out = tmp_path / f"island.{suffix}"
        assert heightmesh.write(result, out) == suffix
        tm = trimesh.load(out, process=False, force="mesh")
        assert len(tm.faces) == result.mesh.n_triangles
        assert len(tm.vertices) == result.mesh.n_vertices


def test_write_matches_the_cli(tmp_path):
    from click.testing import CliRunner

    from heightmesh.cli import main

    src = SAMPLES / "island_utm.tif"
    cli_out = tmp_path / "cli.ply"
    res = CliRunner().invoke(main, ["mesh", str(src), "--max-error", "1", "-o", str(cli_out),
                                    "--quiet"])
    assert res.exit_code == 0, res.output
    api_out = tmp_path / "api.ply"
    heightmesh.write(heightmesh.mesh(heightmesh.read(src), max_error=1.0), api_out)
    a = trimesh.load(cli_out, process=False)
    b = trimesh.load(api_out, process=False)
    assert np.array_equal(a.faces, b.faces)
    assert np.array_equal(a.vertices, b.vertices)


def test_write_needs_a_known_format(tmp_path):
    field = heightmesh.read(SAMPLES / "box.pgm")
    result = heightmesh.mesh(field, max_error=1.0)
    with pytest.raises(ValueError):
        heightmesh.write(result, tmp_path / "box.stl")


def test_release_input_gives_the_same_mesh_and_the_input_back():
    """mesh(release_input=True) re-centres the heights in the input's array for the run
    and puts them back bit for bit; the mesh is the one mesh() makes without it."""
    rng = np.random.default_rng(7)
    z = np.cumsum(rng.normal(size=(60, 70)), axis=1) * 3.0 + 1234.56789
    z[5:9, 10:14] = np.nan  # nodata
    kept = heightmesh.HeightField.from_array(z.copy())
    given = heightmesh.HeightField.from_array(z.copy())
    before = given.z.copy()
    probe = heightmesh.HeightField.from_array(z.copy())
    assert heightmesh.pipeline.analyse(probe, in_place=True).in_place  # the path under test
    plain = heightmesh.mesh(kept, max_error=0.5)
    handed = heightmesh.mesh(given, max_error=0.5, release_input=True)
    assert given.z.tobytes() == before.tobytes()
    assert handed.field is given
    assert handed.errors is None and plain.errors is not None
    np.testing.assert_array_equal(handed.mesh.vertices, plain.mesh.vertices)
    np.testing.assert_array_equal(handed.mesh.faces, plain.mesh.faces)
    assert handed.summary == plain.summary
    assert_mesh_ok(handed.mesh, given, max_error=0.5)

"""--effort: every value keeps the bound, and the option reaches the report."""
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from heightmesh.cli import main
from heightmesh.pipeline import EFFORTS, MeshOptions, mesh
from heightmesh.readers import read
from helpers import assert_mesh_ok

SAMPLE = Path(__file__).resolve().parent.parent / "data" / "samples" / "fbm_257.tif"


@pytest.mark.parametrize("effort", EFFORTS)
def test_every_effort_keeps_the_bound(effort):
    field = read(str(SAMPLE))
    r = mesh(field, MeshOptions(max_error=2.0, effort=effort))
    assert r.options.effort == effort
    assert r.summary["max_error"] <= 2.0
    assert_mesh_ok(r.mesh, field, max_error=2.0)


def test_more_effort_is_not_bigger():
    field = read(str(SAMPLE))
    n = [mesh(field, MeshOptions(max_error=2.0, effort=e)).mesh.n_triangles for e in EFFORTS]
    assert n[0] >= n[-1]


def test_effort_on_the_command_line(tmp_path):
    out, rep = tmp_path / "m.ply", tmp_path / "r.json"
    res = CliRunner().invoke(main, ["mesh", str(SAMPLE), "--max-error", "2", "--effort", "0",
                                    "-o", str(out), "--report", str(rep), "-q"])
    assert res.exit_code == 0, res.output
    report = json.loads(rep.read_text())
    assert report["parameters"]["effort"] == 0 and report["max_error"] <= 2.0
    bad = CliRunner().invoke(main, ["mesh", str(SAMPLE), "--max-error", "2", "--effort", "3",
                                    "-o", str(out)])
    assert bad.exit_code == 2
    assert "--effort" in CliRunner().invoke(main, ["mesh", "--help"]).output

"""The parallel kernels give the same bytes on one thread as on several, run to run."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from heightmesh.gridmesh import GridMesh
from heightmesh.readers import read
from helpers import assert_mesh_ok

SAMPLE = Path(__file__).resolve().parent.parent / "data" / "samples" / "fbm_257.tif"


def _mesh_cli(tmp_path, tag, threads):
    out = tmp_path / f"{tag}.ply"
    rep = tmp_path / f"{tag}.json"
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    p = subprocess.run([sys.executable, "-m", "heightmesh", "mesh", str(SAMPLE), "--max-error",
                        "1", "-o", str(out), "--report", str(rep), "-q"],
                       capture_output=True, text=True, env=env, timeout=900)
    assert p.returncode == 0, p.stderr
    report = json.loads(rep.read_text())
    report.pop("seconds")
    report["parameters"].pop("output")
    report["parameters"].pop("report")
    for level in report["levels"]:
        level.pop("seconds")
    return out.read_bytes(), report


def test_same_bytes_on_one_thread_and_two(tmp_path):
    # fbm_257 spans 25 of the clean-up's tiles, so two threads do run its first removal
    # phase in parallel; its later phases have fewer than cleanup.PARALLEL_CANDIDATES
    # candidates and run on the calling thread (on one thread, every phase does)
    one, rep1 = _mesh_cli(tmp_path, "one", 1)
    two, rep2 = _mesh_cli(tmp_path, "two", 2)
    again, rep3 = _mesh_cli(tmp_path, "again", 2)
    assert one == two == again
    assert rep1 == rep2 == rep3
    assert rep1["max_error"] <= 1.0
    # and the mesh is a real one: vertices on the samples, within the bound everywhere
    import trimesh

    field = read(str(SAMPLE))
    ply = trimesh.load(tmp_path / "one.ply", process=False)
    v = np.asarray(ply.vertices)
    col = np.round(v[:, 0]).astype(int)
    row = (field.shape[0] - 1 - np.round(v[:, 1])).astype(int)
    assert np.allclose(v[:, 2], field.z[row, col])
    gm = GridMesh(np.stack([row, col], 1), np.asarray(ply.faces))
    assert gm.n_triangles == rep1["triangles"]
    assert_mesh_ok(gm, field, max_error=1.0)

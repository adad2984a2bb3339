"""The parallel kernels give the same bytes on one thread as on several, run to run."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from heightmesh.gridmesh import GridMesh
from heightmesh.readers import read
from helpers import assert_mesh_ok, two_triangles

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


def test_tiles_on_two_threads_make_the_one_thread_mesh(monkeypatch):
    # the clean-up's first removal phase runs its tiles on the calling thread and on
    # the phase's pool (Python threads, the kernel without the GIL); on one thread it
    # runs them all on the calling thread, and both make the same mesh
    import copy
    import threading

    import numba
    import pytest
    from heightmesh import cleanup
    from heightmesh.completion import complete
    from heightmesh.halfedge import HalfEdgeMesh

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one core")
    field = read(str(SAMPLE))
    two = HalfEdgeMesh(field.z)
    two.load(two_triangles(*field.z.shape))
    complete(two, 1.0)
    one = copy.deepcopy(two)
    names = []
    tiles = cleanup._tiles

    def recording(*args):
        names.append(threading.current_thread().name)
        return tiles(*args)

    monkeypatch.setattr(cleanup, "_tiles", recording)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(2)
        n2 = cleanup.decimate(two, 1.0, 0, tiled=True)
        on_two = list(names)
        names.clear()
        numba.set_num_threads(1)
        n1 = cleanup.decimate(one, 1.0, 0, tiled=True)
        on_one = list(names)
    finally:
        numba.set_num_threads(threads)
    assert any(n.startswith("heightmesh-tiles") for n in on_two)
    assert on_one and not any(n.startswith("heightmesh-tiles") for n in on_one)
    assert n1 == n2 > 0
    a, b = one.export(), two.export()
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert_mesh_ok(a, field, max_error=1.0)


def test_a_forked_child_gets_its_own_tile_threads():
    # a child forked after a parallel phase holds the pool's object but none of its
    # threads: its own phase must start new ones, not wait on threads that are gone
    import numba
    import pytest

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one core")
    code = (
        "import os, sys, numpy as np, numba\n"
        "numba.set_num_threads(2)\n"
        "from heightmesh.readers import read\n"
        "from heightmesh.pipeline import mesh, MeshOptions\n"
        f"f = read({str(SAMPLE)!r})\n"
        "a = mesh(f, MeshOptions(max_error=1.0)).mesh\n"
        "pid = os.fork()\n"
        "if pid == 0:\n"
        "    b = mesh(f, MeshOptions(max_error=1.0)).mesh\n"
        "    os._exit(0 if np.array_equal(a.faces, b.faces) else 3)\n"
        "_, status = os.waitpid(pid, 0)\n"
        "sys.exit(os.waitstatus_to_exitcode(status))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr


def test_pools_of_two_sizes_live_side_by_side():
    # a caller on another thread may ask for another size while a phase runs on the
    # first pool: asking must not shut that pool down
    from heightmesh.threads import thread_pool

    one = thread_pool(1, "tiles")
    two = thread_pool(2, "tiles")
    assert one is not two and thread_pool(1, "tiles") is one
    assert thread_pool(1, "figures") is not one
    assert one.submit(sum, [1, 2]).result() == 3
    assert two.submit(max, [1, 2]).result() == 2


def test_level_figures_worked_out_aside_are_the_evaluators(monkeypatch):
    # with two threads a level's figures are worked out on a thread of their own from
    # a copy of the mesh's arrays while the next level is meshed (for meshes of
    # pipeline.ASIDE_TRIANGLES, or coarser ones on a grid of ASIDE_SAMPLES); they must
    # be the figures of the mesh as it was at that level, as on one thread, also when
    # a level worked out on the calling thread follows levels worked out aside (the
    # sums are kept level to level)
    import threading

    import numba
    import pytest
    from heightmesh import halfedge, pipeline
    from heightmesh.evaluation import sample_errors, summarize
    from heightmesh.pipeline import MeshOptions, mesh

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one core")
    field = read(str(SAMPLE))
    names = []
    figures = halfedge.FiguresSnapshot.figures

    def recording(self, memo=None):
        names.append(threading.current_thread().name.startswith("heightmesh-figures"))
        return figures(self, memo)

    monkeypatch.setattr(halfedge.FiguresSnapshot, "figures", recording)
    threads = numba.get_num_threads()
    grid_default = pipeline.ASIDE_SAMPLES
    runs = {}
    try:
        never = 1 << 62  # no grid is this large: the slots alone decide
        for case, n, aside, grid in (
                ("default", 2, pipeline.ASIDE_TRIANGLES, grid_default),
                ("by slots", 2, pipeline.ASIDE_TRIANGLES, never),
                ("aside, then not", 2, (0, 20000), never), ("one thread", 1, (0, 0), never)):
            numba.set_num_threads(n)
            monkeypatch.setattr(pipeline, "ASIDE_TRIANGLES", aside)
            monkeypatch.setattr(pipeline, "ASIDE_SAMPLES", grid)
            names.clear()
            runs[case] = mesh(field, MeshOptions(max_error=1.0), keep_levels=True)
            runs[case, "aside"] = list(names)
    finally:
        numba.set_num_threads(threads)
    # fbm_257 has 66,049 samples: every level aside, its coarse ones for the grid; by
    # the slots alone (its levels have 284 to 77,290 triangles) some on each side
    assert field.z.size >= grid_default and all(runs["default", "aside"])
    assert True in runs["by slots", "aside"] and False in runs["by slots", "aside"]
    mixed = runs["aside, then not", "aside"]
    assert mixed.index(False, mixed.index(True)) > mixed.index(True)
    assert not any(runs["one thread", "aside"])
    strip = lambda levels: [{k: v for k, v in e.items() if k != "seconds"} for e in levels]
    two = runs["default"]
    for case in ("by slots", "aside, then not", "one thread"):
        assert strip(runs[case].levels) == strip(two.levels), case
        assert np.array_equal(runs[case].mesh.faces, two.mesh.faces)
    # each refined level's figures are the evaluator's on that level's mesh
    levels = [e for e in two.levels if e["stage"] != "complete"]
    assert len(levels) == len(two.level_meshes) - 1 and len(levels) >= 3
    for e, (level, stage, gm) in zip(levels, two.level_meshes):
        assert (e["level"], e["stage"]) == (level, stage)
        assert (e["vertices"], e["triangles"]) == (gm.n_vertices, gm.n_triangles)
        # (the levels are meshed on heights centred on zero: the last bits differ)
        s = summarize(sample_errors(gm, two.field))
        assert e["max_error"] == pytest.approx(s["max_error"], rel=1e-12)
        assert e["rms_error"] == pytest.approx(s["rms_error"], rel=1e-9)
    assert_mesh_ok(two.mesh, field, max_error=1.0)


def test_final_evaluation_in_two_bands_is_the_single_pass(monkeypatch):
    # with two threads a large mesh is measured in two row bands at once
    # (evaluation.PARALLEL_FACES); every sample must get the value one pass gives it,
    # rows on both sides of the split and faces across it included
    import numba
    import pytest
    from heightmesh import evaluation
    from heightmesh.heightfield import HeightField
    from heightmesh.pipeline import MeshOptions, mesh

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one core")
    field = read(str(SAMPLE))
    gm = mesh(field, MeshOptions(max_error=1.0)).mesh
    assert_mesh_ok(gm, field, max_error=1.0)
    assert gm.n_triangles >= evaluation.PARALLEL_FACES
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(2)
        two = evaluation.sample_errors(gm, field)
        numba.set_num_threads(1)
        one = evaluation.sample_errors(gm, field)
        # a small mesh over an odd number of rows, split too
        z = np.add.outer(np.arange(7.0) ** 2, np.arange(5.0))
        small = GridMesh(np.array([[0, 0], [0, 4], [6, 0], [6, 4], [3, 2]]),
                         np.array([[0, 2, 4], [2, 3, 4], [3, 1, 4], [1, 0, 4]]))
        parabola = HeightField.from_array(z)
        small_one = evaluation.sample_errors(small, parabola)
        numba.set_num_threads(2)
        monkeypatch.setattr(evaluation, "PARALLEL_FACES", 1)
        small_two = evaluation.sample_errors(small, parabola)
    finally:
        numba.set_num_threads(threads)
    for a, b in ((two, one), (small_two, small_one)):
        assert np.array_equal(a.covered, b.covered)
        assert np.array_equal(a.interp, b.interp, equal_nan=True)
        assert a.summary() == b.summary()
    assert one.covered.all() and small_one.covered.all()

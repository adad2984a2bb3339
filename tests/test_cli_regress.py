"""`heightmesh regress`: baselines of triangles, vertices and errors per DEM and option set."""
from __future__ import annotations

import functools
import json

import numpy as np
import pytest

import helpers
from helpers import run_cli

# 16-bit binary PGMs of integer heights up to 1000
write_pgm = functools.partial(helpers.write_pgm, maxval=1000, fmt="P5")


def terrain(rows, cols, seed):
    rng = np.random.RandomState(seed)
    r, c = np.mgrid[0:rows, 0:cols].astype(float)
    z = 300 + 180 * np.sin(c / 5.0 + seed) * np.cos(r / 4.0) + rng.randint(0, 20, (rows, cols))
    return np.rint(z).astype(np.int64)


@pytest.fixture
def dems(tmp_path):
    a = write_pgm(tmp_path / "alpha.pgm", terrain(30, 36, 1))
    b = write_pgm(tmp_path / "beta.pgm", terrain(27, 33, 2))
    return a, b


OPTS = ["--max-error", "6"]


def baseline_of(tmp_path, dems, *extra):
    bl = tmp_path / "baseline.json"
    run_cli("regress", *dems, "--baseline", bl, "--update", *OPTS, *extra, code=0)
    return bl


def test_update_then_rerun_passes(tmp_path, dems):
    bl = baseline_of(tmp_path, dems)
    text = bl.read_text()
    data = json.loads(text)
    # JSON with sorted keys, one entry per DEM and option set
    assert text == json.dumps(data, sort_keys=True, indent=2) + "\n"
    keys = sorted(data)
    assert keys == sorted(f"{d}|max_error=6.0" for d in dems)
    for k, e in data.items():
        assert set(e) >= {"triangles", "vertices", "max_error", "rms_error", "parameters"}
        assert e["parameters"]["max_error"] == 6.0
        assert e["triangles"] > 0 and e["vertices"] > 0
        assert e["max_error"] <= 6.0 + 1e-9
    res = run_cli("regress", *dems, "--baseline", bl, *OPTS, code=0)
    for d in dems:
        assert str(d) in res.stdout
    assert "0 failed" in res.stdout
    # a second --update with nothing changed writes the same bytes
    run_cli("regress", *dems, "--baseline", bl, "--update", *OPTS, code=0)
    assert bl.read_text() == text


def _tamper(bl, dem, metric, factor):
    data = json.loads(bl.read_text())
    key = next(k for k in data if k.startswith(f"{dem}|"))
    v = data[key][metric] * factor
    data[key][metric] = int(round(v)) if metric in ("triangles", "vertices") else v
    bl.write_text(json.dumps(data, sort_keys=True, indent=2))
    return data[key]


def test_fewer_triangles_in_baseline_fails(tmp_path, dems):
    bl = baseline_of(tmp_path, dems)
    _tamper(bl, dems[1], "triangles", 0.5)
    res = run_cli("regress", *dems, "--baseline", bl, *OPTS, code=1)
    rows = [ln for ln in res.stdout.splitlines() if ln.startswith(str(dems[1]))]
    assert any("triangles" in ln and "worse" in ln for ln in rows), res.stdout
    assert any("REGRESSED" in ln for ln in rows)
    # the other DEM is fine
    assert not any("REGRESSED" in ln for ln in res.stdout.splitlines()
                   if ln.startswith(str(dems[0]) + " "))
    assert str(dems[1]) in res.stderr and "triangles" in res.stderr


def test_larger_errors_now_fail(tmp_path, dems):
    bl = baseline_of(tmp_path, dems)
    _tamper(bl, dems[0], "rms_error", 0.5)
    res = run_cli("regress", *dems, "--baseline", bl, *OPTS, code=1)
    assert "rms_error" in res.stderr and str(dems[0]) in res.stderr


def test_improvement_passes(tmp_path, dems):
    bl = baseline_of(tmp_path, dems)
    _tamper(bl, dems[0], "triangles", 2.0)
    _tamper(bl, dems[0], "max_error", 1.5)
    res = run_cli("regress", *dems, "--baseline", bl, *OPTS, code=0)
    assert "improved" in res.stdout
    assert "--update" in res.stdout


def test_missing_case_fails(tmp_path, dems):
    bl = baseline_of(tmp_path, dems[:1])
    res = run_cli("regress", *dems, "--baseline", bl, *OPTS, code=1)
    assert "not in the baseline" in res.stdout + res.stderr
    assert str(dems[1]) in res.stderr
    # other options are another case
    run_cli("regress", dems[0], "--baseline", bl, "--max-error", "4", code=1)
    # --update adds it and keeps the other entry
    before = json.loads(bl.read_text())
    run_cli("regress", dems[1], "--baseline", bl, "--update", *OPTS, code=0)
    after = json.loads(bl.read_text())
    assert set(after) == set(before) | {f"{dems[1]}|max_error=6.0"}
    for k in before:
        assert after[k] == before[k]
    run_cli("regress", *dems, "--baseline", bl, *OPTS, code=0)


def test_absent_baseline_is_an_input_error(tmp_path, dems):
    res = run_cli("regress", dems[0], "--baseline", tmp_path / "none.json", *OPTS, code=3)
    assert "none.json" in res.stderr and "--update" in res.stderr


@pytest.mark.parametrize("content", [
    "{not json",
    "[1, 2, 3]",
    json.dumps({"a.pgm|defaults": {"triangles": 10, "vertices": 8}}),
    json.dumps({"a.pgm|defaults": {"triangles": "many", "vertices": 8, "max_error": 1,
                                   "rms_error": 0.5}}),
    json.dumps({"a.pgm|defaults": 7}),
])
def test_malformed_baseline(tmp_path, dems, content):
    bl = tmp_path / "bad.json"
    bl.write_text(content)
    res = run_cli("regress", dems[0], "--baseline", bl, *OPTS, code=3)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "bad.json" in lines[0] and "malformed baseline" in lines[0]
    # --update does not overwrite a file it cannot read
    run_cli("regress", dems[0], "--baseline", bl, "--update", *OPTS, code=3)
    assert bl.read_text() == content


def test_tolerance_respected(tmp_path, dems):
    bl = baseline_of(tmp_path, dems[:1])
    entry = json.loads(bl.read_text())[f"{dems[0]}|max_error=6.0"]
    now = entry["triangles"]
    # the baseline had 5% fewer triangles: now is 5.26% larger
    _tamper(bl, dems[0], "triangles", 0.95)
    run_cli("regress", dems[0], "--baseline", bl, *OPTS, code=1)  # default 0.02
    run_cli("regress", dems[0], "--baseline", bl, *OPTS, "--tolerance", "0.04", code=1)
    res = run_cli("regress", dems[0], "--baseline", bl, *OPTS, "--tolerance", "0.06", code=0)
    assert "within tolerance" in res.stdout
    assert now > 0
    run_cli("regress", dems[0], "--baseline", bl, *OPTS, "--tolerance", "-1", code=2)


def test_rows_show_baseline_now_and_change(tmp_path, dems):
    bl = baseline_of(tmp_path, dems[:1])
    base = _tamper(bl, dems[0], "vertices", 0.5)
    res = run_cli("regress", dems[0], "--baseline", bl, *OPTS, code=1)
    row = next(ln for ln in res.stdout.splitlines() if " vertices " in ln)
    assert f"{base['vertices']:,}" in row and "->" in row and "%" in row


def test_broken_bound_fails(tmp_path, dems, monkeypatch):
    """A case that no longer meets its --max-error fails even if the baseline agrees."""
    from heightmesh import pipeline

    real = pipeline.mesh

    def fake(field, opts, **kw):
        res = real(field, opts, **kw)
        res.summary = dict(res.summary, max_error=float(opts.max_error) * 1.5)
        return res

    bl = tmp_path / "b.json"
    monkeypatch.setattr(pipeline, "mesh", fake)
    res = run_cli("regress", dems[0], "--baseline", bl, "--update", *OPTS, code=1)
    assert "--max-error bound" in res.stdout + res.stderr
    assert bl.exists()  # written all the same: the figures are what they are
    res = run_cli("regress", dems[0], "--baseline", bl, *OPTS, code=1)
    assert "--max-error bound" in res.stdout + res.stderr
    monkeypatch.setattr(pipeline, "mesh", real)
    run_cli("regress", dems[0], "--baseline", bl, *OPTS, code=0)  # fixed: smaller error passes


def test_unreadable_dem(tmp_path, dems):
    bl = baseline_of(tmp_path, dems[:1])
    bad = tmp_path / "bad.pgm"
    bad.write_bytes(b"P5 oops")
    res = run_cli("regress", dems[0], bad, "--baseline", bl, *OPTS, code=3)
    assert "bad.pgm" in res.stderr


def test_case_keys_are_canonical():
    from heightmesh.regression import canonical_options, case_key, case_parameters
    from heightmesh.cli.options import build_options

    rk = dict(band=None, encoding=None, z_scale=1.0, cell_size=1.0)
    a = case_parameters(build_options({"max_error": 1}), rk, None)
    b = case_parameters(build_options({"max_error": 1.0, "alpha": 0.7}), rk, None)
    assert case_key("x.pgm", a) == case_key("x.pgm", b) == "x.pgm|max_error=1.0"
    c = case_parameters(build_options({"max_error": 1.0, "denoise": True, "levels": 3}),
                        dict(rk, z_scale=2.0), "r.geojson")
    assert canonical_options(c) == "denoise,levels=3,max_error=1.0,region=\"r.geojson\",z_scale=2.0"
    assert canonical_options(case_parameters(build_options({}), rk, None)) == "defaults"


def test_regress_takes_the_mesh_output_options(tmp_path, dems):
    """The contract's meshing options apply to regress too: each case can write its
    report, picture and level meshes, and run the checker, as `mesh` does."""
    import trimesh

    from heightmesh.readers import read
    from heightmesh.gridmesh import GridMesh  # noqa: F401

    bl = baseline_of(tmp_path, dems)
    out = tmp_path / "out"
    out.mkdir()
    res = run_cli("regress", *dems, "--baseline", bl, *OPTS, "--check", "--report",
              out / "{stem}.json", "--report-png", out / "{stem}.png", "--emit-levels",
              out / "{stem}_L{level}.ply", "--ascii", "--normals", code=0)
    base = json.loads(bl.read_text())
    for d in dems:
        stem = d.stem
        rep = json.loads((out / f"{stem}.json").read_text())
        # the report is the one `mesh` writes, with the figures regress compared
        entry = base[f"{d}|max_error=6.0"]
        assert rep["triangles"] == entry["triangles"] and rep["max_error"] == entry["max_error"]
        assert rep["max_error"] <= 6.0
        assert rep["parameters"]["check"] is True and rep["parameters"]["ascii"] is True
        assert (out / f"{stem}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        refined = [lv for lv in rep["levels"] if lv["stage"] == "refine"]
        assert refined
        for lv in refined:
            p = out / f"{stem}_L{lv['level']}.ply"
            assert p.read_bytes().startswith(b"ply\nformat ascii")
            m = trimesh.load(p, process=False)
            assert len(m.faces) == lv["triangles"]
        assert read(str(d)).shape == tuple(rep["input"]["shape"])
    assert "same" in res.output


def test_regress_output_option_errors(tmp_path, dems):
    bl = baseline_of(tmp_path, dems)
    r = run_cli("regress", *dems, "--baseline", bl, *OPTS, "--report", tmp_path / "r.json", code=2)
    assert "{stem}" in r.output
    r = run_cli("regress", dems[0], "--baseline", bl, *OPTS, "--report", "-", code=2)
    assert "table on stdout" in r.output
    r = run_cli("regress", dems[0], "--baseline", bl, *OPTS, "--emit-levels", tmp_path / "x.ply",
            code=2)
    assert "{level}" in r.output


def test_regress_side_outputs_cannot_collide(tmp_path, dems):
    bl = baseline_of(tmp_path, dems)
    (tmp_path / "other").mkdir()
    twin = write_pgm(tmp_path / "other" / "alpha.pgm", terrain(30, 36, 5))
    r = run_cli("regress", dems[0], twin, "--baseline", bl, *OPTS, "--report",
            tmp_path / "{stem}.json", code=2)
    assert "same stem" in r.output
    r = run_cli("regress", dems[0], "--baseline", bl, *OPTS, "--report", tmp_path / "x.json",
            "--report-png", tmp_path / "x.json", code=2)
    assert "name the same file" in r.output
    assert not (tmp_path / "x.json").exists()


def test_regress_report_to_stdout_with_quiet(tmp_path, dems):
    bl = baseline_of(tmp_path, dems)
    r = run_cli("regress", dems[0], "--baseline", bl, *OPTS, "--report", "-", "-q", code=0)
    report = json.loads(r.stdout)
    assert report["triangles"] == json.loads(bl.read_text())[f"{dems[0]}|max_error=6.0"]["triangles"]

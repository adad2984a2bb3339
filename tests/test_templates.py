"""The 47 templates and the initial mesh: exact tilings, conformity, orientation."""
from __future__ import annotations

import itertools
import math
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from heightmesh import wavelets as A
from heightmesh import templates as Tm
from heightmesh.heightfield import HeightField
from heightmesh.gridmesh import GridMesh


# -- our own checker ------------------------------------------------------------
def mesh_faults(gm: GridMesh, valid_cells: np.ndarray | None = None) -> list[str]:
    """Conformity and coverage faults of a grid mesh (empty list: fine).

    signed areas > 0; every directed edge once (so an interior edge is shared
    by exactly two triangles in opposite directions); no vertex strictly inside
    an edge (no T-junction); with ``valid_cells``: total area == number of valid
    cells and a generic point of every valid cell lies in exactly one triangle,
    of every invalid cell in none."""
    faults = []
    V, F = gm.vertices, gm.faces
    if len(F) == 0:
        if valid_cells is not None and valid_cells.any():
            faults.append("no triangles but valid cells")
        return faults
    a2 = gm.signed_area2()
    if (a2 <= 0).any():
        faults.append(f"{int((a2 <= 0).sum())} triangles not CCW / degenerate")
    if len(np.unique(V, axis=0)) != len(V):
        faults.append("duplicate vertices")
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = e[:, 0] * (len(V) + 1) + e[:, 1]
    u, cnt = np.unique(key, return_counts=True)
    if (cnt > 1).any():
        faults.append(f"{int((cnt > 1).sum())} directed edges used twice")
    und = np.sort(e, axis=1)
    _, ucnt = np.unique(und[:, 0] * (len(V) + 1) + und[:, 1], return_counts=True)
    if (ucnt > 2).any():
        faults.append("non-manifold edge")
    # lattice points strictly inside each edge must not be vertices
    vset = {(int(r), int(c)) for r, c in V}
    for a, b in np.unique(und, axis=0):
        (r0, c0), (r1, c1) = V[a], V[b]
        g = math.gcd(int(abs(r1 - r0)), int(abs(c1 - c0)))
        for k in range(1, g):
            p = (int(r0 + (r1 - r0) * k // g), int(c0 + (c1 - c0) * k // g))
            if p in vset:
                faults.append(f"T-junction: vertex {p} inside edge {tuple(V[a])}-{tuple(V[b])}")
                break
    if valid_cells is not None:
        if int(a2.sum()) != 2 * int(valid_cells.sum()):
            faults.append(f"area {a2.sum() / 2} != valid cells {int(valid_cells.sum())}")
        cover = np.zeros(valid_cells.shape, np.int64)
        P = V[F].astype(np.float64)  # (m, 3, 2) (row, col)
        for tri in P:
            rlo, rhi = int(tri[:, 0].min()), int(tri[:, 0].max())
            clo, chi = int(tri[:, 1].min()), int(tri[:, 1].max())
            rr, cc = np.mgrid[rlo:rhi, clo:chi]
            pr, pc = rr + 0.3183098861, cc + 0.6180339887
            inside = np.ones(pr.shape, bool)
            for k in range(3):
                (ar, ac), (br, bc) = tri[k], tri[(k + 1) % 3]
                # left of a->b in (u, v) = (col, -row)
                cross = (bc - ac) * (ar - pr) - (ar - br) * (pc - ac)
                inside &= cross > 0
            cover[rr[inside], cc[inside]] += 1
        if (cover[valid_cells] != 1).any():
            faults.append(f"{int((cover[valid_cells] != 1).sum())} valid cells not covered once")
        if (cover[~valid_cells] != 0).any():
            faults.append(f"{int((cover[~valid_cells] != 0).sum())} invalid cells covered")
    return faults


def to_mesh(tris) -> GridMesh:
    """(n, 3, 2) (row, col) triangles -> GridMesh."""
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3, 2)
    pts, inv = np.unique(t.reshape(-1, 2), axis=0, return_inverse=True)
    return GridMesh(pts, inv.reshape(-1, 3))


def place(tpl, r0, r1, c0, c1):
    return Tm.slot_positions(r0, r1, c0, c1)[np.array(tpl.triangles)]


# -- the table -------------------------------------------------------------------
def test_table_has_47_with_the_papers_counts():
    T = Tm.TEMPLATES
    assert len(T) == 47
    assert Counter(t.role for t in T) == {"basic": 4, "variant": 36, "dual": 7}
    roles = Counter((t.kind, t.role) for t in T)
    assert roles[("f", "variant")] == 15 and roles[("d", "variant")] == 15
    assert roles[("v", "variant")] == 3 and roles[("h", "variant")] == 3
    assert roles[("f", "dual")] == 1 and roles[("v", "dual")] == 3 and roles[("h", "dual")] == 3
    assert roles[("d", "dual")] == 0
    assert all(roles[(k, "basic")] == 1 for k in "fvhd")
    # πf's only dual is the basic one's; its variants have none
    assert [t.sides for t in T if t.kind == "f" and t.dual] == [""]
    assert len({t.name for t in T}) == 47
    # 47 different triangulations
    shapes = {frozenset(frozenset(tr) for tr in t.triangles) for t in T}
    assert len(shapes) == 47
    # every (kind, sides) variant exists exactly once without dual
    for kind, need in Tm.WANTS.items():
        free = [s for s in Tm.SIDE_ORDER if s not in need]
        for n in range(len(free) + 1):
            for extra in itertools.combinations(free, n):
                if kind in "fd" or True:
                    sides = "".join(s for s in Tm.SIDE_ORDER if s in need or s in extra)
                    tpl = Tm.lookup(kind, sides)
                    assert tpl.kind == kind and tpl.sides == sides and not tpl.dual


SIZES = [(0, 2, 0, 2), (0, 16, 0, 16), (3, 8, 10, 17), (0, 2, 0, 9), (5, 16, 0, 3)]


@pytest.mark.parametrize("tpl", Tm.TEMPLATES, ids=lambda t: t.name)
def test_each_template_tiles_its_square(tpl):
    for r0, r1, c0, c1 in SIZES:
        gm = to_mesh(place(tpl, r0, r1, c0, c1))
        cells = np.zeros((r1 + 1, c1 + 1), bool)
        cells[r0:r1, c0:c1] = True
        assert mesh_faults(gm, cells) == [], (tpl.name, (r0, r1, c0, c1))
        # exactly its own vertex set: corners, its midpoints, the centre for πd
        want = {Tm.TL, Tm.TR, Tm.BR, Tm.BL} | {Tm.MIDPOINT[s] for s in tpl.sides}
        if tpl.kind == "d":
            want.add(Tm.C)
        assert tpl.slots == want
        # the boundary edges run through every vertex of each side, in order
        e = Counter()
        for t in tpl.triangles:
            for k in range(3):
                e[(t[k], t[(k + 1) % 3])] += 1
        boundary = {d for d in e if (d[1], d[0]) not in e}
        expect = set()
        for s, (a, m, b) in Tm.SIDE_SLOTS.items():
            expect |= {(a, m), (m, b)} if s in tpl.sides else {(a, b)}
        assert boundary == expect, tpl.name


def _pairs(horizontal):
    for A_, B_ in itertools.product(Tm.TEMPLATES, repeat=2):
        if horizontal and (("R" in A_.sides) == ("L" in B_.sides)):
            yield A_, B_
        if not horizontal and (("B" in A_.sides) == ("T" in B_.sides)):
            yield A_, B_


@pytest.mark.parametrize("horizontal", [True, False])
def test_every_legal_neighbourhood_is_conforming(horizontal):
    n = 0
    for A_, B_ in _pairs(horizontal):
        if horizontal:
            tris = np.concatenate([place(A_, 0, 4, 0, 4), place(B_, 0, 4, 4, 8)])
            cells = np.ones((4, 8), bool)
        else:
            tris = np.concatenate([place(A_, 0, 4, 0, 4), place(B_, 4, 8, 0, 4)])
            cells = np.ones((8, 4), bool)
        f = mesh_faults(to_mesh(tris), cells)
        assert f == [], (A_.name, B_.name, f)
        n += 1
    assert n > 1000


def test_disagreeing_neighbours_are_detected():
    """The checker is not vacuous: πh next to πv (paper Fig. 4a) has a T-junction."""
    tris = np.concatenate([place(Tm.BY_NAME["h"], 0, 4, 0, 4), place(Tm.BY_NAME["v"], 0, 4, 4, 8)])
    assert any("T-junction" in f for f in mesh_faults(to_mesh(tris), np.ones((4, 8), bool)))


# -- whole assignments ------------------------------------------------------------
@st.composite
def assignments(draw):
    level = draw(st.integers(1, 3))
    S = 2 ** level
    rows = draw(st.integers(2, 5 * S + 2))
    cols = draw(st.integers(2, 5 * S + 2))
    ny = max(1, -(-(rows - 1) // S))
    nx = max(1, -(-(cols - 1) // S))
    kinds = np.array(draw(st.lists(st.integers(0, 3), min_size=ny * nx, max_size=ny * nx)))
    slants = np.array(draw(st.lists(st.booleans(), min_size=ny * nx, max_size=ny * nx)))
    mode = draw(st.sampled_from(["none", "sparse", "block", "dense"]))
    seed = draw(st.integers(0, 2 ** 31 - 1))
    rng = np.random.default_rng(seed)
    valid = np.ones((rows, cols), bool)
    if mode == "sparse":
        valid &= rng.random((rows, cols)) > 0.03
    elif mode == "block":
        r0, c0 = rng.integers(0, rows), rng.integers(0, cols)
        valid[r0:r0 + rng.integers(1, rows + 1), c0:c0 + rng.integers(1, cols + 1)] = False
    elif mode == "dense":
        valid &= rng.random((rows, cols)) > 0.4
    z = rng.normal(size=(rows, cols)).cumsum(0)
    return level, HeightField.from_array(np.where(valid, z, np.nan)), kinds.reshape(ny, nx), \
        slants.reshape(ny, nx)


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(assignments())
def test_random_assignments_are_conforming_and_cover_the_valid_cells(case):
    level, f, kinds, slants = case
    gm, info = Tm.assemble(f, level, kinds, slants)
    vc = f.valid_cells()
    assert mesh_faults(gm, vc) == []
    assert f.valid[gm.vertices[:, 0], gm.vertices[:, 1]].all() if len(gm.vertices) else True
    assert info["triangles"] == gm.n_triangles
    # a template square never covers an invalid cell, and fine squares hold them all
    assert info["fine"].shape == kinds.shape


def test_tiny_and_degenerate_rasters():
    for shape in [(1, 1), (1, 7), (7, 1), (2, 2), (2, 3), (3, 2)]:
        f = HeightField.from_array(np.arange(np.prod(shape), dtype=float).reshape(shape))
        a = A.analyse(f)
        gm, info = Tm.template_mesh(f, a)
        if min(shape) > 1:
            assert mesh_faults(gm, f.valid_cells()) == [] and gm.n_triangles >= 2
        else:
            assert gm.n_triangles == 0 and info["triangles"] == 0


# -- orientation --------------------------------------------------------------------
def _grid(rows, cols):
    r, c = np.mgrid[0:rows, 0:cols]
    return r.astype(float), c.astype(float)


def _edges(gm):
    F = gm.faces
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    e = np.unique(e, axis=0)
    return gm.vertices[e[:, 0]], gm.vertices[e[:, 1]]


def test_vertical_and_horizontal_steps_get_edges_along_them():
    M, S = 4, 16
    rr, cc = _grid(129, 129)
    for step in (72, 71, 70):  # z jumps between col step-1 and step
        f = HeightField.from_array(np.where(cc >= step, 20.0, 0.0))
        a = A.analyse(f, levels=M)
        gm, info = Tm.template_mesh(f, a)
        assert mesh_faults(gm, f.valid_cells()) == []
        i = (step - 1) // S
        assert all(n.startswith("v") for n in [row[i] for row in info["names"]]), info["names"]
        # vertical edges at the square's middle column, all the way down
        p, q = _edges(gm)
        cm = i * S + S // 2
        vert = (p[:, 1] == cm) & (q[:, 1] == cm)
        covered = sum(abs(int(q[k, 0] - p[k, 0])) for k in np.nonzero(vert)[0])
        assert covered == 128 and abs(cm - step) <= S // 2
        # flat elsewhere (beyond the filter's reach)
        for row in info["names"]:
            assert all(n in ("f", "f*") or n.startswith("f+") for k, n in enumerate(row)
                       if abs(k - i) >= 2)
    f = HeightField.from_array(np.where(rr >= 72, 20.0, 0.0))
    gm, info = Tm.template_mesh(f, A.analyse(f, levels=M))
    assert all(n.startswith("h") for n in info["names"][4])
    p, q = _edges(gm)
    hor = (p[:, 0] == 72) & (q[:, 0] == 72)
    assert sum(abs(int(q[k, 1] - p[k, 1])) for k in np.nonzero(hor)[0]) == 128


@pytest.mark.parametrize("sense", ["\\", "/"])
def test_diagonal_steps_get_an_edge_along_them(sense):
    M, S = 4, 16
    rr, cc = _grid(129, 129)
    # the step line runs through the square diagonals of the squares on it
    line = (cc - rr) if sense == "\\" else (cc + rr - 128)
    f = HeightField.from_array(np.where(line > 0.5, 20.0, 0.0))
    a = A.analyse(f, levels=M)
    gm, info = Tm.template_mesh(f, a)
    assert mesh_faults(gm, f.valid_cells()) == []
    p, q = _edges(gm)
    on = lambda v: (v[:, 1] - v[:, 0]) if sense == "\\" else (v[:, 1] + v[:, 0] - 128)  # noqa: E731
    along = (np.abs(on(p)) <= 1) & (np.abs(on(q)) <= 1) & (np.abs(p - q).min(axis=1) > 0)
    for j in range(1, 7):  # squares on the line, away from the raster corners
        i = j if sense == "\\" else 7 - j
        r0, c0 = j * S, i * S
        inside = ((p[:, 0] >= r0) & (p[:, 0] <= r0 + S) & (q[:, 0] >= r0) & (q[:, 0] <= r0 + S)
                  & (p[:, 1] >= c0) & (p[:, 1] <= c0 + S) & (q[:, 1] >= c0) & (q[:, 1] <= c0 + S))
        assert (along & inside).any(), (j, info["names"][j][i])
        assert info["names"][j][i][0] in "df", info["names"][j][i]


@pytest.mark.parametrize("a_, b_", [(3.0, 2.0), (-1.5, 4.0), (0.7, -0.2)])
def test_tilted_plane_gives_flat_templates_along_the_contours(a_, b_):
    rr, cc = _grid(101, 133)
    f = HeightField.from_array(a_ * cc + b_ * rr - 50.0)
    a = A.analyse(f)
    gm, info = Tm.template_mesh(f, a)
    assert mesh_faults(gm, f.valid_cells()) == []
    names = {n for row in info["names"] for n in row}
    # same signs: contours "/" -> the dual f*; opposite: the basic "\" diagonal
    assert names == ({"f*"} if a_ * b_ > 0 else {"f"})
    # every diagonal joins two samples of (nearly) equal height: along the contour
    p, q = _edges(gm)
    diag = (p[:, 0] != q[:, 0]) & (p[:, 1] != q[:, 1])
    z = f.z
    dz = np.abs(z[p[diag, 0], p[diag, 1]] - z[q[diag, 0], q[diag, 1]])
    other = np.abs(a_ * (q[diag, 1] - p[diag, 1]) - b_ * (q[diag, 0] - p[diag, 0]))
    assert (dz <= other + 1e-9).all()


# -- nodata and the real pipeline -----------------------------------------------------
def test_nodata_squares_are_full_resolution_and_conforming():
    rr, cc = _grid(97, 130)
    z = 30 * np.sin(cc / 13) + 0.2 * rr
    z[40:47, 60:71] = np.nan
    z[0:3, 0:3] = np.nan
    z[90:, 120:] = np.nan
    f = HeightField.from_array(z)
    a = A.analyse(f)
    gm, info = Tm.template_mesh(f, a)
    assert mesh_faults(gm, f.valid_cells()) == []
    assert info["fine"].any() and info["fine_triangles"] > 0
    assert np.isfinite(f.z[gm.vertices[:, 0], gm.vertices[:, 1]]).all()


@pytest.mark.parametrize("kind", [0, 1, 2, 3])
@pytest.mark.parametrize("slant", [False, True])
def test_templates_next_to_a_fine_square_take_every_side_sample(kind, slant):
    S = 4
    z = np.arange(13 * 13, dtype=float).reshape(13, 13)
    z[6, 6] = np.nan  # the centre square (rows/cols 4..8) is meshed at full resolution
    f = HeightField.from_array(z)
    gm, info = Tm.assemble(f, 2, np.full((3, 3), kind), np.full((3, 3), slant))
    assert mesh_faults(gm, f.valid_cells()) == []
    assert info["fine"].tolist() == [[False] * 3, [False, True, False], [False] * 3]
    verts = {tuple(v) for v in gm.vertices.tolist()}
    ring = {(r, c) for r in range(S, 2 * S + 1) for c in (S, 2 * S)} | \
           {(r, c) for c in range(S, 2 * S + 1) for r in (S, 2 * S)}
    assert ring <= verts
    assert info["fine_triangles"] == 2 * (16 - 4)  # 4 cells touch the invalid sample


def test_template_mesh_also_passes_the_project_checker():
    from helpers import assert_mesh_ok

    rr, cc = _grid(70, 90)
    z = np.where(cc > 40, 10.0, 0.0) + 0.1 * rr
    z[30:35, 10:20] = np.nan
    f = HeightField.from_array(z)
    gm, _ = Tm.template_mesh(f, A.analyse(f, levels=3))
    assert_mesh_ok(gm, f)


# -- the paper's synthetic sets (M = 4, 8x8 squares) ----------------------------------
def paper_sets():
    u = np.linspace(-1.0, 1.0, 128)
    U, V = np.meshgrid(u, u)
    quad = 16.1 + 36.1 * (U ** 2 - V ** 2)  # hyperbolic quadratic, -20 .. 52.2
    k = np.arange(128)
    hill = 64.0 * (1 - np.cos(np.pi * (k[None, :] + k[:, None]) / 254.0))  # 0 .. 128 diagonally
    return {"quadratic": quad, "hill": hill}


@pytest.mark.parametrize("name", ["quadratic", "hill"])
def test_paper_synthetic_sets(name, capsys):
    z = paper_sets()[name]
    f = HeightField.from_array(z)
    a = A.analyse(f, levels=4)
    assert a.grid_shape(4) == (8, 8)
    gm, info = Tm.template_mesh(f, a)
    assert mesh_faults(gm, f.valid_cells()) == []
    assert gm.n_triangles == info["triangles"] >= 128
    with capsys.disabled():
        print(f"\n[{name}] template mesh: {info['triangles']} triangles (paper: "
              f"{ {'quadratic': 272, 'hill': 158}[name] }), templates {dict(info['counts'])}")


@pytest.mark.slow
def test_figure(tmp_path):
    out = tmp_path / "t.png"
    Tm.draw_templates(str(out))
    assert out.stat().st_size > 10000

"""The tet walk: watertightness, agreement with independent ray/triangle oracles, location."""
import itertools
from fractions import Fraction

import numpy as np
import pytest

from deformtet import TetMesh
from deformtet.accel import culls as C
from deformtet.accel import tetwalk as tr
from deformtet.accel._kernels import kdop as KD
from deformtet.accel._kernels import walk_signs as K
from deformtet.accel.tetwalk import TetWalk, WalkOptions, intersect, locate
from deformtet.accel.topology import layout
from deformtet.exact.predicates import orient3d_exact
from deformtet.pipeline.study.extremes import kuhn_lattice

from _meshes import two_boxes_mesh
from _walk import TO_THE_END, start_tets, walk_frame

PRECISIONS = ["float64", "float32"]


# ----------------------------------------------------------------------------- scenes
def kuhn_grid(n):
    """Kuhn/Freudenthal subdivision of [0, n]^3: 6 tets per unit cube, integer vertices."""
    return kuhn_lattice(n)


def kuhn_box_mesh(n=6, lo=2, hi=4):
    """Kuhn grid with the tets inside [lo, hi]^3 labelled 1: the box surface is constrained."""
    pts, tets = kuhn_grid(n)
    cen = pts[tets].mean(axis=1)
    labels = ((cen > lo) & (cen < hi)).all(axis=1).astype(int)
    return TetMesh.from_tets(pts, tets, labels)


def kuhn_wall_mesh(n=4):
    """Kuhn grid with every face in the plane x == y constrained (an open, slanted wall) and the
    faces of the cube face z == 1 inside [0, 2]^2 (a second, axis-aligned patch)."""
    pts, tets = kuhn_grid(n)
    faces = np.sort(tets[:, [[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]]].reshape(-1, 3), axis=1)
    faces = np.unique(faces, axis=0)
    p = pts[faces]
    wall = (p[:, :, 0] == p[:, :, 1]).all(axis=1)
    patch = (p[:, :, 2] == 1).all(axis=1) & (p[:, :, :2] <= 2).all(axis=(1, 2))
    return TetMesh.from_tets(pts, tets, np.zeros(len(tets), int),
                             constrained_faces=faces[wall | patch])


def icosphere(subdiv=3, radius=1.0, jitter=0.0, seed=0):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdiv, radius=radius)
    v = np.asarray(s.vertices, dtype=np.float64)
    if jitter:
        rng = np.random.default_rng(seed)
        v = v * (1.0 + jitter * rng.uniform(-1, 1, (len(v), 1)))
    return v, np.asarray(s.faces)


def tetgen_scene(surfaces, lo, hi, switches="pq1.5YQ"):
    """Tetrahedralize closed surfaces inside the box [lo, hi]^3 with TetGen directly."""
    tetgen = pytest.importorskip("tetgen", reason="the tetgen extra builds the test meshes")
    import trimesh

    lo = np.full(3, lo, float) if np.isscalar(lo) else np.asarray(lo, float)
    hi = np.full(3, hi, float) if np.isscalar(hi) else np.asarray(hi, float)
    box = trimesh.creation.box(bounds=[lo, hi])
    vs, fs, off = [], [], 0
    for v, f in surfaces + [(np.asarray(box.vertices), np.asarray(box.faces))]:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    v_all, f_all = np.vstack(vs), np.vstack(fs)
    nodes, elems = tetgen.TetGen(v_all, f_all).tetrahedralize(switches=switches)[:2]
    cen = nodes[elems].mean(axis=1)
    labels = np.zeros(len(elems), int)
    for s, (v, f) in enumerate(surfaces, start=1):
        inside = trimesh.Trimesh(v, f, process=False).contains(cen)
        labels[inside] = s
    surf_faces = np.vstack(fs[:-1])
    return TetMesh.from_tets(nodes, elems, labels, constrained_faces=surf_faces)


# ----------------------------------------------------------------------------- oracles
def moller_trumbore(vertices, faces, origins, dirs, eps=1e-12):
    """Nearest hit per ray against every triangle (numpy, Moller & Trumbore 1997).

    Returns t (inf for a miss), face (-1) and the smallest barycentric coordinate of the hit
    (how close the hit is to an edge of its triangle).
    """
    tri = vertices[faces]
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    n = len(origins)
    t_out = np.full(n, np.inf)
    f_out = np.full(n, -1)
    b_out = np.zeros(n)
    for s in range(0, n, 256):
        o = origins[s:s + 256, None, :]
        d = dirs[s:s + 256, None, :]
        p = np.cross(d, e2[None])
        det = np.einsum("rfk,fk->rf", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tv = o - a[None]
            u = np.einsum("rfk,rfk->rf", tv, p) * inv
            q = np.cross(tv, e1[None])
            v = np.einsum("rfk,rfk->rf", d, q) * inv
            t = np.einsum("rfk,fk->rf", q, e2) * inv
        ok = (np.abs(det) > eps) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        t = np.where(ok, t, np.inf)
        j = np.argmin(t, axis=1)
        r = np.arange(len(j))
        t_out[s:s + 256] = t[r, j]
        f_out[s:s + 256] = np.where(np.isfinite(t[r, j]), j, -1)
        b_out[s:s + 256] = np.minimum(np.minimum(u[r, j], v[r, j]), 1 - u[r, j] - v[r, j])
    return t_out, f_out, b_out


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def slab(o, d, lo, hi):
    """Entry and exit distance of the line o + t d through the box [lo, hi]^3."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    inside = (o >= lo) & (o <= hi)
    tn = np.where(d == 0, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)).max(axis=1)
    tf = np.where(d == 0, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2)).min(axis=1)
    return tn, tf


# ----------------------------------------------------------------------------- edge signs
def test_edge_sign_is_antisymmetric_and_exact():
    rng = np.random.default_rng(1)
    # generic values, exact zeros, and nearly-degenerate products
    vals = np.concatenate([rng.normal(size=200), np.zeros(50), np.ones(50),
                           1.0 + rng.integers(-3, 4, 100) * 2.0**-52])
    for _ in range(4000):
        ax, ay, bx, by = rng.choice(vals, 4)
        for exact32 in (False, True):
            if exact32:
                ax, ay, bx, by = (float(np.float32(x)) for x in (ax, ay, bx, by))
            s_ab = K._side(3, ax, ay, 7, bx, by, exact32)
            s_ba = K._side(7, bx, by, 3, ax, ay, exact32)
            assert s_ab == -s_ba and s_ab in (-1, 1)
            exact = Fraction(ax) * Fraction(by) - Fraction(ay) * Fraction(bx)
            if exact != 0:
                assert s_ab == (1 if exact > 0 else -1)


def test_projection_is_fused_and_deterministic():
    """The float64 projection X = (p_x - o_x) - s_x (p_z - o_z) rounds once after the product
    (an FMA): it must equal the correctly rounded value of the exact expression on the rounded
    differences, including where the unfused formula rounds differently."""
    rng = np.random.default_rng(4)
    differ = 0
    for _ in range(3000):
        px, py, pz, ox, oy, oz = rng.normal(size=6) * 10.0 ** rng.integers(-3, 4, 6)
        sx, sy = rng.normal(size=2)
        X, Y = K._proj(px, py, pz, ox, oy, oz, sx, sy, False)
        az = pz - oz
        for got, d, s in ((X, px - ox, sx), (Y, py - oy, sy)):
            want = float(Fraction(d) - Fraction(s) * Fraction(az))
            assert got == want
            differ += got != d - s * az
    assert differ > 100  # the unfused formula would fail this test


def _fraction_sign(ax, ay, bx, by):
    exact = Fraction(ax) * Fraction(by) - Fraction(ay) * Fraction(bx)
    return (exact > 0) - (exact < 0)


def _near_singular_cases(n, seed):
    """(ax, ay, bx, by) with ax*by within a few ulps of ay*bx (or equal): the filter cannot
    decide them, the exact stage must."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        ax, ay = rng.normal(size=2) * 10.0 ** rng.integers(-8, 9, 2)
        lam = rng.normal() * 10.0 ** rng.integers(-4, 5)
        bx, by = ax * lam, ay * lam  # collinear up to the rounding of the two products
        k = rng.integers(-3, 4)
        by = np.nextafter(by, np.inf) if k > 0 else (np.nextafter(by, -np.inf) if k < 0 else by)
        out.append((ax, ay, bx, by))
    # exactly collinear integers and powers of two, where the determinant is exactly zero
    out += [(3.0, 5.0, 6.0, 10.0), (2.0**-40, 2.0**40, 1.0, 2.0**80), (0.0, 1.0, 0.0, 7.0)]
    return out


def test_exact_sign_resolves_cancellation():
    # ax*by and ay*bx agree to the last bit in floating point but differ exactly
    a = 1.0 + 2.0**-30
    b = 1.0 - 2.0**-30
    c = 1.0 + 2.0**-29
    cases = [(a, 1.0, 1.0, b), (c, a, b, 1.0), (a, b, a, b), (1e-200, 1e-200, 3.0, 3.0)]
    cases += _near_singular_cases(3000, 11)
    signs = []
    for ax, ay, bx, by in cases:
        want = _fraction_sign(ax, ay, bx, by)
        assert K._exact_sign2(ax, ay, bx, by) == want, (ax, ay, bx, by)
        signs.append(want)
    # the cases span both signs and zero, and the naive difference gets many of them wrong
    assert {-1, 0, 1} <= set(signs)
    naive = [np.sign(ax * by - ay * bx) for ax, ay, bx, by in cases]
    assert sum(int(s != w) for s, w in zip(naive, signs)) > 300


def test_side_is_exact_antisymmetric_and_perturbed():
    """sigma(a, b) in both precisions: the exact sign where it is nonzero, the perturbation
    (sign of a_y - b_y, then of b_x - a_x) where it is zero, +1 with the lower id first for a
    point-edge, and sigma(b, a) = -sigma(a, b) always."""
    cases = _near_singular_cases(2000, 12)
    cases += [(1.0, 2.0, 1.0, 2.0), (0.0, 0.0, 0.0, 0.0), (2.0, 4.0, 1.0, 2.0),
              (1.0, 0.0, 3.0, 0.0)]
    for ax, ay, bx, by in cases:
        for exact32 in (False, True):
            if exact32:  # the float32 path sees float32 coordinates
                ax, ay, bx, by = (float(np.float32(v)) for v in (ax, ay, bx, by))
            want = _fraction_sign(ax, ay, bx, by)
            if want == 0:
                want = (ay > by) - (ay < by) or (bx > ax) - (bx < ax) or 1
            s = K._side(3, ax, ay, 7, bx, by, exact32)
            assert s == want, (ax, ay, bx, by, exact32)
            assert K._side(7, bx, by, 3, ax, ay, exact32) == -s


# ----------------------------------------------------------------------------- watertightness
@pytest.fixture(scope="module")
def kuhn_box():
    return kuhn_box_mesh()


def lattice_rays(n=6, lo=2, hi=4, comps=(0, 1, -1, 2, -2, 4, -4, 3)):
    """Origins on the half-integer lattice (vertices, edge midpoints, face and cube centres of the
    Kuhn grid) and integer directions: many rays pass exactly through vertices, along edges and
    inside faces."""
    d = unit([v for v in itertools.product(comps, repeat=3) if any(v)])
    g = np.arange(1, 2 * n) / 2.0
    o = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    in_box = ((o >= lo) & (o <= hi)).all(axis=1)
    on_surface = in_box & ((o == lo) | (o == hi)).any(axis=1)
    o = o[~on_surface]  # a ray starting on the surface has no well-defined first hit
    return np.repeat(o, len(d), axis=0), np.tile(d, (len(o), 1))


@pytest.mark.parametrize("precision", PRECISIONS)
def test_kuhn_lattice_rays_watertight(kuhn_box, precision):
    lo, hi = 2.0, 4.0
    o, d = lattice_rays()
    assert len(o) > 600_000  # with both precisions, over 10^6 degenerate-rich rays
    res = intersect(kuhn_box, o, d, precision=precision,
                    options=WalkOptions(kdop=False))  # every ray walked
    t, face, steps = res
    assert res.lost == 0
    assert res.step_cap_hits == 0
    assert res.start_searches > 0  # origins on vertices / edges / faces were exercised
    assert steps.min() >= 1 and res.culled == 0
    # the k-DOP cull decides many of these rays (grazing the box's edges and corners) without
    # walking them, and changes no result
    rc = intersect(kuhn_box, o, d, precision=precision)
    assert rc.culled > 100_000 and (rc.steps == 0).sum() == rc.culled
    assert rc.lost == 0 and rc.step_cap_hits == 0
    np.testing.assert_array_equal(rc.face, face)
    np.testing.assert_array_equal(rc.t, t)
    assert (rc.face[rc.steps == 0] == -1).all()
    # walked to the domain boundary (no early exit either): the same results, more tets
    rf = intersect(kuhn_box, o, d, precision=precision, options=WalkOptions(early_exit=False))
    np.testing.assert_array_equal(rf.face, face)
    np.testing.assert_array_equal(rf.t, t)
    assert (rf.steps >= steps).all() and rf.steps.sum() > steps.sum()
    tol = 1e-12 if precision == "float64" else 1e-6
    tn, tf = slab(o, d, lo, hi)
    # every ray from inside the box hits its surface, exactly where the box says
    inside = ((o > lo) & (o < hi)).all(axis=1)
    assert np.isfinite(t[inside]).all() and (face[inside] >= 0).all()
    np.testing.assert_allclose(t[inside], tf[inside], rtol=tol, atol=tol)
    # from outside: clear hits (interior of a box side) and clear misses must agree exactly
    out = ~inside
    with np.errstate(invalid="ignore"):
        hp = o + np.where(np.isfinite(tn), tn, 0.0)[:, None] * d
    n_planes = ((np.abs(hp - lo) < 1e-9) | (np.abs(hp - hi) < 1e-9)).sum(axis=1)
    clear_hit = out & (tn > 0) & (tn < tf - 1e-9) & (n_planes == 1)
    clear_miss = out & ((tn > tf + 1e-9) | (tf < 0))
    assert clear_hit.sum() > 10_000 and clear_miss.sum() > 100_000
    assert (face[clear_hit] >= 0).all()
    np.testing.assert_allclose(t[clear_hit], tn[clear_hit], rtol=tol, atol=tol)
    assert (face[clear_miss] == -1).all() and np.isinf(t[clear_miss]).all()
    # every reported hit lies on the box surface, on the face that was reported
    hit = face >= 0
    p = o[hit] + t[hit, None] * d[hit]
    tri = kuhn_box.points[kuhn_box.surface_faces[face[hit]]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert np.abs(np.einsum("ij,ij->i", p - tri[:, 0], n)).max() < 1e-9 if precision == "float64" \
        else np.abs(np.einsum("ij,ij->i", p - tri[:, 0], n)).max() < 1e-5


@pytest.mark.parametrize("precision", PRECISIONS)
def test_kuhn_wall_degenerate_rays_and_oracle(precision):
    mesh = kuhn_wall_mesh()
    # degenerate rays: lattice origins, integer directions (through vertices, along edges,
    # inside the constrained plane x == y)
    comps = (0, 1, -1, 2, -2)
    d = unit([v for v in itertools.product(comps, repeat=3) if any(v)])
    g = np.arange(1, 8) / 2.0
    o = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    oo, dd = np.repeat(o, len(d), axis=0), np.tile(d, (len(o), 1))
    res = intersect(mesh, oo, dd, precision=precision)
    assert res.lost == 0 and res.step_cap_hits == 0
    # generic rays: same answer as an independent brute-force test on mesh.surface()
    rng = np.random.default_rng(7)
    o = rng.uniform(0.05, 3.95, (20000, 3))
    d = unit(rng.normal(size=(20000, 3)))
    t, face, _ = intersect(mesh, o, d, precision=precision)
    surf = mesh.surface()
    t_ref, f_ref, b_ref = moller_trumbore(np.asarray(surf.vertices), np.asarray(surf.faces), o, d)
    clear = b_ref > 1e-6  # not within rounding of a triangle edge
    clear |= f_ref < 0
    assert (face[clear] == f_ref[clear]).all()
    both = clear & (f_ref >= 0)
    tol = 1e-10 if precision == "float64" else 1e-5
    np.testing.assert_allclose(t[both], t_ref[both], rtol=tol, atol=tol)


@pytest.fixture(scope="module")
def sphere_scene():
    v, f = icosphere(subdiv=3, radius=1.0, jitter=0.05, seed=3)
    return tetgen_scene([(v, f)], -2.0, 2.0)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_closed_surface_interior_rays_all_hit(sphere_scene, precision):
    """pbrt's Triangle.Watertight in the tet mesh: from inside a closed jittered sphere every
    ray must hit it."""
    rng = np.random.default_rng(11)
    n = 100_000
    o = unit(rng.normal(size=(n, 3))) * rng.uniform(0.0, 0.9, (n, 1)) ** (1 / 3) * 0.9
    d = unit(rng.normal(size=(n, 3)))
    res = intersect(sphere_scene, o, d, precision=precision)
    t, face, _ = res
    assert res.lost == 0 and res.step_cap_hits == 0
    assert (face >= 0).all() and np.isfinite(t).all()
    assert (t > 0).all() and (t < 2.0).all()  # |o| < 0.87, the sphere lies within r < 1.05
    # rays aimed from the box at the sphere's centre hit it too
    o2 = unit(rng.normal(size=(n, 3))) * 1.7
    d2 = unit(-o2 + rng.normal(scale=1e-3, size=o2.shape))
    res2 = intersect(sphere_scene, o2, d2, precision=precision)
    assert res2.lost == 0 and (res2.face >= 0).all()


@pytest.mark.parametrize("precision", PRECISIONS)
def test_agrees_with_brute_force_on_same_triangles(sphere_scene, precision):
    rng = np.random.default_rng(5)
    n = 20000
    o = rng.uniform(-1.9, 1.9, (n, 3))
    d = unit(rng.normal(size=(n, 3)))
    t, face, steps = intersect(sphere_scene, o, d, precision=precision)
    surf = sphere_scene.surface()
    t_ref, f_ref, b_ref = moller_trumbore(np.asarray(surf.vertices), np.asarray(surf.faces), o, d)
    clear = (b_ref > 1e-7) | (f_ref < 0)
    assert clear.mean() > 0.99
    assert ((face >= 0) == (f_ref >= 0)).mean() > 0.9999
    assert (face[clear] == f_ref[clear]).mean() > 0.9999
    both = (face == f_ref) & (face >= 0)
    # float32 vertices: errors of about 1e-7 of the coordinates (~2), not of t
    rtol, atol = (1e-9, 1e-12) if precision == "float64" else (1e-5, 1e-6)
    np.testing.assert_allclose(t[both], t_ref[both], rtol=rtol, atol=atol)


def test_deformed_frame_and_t_max(sphere_scene):
    # a new frame (same topology, moved points) reuses the cached layout and stays exact
    p = sphere_scene.points
    moved = sphere_scene.with_points(p + 0.02 * np.sin(3 * p[:, [1, 2, 0]]))
    assert (moved.volumes() > 0).all()
    assert layout(moved) is layout(sphere_scene)  # one layout per topology
    rng = np.random.default_rng(9)
    o = rng.uniform(-1.5, 1.5, (5000, 3))
    d = unit(rng.normal(size=(5000, 3)))
    t, face, _ = intersect(moved, o, d)
    surf = moved.surface()
    t_ref, f_ref, b_ref = moller_trumbore(np.asarray(surf.vertices), np.asarray(surf.faces), o, d)
    clear = (b_ref > 1e-7) | (f_ref < 0)
    assert (face[clear] == f_ref[clear]).all()
    # t_max turns farther hits into misses
    tm = np.where(np.isfinite(t), 0.5 * t, 1.0)
    t2, face2, _ = intersect(moved, o, d, t_max=tm)
    assert (face2 == -1).all() and np.isinf(t2).all()


@pytest.mark.parametrize("precision", PRECISIONS)
def test_trace_order_and_shared_origin_do_not_change_results(sphere_scene, precision,
                                                             monkeypatch):
    """The kernel's tracing order (render() traces camera rays tile by tile) and a single shared
    origin, given as one row or as the eye's frame (the points translated to it), and a single
    shared start tet, must give, ray by ray, exactly what tracing in input order with one origin
    and one start tet per ray gives."""
    rng = np.random.default_rng(21)
    n = 3000
    eye = np.array([0.3, -0.2, 1.6])
    d = unit(-eye + rng.normal(scale=0.6, size=(n, 3)))  # about the sphere, some past it
    frame = walk_frame(sphere_scene, precision)
    pts = frame.pts
    start = start_tets(frame, eye)
    start = np.full(n, start[0], np.int64)
    tmax = np.full(n, np.inf)
    # the same early-exit masks for all (by default one origin outside the k-DOP takes none)
    culls = tr.Culls(masks=C.cull_masks(frame.layout, pts))
    ref = tr._trace_prepared(frame, np.repeat(eye[None, :], n, axis=0), d, start, tmax,
                             tr.DEFAULT_STEP_CAP, culls)
    perm = rng.permutation(n)
    assert n * tr.EYE_FRAME_RAYS_PER_POINT >= len(pts)  # so float64 uses the eye's frame here
    got = tr._trace_prepared(frame, eye[None, :].copy(), d, start, tmax, tr.DEFAULT_STEP_CAP,
                             culls, seq=perm)
    monkeypatch.setattr(tr, "EYE_FRAME_RAYS_PER_POINT", 0)  # one origin row, not translated
    row = tr._trace_prepared(frame, eye[None, :].copy(), d, start, tmax, tr.DEFAULT_STEP_CAP,
                             culls, seq=perm)
    one = tr._trace_prepared(frame, eye[None, :].copy(), d, start[:1], tmax,
                             tr.DEFAULT_STEP_CAP, culls, seq=perm)
    assert (ref["face"] >= 0).mean() > 0.3 and (ref["face"] < 0).mean() > 0.05
    for key in tr._RAY_KEYS:
        np.testing.assert_array_equal(got[key], ref[key], err_msg=key)
        np.testing.assert_array_equal(row[key], ref[key], err_msg=key)
        np.testing.assert_array_equal(one[key], ref[key], err_msg=key)
    if precision == "float32":  # the float64 retry of capped rays, with one shared start tet
        runs = [tr.trace_rays(frame, eye[None, :].copy(), d, s, tmax, 3, tr.Culls(),
                              fallback=True)
                for s in (start, start[:1])]
        assert runs[0][1] > 100 and runs[1][1] == runs[0][1]  # rays retried
        for key in tr._RAY_KEYS:
            np.testing.assert_array_equal(runs[1][0][key], runs[0][0][key], err_msg=key)
    with pytest.raises(ValueError, match="start must hold one tet or one per ray"):
        tr._trace_prepared(frame, eye[None, :].copy(), d, start[:2], tmax, tr.DEFAULT_STEP_CAP,
                           tr.Culls())


def _box_rays(precision, seed, n=20000):
    """A Kuhn grid whose constrained box fills 1/216 of the domain, and n random rays from
    inside the domain: (the frame in that precision, origins, directions, start tets)."""
    mesh = kuhn_box_mesh(n=12, lo=5, hi=7)
    rng = np.random.default_rng(seed)
    o = rng.uniform(3.3, 8.7, (n, 3))
    d = unit(rng.normal(size=(n, 3)))
    frame = walk_frame(mesh, precision)
    return frame, o, d, start_tets(frame, o)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_early_exit_beyond_the_surface_box_changes_no_result(precision):
    """Rays that leave the constrained faces' bounding box for good stop there as misses: every
    face and depth must equal those of the walk run to the domain boundary, with fewer tets."""
    frame, o, d, start = _box_rays(precision, seed=8)
    n = len(d)
    tmax = np.full(n, np.inf)
    masks = C.cull_masks(frame.layout, frame.pts)
    assert masks.any()
    full = tr._trace_prepared(frame, o, d, start, tmax, tr.DEFAULT_STEP_CAP, TO_THE_END)
    cut = tr._trace_prepared(frame, o, d, start, tmax, tr.DEFAULT_STEP_CAP,
                             tr.Culls(masks=masks, kdop=tr.OFF))
    np.testing.assert_array_equal(cut["face"], full["face"])
    np.testing.assert_array_equal(cut["t"], full["t"])
    np.testing.assert_array_equal(cut["status"], full["status"])
    assert (cut["steps"] <= full["steps"]).all()
    miss = full["face"] < 0
    assert miss.mean() > 0.2 and cut["steps"][miss].sum() < 0.8 * full["steps"][miss].sum()
    # the criterion itself: a ray stopped early is beyond the box of the sphere and moving away
    lo, hi = np.full(3, 5.0), np.full(3, 7.0)
    early = np.flatnonzero(cut["steps"] < full["steps"])
    assert len(early) > 0
    far = o[early] + 100.0 * d[early]  # far along the ray: still outside the box on some axis
    assert ((far > hi) | (far < lo)).any(axis=1).all()


@pytest.mark.parametrize("precision", PRECISIONS)
def test_no_masks_walk_equals_the_all_zero_masks_walk(precision):
    """Without early-exit masks (an empty array: the kernel's second copy of the walk, its mask
    test folded away, and no direction masks) every output equals the walk given all-zero masks
    (the first copy, testing each face and never exiting): rays starting inside tets, rays
    passing through a given triangle, rays starting on a face (as shadow rays do) and rays
    stopped by a small step cap; with the real masks the misses end earlier."""
    frame, o, d, start = _box_rays(precision, seed=9)
    n = len(d)
    zero = np.zeros(frame.layout.n_points, np.uint32)
    assert C.NO_MASKS.shape == (0,)

    def both(o, d, start, cap=tr.DEFAULT_STEP_CAP, **kw):
        args = (frame, np.ascontiguousarray(o), np.ascontiguousarray(d), start,
                np.full(len(d), np.inf), cap)
        none = tr._trace_prepared(*args, tr.Culls(masks=C.NO_MASKS, kdop=tr.OFF), **kw)
        zeros = tr._trace_prepared(*args, tr.Culls(masks=zero, kdop=tr.OFF), **kw)
        for key in tr._RAY_KEYS:
            np.testing.assert_array_equal(none[key], zeros[key], err_msg=key)
        assert len(none["masks"]) == 0 and none["masks"].dtype == np.uint32
        return none

    none = both(o, d, start)
    cut = tr._trace_prepared(frame, o, d, start, np.full(n, np.inf), tr.DEFAULT_STEP_CAP,
                             tr.Culls(masks=C.cull_masks(frame.layout, frame.pts), kdop=tr.OFF))
    np.testing.assert_array_equal(cut["face"], none["face"])
    assert (cut["steps"] < none["steps"]).sum() > 0.1 * n
    hit = np.flatnonzero(none["face"] >= 0)
    assert len(hit) > 1000
    # through the first hit's triangle, on to the next one
    through = both(o, d, start, ignore_tri=none["face"])
    assert (through["face"][hit] != none["face"][hit]).mean() > 0.9
    # a step cap most rays reach
    capped = both(o, d, start, cap=4)
    assert (capped["status"] == K.ST_CAP).sum() > 0.3 * n
    # from the hit point back into the tet the hit left through (the shadow rays' start)
    ph = o[hit] + none["t"][hit, None] * d[hit]
    back = both(ph, -d[hit], none["tet"][hit], start_face=none["lface"][hit].astype(np.int8),
                ignore_tri=none["face"][hit])
    assert (back["steps"] > 0).all() and (back["face"] >= 0).mean() > 0.3


def test_chunk_size_changes_no_result(monkeypatch):
    """The rays' split into parallel tasks (``_chunk_size``) changes no output and drops no
    ray: tasks of 1, 7 (a partial last one), 64 and 1,024 rays, and the default; the default
    shrinks its tasks for few rays, down to 64."""
    from deformtet.accel._kernels import walk as KW

    assert KW._chunk_size(10**6, 2) == 1024 and KW._chunk_size(16384, 2) == 1024
    assert KW._chunk_size(16383, 2) == 512 and KW._chunk_size(100, 4) == 64
    frame, o, d, start = _box_rays("float64", seed=10, n=5000)

    def run():
        return tr._trace_prepared(frame, o, d, start, np.full(len(d), np.inf),
                                  tr.DEFAULT_STEP_CAP, tr.Culls(kdop=tr.OFF))

    ref = run()
    assert (ref["steps"] > 0).mean() > 0.5 and (ref["face"] >= 0).mean() > 0.1
    for ch in (1, 7, 64, 1024):
        monkeypatch.setattr(KW, "_chunk_size", lambda n, threads, ch=ch: ch)
        got = run()
        for key in tr._RAY_KEYS:
            np.testing.assert_array_equal(got[key], ref[key], err_msg=f"{key}, {ch} rays")


@pytest.mark.parametrize("precision", PRECISIONS)
def test_early_exit_masks_widen_the_box(precision):
    """The early-exit bits (per vertex; a face's are the AND of its vertices') are set exactly
    for faces beyond the widened slabs: never on a face whose vertices all lie on the
    constrained box (they touch its planes: a narrowed slab would mark the box's own faces and
    stop rays before they hit them), always on a face a full grid step beyond a plane."""
    mesh = kuhn_box_mesh(n=12, lo=5, hi=7)
    lay = layout(mesh)
    pts = lay.points(mesh, precision)
    vm = C.cull_masks(lay, pts)
    assert vm.shape == (len(pts),)
    fv = lay.rec[:, :4][:, K._FVA]  # (m, 4, 3) layout vertex ids of each local face
    masks = np.bitwise_and.reduce(vm[fv], axis=2)  # (m, 4): a face's bits, as the walk forms them
    on_surf = np.zeros(len(pts), bool)
    on_surf[lay.surf_verts] = True
    touching = on_surf[fv].all(axis=2)
    assert touching.sum() > 100
    assert not masks[touching].any()
    x = np.asarray(pts, np.float64)[fv][..., 0]  # (m, 4, 3) x of each face's vertices
    beyond_hi = (x >= 8.0).all(axis=2)
    beyond_lo = (x <= 4.0).all(axis=2)
    assert beyond_hi.sum() > 1000 and beyond_lo.sum() > 1000
    assert ((masks[beyond_hi] & 1) == 1).all()  # bit 0: above slab 0 (x)
    assert ((masks[beyond_lo] & 2) == 2).all()  # bit 1: below it
    assert not (masks[~beyond_hi & (x <= 7.0).any(axis=2)] & 1).any()


KDOP_DIRS = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1),
             (1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1), (0, 1, -1)]


def exact_kdop(points):
    """The 13 exact (rational) slabs (lo, hi) of the 26-plane k-DOP of points."""
    P = [[Fraction(float(c)) for c in p] for p in points]
    slabs = []
    for n in KDOP_DIRS:
        proj = [sum(ni * pi for ni, pi in zip(n, p)) for p in P]
        slabs.append((min(proj), max(proj)))
    return slabs


def exact_kdop_gap(slabs, o, d, widen=Fraction(0)):
    """Exact test of the half-line o + t d, t >= 0, against the k-DOP ``slabs`` widened by
    ``widen``: True when it misses.  Written independently of the kernel."""
    te, tx = Fraction(0), None
    for n, (lo, hi) in zip(KDOP_DIRS, slabs):
        lo, hi = lo - widen, hi + widen
        dn = sum(ni * Fraction(float(di)) for ni, di in zip(n, d))
        on = sum(ni * Fraction(float(oi)) for ni, oi in zip(n, o))
        if dn == 0:
            if not lo <= on <= hi:
                return True
            continue
        a, b = (lo - on) / dn, (hi - on) / dn
        a, b = min(a, b), max(a, b)
        te = max(te, a)
        tx = b if tx is None else min(tx, b)
        if te > tx:
            return True
    return False


@pytest.mark.parametrize("precision", PRECISIONS)
def test_kdop_cull_is_conservative(precision):
    """The k-DOP ray cull never culls a ray that meets the exact k-DOP of the constrained
    vertices (rays aimed exactly at those vertices graze it), and does cull every ray that misses
    it by a clear gap (against an exact rational slab test)."""
    rng = np.random.default_rng(11)
    pts = rng.normal(size=(40, 3)) * [3.0, 1.0, 2.0] + [10.0, -4.0, 7.0]
    if precision == "float32":
        pts = pts.astype(np.float32).astype(np.float64)
    sv = np.arange(len(pts))
    kd = np.empty(26)
    KD._kdop_bounds(pts, sv, C.KDOP_MARGIN[precision], 60.0, kd)
    slabs = exact_kdop(pts)
    hits = misses = 0
    for i in range(600):
        o = pts.mean(axis=0) + unit(rng.normal(size=(1, 3)))[0] * rng.uniform(8, 40)
        if i % 3 == 0:  # aimed exactly at a constrained vertex: meets the k-DOP
            d = unit((pts[rng.integers(len(pts))] - o)[None])[0]
        elif i % 3 == 1:  # axis- or diagonal-parallel directions (exact zeros in n . d)
            d = unit(np.array([KDOP_DIRS[rng.integers(13)]], float)
                     * rng.choice([-1.0, 1.0]))[0]
        else:
            d = unit(rng.normal(size=(1, 3)))[0]
        ab = np.empty(26)
        KD._kdop_offsets(o[0], o[1], o[2], kd, ab)
        culled = KD._kdop_miss(d[0], d[1], d[2], ab)
        if i % 3 == 0:
            assert not culled, (o, d)
        if culled:
            assert exact_kdop_gap(slabs, o, d), (o, d)  # never a ray that meets the k-DOP
            misses += 1
        else:
            # not culled: then it does not miss by a clear gap (1e-4 of the scene's scale),
            # unless a slab it is nearly but not exactly parallel to was skipped
            dn = np.array(KDOP_DIRS, float) @ d
            skipped = ((dn != 0) & (np.abs(dn) <= 2.0**-12 * np.abs(d).sum())).any()
            assert skipped or not exact_kdop_gap(slabs, o, d, widen=Fraction(1, 10**4) * 30), (o, d)
            hits += 1
    assert misses > 100 and hits > 150


def test_step_cap_is_counted(sphere_scene):
    o = np.zeros((100, 3))
    d = unit(np.random.default_rng(2).normal(size=(100, 3)))
    res = intersect(sphere_scene, o, d, step_cap=2)
    full = intersect(sphere_scene, o, d)
    assert res.step_cap_hits == int((full.steps > 2).sum()) > 0
    assert (res.face[full.steps > 2] == -1).all()


def test_tetwalk_accelerator_interface(sphere_scene):
    rng = np.random.default_rng(4)
    o = rng.uniform(-1.5, 1.5, (1000, 3))
    d = unit(rng.normal(size=(1000, 3)))
    acc = TetWalk(sphere_scene)
    h = acc.intersect(o, d)
    ref = intersect(sphere_scene, o, d)
    np.testing.assert_array_equal(h.face, ref.face)
    np.testing.assert_array_equal(h.t, ref.t)
    np.testing.assert_array_equal(h.cost, ref.steps)  # cost: tets visited
    assert len(h) == 1000 and acc.last is not None and acc.last.lost == 0
    np.testing.assert_array_equal(acc.last.face, ref.face)
    c = h.counters
    assert c.rays == 1000 and c.lost == 0 and c.step_cap_hits == 0
    assert c.precision_used == "float64" and c.start_searches == ref.start_searches
    assert 0.2 < (h.face >= 0).mean() < 1.0
    np.testing.assert_array_equal(acc.bounds(), sphere_scene.bounds)
    # occluded: a hit strictly before t_max
    tm = np.where(h.face >= 0, np.where(np.arange(1000) % 2 == 0, 0.5, 2.0) * h.t, 10.0)
    np.testing.assert_array_equal(acc.occluded(o, d, tm), (h.face >= 0) & (tm > h.t))
    # its options, precision and step cap are those of intersect()
    acc32 = TetWalk(sphere_scene, precision="float32", step_cap=3,
                    options=WalkOptions(fallback=False))
    h32 = acc32.intersect(o, d)
    r32 = intersect(sphere_scene, o, d, precision="float32", step_cap=3,
                    options=WalkOptions(fallback=False))
    np.testing.assert_array_equal(h32.face, r32.face)
    np.testing.assert_array_equal(h32.cost, r32.steps)
    assert h32.counters.precision_used == "float32"
    assert h32.counters.step_cap_hits == r32.step_cap_hits > 100 and r32.retried == 0
    # update(): the next frame's points
    p = sphere_scene.points
    moved = sphere_scene.with_points(p + 0.02 * np.sin(3 * p[:, [1, 2, 0]]))
    acc.update(moved)
    assert acc.mesh is moved
    hm = acc.intersect(o, d)
    rm = intersect(moved, o, d)
    np.testing.assert_array_equal(hm.face, rm.face)
    np.testing.assert_array_equal(hm.t, rm.t)
    assert (hm.t != h.t).any()
    for bad, msg in ((dict(step_cap=0), "step_cap"), (dict(options={"kdop": False}), "options"),
                     (dict(precision="float16"), "precision")):
        with pytest.raises(ValueError, match=msg):
            TetWalk(sphere_scene, **bad)


# ----------------------------------------------------------------------------- location
def test_locate_returns_containing_tet(sphere_scene):
    rng = np.random.default_rng(8)
    q = rng.uniform(-1.99, 1.99, (300, 3))
    tets = locate(sphere_scene, q)
    p = sphere_scene.points

    def contains(ti, qi):
        a, b, c, dd = p[sphere_scene.tets[ti]]
        # inside or on the boundary of the positive tet: no face sees q strictly outside
        return all(orient3d_exact(*f, qi) <= 0
                   for f in [(b, c, dd), (a, dd, c), (a, b, dd), (a, c, b)])

    assert all(contains(ti, qi) for qi, ti in zip(q, tets))
    # from another start tet (last frame's answer) the walk still ends in a containing tet
    hinted = locate(sphere_scene, q[:50], start=int(tets[-1]))
    assert all(contains(ti, qi) for qi, ti in zip(q[:50], hinted))
    single = locate(sphere_scene, q[0])
    assert isinstance(single, int) and contains(single, q[0])


def test_origin_outside_domain_is_a_clear_error(sphere_scene):
    with pytest.raises(ValueError, match="outside the tetrahedralized domain"):
        locate(sphere_scene, [5.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="outside the tetrahedralized domain"):
        intersect(sphere_scene, [0.0, 0.0, 2.5], [[0.0, 0.0, 1.0]])


def test_bad_input_errors(sphere_scene):
    with pytest.raises(ValueError, match="unit vectors"):
        intersect(sphere_scene, np.zeros(3), [[0.0, 0.0, 2.0]])
    with pytest.raises(ValueError, match="precision"):
        intersect(sphere_scene, np.zeros(3), [[0.0, 0.0, 1.0]], precision="float16")
    with pytest.raises(ValueError, match="same shape"):
        intersect(sphere_scene, np.zeros((2, 3)), np.tile([0.0, 0.0, 1.0], (3, 1)))
    with pytest.raises(ValueError, match="NaN"):
        intersect(sphere_scene, [np.nan, 0, 0], [[0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------- Embree
@pytest.fixture(scope="module")
def elephant():
    import deformtet

    if not hasattr(deformtet, "tetrahedralize"):
        pytest.skip("deformtet.tetrahedralize is not available")
    pytest.importorskip("tetgen", reason="the tetgen extra builds the elephant mesh")
    return deformtet.tetrahedralize("elephant.off", backend="tetgen", progress=False)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_agrees_with_embree_on_elephant(elephant, precision):
    pytest.importorskip("embreex", reason="the embree extra (embreex) is the anchor")
    from deformtet.renderer.camera import Camera
    from deformtet.accel.embree import EmbreeBVH

    lo, hi = elephant.bounds
    cam = Camera(eye=[0.1, 0.2, 0.6], target=[0.0, 0.0, 0.0], fov_deg=60, width=128,
                 height=128)
    assert ((cam.eye > lo) & (cam.eye < hi)).all()
    o, d = cam.rays()
    res = intersect(elephant, o, d, precision=precision)
    assert res.lost == 0 and res.step_cap_hits == 0
    eh = EmbreeBVH(elephant).intersect(o, d)  # Embree's face, t recomputed in float64 on it
    te, fe = eh.t, eh.face
    assert eh.cost is None and eh.counters.rays == len(d)
    hit_agree = ((res.face >= 0) == (fe >= 0)).mean()
    assert hit_agree >= 0.9999
    assert (fe >= 0).mean() > 0.3
    same = (res.face == fe) & (fe >= 0)
    assert same.mean() / (fe >= 0).mean() > 0.999
    rel = np.abs(res.t[same] - te[same]) / te[same]
    assert rel.max() < (1e-9 if precision == "float64" else 1e-5)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_kdop_cull_replaces_the_early_exit_for_an_eye_outside_it(precision):
    """With the k-DOP ray cull on, rays from one origin outside the k-DOP take no early-exit
    masks (``culls.kdop_replaces_masks``): their tets per ray are those of a trace given no
    masks, not those of one given them.  From an origin inside the k-DOP (the gap between two
    boxes), and for rays with their own origins, the masks stay.  The faces and depths are the
    same every way; ``intersect`` with one origin follows the same rule."""
    mesh = two_boxes_mesh()
    frame = walk_frame(mesh, precision)
    lay, pts = frame.layout, frame.pts
    masks = C.cull_masks(lay, pts)
    rng = np.random.default_rng(21)
    d = unit(rng.normal(size=(3000, 3)))
    tmax = np.full(len(d), np.inf)
    for eye, inside in (((0.6, 7.3, 0.45), False), ((4.1, 3.9, 4.3), True)):
        eye = np.array(eye)[None, :]
        hull = C.kdop_bounds(lay, pts, precision, eye)
        assert C.kdop_replaces_masks(hull, eye) is (not inside)
        start = start_tets(frame, eye)
        args = (frame, eye, d, start, tmax, tr.DEFAULT_STEP_CAP)
        default = tr._trace_prepared(*args, tr.Culls())
        bare = tr._trace_prepared(*args, tr.Culls(masks=C.NO_MASKS))
        masked = tr._trace_prepared(*args, tr.Culls(masks=masks))
        # the masks the default trace resolved to
        np.testing.assert_array_equal(default["masks"], masks if inside else C.NO_MASKS)
        for r in (bare, masked):
            np.testing.assert_array_equal(r["face"], default["face"])
            np.testing.assert_array_equal(r["t"], default["t"])
        # the masks end some walks earlier (else this test could not tell the two apart)
        assert (masked["steps"] < bare["steps"]).sum() > 20
        want = masked if inside else bare
        np.testing.assert_array_equal(default["steps"], want["steps"])
        got = intersect(mesh, eye[0], d, precision=precision,
                        options=WalkOptions(fallback=False))
        np.testing.assert_array_equal(got.steps, want["steps"])
        np.testing.assert_array_equal(got.face, default["face"])
    # rays with their own origins (all outside the k-DOP) keep the masks
    o = np.broadcast_to(np.array([0.6, 7.3, 0.45]), d.shape) + 0.01 * rng.random(d.shape)
    o = np.ascontiguousarray(o)
    start = start_tets(frame, o)
    hull = C.kdop_bounds(lay, pts, precision, o)
    assert not C.kdop_replaces_masks(hull, o)
    args = (frame, o, d, start, tmax, tr.DEFAULT_STEP_CAP)
    default = tr._trace_prepared(*args, tr.Culls())
    masked = tr._trace_prepared(*args, tr.Culls(masks=masks))
    np.testing.assert_array_equal(default["steps"], masked["steps"])
    np.testing.assert_array_equal(default["masks"], masks)
    np.testing.assert_array_equal(C.default_masks(lay, pts, len(d), hull, o), masks)
    # and with no k-DOP there is nothing to replace them: an empty hull keeps the masks for an
    # eye outside the k-DOP too (unless the rays are too few to repay them)
    outside = np.array([[0.6, 7.3, 0.45]])
    assert C.kdop_replaces_masks(C.kdop_bounds(lay, pts, precision, outside), outside)
    assert not C.kdop_replaces_masks(C.NO_KDOP, outside)
    np.testing.assert_array_equal(C.default_masks(lay, pts, len(d), C.NO_KDOP, outside), masks)
    n_few = (len(pts) - 1) // 16
    assert len(C.default_masks(lay, pts, n_few, C.NO_KDOP, outside)) == 0
    np.testing.assert_array_equal(C.default_masks(lay, pts, n_few + 1, C.NO_KDOP, outside),
                                  masks)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_t_max_cut_keeps_the_walk_end(precision):
    """A hit beyond t_max is a miss at infinity (status 1, face -1) whose other outputs are
    the uncut walk's end: its tet, local face, vertex ids and barycentrics on that face."""
    frame, o, d, start = _box_rays(precision, seed=12, n=4000)
    args = (frame, o, d, start)
    full = tr._trace_prepared(*args, np.full(len(d), np.inf), tr.DEFAULT_STEP_CAP, tr.Culls())
    hit = full["face"] >= 0
    assert hit.sum() > 400
    cut = tr._trace_prepared(*args, np.where(hit, 0.5 * full["t"], np.inf),
                             tr.DEFAULT_STEP_CAP, tr.Culls())
    assert (cut["face"][hit] == -1).all() and np.isinf(cut["t"][hit]).all()
    assert (cut["status"][hit] == K.ST_MISS).all()
    for key in ("steps", "tet", "lface", "bary", "vid"):
        np.testing.assert_array_equal(cut[key][hit], full[key][hit], err_msg=key)
    assert (full["bary"][hit] > 0).any(axis=1).all()

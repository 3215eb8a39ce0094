"""Embree (embreex) against the kd-tree and the brute-force oracle on the same rays."""
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

import deformtet.accel.embree as dembree
from deformtet.accel.base import Hits, TraversalCounters
from deformtet.accel.bruteforce import brute_force_intersect, ray_face_distance
from deformtet.accel.kdtree import KdTree

DATA = Path(__file__).resolve().parents[1] / "deformtet" / "data"
REASON = "embreex is not installed (the optional extra: pip install deformtet[embree])"


@pytest.fixture
def embreex():
    return pytest.importorskip("embreex", reason=REASON)


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def trace(scene, o, d, t_max=None):
    """``scene.intersect`` as (t, face), after checking its Hits against the accelerator
    interface: shapes and dtypes, inf exactly where -1, hits within (0, t_max] (Embree's bound
    is inclusive, in float32), no per-ray cost."""
    h = scene.intersect(o, d, t_max)
    n = len(d)
    assert isinstance(h, Hits) and isinstance(h.counters, TraversalCounters)
    assert h.t.shape == h.face.shape == (n,) and h.cost is None
    assert h.t.dtype == np.float64 and h.face.dtype == np.int64
    hit = h.face >= 0
    np.testing.assert_array_equal(np.isinf(h.t), ~hit)
    assert (h.face >= -1).all() and (h.face < len(scene.faces)).all() and (h.t[hit] > 0).all()
    if t_max is not None:
        tm = np.broadcast_to(np.asarray(t_max, float), (n,))
        assert (h.t[hit] <= tm[hit] * (1 + 1e-5)).all()
    assert h.counters.rays == n and h.counters.precision_used == "float32"
    return h.t, h.face


def pinhole_rays(eye, target, fov_deg, n):
    """Rays through the pixel centres of an n x n pinhole image, row-major, unit directions."""
    eye = np.asarray(eye, float)
    fwd = unit(np.asarray(target, float) - eye)
    right = unit(np.cross(fwd, [0.0, 1.0, 0.0]))
    up = np.cross(right, fwd)
    s = np.tan(np.radians(fov_deg) / 2)
    u = ((np.arange(n) + 0.5) / n * 2 - 1) * s
    x, y = np.meshgrid(u, -u)
    d = unit(fwd + x.reshape(-1, 1) * right + y.reshape(-1, 1) * up)
    return np.broadcast_to(eye, d.shape).copy(), d


def random_rays(rng, v, f, n):
    """Origins in a box twice the mesh's size: a quarter of the rays in random directions, half
    aimed at random points of random triangles, a quarter at random points of random edges
    (where Embree's float32 and the float64 test may decide differently: a silhouette edge).
    Returns (origins, directions, aimed at an edge)."""
    lo, hi = v.min(0), v.max(0)
    o = (lo + hi) / 2 + rng.uniform(-1, 1, (n, 3)) * (hi - lo).max()
    w = rng.dirichlet([1, 1, 1], n)
    tgt = np.einsum("ij,ijk->ik", w, v[f[rng.integers(0, len(f), n)]])
    kind = rng.integers(0, 4, n)
    on_edge = kind == 3
    edges = mesh_edges(f)
    e = edges[rng.integers(0, len(edges), int(on_edge.sum()))]
    u = rng.random((len(e), 1))
    tgt[on_edge] = (1 - u) * v[e[:, 0]] + u * v[e[:, 1]]
    d = unit(tgt - o)
    d[kind == 0] = unit(rng.normal(size=(int((kind == 0).sum()), 3)))
    return o, d, on_edge


def mesh_edges(f):
    """(e, 2) unique edges of the faces."""
    f = np.asarray(f)
    return np.unique(np.sort(np.vstack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1), axis=0)


def segment_edge_distance(o, d, s_max, a, b):
    """Least distance between the segment o + s d (0 <= s <= s_max, d unit) and the segments
    a[i] b[i] (Ericson, Real-Time Collision Detection 5.1.9, vectorised over the edges)."""
    d1 = s_max * d
    d2 = b - a
    r = o - a
    aa = d1 @ d1
    ee = np.einsum("ij,ij->i", d2, d2)
    ff = np.einsum("ij,ij->i", d2, r)
    c = r @ d1
    bb = d2 @ d1
    den = aa * ee - bb * bb
    s = np.where(den > 0, np.clip((bb * ff - c * ee) / np.where(den > 0, den, 1.0), 0, 1), 0.0)
    u = (bb * s + ff) / ee
    s = np.where(u < 0, np.clip(-c / aa, 0, 1), np.where(u > 1, np.clip((bb - c) / aa, 0, 1), s))
    u = np.clip((bb * s + ff) / ee, 0, 1)
    x = o + s[:, None] * d1 - (a + u[:, None] * d2)
    return float(np.sqrt(np.einsum("ij,ij->i", x, x)).min())


@pytest.fixture(scope="module")
def elephant():
    m = trimesh.load(DATA / "elephant.off")
    return np.asarray(m.vertices, float), np.asarray(m.faces)


def test_missing_embreex_names_the_extra(monkeypatch):
    monkeypatch.setattr(dembree, "HAS_EMBREE", False)
    assert not dembree.has_embree()
    with pytest.raises(ImportError, match=r"pip install deformtet\[embree\]"):
        dembree.EmbreeBVH.from_triangles(np.eye(3), [[0, 1, 2]])
    with pytest.raises(ImportError, match=r"pip install deformtet\[embree\]"):
        dembree.EmbreeBVH(SimpleNamespace(points=np.eye(3), surface_faces=np.array([[0, 1, 2]])))


def test_embree_equals_brute_force(embreex):
    rng = np.random.default_rng(0)
    m = trimesh.creation.icosphere(subdivisions=3)
    v = m.vertices * (1 + rng.uniform(-0.05, 0.05, (len(m.vertices), 1)))
    f = m.faces
    o = rng.uniform(-3, 3, (3000, 3))
    d = unit(rng.uniform(-0.8, 0.8, (3000, 3)) - o)
    t, face = brute_force_intersect(v, f, o, d)
    scene = dembree.EmbreeBVH.from_triangles(v, f)
    te, fe = trace(scene, o, d)
    assert (face >= 0).mean() > 0.5
    assert (fe != face).sum() <= 1  # float32 may pick the neighbour at an edge
    same = (fe == face) & (face >= 0)
    np.testing.assert_array_equal(te[same], t[same])  # refined: the same float64 test
    raw, fr = trace(dembree.EmbreeBVH.from_triangles(v, f, refine=False), o, d)
    np.testing.assert_array_equal(fr, fe)
    np.testing.assert_allclose(raw[same], t[same], rtol=2e-5)
    assert not np.array_equal(raw[same], t[same])  # refine=False really is Embree's float32 t
    assert np.isinf(te[fe < 0]).all()
    for key in ("copy", "build", "update", "trace", "refine"):
        assert scene.timings[key] >= 0.0


@pytest.mark.parametrize("method", ["sah", "binned"])
def test_kdtree_equals_embree_on_elephant(embreex, elephant, method):
    v, f = elephant
    o, d = pinhole_rays([0.3, 0.1, -1.1], [0, 0, 0], 40, 128)
    tree = KdTree.from_triangles(v, f, method=method)
    h = tree.intersect(o, d)
    tk, fk = h.t, h.face
    scene = dembree.EmbreeBVH.from_triangles(v, f)
    te, fe = trace(scene, o, d)
    raw, _ = trace(dembree.EmbreeBVH.from_triangles(v, f, refine=False), o, d)
    assert (fk >= 0).mean() > 0.3
    agree = fk == fe
    assert agree.mean() >= 0.9999, f"{(~agree).sum()} of {len(agree)} pixels differ"
    hit = agree & (fk >= 0)
    np.testing.assert_array_equal(te[hit], tk[hit])
    np.testing.assert_allclose(raw[hit], tk[hit], rtol=2e-5)
    # where they differ, both faces are hit at (nearly) the same depth: an edge in float32
    for i in np.flatnonzero(~agree):
        assert fk[i] >= 0 and fe[i] >= 0
        tr, _ = ray_face_distance(v, f, o[i:i + 1], d[i:i + 1], fe[i:i + 1])
        assert abs(tr[0] - tk[i]) <= 1e-5 * tk[i]


def test_embree_t_max_threads_and_bounds(embreex, elephant):
    v, f = elephant
    o, d = pinhole_rays([0.3, 0.1, -1.1], [0, 0, 0], 40, 96)
    assert len(o) >= 2 * dembree._MIN_RAYS_PER_THREAD  # enough rays for two chunks
    scene = dembree.EmbreeBVH.from_triangles(v, f, n_threads=1)
    two = dembree.EmbreeBVH.from_triangles(v, f, n_threads=2)
    assert scene._threads(len(o)) == 1 and two._threads(len(o)) == 2
    t1, f1 = trace(scene, o, d)
    t2, f2 = trace(two, o, d)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(t1, t2)
    hit = f1 >= 0
    assert hit.mean() > 0.3
    ts, fs = trace(scene, o, d, t_max=np.where(hit, 0.5 * t1, np.inf))
    assert (fs == -1).all() and np.isinf(ts).all()
    np.testing.assert_array_equal(scene.bounds(), np.stack([v.min(0), v.max(0)]))
    empty_rays = scene.intersect(np.zeros((0, 3)), np.zeros((0, 3)))
    assert empty_rays.t.shape == (0,) and empty_rays.face.shape == (0,)
    assert scene.occluded(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)).shape == (0,)


def test_kdtree_equals_embree_on_a_deformed_frame(embreex, elephant):
    """A smooth deformation (twist about y and a bend) of the same mesh: rebuilt per frame
    by ``update``."""
    v, f = elephant
    y = v[:, 1]
    ang = 0.8 * (y - y.min()) / np.ptp(y)
    c, s = np.cos(ang), np.sin(ang)
    w = np.column_stack([c * v[:, 0] + s * v[:, 2], v[:, 1] + 0.1 * v[:, 0] ** 2,
                         -s * v[:, 0] + c * v[:, 2]])
    o, d = pinhole_rays([0.3, 0.1, -1.1], [0, 0, 0], 40, 128)
    # built on the rest frame, then brought to the deformed one by update (a new frame of the
    # same triangles): the answers of accelerators built on the deformed frame directly
    kd = KdTree.from_triangles(v, f)
    em = dembree.EmbreeBVH.from_triangles(v, f)
    rest = em.intersect(o, d)
    frame = SimpleNamespace(points=w, surface_faces=f)
    kd.update(frame)
    em.update(frame)
    assert kd.mesh is frame and em.mesh is frame
    kh = kd.intersect(o, d)
    eh = em.intersect(o, d)
    fresh = dembree.EmbreeBVH.from_triangles(w, f).intersect(o, d)
    np.testing.assert_array_equal(eh.face, fresh.face)
    np.testing.assert_array_equal(eh.t, fresh.t)
    np.testing.assert_array_equal(kh.t, KdTree.from_triangles(w, f).intersect(o, d).t)
    assert (rest.face != eh.face).mean() > 0.1  # the frames differ: update changed the answers
    tk, fk, te, fe = kh.t, kh.face, eh.t, eh.face
    # Embree reports no traversal cost (the old per-ray nodes of -1); the kd-tree its nodes
    assert eh.cost is None and eh.counters.tri_tests is None and eh.counters.steps == -1
    assert kh.cost.shape == (len(o),) and (kh.cost >= 0).all() and (kh.cost[fk >= 0] >= 1).all()
    assert (fk >= 0).mean() > 0.3
    agree = fk == fe
    assert agree.mean() >= 0.9999, f"{(~agree).sum()} of {len(agree)} pixels differ"
    np.testing.assert_array_equal(te[agree & (fk >= 0)], tk[agree & (fk >= 0)])


@pytest.mark.parametrize("scene_name", ["elephant", "sphere"])
def test_embree_occluded_equals_brute_force(embreex, elephant, scene_name):
    """Embree's any-hit query against brute-force occlusion (a hit with 0 < t < t_max) on
    random rays and t_max.  They may disagree only on rays whose brute-force hit distance lies
    within 1e-5 relative of t_max (Embree's bound is inclusive and in float32), that pass
    within float32 rounding of an edge (a silhouette edge a float32 ray may miss), or, a third
    kind, that graze their hit triangle so that Embree's float32 t is off by more than 1e-5
    (its error grows as 1 / |cos| of the angle to the normal: the 1e-5 band widened to
    8 eps32 / |cos|).  Each kind is counted and bounded; every other ray must agree."""
    rng = np.random.default_rng(21 if scene_name == "elephant" else 22)
    if scene_name == "elephant":
        v, f = elephant
    else:
        m = trimesh.creation.icosphere(subdivisions=3)
        v = m.vertices * (1 + rng.uniform(-0.05, 0.05, (len(m.vertices), 1)))
        f = m.faces
    n = 20000
    o, d, on_edge = random_rays(rng, v, f, n)
    t, face = brute_force_intersect(v, f, o, d)
    hit = face >= 0
    assert 0.5 < hit.mean() < 1.0
    # t_max: for hits, 1e-4 below / above the nearest hit (both must agree), exactly at it,
    # unbounded, or uniform; for misses, unbounded or uniform
    kind = rng.integers(0, 5, n)
    kind[~hit] = np.where(rng.random(int((~hit).sum())) < 0.5, 3, 4)
    tm = rng.uniform(0.0, 2.0 * t[hit].max(), n)
    tm[kind == 0] = t[kind == 0] * (1 - 1e-4)
    tm[kind == 1] = t[kind == 1] * (1 + 1e-4)
    tm[kind == 2] = t[kind == 2]
    tm[kind == 3] = np.inf
    scene = dembree.EmbreeBVH.from_triangles(v, f)
    occ = scene.occluded(o, d, tm)
    assert occ.shape == (n,) and occ.dtype == np.bool_
    expect = t < tm  # brute-force occlusion: a hit with 0 < t < t_max (the nearest one)
    assert not expect[hit & (kind == 0)].any() and expect[hit & (kind == 1)].all()
    assert 0.2 < expect[kind == 4].mean() < 0.9

    differ = occ != expect
    eps32 = float(np.finfo(np.float32).eps)
    gap = np.full(n, np.inf)  # |t - t_max| / t_max, for hits and a finite t_max
    fin = hit & np.isfinite(tm)
    gap[fin] = np.abs(t[fin] - tm[fin]) / tm[fin]
    at_t_max = gap <= 1e-5
    nrm = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    cos = np.ones(n)
    cos[hit] = np.abs(np.einsum("ij,ij->i", nrm[face[hit]], d[hit]))
    grazing = ~at_t_max & (gap <= 8 * eps32 / np.maximum(cos, 1e-300))
    tol = 8 * eps32 * (np.abs(v).max() + np.abs(o).max())  # float32 rounding of the rays
    e = mesh_edges(f)
    a, b = v[e[:, 0]], v[e[:, 1]]
    far = np.linalg.norm(o - v.mean(0), axis=1) + 2 * np.linalg.norm(np.ptp(v, axis=0))
    near_edge = np.zeros(n, bool)
    for i in np.flatnonzero(differ & ~at_t_max):
        near_edge[i] = segment_edge_distance(o[i], d[i], min(tm[i], far[i]), a, b) <= tol
    grazing &= ~near_edge
    unexplained = np.flatnonzero(differ & ~at_t_max & ~near_edge & ~grazing)
    assert len(unexplained) == 0, (
        f"{len(unexplained)} rays differ far from t_max and from every edge: "
        f"{[(int(i), bool(occ[i]), float(t[i]), float(tm[i])) for i in unexplained[:5]]}")
    n_t_max = int((differ & at_t_max).sum())
    n_edge = int((differ & near_edge).sum())
    n_grazing = int((differ & grazing).sum())
    counts = (f"{n_t_max} rays differ within 1e-5 of t_max, {n_edge} near an edge, "
              f"{n_grazing} grazing, of {n}")
    # t_max exactly at the hit is where Embree's inclusive float32 bound decides otherwise;
    # elsewhere (t_max 1e-4 off the hit, or random) hardly ever
    assert int((differ & at_t_max & (kind != 2)).sum()) <= 1e-3 * n, counts
    assert n_t_max <= int((kind == 2).sum()), counts
    # edges: a small share of the rays aimed at an edge (silhouette edges), hardly any other
    assert n_edge <= 0.03 * on_edge.sum(), counts
    assert int((differ & near_edge & ~on_edge).sum()) <= 1e-3 * n, counts
    assert n_grazing <= 1e-3 * n, counts
    assert differ[~on_edge & (kind != 2)].mean() <= 1e-3, counts

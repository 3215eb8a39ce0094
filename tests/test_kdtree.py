"""SAH kd-tree and the watertight ray/triangle test, against independent oracles."""
from pathlib import Path

import numpy as np
import pytest
import trimesh

from deformtet.accel.base import Hits, TraversalCounters
from deformtet.accel.bruteforce import brute_force_intersect, ray_face_distance
from deformtet.accel.kdtree import KdTree, nodes_visited_image

DATA = Path(__file__).resolve().parents[1] / "deformtet" / "data"
BUILDS = [("sah", False), ("sah", True), ("binned", False), ("binned", True)]


# ----------------------------------------------------------------------------------------------
# helpers (independent of the code under test)


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def moller_trumbore(vertices, faces, origins, directions):
    """Closest hit by Moller-Trumbore in numpy (not watertight; fine away from edges)."""
    a = vertices[faces[:, 0]]
    e1 = vertices[faces[:, 1]] - a
    e2 = vertices[faces[:, 2]] - a
    t_best = np.full(len(origins), np.inf)
    f_best = np.full(len(origins), -1)
    for r, (o, d) in enumerate(zip(origins, directions)):
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        ok = np.abs(det) > 1e-300
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - a
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        if hit.any():
            i = np.flatnonzero(hit)[np.argmin(t[hit])]
            t_best[r] = t[i]
            f_best[r] = i
    return t_best, f_best


def assert_same_hits(v, f, o, d, t, face, tk, fk, max_tie_fraction=0.005):
    """Same depths (exactly: the same float64 test) and the same faces, except at exact ties
    (a ray through a shared edge or vertex), where the other face must really be hit at t."""
    np.testing.assert_array_equal(fk >= 0, face >= 0)
    np.testing.assert_array_equal(tk, t)
    diff = np.flatnonzero(fk != face)
    assert len(diff) <= max_tie_fraction * len(face), f"{len(diff)} rays hit other faces"
    if len(diff):
        tr, inside = ray_face_distance(v, f, o[diff], d[diff], fk[diff])
        assert inside.all()
        np.testing.assert_array_equal(tr, t[diff])


def checked_hits(tree, o, d, t_max=None):
    """``tree.intersect``, after checking the Hits it returns against the accelerator
    interface (accel.base): shapes and dtypes, inf exactly where -1, hits within (0, t_max),
    per-ray nodes visited in ``cost`` and triangle tests in ``counters``."""
    h = tree.intersect(o, d, t_max)
    n = len(np.atleast_2d(d))
    assert isinstance(h, Hits) and isinstance(h.counters, TraversalCounters)
    assert h.t.shape == h.face.shape == h.cost.shape == (n,)
    assert h.t.dtype == np.float64 and h.face.dtype == np.int64 and h.cost.dtype == np.int32
    hit = h.face >= 0
    np.testing.assert_array_equal(np.isinf(h.t), ~hit)
    assert (h.face < len(tree.faces)).all() and (h.face >= -1).all()
    tm = np.broadcast_to(np.inf if t_max is None else np.asarray(t_max, float), (n,))
    assert (h.t[hit] > 0).all() and (h.t[hit] < tm[hit]).all()
    c = h.counters
    assert c.rays == n and c.lost == 0 and c.step_cap_hits == 0
    assert c.steps == int(h.cost.sum()) and (h.cost >= 0).all() and (h.cost[hit] >= 1).all()
    assert c.tri_tests.shape == (n,) and c.tri_tests.dtype == np.int32
    assert (c.tri_tests[hit] >= 1).all() and (c.tri_tests[h.cost == 0] == 0).all()
    return h


def trace(tree, o, d, t_max=None):
    """(t, face) of :func:`checked_hits`."""
    h = checked_hits(tree, o, d, t_max)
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


def random_soup(rng, n_tris, size):
    c = rng.uniform(0, 1, (n_tris, 1, 3))
    return (c + rng.normal(0, size, (n_tris, 3, 3))).reshape(-1, 3), \
        np.arange(3 * n_tris).reshape(-1, 3)


def jittered_sphere(rng, subdiv=2, jitter=0.03):
    m = trimesh.creation.icosphere(subdivisions=subdiv)
    return m.vertices * (1 + rng.uniform(-jitter, jitter, (len(m.vertices), 1))), m.faces


def integer_heightfield(rng, n=6):
    """Triangulated height field with integer coordinates: many axis-aligned and planar faces."""
    h = rng.integers(0, 3, (n + 1, n + 1))
    ii, jj = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    v = np.stack([ii.ravel(), h.ravel(), jj.ravel()], 1).astype(float)
    idx = lambda i, j: i * (n + 1) + j  # noqa: E731
    f = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
            f += [[a, b, c], [a, c, d]]
    return v, np.array(f)


def random_rays(rng, vertices, faces, n, aim_fraction=0.7):
    """Origins around the mesh; most rays aimed at random points of random triangles."""
    lo, hi = vertices.min(0), vertices.max(0)
    c, ext = (lo + hi) / 2, (hi - lo).max()
    o = c + rng.uniform(-1, 1, (n, 3)) * ext
    d = unit(rng.normal(size=(n, 3)))
    k = int(aim_fraction * n)
    tri = vertices[faces[rng.integers(0, len(faces), k)]]
    w = rng.dirichlet([1, 1, 1], k)
    tgt = np.einsum("ij,ijk->ik", w, tri)
    d[:k] = unit(tgt - o[:k])
    return o, d


# ----------------------------------------------------------------------------------------------
# the ray/triangle test and the oracle


def test_brute_force_matches_moller_trumbore():
    rng = np.random.default_rng(1)
    v, f = random_soup(rng, 80, 0.1)
    o, d = random_rays(rng, v, f, 400)
    t, face = brute_force_intersect(v, f, o, d)
    t_mt, f_mt = moller_trumbore(v, f, o, d)
    assert 0.3 < (face >= 0).mean() < 1.0
    np.testing.assert_array_equal(face, f_mt)
    hit = face >= 0
    np.testing.assert_allclose(t[hit], t_mt[hit], rtol=1e-10)
    assert np.all(np.isinf(t[~hit]))


def test_watertight_closed_sphere_from_inside():
    """pbrt's Triangle.Watertight: every ray from inside a closed jittered sphere hits it."""
    rng = np.random.default_rng(2)
    v, f = jittered_sphere(rng, subdiv=3)
    n = 4000
    o = unit(rng.normal(size=(n, 3))) * rng.uniform(0, 0.9, (n, 1)) ** 3
    d = unit(rng.normal(size=(n, 3)))
    # also rays aimed exactly at mesh vertices (through shared edges/vertices)
    o2 = rng.uniform(-0.3, 0.3, (n, 3))
    d2 = unit(v[rng.integers(0, len(v), n)] - o2)
    o, d = np.vstack([o, o2]), np.vstack([d, d2])
    t, face = brute_force_intersect(v, f, o, d)
    assert (face >= 0).all()
    for method, clip in BUILDS:
        tree = KdTree.from_triangles(v, f, method=method, clip=clip)
        tk, fk = trace(tree, o, d)
        assert (fk >= 0).all(), (method, clip)
        np.testing.assert_allclose(tk, t, rtol=1e-12)


def test_ray_face_distance_refines():
    rng = np.random.default_rng(3)
    v, f = jittered_sphere(rng)
    o, d = random_rays(rng, v, f, 300, aim_fraction=1.0)
    t, face = brute_force_intersect(v, f, o, d)
    tr, inside = ray_face_distance(v, f, o, d, face)
    hit = face >= 0
    assert inside[hit].all() and not inside[~hit].any()
    np.testing.assert_array_equal(tr[hit], t[hit])
    assert np.isinf(tr[~hit]).all()


def test_t_max_bounds_hits():
    rng = np.random.default_rng(4)
    v, f = jittered_sphere(rng)
    o = np.tile([[0.0, 0.0, -3.0]], (50, 1))
    d = unit(np.column_stack([rng.uniform(-0.2, 0.2, (50, 2)), np.ones(50)]))
    t, face = brute_force_intersect(v, f, o, d)
    assert (face >= 0).all()
    tree = KdTree.from_triangles(v, f)
    t_short, f_short = trace(tree, o, d, t_max=0.5 * t)
    assert (f_short == -1).all() and np.isinf(t_short).all()
    # the back of the sphere: the first hit is excluded by t_max, the far one is not
    t_far, f_far = trace(tree, o + 1.001 * t[:, None] * d, d)
    tb, fb = brute_force_intersect(v, f, o + 1.001 * t[:, None] * d, d)
    np.testing.assert_array_equal(f_far, fb)
    np.testing.assert_array_equal(t_far, tb)
    assert (fb >= 0).all()


# ----------------------------------------------------------------------------------------------
# kd-tree against the brute-force oracle


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("method,clip", BUILDS)
def test_kdtree_equals_brute_force_random(seed, method, clip):
    rng = np.random.default_rng(100 + seed)
    kind = seed % 3
    if kind == 0:
        v, f = random_soup(rng, int(rng.integers(20, 300)), float(rng.choice([0.02, 0.1, 0.3])))
    elif kind == 1:
        v, f = jittered_sphere(rng, subdiv=int(rng.integers(1, 4)))
    else:
        v, f = integer_heightfield(rng, n=int(rng.integers(3, 9)))
    o, d = random_rays(rng, v, f, 1500)
    t, face = brute_force_intersect(v, f, o, d)
    tree = KdTree.from_triangles(v, f, method=method, clip=clip)
    hits = checked_hits(tree, o, d)
    tk, fk = hits.t, hits.face
    assert 0.2 < (face >= 0).mean()
    assert_same_hits(v, f, o, d, t, face, tk, fk)
    counters = hits.counters
    assert isinstance(counters, TraversalCounters)
    assert (counters.tri_tests[face >= 0] >= 1).all()
    assert (hits.cost[face >= 0] >= 1).all()  # the old per-ray counters.nodes
    lo, hi = tree.bounds()
    np.testing.assert_array_equal(lo, v[f].reshape(-1, 3).min(0))
    np.testing.assert_array_equal(hi, v[f].reshape(-1, 3).max(0))


def random_t_max(rng, t):
    """A t_max per ray whose nearest (brute-force) hit is at t: for hits, a fifth each just
    below t, just above it, exactly t (hits need t < t_max: not occluded), unbounded, and
    uniform up to twice the farthest hit; for misses, uniform or unbounded.  Returns
    (t_max, kind) with kind 0..4 in that order."""
    n = len(t)
    hit = np.isfinite(t)
    scale = 2.0 * t[hit].max()
    kind = rng.integers(0, 5, n)
    kind[~hit] = np.where(rng.random(int((~hit).sum())) < 0.5, 3, 4)
    tm = rng.uniform(0.0, scale, n)
    tm[kind == 0] = t[kind == 0] * (1 - 1e-9)
    tm[kind == 1] = t[kind == 1] * (1 + 1e-9)
    tm[kind == 2] = t[kind == 2]
    tm[kind == 3] = np.inf
    return tm, kind


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("method,clip", BUILDS)
def test_kdtree_occluded_equals_intersect_and_brute_force(seed, method, clip):
    """Shadow-ray queries: ``occluded`` is ``intersect(...).face >= 0`` and brute force's
    (``0 < t < t_max``) on random rays with random t_max, including t_max exactly at, just
    below and just above the nearest hit."""
    rng = np.random.default_rng(300 + seed)
    if seed == 0:
        v, f = random_soup(rng, 200, 0.1)
    elif seed == 1:
        v, f = jittered_sphere(rng, subdiv=2)
    else:
        v, f = integer_heightfield(rng, n=6)
    o, d = random_rays(rng, v, f, 3000)
    t, face = brute_force_intersect(v, f, o, d)
    assert 0.3 < (face >= 0).mean() < 1.0
    tm, kind = random_t_max(rng, t)
    tree = KdTree.from_triangles(v, f, method=method, clip=clip)
    occ = tree.occluded(o, d, tm)
    assert occ.shape == (len(o),) and occ.dtype == np.bool_
    np.testing.assert_array_equal(occ, trace(tree, o, d, tm)[1] >= 0)
    _, fb = brute_force_intersect(v, f, o, d, tm)
    np.testing.assert_array_equal(occ, fb >= 0)
    # the rays were made to decide each case: not a vacuous agreement
    hit = face >= 0
    assert not occ[hit & ((kind == 0) | (kind == 2))].any()
    assert occ[hit & (kind == 1)].all() and occ[hit & (kind == 3)].all()
    assert not occ[~hit].any()
    assert 0.2 < occ[kind == 4].mean() < 0.9
    # a scalar t_max is shared by every ray
    for s in (0.5 * np.median(t[hit]), np.inf):
        np.testing.assert_array_equal(tree.occluded(o, d, s),
                                      brute_force_intersect(v, f, o, d, s)[1] >= 0)


@pytest.mark.parametrize("method,clip", BUILDS)
def test_kdtree_grid_aligned_exact_rays(method, clip):
    """Integer geometry; axis-parallel rays and rays lying in grid (split) planes, aimed exactly at
    vertices and edge midpoints: the same depths as brute force and a face that is really hit."""
    rng = np.random.default_rng(7)
    v, f = integer_heightfield(rng, n=6)
    n = 3000
    tgt = np.column_stack([rng.integers(0, 13, n) / 2, rng.integers(0, 5, n) / 2,
                           rng.integers(0, 13, n) / 2])
    kind = rng.integers(0, 3, n)
    o = tgt.copy()
    d = np.zeros((n, 3))
    # kind 0: straight down the y axis; kind 1: diagonal inside an x = const plane;
    # kind 2: from an integer point anywhere above
    d[kind == 0] = [0.0, -1.0, 0.0]
    d[kind == 1] = unit(np.array([0.0, -1.0, 1.0]))
    src = np.column_stack([rng.integers(-2, 9, n), np.full(n, 5),
                           rng.integers(-2, 9, n)]).astype(float)
    d[kind == 2] = unit(tgt[kind == 2] - src[kind == 2])
    o = np.where((kind == 2)[:, None], src, tgt - 6.0 * d)
    t, face = brute_force_intersect(v, f, o, d)
    tree = KdTree.from_triangles(v, f, method=method, clip=clip)
    tk, fk = trace(tree, o, d)
    hit = face >= 0
    assert hit.mean() > 0.5
    np.testing.assert_array_equal(fk >= 0, hit)
    np.testing.assert_allclose(tk[hit], t[hit], rtol=1e-12, atol=0)
    # at exact ties (a shared edge or vertex) the face may differ; it must be a real hit there
    tr, inside = ray_face_distance(v, f, o, d, fk)
    assert inside[hit].all()
    np.testing.assert_allclose(tr[hit], t[hit], rtol=1e-12, atol=0)


def test_kdtree_degenerate_inputs():
    rng = np.random.default_rng(8)
    v, f = jittered_sphere(rng, subdiv=1)
    # duplicated triangles, zero-area triangles, and one axis-aligned planar triangle
    dup = np.vstack([f, f, f])
    zero = np.array([[0, 0, 1], [2, 2, 2]])
    vv = np.vstack([v, [[0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    ff = np.vstack([dup, zero, [[len(v), len(v) + 1, len(v) + 2]]])
    o, d = random_rays(rng, vv, ff, 800)
    t, face = brute_force_intersect(vv, ff, o, d)
    for method, clip in BUILDS:
        tree = KdTree.from_triangles(vv, ff, method=method, clip=clip)
        tk, fk = trace(tree, o, d)
        # duplicates tie exactly: compare the geometry of the face, not its copy index
        uf, canon = np.unique(np.sort(ff, 1), axis=0, return_inverse=True)
        canon = canon.ravel()
        cf = np.where(face >= 0, canon[face], -1)
        ck = np.where(fk >= 0, canon[fk], -1)
        assert_same_hits(vv, uf, o, d, t, cf, tk, ck)
    # a single triangle and an empty mesh
    tri = KdTree.from_triangles(np.eye(3), [[0, 1, 2]])
    t1, f1 = trace(tri, [[0.0, 0.0, 0.0]], unit(np.array([[1.0, 1.0, 1.0]])))
    assert f1[0] == 0 and np.isclose(t1[0], 1 / np.sqrt(3))
    empty = KdTree.from_triangles(np.zeros((0, 3)), np.zeros((0, 3), dtype=int))
    te, fe = trace(empty, [[0.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    assert fe[0] == -1 and np.isinf(te[0])


def leaf_voxels(tree):
    """(leaf node index, lo, hi) of every leaf, by an independent walk of the flat arrays."""
    out = []
    stack = [(0, tree._lo.copy(), tree._hi.copy())]
    while stack:
        node, lo, hi = stack.pop()
        info = int(tree._info[node])
        axis = info & 3
        if axis == 3:
            out.append((node, lo, hi))
            continue
        s = tree._split[node]
        assert lo[axis] < s < hi[axis]
        hl, la = hi.copy(), lo.copy()
        hl[axis] = s
        la[axis] = s
        stack.append((node + 1, lo, hl))
        stack.append((info >> 2, la, hi))
    return out


@pytest.mark.parametrize("method,clip", BUILDS)
def test_kdtree_structure(method, clip):
    """Every node is reached once; the leaf holding a point of a triangle lists that triangle;
    leaves hold only triangles whose bounding box touches their voxel; stats add up."""
    rng = np.random.default_rng(9)
    v, f = jittered_sphere(rng, subdiv=2)
    tree = KdTree.from_triangles(v, f, method=method, clip=clip)
    leaves = leaf_voxels(tree)
    st = tree.stats
    n_interior = st.n_nodes - st.n_leaves
    assert len(leaves) == st.n_leaves == n_interior + 1
    assert st.n_references == len(tree._leaf_tris) == sum(int(tree._count[n]) for n, _, _ in leaves)
    assert st.n_triangles == len(f) and st.max_depth <= st.depth_limit
    assert 0 < st.sah_cost < 20.0 * len(f)
    tb = v[f]
    tlo, thi = tb.min(1), tb.max(1)
    # a point strictly inside each triangle
    pts = tb.mean(1)
    found = np.zeros(len(f), bool)
    for node, lo, hi in leaves:
        off = int(tree._info[node]) >> 2
        tris = tree._leaf_tris[off:off + int(tree._count[node])]
        assert len(np.unique(tris)) == len(tris)
        assert (np.all(tlo[tris] <= hi, 1) & np.all(thi[tris] >= lo, 1)).all()
        inside = np.all((pts >= lo) & (pts <= hi), 1)
        need = np.flatnonzero(inside)
        assert np.isin(need, tris).all()
        found[need] = True
    assert found.all()


def test_sah_builder_is_at_least_as_good_as_binned():
    """The exact sweep evaluates a superset of the binned candidates: a lower tree SAH cost."""
    m = trimesh.load(DATA / "elephant.off")
    for clip in (False, True):
        exact = KdTree.from_triangles(m.vertices, m.faces, method="sah", clip=clip, max_depth=200)
        binned = KdTree.from_triangles(m.vertices, m.faces, method="binned", clip=clip,
                                       max_depth=200, exact_below=0, n_bins=8)
        assert exact.stats.sah_cost < binned.stats.sah_cost


def test_clipping_reduces_references_per_leaf_cost():
    m = trimesh.load(DATA / "elephant.off")
    plain = KdTree.from_triangles(m.vertices, m.faces, method="sah", clip=False)
    clipped = KdTree.from_triangles(m.vertices, m.faces, method="sah", clip=True)
    assert clipped.stats.sah_cost < plain.stats.sah_cost


def test_cost_image_uses_given_colour():
    rng = np.random.default_rng(10)
    v, f = jittered_sphere(rng)
    tree = KdTree.from_triangles(v, f)
    o, d = pinhole_rays([0, 0, -3.0], [0, 0, 0], 100, 16)
    calls = {}

    def colour(cost, vmax=None):
        calls["shape"] = cost.shape
        calls["vmax"] = vmax
        return np.repeat((cost * 10).clip(0, 255).astype(np.uint8)[..., None], 3, axis=2)

    rgb, nodes = nodes_visited_image(tree, o, d, (16, 16), colour=colour, vmax=30)
    assert rgb.shape == (16, 16, 3) and rgb.dtype == np.uint8
    assert calls == {"shape": (16, 16), "vmax": 30}
    hits = checked_hits(tree, o, d)
    np.testing.assert_array_equal(nodes.ravel(), hits.cost)  # the old counters.nodes
    # rays through the centre traverse nodes; rays in the corners miss the root box
    assert nodes[8, 8] > 0 and nodes[0, 0] == 0
    with pytest.raises(ValueError, match="pixels"):
        nodes_visited_image(tree, o, d, (4, 4), colour=colour)


def test_bad_input_raises_clear_errors():
    v = np.eye(3)
    with pytest.raises(ValueError, match="faces must have shape"):
        KdTree.from_triangles(v, [[0, 1, 2, 0]])
    with pytest.raises(ValueError, match="outside"):
        KdTree.from_triangles(v, [[0, 1, 3]])
    with pytest.raises(ValueError, match="finite"):
        KdTree.from_triangles(np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), [[0, 1, 2]])
    with pytest.raises(ValueError, match="method"):
        KdTree.from_triangles(v, [[0, 1, 2]], method="median")
    tree = KdTree.from_triangles(v, [[0, 1, 2]])
    with pytest.raises(ValueError, match="nonzero"):
        tree.intersect([[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="same shape"):
        tree.intersect([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]] * 3)
    with pytest.raises(ValueError, match="same shape"):
        tree.intersect([[0.0, 0.0, 0.0]] * 3, [[0.0, 0.0, 1.0]])
    # one origin ((3,) or (1, 3)) is shared by every direction (the accelerator interface)
    d = unit(np.array([[1.0, 1.0, 1.0], [1.0, 2.0, 1.0], [-1.0, 1.0, 1.0]]))
    t_rep, f_rep = trace(tree, np.zeros((3, 3)), d)
    for shared in ([0.0, 0.0, 0.0], [[0.0, 0.0, 0.0]]):
        t_sh, f_sh = trace(tree, shared, d)
        np.testing.assert_array_equal(t_sh, t_rep)
        np.testing.assert_array_equal(f_sh, f_rep)
    np.testing.assert_array_equal(f_rep, [0, 0, -1])
    with pytest.raises(ValueError, match="finite"):
        tree.intersect([[0.0, 0.0, np.inf]], [[0.0, 0.0, 1.0]])


@pytest.mark.parametrize("method", ["sah", "binned"])
def test_kdtree_elephant_equals_brute_force_on_a_subset(method):
    """The real mesh: kd-tree against the oracle on a pinhole subset of pixels."""
    m = trimesh.load(DATA / "elephant.off")
    o, d = pinhole_rays([0.3, 0.1, -1.1], [0, 0, 0], 40, 48)
    tree = KdTree.from_triangles(m.vertices, m.faces, method=method)
    t, face = brute_force_intersect(m.vertices, m.faces, o, d)
    tk, fk = trace(tree, o, d)
    assert (face >= 0).mean() > 0.3
    assert_same_hits(m.vertices, m.faces, o, d, t, face, tk, fk)


def test_binned_with_exact_sweep_everywhere_is_the_sah_tree():
    """Two implementations of the exact sweep (events kept sorted vs sorted per node) agree."""
    rng = np.random.default_rng(11)
    v, f = jittered_sphere(rng, subdiv=3)
    for clip in (False, True):
        a = KdTree.from_triangles(v, f, method="sah", clip=clip)
        b = KdTree.from_triangles(v, f, method="binned", clip=clip, exact_below=10**9)
        np.testing.assert_array_equal(a._nodes, b._nodes)
        for n in np.flatnonzero((a._info & 3) == 3):
            off, cnt = a._info[n] >> 2, a._count[n]
            np.testing.assert_array_equal(np.sort(a._leaf_tris[off:off + cnt]),
                                          np.sort(b._leaf_tris[off:off + cnt]))


@pytest.mark.parametrize("method,clip", BUILDS)
def test_ray_origins_on_split_planes(method, clip):
    """Origins exactly on split planes of the tree, moving away from them or along them."""
    rng = np.random.default_rng(12)
    v, f = jittered_sphere(rng, subdiv=2)
    tree = KdTree.from_triangles(v, f, method=method, clip=clip)
    interior = np.flatnonzero((tree._info & 3) != 3)
    pick = rng.choice(interior, 1500)
    axis = tree._info[pick] & 3
    o = rng.uniform(-1.2, 1.2, (len(pick), 3))
    o[np.arange(len(pick)), axis] = tree._split[pick]
    d = unit(rng.normal(size=(len(pick), 3)))
    along = rng.random(len(pick)) < 0.3  # a third of them inside the plane
    d[along, axis[along]] = 0.0
    d = unit(d)
    t, face = brute_force_intersect(v, f, o, d)
    tk, fk = trace(tree, o, d)
    assert (face >= 0).mean() > 0.3
    assert_same_hits(v, f, o, d, t, face, tk, fk)


@pytest.mark.parametrize("method,clip", BUILDS)
def test_parallel_build_is_the_serial_tree(monkeypatch, method, clip):
    """Subtrees built concurrently and stitched in give the serial tree exactly."""
    import deformtet.accel.kdtree as kd
    monkeypatch.setattr(kd, "_MIN_TASK_TRIANGLES", 40)  # many subtree tasks
    m = trimesh.load(DATA / "elephant.off")
    a = KdTree.from_triangles(m.vertices, m.faces, method=method, clip=clip, n_threads=1)
    b = KdTree.from_triangles(m.vertices, m.faces, method=method, clip=clip, n_threads=3)
    np.testing.assert_array_equal(a._nodes, b._nodes)
    for n in np.flatnonzero((a._info & 3) == 3):
        off, cnt = a._info[n] >> 2, a._count[n]
        np.testing.assert_array_equal(np.sort(a._leaf_tris[off:off + cnt]),
                                      np.sort(b._leaf_tris[off:off + cnt]))
    sa, sb = a.stats, b.stats
    assert (sa.n_nodes, sa.n_leaves, sa.n_empty_leaves, sa.n_references, sa.max_depth,
            sa.n_depth_limited, sa.work) == (sb.n_nodes, sb.n_leaves, sb.n_empty_leaves,
                                             sb.n_references, sb.max_depth, sb.n_depth_limited,
                                             sb.work)
    assert sa.sah_cost == pytest.approx(sb.sah_cost, rel=1e-12)


def test_parallel_build_without_subtrees_and_unused_vertices(monkeypatch):
    """Coincident triangles cannot be split (no subtree tasks); unused far vertices (as in a tet
    mesh's point array) do not enter the bounds."""
    import deformtet.accel.kdtree as kd
    monkeypatch.setattr(kd, "_MIN_TASK_TRIANGLES", 4)
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [50.0, 50.0, 50.0]])
    f = np.tile([[0, 1, 2]], (40, 1))
    tree = KdTree.from_triangles(v, f, n_threads=2)
    assert tree.stats.n_nodes == 1 and tree.stats.n_references == 40
    np.testing.assert_array_equal(tree.bounds(), [[0, 0, 0], [1, 1, 0]])
    t, face = trace(tree, [[0.2, 0.2, 1.0]], [[0.0, 0.0, -1.0]])
    assert t[0] == 1.0 and 0 <= face[0] < 40

"""Embree (embreex) against the kd-tree and the brute-force oracle on the same rays."""
from pathlib import Path

import numpy as np
import pytest
import trimesh

import deformtet.accel.embree as dembree
from deformtet.accel.bruteforce import brute_force_intersect, ray_face_distance
from deformtet.accel.kdtree import KdTree

DATA = Path(__file__).resolve().parents[1] / "deformtet" / "data"
REASON = "embreex is not installed (the optional extra: pip install deformtet[embree])"


@pytest.fixture
def embreex():
    return pytest.importorskip("embreex", reason=REASON)


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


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


@pytest.fixture(scope="module")
def elephant():
    m = trimesh.load(DATA / "elephant.off")
    return np.asarray(m.vertices, float), np.asarray(m.faces)


def test_missing_embreex_names_the_extra(monkeypatch):
    monkeypatch.setattr(dembree, "HAS_EMBREE", False)
    with pytest.raises(ImportError, match=r"pip install deformtet\[embree\]"):
        dembree.EmbreeScene(np.eye(3), [[0, 1, 2]])


def test_embree_equals_brute_force(embreex):
    rng = np.random.default_rng(0)
    m = trimesh.creation.icosphere(subdivisions=3)
    v = m.vertices * (1 + rng.uniform(-0.05, 0.05, (len(m.vertices), 1)))
    f = m.faces
    o = rng.uniform(-3, 3, (3000, 3))
    d = unit(rng.uniform(-0.8, 0.8, (3000, 3)) - o)
    t, face = brute_force_intersect(v, f, o, d)
    scene = dembree.EmbreeScene(v, f)
    te, fe = scene.intersect(o, d)
    assert (face >= 0).mean() > 0.5
    assert (fe != face).sum() <= 1  # float32 may pick the neighbour at an edge
    same = (fe == face) & (face >= 0)
    np.testing.assert_array_equal(te[same], t[same])  # refined: the same float64 test
    raw, _ = scene.intersect(o, d, refine=False)
    np.testing.assert_allclose(raw[same], t[same], rtol=2e-5)
    assert np.isinf(te[fe < 0]).all()
    for key in ("copy", "build", "trace", "refine"):
        assert scene.timings[key] >= 0.0


@pytest.mark.parametrize("method", ["sah", "binned"])
def test_kdtree_equals_embree_on_elephant(embreex, elephant, method):
    v, f = elephant
    o, d = pinhole_rays([0.3, 0.1, -1.1], [0, 0, 0], 40, 128)
    tree = KdTree.build(v, f, method=method)
    tk, fk = tree.intersect(o, d)
    scene = dembree.EmbreeScene(v, f)
    te, fe = scene.intersect(o, d)
    raw, _ = scene.intersect(o, d, refine=False)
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
    scene = dembree.EmbreeScene(v, f)
    t1, f1 = scene.intersect(o, d, n_threads=1)
    t2, f2 = scene.intersect(o, d, n_threads=2)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(t1, t2)
    hit = f1 >= 0
    ts, fs = scene.intersect(o, d, t_max=np.where(hit, 0.5 * t1, np.inf))
    assert (fs == -1).all() and np.isinf(ts).all()
    np.testing.assert_array_equal(scene.bounds, np.stack([v.min(0), v.max(0)]))
    empty_rays = scene.intersect(np.zeros((0, 3)), np.zeros((0, 3)))
    assert empty_rays[0].shape == (0,) and empty_rays[1].shape == (0,)


def test_kdtree_equals_embree_on_a_deformed_frame(embreex, elephant):
    """A smooth deformation (twist about y and a bend) of the same mesh: rebuilt per frame."""
    v, f = elephant
    y = v[:, 1]
    ang = 0.8 * (y - y.min()) / np.ptp(y)
    c, s = np.cos(ang), np.sin(ang)
    w = np.column_stack([c * v[:, 0] + s * v[:, 2], v[:, 1] + 0.1 * v[:, 0] ** 2,
                         -s * v[:, 0] + c * v[:, 2]])
    o, d = pinhole_rays([0.3, 0.1, -1.1], [0, 0, 0], 40, 128)
    tk, fk, counters = KdTree.build(w, f).intersect(o, d, return_stats=True)
    te, fe, unknown = dembree.EmbreeScene(w, f).intersect(o, d, return_stats=True)
    assert (unknown.nodes == -1).all() and (counters.nodes >= 0).all()
    assert (fk >= 0).mean() > 0.3
    agree = fk == fe
    assert agree.mean() >= 0.9999, f"{(~agree).sum()} of {len(agree)} pixels differ"
    np.testing.assert_array_equal(te[agree & (fk >= 0)], tk[agree & (fk >= 0)])

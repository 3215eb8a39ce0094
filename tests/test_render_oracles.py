"""The tet walk against independent oracles, watertightness, and the renderer."""
import numpy as np
import pytest
import trimesh

import deformtet as dt
from deformtet import Camera, TetMesh, render
from deformtet.accel.bruteforce import brute_force_intersect
from deformtet.accel.kdtree import KdTree
from deformtet.accel.tetwalk import intersect, locate
from tests.conftest import kuhn_grid


def _grid_mesh(n=6, lo=2, hi=4, scale=1.0, offset=(0.0, 0.0, 0.0)):
    """A Kuhn grid whose inner box [lo, hi]^3 (integer coords) is labelled 1."""
    pts, tets = kuhn_grid(n)
    c = pts[tets].mean(axis=1)
    lab = ((c > lo) & (c < hi)).all(axis=1).astype(int)
    return TetMesh.from_tets(pts * scale + np.asarray(offset), tets, lab)


def _sphere_mesh():
    s = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    return dt.tetrahedralize(s, backend="tetgen", quality=True,
                             domain=[[-2.5, -2.5, -2.5], [2.5, 2.5, 2.5]])


@pytest.fixture(scope="module")
def sphere_mesh():
    pytest.importorskip("tetgen", reason="the tetgen extra builds the test mesh")
    return _sphere_mesh()


def test_camera_rays_are_unit_and_row_major():
    cam = Camera((0, 0, 5), (0, 0, 0), width=4, height=3, fov_deg=60)
    o, d = cam.rays()
    assert o.shape == d.shape == (12, 3)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    # row 0 is the top (y > 0), column 0 the left (x < 0)
    assert d[0, 1] > 0 and d[0, 0] < 0 and d[-1, 1] < 0 and d[-1, 0] > 0
    with pytest.raises(ValueError):
        Camera((0, 0, 0), (0, 0, 0))
    with pytest.raises(ValueError):
        Camera((0, 0, 0), (0, 1, 0), up=(0, 1, 0))


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_walk_equals_brute_force(sphere_mesh, precision):
    rng = np.random.default_rng(1)
    o = rng.uniform(-2.0, 2.0, (3000, 3))
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = intersect(sphere_mesh, o, d, precision=precision)
    tb, fb = brute_force_intersect(sphere_mesh.points, sphere_mesh.surface_faces, o, d)
    assert r.lost == 0 and r.step_cap_hits == 0
    if precision == "float64":
        assert (r.face == fb).mean() >= 0.9999
        both = (r.face >= 0) & (fb >= 0)
        assert np.allclose(r.t[both], tb[both], rtol=1e-9, atol=1e-12)
    else:
        assert (r.face == fb).mean() >= 0.999
        both = (r.face >= 0) & (fb >= 0)
        assert np.allclose(r.t[both], tb[both], rtol=1e-4, atol=1e-5)


def test_rays_from_inside_a_closed_surface_all_hit(sphere_mesh):
    """pbrt's Triangle.Watertight, through the walk: from inside, every direction hits."""
    rng = np.random.default_rng(7)
    inside = rng.normal(size=(200, 3))
    inside *= (0.9 * rng.random(200) ** (1 / 3) / np.linalg.norm(inside, axis=1))[:, None]
    o = np.repeat(inside, 500, axis=0)
    d = rng.normal(size=(len(o), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for precision in ("float64", "float32"):
        r = intersect(sphere_mesh, o, d, precision=precision)
        assert r.lost == 0 and r.step_cap_hits == 0
        assert (r.face >= 0).all(), f"{int((r.face < 0).sum())} rays escaped ({precision})"


def _grid_rays(n_rays, rng):
    """Rays on a Kuhn grid aimed exactly at points strictly inside the labelled cube [2, 4]^3.

    Origins sit on grid vertices, edge midpoints, face midpoints or anywhere; targets are the
    cube's interior grid vertex (3, 3, 3), edge midpoints like (2.5, 3, 3) and face centres like
    (2.5, 2.5, 3): the rays pass exactly through tet vertices, along tet edges and within tet
    faces, and every one of them must hit the cube's surface.
    """
    o = rng.integers(0, 7, size=(n_rays, 3)).astype(float)
    kind = rng.integers(0, 4, n_rays)
    o[kind == 1] += [0.5, 0, 0]
    o[kind == 2] += [0.5, 0.5, 0]
    o[kind == 3] = rng.uniform(0.1, 5.9, (int((kind == 3).sum()), 3))
    o = np.clip(o, 0.0, 6.0)
    targets = np.array([[3, 3, 3], [2.5, 3, 3], [3, 2.5, 3], [3, 3, 3.5], [2.5, 2.5, 3],
                        [3, 3.5, 3.5], [3.5, 2.5, 3.5], [2.5, 3.5, 2.5]], float)
    tgt = targets[rng.integers(0, len(targets), n_rays)]
    d = tgt - o
    nrm = np.linalg.norm(d, axis=1)
    keep = nrm > 1e-9
    d = d[keep] / nrm[keep, None]
    return o[keep], d


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_grid_scene_is_watertight_through_vertices_edges_faces(precision):
    mesh = _grid_mesh()
    kd = KdTree.build(mesh.points, mesh.surface_faces)
    rng = np.random.default_rng(11)
    total = 0
    for _ in range(5):
        o, d = _grid_rays(110_000, rng)
        r = intersect(mesh, o, d, precision=precision)
        assert r.lost == 0, f"{r.lost} lost rays"
        assert r.step_cap_hits == 0
        assert (r.face >= 0).all(), f"{int((r.face < 0).sum())} rays aimed into the cube missed"
        tk, fk = kd.intersect(o, d)
        # an origin on the cube's surface starts in a tet on either side: the walk reports that
        # face at t = 0 or the far side, the kd-tree (hits need t > 0) the far side
        on = ((o >= 2) & (o <= 4)).all(axis=1) & ((o == 2) | (o == 4)).any(axis=1)
        assert ((r.t[on] == 0) | np.isclose(r.t[on], tk[on], rtol=1e-6)).all()
        assert (fk[~on] >= 0).all()
        tol = 1e-6 if precision == "float32" else 1e-12
        assert np.allclose(r.t[~on], tk[~on], rtol=tol, atol=tol)
        total += len(o)
    assert total >= 500_000  # two precisions: >= 10^6 rays in this test


def test_walk_and_kdtree_agree_on_generic_grid_rays():
    """Rays between random points (no exact ties): the walk and the kd-tree agree exactly."""
    mesh = _grid_mesh()
    kd = KdTree.build(mesh.points, mesh.surface_faces)
    rng = np.random.default_rng(5)
    o = rng.uniform(0.01, 5.99, (100_000, 3))
    d = rng.normal(size=o.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = intersect(mesh, o, d)
    tk, fk = kd.intersect(o, d)
    assert r.lost == 0 and r.step_cap_hits == 0
    assert (r.face == fk).mean() >= 0.9999
    both = (r.face >= 0) & (fk >= 0)
    assert np.allclose(r.t[both], tk[both], rtol=1e-12)


def test_locate_finds_containing_tet_and_refuses_outside():
    mesh = _grid_mesh(4, 1, 3)
    rng = np.random.default_rng(2)
    q = rng.uniform(0.01, 3.99, (500, 3))
    tets = locate(mesh, q)
    p = mesh.points[mesh.tets[tets]]
    # barycentric coordinates all >= 0
    for i in range(len(q)):
        A = np.c_[p[i, 1] - p[i, 0], p[i, 2] - p[i, 0], p[i, 3] - p[i, 0]]
        lam = np.linalg.solve(A, q[i] - p[i, 0])
        assert lam.min() >= -1e-12 and lam.sum() <= 1 + 1e-12
    with pytest.raises(ValueError, match="outside the tetrahedralized domain"):
        locate(mesh, [5.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def elephant_scene():
    pytest.importorskip("tetgen", reason="the tetgen extra builds the test mesh")
    s = dt.load_surface("elephant.off")
    lo, hi = s.bounds
    eye = np.array([0.35, 0.3, 1.1])
    dom = [np.minimum(lo, eye) - 0.1, np.maximum(hi, eye) + 0.1]
    mesh = dt.tetrahedralize(s, backend="tetgen", quality=True, domain=dom)
    cam = Camera(eye, (lo + hi) / 2, fov_deg=45, width=256, height=256)
    return mesh, cam


def test_render_matches_kdtree_and_embree(elephant_scene):
    mesh, cam = elephant_scene
    light = (1.0, 2.0, 1.5)
    r = render(mesh, cam, light=light, cost_image=True)
    assert r.image.shape == (256, 256, 3) and r.image.dtype == np.uint8
    assert r.lost == 0 and r.step_cap_hits == 0
    assert (r.face >= 0).mean() > 0.1  # the model is in view
    assert r.cost.shape == (256, 256, 3)
    kd = KdTree.build(mesh.points, mesh.surface_faces)
    k = render(mesh, cam, light=light, accelerator=kd)
    assert (r.face == k.face).mean() >= 0.9999
    both = (r.face >= 0) & (k.face >= 0)
    assert np.allclose(r.depth[both], k.depth[both], rtol=1e-9)
    assert np.isinf(r.depth[r.face < 0]).all()
    from deformtet.accel.embree import has_embree

    if has_embree():
        from deformtet.accel.embree import EmbreeScene

        e = render(mesh, cam, light=light, accelerator=EmbreeScene(mesh.points,
                                                                     mesh.surface_faces))
        assert (r.face == e.face).mean() >= 0.9999
    # shadows: some lit pixels are darker with shadows than without
    ns = render(mesh, cam, light=light, shadows=False)
    assert (ns.image.astype(int) >= r.image.astype(int)).all()
    assert (ns.image != r.image).any()


def test_render_deformed_frame_matches_kdtree(elephant_scene):
    import fields

    mesh, cam = elephant_scene
    f = fields.Twist(axis=(0, 1, 0), radius=0.7, strength=0.3)
    cur = mesh.with_points(fields.advect(f, mesh.points, 0.0, 0.05))
    assert dt.validate(cur).ok
    r = render(cur, cam, light=(1.0, 2.0, 1.5))
    k = render(cur, cam, light=(1.0, 2.0, 1.5),
               accelerator=KdTree.build(cur.points, cur.surface_faces))
    assert r.lost == 0
    assert (r.face == k.face).mean() >= 0.9999


def test_camera_outside_domain_is_a_clear_error(elephant_scene):
    mesh, _ = elephant_scene
    cam = Camera((10.0, 0.0, 0.0), (0, 0, 0), width=8, height=8)
    with pytest.raises(ValueError, match="outside the tetrahedralized domain"):
        render(mesh, cam)

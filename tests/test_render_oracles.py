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
    kd = KdTree(mesh)
    rng = np.random.default_rng(11)
    total = 0
    for _ in range(5):
        o, d = _grid_rays(110_000, rng)
        r = intersect(mesh, o, d, precision=precision)
        assert r.lost == 0, f"{r.lost} lost rays"
        assert r.step_cap_hits == 0
        assert (r.face >= 0).all(), f"{int((r.face < 0).sum())} rays aimed into the cube missed"
        kh = kd.intersect(o, d)
        tk, fk = kh.t, kh.face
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
    kd = KdTree(mesh)
    rng = np.random.default_rng(5)
    o = rng.uniform(0.01, 5.99, (100_000, 3))
    d = rng.normal(size=o.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = intersect(mesh, o, d)
    kh = kd.intersect(o, d)
    tk, fk = kh.t, kh.face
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
    kd = KdTree(mesh)
    k = render(mesh, cam, light=light, accelerator=kd)
    assert r.counters["accelerator"] == "tets" and k.counters["accelerator"] == "kd-tree"
    assert (r.face == k.face).mean() >= 0.9999
    both = (r.face >= 0) & (k.face >= 0)
    assert np.allclose(r.depth[both], k.depth[both], rtol=1e-9)
    assert np.isinf(r.depth[r.face < 0]).all()
    if dt.has_embree():
        e = render(mesh, cam, light=light, accelerator=dt.EmbreeBVH(mesh))
        assert e.counters["accelerator"] == "embree"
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
    k = render(cur, cam, light=(1.0, 2.0, 1.5), accelerator=KdTree(cur))
    assert r.lost == 0
    assert (r.face == k.face).mean() >= 0.9999
    # the deformation moved the surface in view: the frames are not the same image
    rest = render(mesh, cam, light=(1.0, 2.0, 1.5))
    assert (rest.face != r.face).mean() > 0.01


def test_camera_outside_domain_is_a_clear_error(elephant_scene):
    mesh, _ = elephant_scene
    cam = Camera((10.0, 0.0, 0.0), (0, 0, 0), width=8, height=8)
    with pytest.raises(ValueError, match="outside the tetrahedralized domain"):
        render(mesh, cam)


# ----------------------------------------------------------------------------------------------
# one render driver for every accelerator

NEEDS_EMBREE = pytest.mark.skipif(
    not dt.has_embree(),
    reason="embreex is not installed (the optional extra: pip install deformtet[embree])")
ACCELERATORS = {"tets": dt.TetWalk, "kd-tree": dt.KdTree, "embree": dt.EmbreeBVH,
                "brute force": dt.BruteForce}
NAMES = ["tets", "kd-tree", pytest.param("embree", marks=NEEDS_EMBREE), "brute force"]
OTHERS = ["kd-tree", pytest.param("embree", marks=NEEDS_EMBREE), "brute force"]
REBUILT = ["kd-tree", pytest.param("embree", marks=NEEDS_EMBREE)]
LIGHT = (1.0, 2.0, 1.5)


@pytest.fixture(scope="module")
def elephant_frames(elephant_scene):
    """The elephant at rest and a frame of a twist about y (every tet vertex advected)."""
    import fields

    mesh, cam = elephant_scene
    flow = fields.Twist(axis=(0, 1, 0), radius=0.7, strength=0.3)
    cur = mesh.with_points(fields.advect(flow, mesh.points, 0.0, 0.05))
    assert dt.validate(cur).ok
    assert np.array_equal(cur.surface_faces, mesh.surface_faces)  # the same topology
    return {"rest": mesh, "deformed": cur}, cam


@pytest.fixture(scope="module")
def frame_renders(elephant_frames):
    """(name, frame) -> RenderResult: each accelerator is built on the rest frame, renders it,
    then renders the deformed frame (the driver brings it there with ``update``)."""
    frames, cam = elephant_frames
    done = {}

    def get(name, frame):
        if (name, frame) not in done:
            acc = ACCELERATORS[name](frames["rest"])
            for f in ("rest", "deformed"):
                done[name, f] = render(frames[f], cam, light=LIGHT, accelerator=acc)
                assert acc.mesh is frames[f]
        return done[name, frame]

    return get


def _hit_points(cam, r):
    """Per pixel (row-major): the primary ray's direction and hit point eye + depth d."""
    _, d = cam.rays()
    t = r.depth.reshape(-1)
    p = np.asarray(cam.eye, float) + np.where(np.isfinite(t), t, 0.0)[:, None] * d
    return d, p


def _brute_occluded(mesh, origin, light, skip_face=-1):
    """Brute force: is anything hit on the way from origin to the light (0 < t < distance),
    the face skip_face left out (the shadow ray's own face)?"""
    keep = np.arange(len(mesh.surface_faces)) != skip_face
    d = np.asarray(light, float) - origin
    dist = np.linalg.norm(d)
    _, f = brute_force_intersect(mesh.points, mesh.surface_faces[keep], origin[None],
                                 (d / dist)[None], dist)
    return bool(f[0] >= 0)


@pytest.mark.parametrize("frame", ["rest", "deformed"])
@pytest.mark.parametrize("name", OTHERS)
def test_render_is_the_same_through_every_accelerator(elephant_frames, frame_renders, frame,
                                                       name):
    """render(mesh, cam, accelerator=X) for the walk, the kd-tree, Embree and brute force:
    the same coverage cull, faces on >= 99.99 % of the pixels, and where the faces agree the
    same depth (1e-9 relative), shadowed mask and image.  Shadow rays of the other
    accelerators start off the surface by SHADOW_OFFSET_REL_DIAG of the domain diagonal (the
    walk's start on the hit face, by ray connectivity): a pixel whose shadowed flag differs
    must be one where brute force from the exact hit point and from the offset one differ
    as the two renders do; those are counted and bounded."""
    from deformtet.accel.base import SHADOW_OFFSET_REL_DIAG

    frames, cam = elephant_frames
    mesh = frames[frame]
    w = frame_renders("tets", frame)
    x = frame_renders(name, frame)
    n = w.face.size
    assert w.counters["accelerator"] == "tets" and x.counters["accelerator"] == name
    assert x.counters["precision_used"] == ("float32" if name == "embree" else "float64")
    assert w.counters["coverage_culled"] == x.counters["coverage_culled"] > 0.5 * n
    assert w.lost == x.lost == 0 and w.step_cap_hits == x.step_cap_hits == 0
    assert (w.steps >= 0).all()
    if name == "kd-tree":
        assert (x.steps[x.face >= 0] >= 1).all()
    else:
        assert (x.steps == -1).all()  # no traversal cost reported
    assert 0.1 < (w.face >= 0).mean() < 0.9  # the model is in view, with background around
    agree = w.face == x.face
    assert agree.mean() >= 0.9999, f"{int((~agree).sum())} of {n} pixels hit other faces"
    hit = agree & (w.face >= 0)
    np.testing.assert_allclose(x.depth[hit], w.depth[hit], rtol=1e-9, atol=0)
    assert np.isinf(x.depth[agree & (w.face < 0)]).all()
    assert w.shadowed[hit].sum() > 100  # shadows are in the picture
    # shadow flags: equal but where the exact and the offset shadow rays really differ
    differ = np.flatnonzero((agree & (w.shadowed != x.shadowed)).reshape(-1))
    assert len(differ) <= 1e-4 * n, f"{len(differ)} pixels are shadowed differently"
    d, p = _hit_points(cam, w)
    lo, hi = mesh.bounds
    eps = SHADOW_OFFSET_REL_DIAG * float(np.linalg.norm(hi - lo))
    pts, faces = mesh.points, mesh.surface_faces
    for k in differ:
        f0 = int(w.face.reshape(-1)[k])
        a, b, c = pts[faces[f0]]
        nrm = np.cross(b - a, c - a)
        nrm /= np.linalg.norm(nrm)
        nrm = -nrm if nrm @ d[k] > 0 else nrm  # facing the camera ray
        assert _brute_occluded(mesh, p[k], LIGHT, skip_face=f0) == w.shadowed.reshape(-1)[k]
        assert _brute_occluded(mesh, p[k] + eps * nrm, LIGHT) == x.shadowed.reshape(-1)[k]
    same = agree & (w.shadowed == x.shadowed)
    np.testing.assert_array_equal(x.image[same], w.image[same])
    # a pixel shadowed in one render only is darker there
    sh_w = (agree & w.shadowed & ~x.shadowed)
    sh_x = (agree & x.shadowed & ~w.shadowed)
    assert (w.image[sh_w].astype(int) <= x.image[sh_w]).all()
    assert (x.image[sh_x].astype(int) <= w.image[sh_x]).all()


@pytest.mark.parametrize("name", NAMES)
def test_every_accelerator_has_the_interface(elephant_frames, name):
    """update, intersect, occluded and bounds on every accelerator, each checked against brute
    force on the deformed frame (rays from the eye through the surface's vertices' region)."""
    frames, cam = elephant_frames
    rest, cur = frames["rest"], frames["deformed"]
    acc = ACCELERATORS[name](rest)
    assert isinstance(acc, dt.Accelerator) and acc.name == name
    for method in ("update", "intersect", "occluded", "bounds"):
        assert callable(getattr(acc, method)), method
    acc.update(cur)
    assert acc.mesh is cur
    surf = cur.points[np.unique(cur.surface_faces)]
    box = acc.bounds()
    assert box.shape == (2, 3) and box.dtype == np.float64
    assert (box[0] <= surf.min(0)).all() and (box[1] >= surf.max(0)).all()
    rng = np.random.default_rng(31)
    eye = np.asarray(cam.eye, float)
    tgt = surf[rng.integers(0, len(surf), 2000)] + rng.normal(0, 0.01, (2000, 3))
    d = tgt - eye
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(eye, d.shape).copy()
    tb, fb = brute_force_intersect(cur.points, cur.surface_faces, o, d)
    h = acc.intersect(o, d)
    assert isinstance(h, dt.Hits) and isinstance(h.counters, dt.TraversalCounters)
    assert h.t.shape == h.face.shape == (len(d),) and h.counters.rays == len(d)
    assert h.t.dtype == np.float64 and h.face.dtype == np.int64
    np.testing.assert_array_equal(np.isinf(h.t), h.face < 0)
    assert 0.3 < (fb >= 0).mean() < 1.0
    agree = h.face == fb
    assert agree.mean() >= 0.999
    both = agree & (fb >= 0)
    np.testing.assert_allclose(h.t[both], tb[both], rtol=1e-9, atol=0)
    # occluded: t_max half way to the hit (nothing before it), just past it, and unbounded
    tm = np.where(fb >= 0, tb, 1.0) * rng.choice([0.5, 1.0 + 1e-6, np.inf], len(d))
    occ = acc.occluded(o, d, tm)
    assert occ.shape == (len(d),) and occ.dtype == np.bool_
    expect = brute_force_intersect(cur.points, cur.surface_faces, o, d, tm)[1] >= 0
    assert 0.2 < expect.mean() < 0.9
    assert (occ == expect).mean() >= 0.999


@pytest.mark.parametrize("name", REBUILT)
def test_update_rebuilds_for_the_deformed_frame(elephant_frames, frame_renders, name):
    """A KdTree / EmbreeBVH built at rest and updated to the deformed frame answers for the
    deformed frame: rays that hit at rest and at another t after the deformation give the
    new t, and occluded with t_max half way between the two depths flips; a tree that was
    not rebuilt would keep the rest answers."""
    frames, cam = elephant_frames
    rest, cur = frames["rest"], frames["deformed"]
    eye = np.asarray(cam.eye, float)
    _, d = cam.rays()
    d = d[::3]  # every third pixel
    o = np.broadcast_to(eye, d.shape).copy()
    t0, f0 = brute_force_intersect(rest.points, rest.surface_faces, o, d)
    t1, f1 = brute_force_intersect(cur.points, cur.surface_faces, o, d)
    moved = (f0 >= 0) & (f1 >= 0)
    moved[moved] = np.abs(t1[moved] - t0[moved]) > 1e-6 * t0[moved]
    assert moved.sum() > 0.1 * (f0 >= 0).sum()  # the twist moved most of the visible surface
    acc = ACCELERATORS[name](rest)
    before = acc.intersect(o, d)
    np.testing.assert_allclose(before.t[moved], t0[moved], rtol=1e-9)
    occ_before = acc.occluded(o[moved], d[moved], (t0[moved] + t1[moved]) / 2)
    acc.update(cur)
    after = acc.intersect(o, d)
    assert (after.face == f1).mean() >= 0.9999
    ok = moved & (after.face == f1)
    np.testing.assert_allclose(after.t[ok], t1[ok], rtol=1e-9)
    assert (np.abs(after.t[ok] - t0[ok]) > 1e-7 * t0[ok]).all()
    occ_after = acc.occluded(o[moved], d[moved], (t0[moved] + t1[moved]) / 2)
    np.testing.assert_array_equal(occ_before, t0[moved] < t1[moved])
    np.testing.assert_array_equal(occ_after, t1[moved] < t0[moved])
    surf = cur.points[np.unique(cur.surface_faces)]
    np.testing.assert_array_equal(acc.bounds(), np.stack([surf.min(0), surf.max(0)]))
    # and through the driver: the accelerator built at rest renders the deformed frame as
    # one built for it
    fresh = render(cur, cam, light=LIGHT, accelerator=ACCELERATORS[name](cur))
    moved_render = frame_renders(name, "deformed")
    np.testing.assert_array_equal(moved_render.face, fresh.face)
    np.testing.assert_array_equal(moved_render.image, fresh.image)
    assert (frame_renders(name, "rest").face != fresh.face).mean() > 0.01

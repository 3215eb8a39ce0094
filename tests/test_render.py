"""render(): the walk against an independent brute-force accelerator, shading, shadows, cost."""
import numpy as np
import pytest

from deformtet import TetMesh, WalkOptions
from deformtet.accel.base import Accelerator, Hits, TraversalCounters
from deformtet.renderer.camera import Camera
from deformtet.renderer.colormap import DEFAULT_COST_VMAX, cost_to_rgb
from deformtet.renderer.driver import AMBIENT, GAMMA, PALETTE, PointLight, RenderResult, render
from deformtet.exact.predicates import orient3d_exact
from deformtet.accel.tetwalk import intersect, locate

from _meshes import two_boxes_mesh
from _walk import start_tets, walk_frame


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


class BruteForce(Accelerator):
    """Independent accelerator: every ray against every triangle (Moller & Trumbore 1997), in
    numpy, written apart from the package's own (``deformtet.BruteForce``)."""

    name = "test brute force"

    def __init__(self, mesh):
        super().__init__(mesh)
        self.update(mesh)

    def update(self, mesh):
        self.mesh = mesh
        tri = np.asarray(mesh.points, dtype=np.float64)[np.asarray(mesh.surface_faces)]
        self.a, self.e1, self.e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]

    def bounds(self):
        return self.mesh.bounds

    def intersect(self, origins, directions, t_max=None):
        d_all = np.asarray(directions, dtype=np.float64)
        n = len(d_all)
        o_all = np.broadcast_to(np.asarray(origins, dtype=np.float64).reshape(-1, 3), (n, 3))
        tm = np.full(n, np.inf) if t_max is None else np.broadcast_to(t_max, (n,))
        t_out = np.full(n, np.inf)
        f_out = np.full(n, -1, dtype=np.int64)
        for s in range(0, n, 128):
            o = o_all[s:s + 128, None]
            d = d_all[s:s + 128, None]
            p = np.cross(d, self.e2[None])
            det = np.einsum("rfk,fk->rf", p, self.e1)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                tv = o - self.a[None]
                u = np.einsum("rfk,rfk->rf", tv, p) * inv
                q = np.cross(tv, self.e1[None])
                v = np.einsum("rfk,rfk->rf", d, q) * inv
                t = np.einsum("rfk,fk->rf", q, self.e2) * inv
            ok = (np.abs(det) > 1e-14) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
            ok &= t < tm[s:s + 128, None]
            t = np.where(ok, t, np.inf)
            j = np.argmin(t, axis=1)
            tj = t[np.arange(len(j)), j]
            t_out[s:s + 128] = tj
            f_out[s:s + 128] = np.where(np.isfinite(tj), j, -1)
        return Hits(t=t_out, face=f_out, cost=None, counters=TraversalCounters(rays=n))


class Counting(BruteForce):
    """Reports a per-ray cost that names the ray's pixel (``pixel % 200 + 1``, looked up from
    its direction, bit for bit one of ``camera.directions()``), as a kd-tree reports nodes;
    records the pixels it was asked for, in the order asked."""

    name = "counting"

    def __init__(self, mesh, camera):
        super().__init__(mesh)
        self.pixel = {row.tobytes(): i for i, row in enumerate(camera.directions())}
        self.calls = []

    def _reports_cost(self):
        return True

    def intersect(self, origins, directions, t_max=None):
        h = super().intersect(origins, directions, t_max)
        px = np.array([self.pixel.get(np.asarray(r, np.float64).tobytes(), -1)
                       for r in directions], np.int64)
        self.calls.append(px)
        return Hits(t=h.t, face=h.face, cost=(px % 200 + 1).astype(np.int32),
                    counters=h.counters)


@pytest.fixture(scope="module")
def scene():
    """A floor slab and a sphere above it (the sphere shadows the floor) in a box."""
    tetgen = pytest.importorskip("tetgen", reason="the tetgen extra builds the test scene")
    import trimesh

    floor = trimesh.creation.box(bounds=[[-1.5, -1.2, -1.5], [1.5, -1.0, 1.5]])
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    ball.apply_translation([0.0, -0.2, 0.0])
    dom = trimesh.creation.box(bounds=[[-2.0, -2.0, -2.0], [2.0, 2.0, 2.0]])
    parts = [floor, ball, dom]
    v = np.vstack([p.vertices for p in parts])
    offs = np.cumsum([0] + [len(p.vertices) for p in parts])
    f = np.vstack([p.faces + o for p, o in zip(parts, offs)])
    nodes, elems = tetgen.TetGen(v, f).tetrahedralize(switches="pq1.5YQ")[:2]
    cen = nodes[elems].mean(axis=1)
    labels = np.zeros(len(elems), int)
    labels[floor.contains(cen)] = 1
    labels[ball.contains(cen)] = 2
    surf = np.vstack([floor.faces + offs[0], ball.faces + offs[1]])
    return TetMesh.from_tets(nodes, elems, labels, constrained_faces=surf)


CAM = Camera([0.0, 0.9, 1.7], [0.0, -0.7, 0.0], fov_deg=60, width=64, height=64)
LIGHT = PointLight([0.1, 1.8, 0.2])


@pytest.fixture(scope="module")
def walk_render(scene):
    return render(scene, CAM, light=LIGHT, cost_image=True)


@pytest.fixture(scope="module")
def brute_render(scene):
    return render(scene, CAM, light=LIGHT, accelerator=BruteForce(scene))


def test_result_contract(scene, walk_render):
    r = walk_render
    assert isinstance(r, RenderResult)
    assert r.image.shape == (64, 64, 3) and r.image.dtype == np.uint8
    assert r.depth.shape == (64, 64) and r.depth.dtype == np.float64
    assert r.face.shape == (64, 64) and r.face.dtype == np.int64
    assert r.steps.shape == (64, 64) and r.steps.dtype == np.int32
    assert r.lost == 0 and r.step_cap_hits == 0
    assert ((r.face == -1) == np.isinf(r.depth)).all()
    assert r.seconds > 0
    # rays no surface's projection covers, and rays missing the surfaces' k-DOP, are decided
    # without a walk (0 tets); every other ray walks
    culled = r.steps == 0
    assert r.counters["coverage_culled"] > 0
    assert culled.sum() == r.counters["coverage_culled"] + r.counters["kdop_culled"]
    assert (r.face[culled] == -1).all()
    assert (r.steps[~culled] >= 1).all()
    assert 0.2 < (r.face >= 0).mean() < 1.0
    # the reported eye tet contains the eye (exactly: no face sees it outside)
    a, b, c, dd = scene.points[scene.tets[r.eye_tet]]
    assert all(orient3d_exact(*f, CAM.eye) <= 0
               for f in [(b, c, dd), (a, dd, c), (a, b, dd), (a, c, b)])
    # and it is a good start for the next frame
    assert locate(scene, CAM.eye, start=r.eye_tet) == r.eye_tet
    np.testing.assert_array_equal(r.cost, cost_to_rgb(r.steps))
    assert render(scene, CAM, light=LIGHT, shadows=False).shadowed is None


def test_walk_matches_brute_force_accelerator(walk_render, brute_render):
    w, b = walk_render, brute_render
    assert ((w.face >= 0) == (b.face >= 0)).mean() >= 0.999
    same = (w.face == b.face) & (w.face >= 0)
    assert same.sum() >= 0.999 * (b.face >= 0).sum()
    np.testing.assert_allclose(w.depth[same], b.depth[same], rtol=1e-9)
    # shadows: walk (connectivity-started shadow rays) and brute force (offset origins) agree
    assert b.shadowed.sum() > 50  # the sphere does shadow the floor
    assert (w.shadowed == b.shadowed).mean() >= 0.995
    close = (np.abs(w.image.astype(int) - b.image.astype(int)) <= 1).all(axis=-1)
    assert close.mean() >= 0.995
    # one driver: the same coverage cull for both, counted the same
    assert w.counters["coverage_culled"] == b.counters["coverage_culled"] > 0
    assert w.counters["accelerator"] == "tets"
    assert b.counters["accelerator"] == "test brute force"
    assert b.counters["precision_used"] == "float64" and (b.steps == -1).all()


def _covered_pixels(mesh, camera, precision="float64"):
    """(h * w,) bool: the row-major pixels the driver's coverage cull keeps."""
    from deformtet.accel.culls import camera_view
    from deformtet.accel.tiles import tile_order

    h, w = camera.shape
    view = camera_view(mesh, camera, precision)
    covered = np.zeros(h * w, bool)
    covered[tile_order(h, w)] = view.covered.astype(bool)
    return covered


def test_every_accelerator_runs_the_same_pipeline(scene, walk_render):
    """render() with the walk, the kd-tree, the package's brute force, the test's own brute
    force and Embree: the same coverage cull (the same rays culled, counted the same), the same
    faces, and the same image wherever the faces and shadows agree; steps are tets or nodes
    (0 for a culled ray), or -1 for an accelerator that reports no cost."""
    import deformtet as dt

    accs = [dt.KdTree(scene), dt.BruteForce(scene), BruteForce(scene)]
    if dt.has_embree():
        accs.append(dt.EmbreeBVH(scene))
    w = walk_render
    covered = _covered_pixels(scene, CAM).reshape(CAM.shape)
    assert 0 < covered.sum() < covered.size
    assert w.counters["coverage_culled"] == int((~covered).sum())
    assert (w.steps[~covered] == 0).all() and (w.face[~covered] == -1).all()
    assert w.timings["primary"] >= w.timings["tile_prefix"] > 0
    for acc in accs:
        r = render(scene, CAM, light=LIGHT, accelerator=acc, cost_image=True)
        c = r.counters
        assert c["accelerator"] == acc.name, acc.name
        assert c["coverage_culled"] == w.counters["coverage_culled"], acc.name
        assert c["precision_used"] == ("float32" if acc.name == "embree" else "float64")
        assert r.lost == 0 and r.step_cap_hits == 0 and c["tile_prefix_steps"] == 0
        assert (r.face[~covered] == -1).all(), acc.name
        same = r.face == w.face
        assert same.mean() >= 0.999, acc.name
        hit = same & (w.face >= 0)
        np.testing.assert_allclose(r.depth[hit], w.depth[hit], rtol=1e-9, err_msg=acc.name)
        agree = same & (r.shadowed == w.shadowed)
        assert agree.mean() >= 0.995, acc.name
        np.testing.assert_array_equal(r.image[agree], w.image[agree], err_msg=acc.name)
        if acc.name == "kd-tree":
            assert (r.steps[~covered] == 0).all() and (r.steps[covered] > 0).mean() > 0.99
            np.testing.assert_array_equal(r.cost, cost_to_rgb(r.steps))
        else:
            assert (r.steps == -1).all() and r.cost is None, acc.name


def test_lambert_shading_and_shadow_colour(scene, walk_render):
    r = walk_render
    o, d = CAM.rays()
    face = r.face.ravel()
    lit = (face >= 0) & ~r.shadowed.ravel()
    i = np.flatnonzero(lit)
    p = o[i] + r.depth.ravel()[i, None] * d[i]
    tri = scene.points[scene.surface_faces[face[i]]]
    n = unit(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    n[np.einsum("ij,ij->i", n, d[i]) > 0] *= -1
    lam = np.maximum(0, np.einsum("ij,ij->i", n, unit(LIGHT.position - p)))
    albedo = np.asarray(PALETTE)[scene.surface_ids[face[i]] - 1]
    expect = np.round(np.clip(albedo * (AMBIENT + (1 - AMBIENT) * lam)[:, None], 0, 1)
                      ** (1 / GAMMA) * 255)
    img = r.image.reshape(-1, 3)
    assert np.abs(img[i] - expect).max() <= 1
    # shadowed points get the ambient term only
    s = np.flatnonzero(r.shadowed.ravel())
    amb = np.round((np.asarray(PALETTE)[scene.surface_ids[face[s]] - 1] * AMBIENT)
                   ** (1 / GAMMA) * 255)
    np.testing.assert_array_equal(img[s], amb)


def test_float32_render_agrees(scene, walk_render):
    r32 = render(scene, CAM, light=LIGHT, precision="float32")
    assert r32.lost == 0 and r32.step_cap_hits == 0
    assert (r32.face == walk_render.face).mean() >= 0.999
    same = (r32.face == walk_render.face) & (r32.face >= 0)
    np.testing.assert_allclose(r32.depth[same], walk_render.depth[same], rtol=1e-5)


def test_accelerator_costs_become_steps(scene):
    """An accelerator's per-ray cost becomes the steps of its ray's pixel: the driver hands it
    the camera rays in tile order (one call), the rays the coverage cull keeps only, and puts
    each cost back at its pixel; a culled ray's steps are 0."""
    from deformtet.accel.tiles import tile_order

    want = np.arange(64 * 64) % 200 + 1
    acc = Counting(scene, CAM)
    r = render(scene, CAM, light=LIGHT, accelerator=acc, cost_image=True, shadows=False,
               options=WalkOptions(coverage=False))
    assert len(acc.calls) == 1
    np.testing.assert_array_equal(acc.calls[0], tile_order(64, 64))
    np.testing.assert_array_equal(r.steps.ravel(), want)
    np.testing.assert_array_equal(r.cost, cost_to_rgb(r.steps))
    assert r.counters["coverage_culled"] == 0
    acc = Counting(scene, CAM)
    got = render(scene, CAM, light=LIGHT, accelerator=acc, cost_image=True, shadows=False)
    covered = _covered_pixels(scene, CAM)
    order = tile_order(64, 64)
    assert len(acc.calls) == 1
    np.testing.assert_array_equal(acc.calls[0], order[covered[order]])
    steps = got.steps.ravel()
    np.testing.assert_array_equal(steps[covered], want[covered])
    assert (steps[~covered] == 0).all() and got.counters["coverage_culled"] == (~covered).sum()
    for key in ("face", "depth", "image"):  # the cull changes no result
        np.testing.assert_array_equal(getattr(got, key), getattr(r, key), err_msg=key)
    plain = render(scene, CAM, light=LIGHT, accelerator=BruteForce(scene), cost_image=True,
                   shadows=False)
    assert plain.cost is None and (plain.steps == -1).all()


def test_one_pixel_camera_with_every_renderer(scene):
    """A 1 x 1 camera: one ray from the eye (the driver hands an accelerator the eye as one
    (3,) origin shared by the rays, here by one ray; a one-ray broadcast origin row is a
    read-only view that is already contiguous, and the kd-tree's ray checks must still hand
    the kernels writable arrays)."""
    import deformtet as dt

    cam = Camera(CAM.eye, (0.0, 0.0, 0.0), fov_deg=30, width=1, height=1)
    w = render(scene, cam, light=LIGHT)
    assert w.face.shape == (1, 1) and w.face[0, 0] >= 0
    accs = [dt.KdTree(scene), dt.BruteForce(scene)]
    if dt.has_embree():
        accs.append(dt.EmbreeBVH(scene))
    for acc in accs:
        k = render(scene, cam, light=LIGHT, accelerator=acc)
        assert k.face.shape == (1, 1) and w.face[0, 0] == k.face[0, 0], acc.name
        np.testing.assert_allclose(w.depth, k.depth, rtol=1e-9, err_msg=acc.name)


def test_bad_input(scene):
    with pytest.raises(ValueError, match="outside the tetrahedralized domain"):
        render(scene, Camera([0, 0, 3.0], [0, 0, 0], width=4, height=4))
    with pytest.raises(ValueError, match="light position"):
        render(scene, CAM, light=[0, 1])
    with pytest.raises(ValueError, match="precision"):
        render(scene, CAM, precision="half")
    # an accelerator is an Accelerator, configured by its own constructor
    with pytest.raises(ValueError, match="accelerator must be"):
        render(scene, CAM, accelerator=object())
    for kw in (dict(precision="float32"), dict(step_cap=5)):
        with pytest.raises(ValueError, match="precision and step_cap"):
            render(scene, CAM, accelerator=BruteForce(scene), **kw)


def test_cost_colour_scale():
    lut_lo, lut_hi = cost_to_rgb(0), cost_to_rgb(DEFAULT_COST_VMAX)
    assert lut_lo.shape == (3,) and lut_lo.dtype == np.uint8
    assert (lut_lo != lut_hi).any()
    # one fixed default scale; values above it saturate, negatives (no data) are black
    np.testing.assert_array_equal(cost_to_rgb(10 * DEFAULT_COST_VMAX), lut_hi)
    np.testing.assert_array_equal(cost_to_rgb([5, 50]), cost_to_rgb([5, 50], DEFAULT_COST_VMAX))
    np.testing.assert_array_equal(cost_to_rgb(-1), [0, 0, 0])
    img = cost_to_rgb(np.arange(12).reshape(3, 4), vmax=11)
    assert img.shape == (3, 4, 3)
    np.testing.assert_array_equal(img[0, 0], lut_lo)
    np.testing.assert_array_equal(img[-1, -1], lut_hi)
    with pytest.raises(ValueError, match="vmax"):
        cost_to_rgb([1, 2], vmax=0)


def test_tile_order_is_a_permutation_of_tiles():
    from deformtet.accel.tiles import tile_order

    order = tile_order(5, 7, tile=2)
    np.testing.assert_array_equal(np.sort(order), np.arange(35))
    i, j = np.divmod(order, 7)
    # the first tile is the top-left 2 x 2 block, row by row; partial tiles at the borders
    np.testing.assert_array_equal(order[:4], [0, 1, 7, 8])
    tiles = (i // 2) * 4 + j // 2
    assert (np.diff(tiles) >= 0).all()


def test_gamma_encoding_by_thresholds_matches_the_formula():
    """The shader's 8-bit encoding (binary search of the step thresholds) against the direct
    round(255 v ** (1 / GAMMA)), on a dense grid, on every step and at both sides of it."""
    from deformtet.renderer import _kernels as sk

    thr = sk.encode_thresholds(GAMMA)
    steps = thr[np.isfinite(thr)]
    assert len(steps) == 255 and (np.diff(steps) > 0).all()
    v = np.concatenate([np.linspace(0.0, 1.0, 20001), np.nextafter(steps, 0.0),
                        np.nextafter(steps, 1.0), steps])
    got = np.array([sk._encode(x, thr) for x in v]).astype(int)
    # by definition: the number of steps at or below v
    assert np.array_equal(got, np.searchsorted(steps, v, side="right"))
    scaled = v ** (1 / GAMMA) * 255
    expect = np.round(scaled).astype(int)
    assert np.array_equal(got[:20001], expect[:20001])  # the grid: no value near a step
    # next to a step the formula's own rounding decides (it lands on k + 1/2 exactly)
    bad = got != expect
    assert (np.abs(got - expect) <= 1).all()
    assert (np.abs(scaled[bad] - np.floor(scaled[bad]) - 0.5) < 1e-9).all()
    assert got.min() == 0 and got.max() == 255


def _same_render(a, b):
    for key in ("face", "depth", "steps", "image"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    np.testing.assert_array_equal(a.shadowed, b.shadowed)


def test_tile_prefixes_change_no_result(scene):
    """Rays of a tile walk their certified common prefix once: faces, depths (to the bit), tets
    visited and images must equal those of every ray walked from the eye."""
    for cam in (CAM, Camera([0.3, 0.2, 1.9], [0.0, -0.5, 0.0], fov_deg=40, width=96,
                            height=80)):
        full = render(scene, cam, light=LIGHT, options=WalkOptions(tile_prefix=False))
        got = render(scene, cam, light=LIGHT)
        _same_render(got, full)
        assert full.counters["tile_prefix_steps"] == 0
        assert got.counters["tile_prefix_steps"] > 0.05 * full.steps.sum()
        assert got.lost == 0 and got.step_cap_hits == 0


def test_tile_prefixes_on_a_degenerate_lattice():
    """A Kuhn lattice seen from a lattice vertex along a lattice diagonal: many camera rays run
    exactly through vertices and along edges and faces, where no sign can be certified for a
    whole tile; the renders must still be identical, with and without the prefixes."""
    from deformtet.pipeline.study.extremes import kuhn_lattice

    pts, tets = kuhn_lattice(8)
    cen = pts[tets].mean(axis=1)
    labels = ((cen > 5) & (cen < 7)).all(axis=1).astype(int)
    mesh = TetMesh.from_tets(pts, tets, labels)
    for eye, target in (([1.0, 1.0, 1.0], [6.0, 6.0, 6.0]), ([6.0, 6.0, 1.0], [6.0, 6.0, 7.0]),
                        ([1.5, 2.0, 1.0], [6.0, 6.0, 6.5])):
        cam = Camera(eye, target, fov_deg=50, width=64, height=64)
        full = render(mesh, cam, light=PointLight([0.5, 7.5, 0.5]),
                      options=WalkOptions(tile_prefix=False))
        got = render(mesh, cam, light=PointLight([0.5, 7.5, 0.5]))
        _same_render(got, full)
        assert got.lost == 0 and got.step_cap_hits == 0
        assert (full.face >= 0).mean() > 0.05


def _same_render_culled(got, full):
    """got culls rays that full walks: the same image, faces, depths and shadows; the same
    steps wherever got walked to a hit (a walked miss takes no early exit in got: at least as
    many), and only misses where it did not walk; the same lost rays, and no more step-cap
    hits and float32 retries than full's and got's walked misses (which may reach a small
    cap)."""
    for key in ("face", "depth", "image"):
        np.testing.assert_array_equal(getattr(got, key), getattr(full, key), err_msg=key)
    np.testing.assert_array_equal(got.shadowed, full.shadowed)
    walked = got.steps > 0
    hit = got.face >= 0
    np.testing.assert_array_equal(got.steps[walked & hit], full.steps[walked & hit])
    assert (got.steps[walked & ~hit] >= full.steps[walked & ~hit]).all()
    assert (full.face[~walked] < 0).all()
    kept_miss = int((walked & ~hit).sum())  # they may reach a small step cap
    assert got.lost == full.lost and got.step_cap_hits <= full.step_cap_hits + kept_miss
    assert got.counters["float32_retried"] <= full.counters["float32_retried"] + kept_miss


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_coverage_cull_changes_no_result(scene, precision):
    """Camera rays whose pixel no constrained triangle's projection covers are not walked; the
    renders must be the same, and the cull must take some rays and fewer steps."""
    for cam in (CAM, Camera([0.3, 0.2, 1.9], [0.0, -0.5, 0.0], fov_deg=40, width=96,
                            height=80)):
        full = render(scene, cam, light=LIGHT, precision=precision,
                      options=WalkOptions(coverage=False))
        got = render(scene, cam, light=LIGHT, precision=precision)
        _same_render_culled(got, full)
        assert full.counters["coverage_culled"] == 0
        assert got.counters["coverage_culled"] > 0
        assert got.steps.sum() < full.steps.sum()
        assert got.lost == 0 and got.step_cap_hits == 0


def test_coverage_cull_on_a_degenerate_lattice():
    """Kuhn lattice cameras (rays exactly through vertices, along edges and faces, and pixel
    centres exactly on projected lattice vertices): the coverage cull changes no result in
    either precision."""
    from deformtet.pipeline.study.extremes import kuhn_lattice

    pts, tets = kuhn_lattice(8)
    cen = pts[tets].mean(axis=1)
    labels = ((cen > 5) & (cen < 7)).all(axis=1).astype(int)
    mesh = TetMesh.from_tets(pts, tets, labels)
    culled = 0
    # odd image sizes: the central pixel's ray is a lattice line; with tan(fov / 2) = 1/2 other
    # pixel rays pass through lattice vertices too
    # (the fourth eye lies in the plane of the box's faces x = 5, which it sees edge-on)
    for eye, target, fov in (([1.0, 1.0, 1.0], [6.0, 6.0, 6.0], 50),
                             ([6.0, 6.0, 1.0], [6.0, 6.0, 7.0], 53.13010235415598),
                             ([1.5, 2.0, 1.0], [6.0, 6.0, 6.5], 50),
                             ([5.0, 6.0, 1.0], [5.0, 6.0, 7.0], 53.13010235415598)):
        cam = Camera(eye, target, fov_deg=fov, width=63, height=63)
        for precision in ("float64", "float32"):
            full = render(mesh, cam, light=PointLight([0.5, 7.5, 0.5]), precision=precision,
                          options=WalkOptions(tile_prefix=False, coverage=False))
            got = render(mesh, cam, light=PointLight([0.5, 7.5, 0.5]), precision=precision)
            _same_render_culled(got, full)
            assert got.lost == 0 and got.step_cap_hits == 0
            culled += got.counters["coverage_culled"]
    assert culled > 0


def test_coverage_cull_keeps_the_float32_walks_hits():
    """The float32 walk sees float32-rounded vertices: it can hit a triangle whose float64
    projection misses the pixel centre.  A box edge is placed 1e-5 pixels beside a column of
    pixel centres, with its vertices' x rounding outwards by more than that in float32: the
    float32 walk hits there and the float64 walk misses (checked, so the setup stays sensitive),
    and the coverage cull must keep those rays (its float32 margin covers the rounding)."""
    from deformtet.pipeline.study.extremes import kuhn_lattice

    pts, tets = kuhn_lattice(8)
    cen = pts[tets].mean(axis=1)
    labels = ((cen > 5) & (cen < 7)).all(axis=1).astype(int)
    w = 63
    tan = 0.5  # fov 2 atan(1/2): pixel column j looks along x / z = (j - 31) / 63
    d_t = 1e-5 / 63  # the edge x = 5 of the box's front face is 1e-5 pixels beside column 42
    eye_x = 100.0  # the eye's coordinates are exact in float32
    for eye_z in 1.0 + np.arange(64) / 1024.0:
        x_e = eye_x - (5.0 - eye_z) * (11.0 / 63.0 - d_t)  # the edge's x at the front face
        if float(np.float32(x_e)) < x_e - 3.0 * d_t * (5.0 - eye_z):  # float32: outwards
            break
    else:
        pytest.fail("no eye position found whose edge rounds outwards")
    mesh = TetMesh.from_tets(pts + [x_e - 5.0, 0.0, 0.0], tets, labels)
    cam = Camera([eye_x, 6.0, eye_z], [eye_x, 6.0, 7.0], fov_deg=2 * np.degrees(np.arctan(tan)),
                 width=w, height=w)
    f64 = render(mesh, cam, shadows=False, options=WalkOptions(coverage=False))
    f32 = render(mesh, cam, shadows=False, precision="float32",
                 options=WalkOptions(coverage=False))
    assert f32.counters["precision_used"] == "float32"
    only32 = (f32.face >= 0) & (f64.face < 0)
    assert only32[:, 42].sum() >= 10 and only32[:, :42].sum() == 0
    got = render(mesh, cam, shadows=False, precision="float32")
    _same_render_culled(got, f32)
    assert got.counters["coverage_culled"] > 0
    # the edge moved 2 d_t farther: the float32 walk misses there too, but the cull (its
    # margin) keeps those rays, which then walk on to the domain boundary (no early exit; nor
    # does coverage=False take one, its eye being outside the k-DOP)
    mesh = TetMesh.from_tets(pts + [x_e - 5.0 + 2.0 * d_t * (5.0 - eye_z), 0.0, 0.0], tets,
                             labels)
    f32 = render(mesh, cam, shadows=False, precision="float32",
                 options=WalkOptions(coverage=False))
    got = render(mesh, cam, shadows=False, precision="float32")
    _same_render_culled(got, f32)
    kept_miss = ((got.steps > 0) & (got.face < 0)).ravel()
    assert kept_miss.sum() >= 10
    np.testing.assert_array_equal(got.steps.ravel()[kept_miss], f32.steps.ravel()[kept_miss])
    # the early exit (with no k-DOP cull, intersect takes it) would have stopped them sooner
    early = intersect(mesh, cam.eye, cam.rays()[1], precision="float32",
                      options=WalkOptions(fallback=False, kdop=False))
    assert (got.steps.ravel()[kept_miss] > early.steps[kept_miss]).any()


def test_coverage_modes_follow_the_eye_component(scene):
    """The surfaces' triangles (outward-oriented, as trimesh makes them) seen from outside are
    reached from outside only (mode -1: their normal points towards the outside); from inside the
    ball the ball's triangles are reached from inside (+1) and the floor's not at all (2)."""
    from deformtet.accel.locate import origin_tets
    from deformtet.accel.topology import layout

    lay = layout(scene)
    pts = lay.points(scene, "float64")
    n_floor = 12
    for eye, want_floor, want_ball in (([0.0, 0.9, 1.7], -1, -1), ([0.05, -0.15, 0.1], 2, 1),
                                       ([0.0, 0.9, 1.7], -1, -1)):  # (the modes are cached)
        _, eye_l = origin_tets(lay, pts, np.array([eye]))
        modes = lay.coverage_modes(eye_l[0])
        assert len(modes) == len(scene.surface_faces)
        assert (modes[:n_floor] == want_floor).all() and (modes[n_floor:] == want_ball).all()


def test_beyond_bound():
    """_beyond skips a triangle exactly when the eye is beyond its plane (on the side of
    sign * normal) by more than its documented bound."""
    from deformtet.accel._kernels import coverage as ck

    rng = np.random.default_rng(2)
    for _ in range(200):
        P = rng.normal(size=(4, 3))
        a, b, c = P[:3]
        n = np.cross(b - a, c - a)
        L = max(np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c))
        slack = 10.0 ** rng.uniform(-12, -4)
        sign = rng.choice([-1.0, 1.0])
        for side in (-1.0, 1.0):
            for f in (0.9, 1.1):
                q = rng.normal(size=3) * 3.0
                q -= (q @ n) / (n @ n) * n  # in the plane, then moved off it
                Q = np.linalg.norm(q)
                bound = 16 * slack * L * (Q + L) + 16 * 2.0**-52 * L * L * Q
                q = q + side * sign * f * bound / (n @ n) * n
                eye = a + q
                got = ck._beyond(np.vstack([P[:3]]), 0, 1, 2, *eye, sign, slack)
                assert got == (side > 0 and f > 1.0), (side, f)


def test_coverage_cull_with_a_telephoto_camera():
    """A triangle whose vertex projects beyond 2^63 pixels (fov 1e-11 degrees, a vertex near
    the eye's plane) still covers the image: the cull must keep its rays (its pixel box is
    clamped before any integer conversion)."""
    pts = np.array([[-1e-12, -1e-12, -1.0], [-1e-12, 1e-12, -1.0], [1.0, 0.0, -4e-6],
                    [-2.0, 0.0, 2.0], [3.0, 0.0, -3.0]])
    mesh = TetMesh.from_tets(pts, np.array([[0, 1, 2, 3], [0, 1, 2, 4]]), np.array([0, 1]))
    cam = Camera([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], fov_deg=1e-11, width=8, height=8)
    assert cam.project(pts[2:3])[0, 1] > 2.0**63
    full = render(mesh, cam, shadows=False, options=WalkOptions(coverage=False))
    got = render(mesh, cam, shadows=False)
    assert (full.face >= 0).sum() > 0
    _same_render_culled(got, full)


def test_camera_coverage_rejects_bad_input():
    from deformtet.accel.culls import camera_coverage

    cam = Camera([0.0, 0.0, 2.0], [0.0, 0.0, 0.0], fov_deg=40, width=8, height=8)
    tri = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.0, 0.1, 0.0]])
    for pts, faces, modes, msg in ((np.array([[np.nan, 0, 0], [1, 0, 0], [0, 1, 0]]),
                                    [[0, 1, 2]], None, "NaN"),
                                   (tri, [[0, 1, 3]], None, "outside"),
                                   (tri, [[0, 1]], None, "shape"),
                                   (tri[:, :2], [[0, 1, 2]], None, "shape"),
                                   (tri, [[0, 1, 2]], np.zeros(2, np.int8), "modes")):
        with pytest.raises(ValueError, match=msg):
            camera_coverage(pts, np.array(faces), cam, modes=modes)


def test_coverage_modes_only_for_an_eye_clear_of_its_tet(scene):
    """The coverage modes assume every walk starts in the eye's tet: render uses them only
    for an eye clear of its tet's faces (not for an eye on a lattice vertex)."""
    from deformtet.accel import culls
    from deformtet.accel.locate import origin_tets
    from deformtet.accel.topology import WalkLayout, layout
    from deformtet.pipeline.study.extremes import kuhn_lattice

    lay = layout(scene)
    pts = lay.points(scene, "float64")
    _, eye_l = origin_tets(lay, pts, CAM.eye[None, :])
    assert culls.eye_clear_of_its_tet(lay, pts, eye_l[0], CAM.eye, "float64")
    view = culls.camera_view(scene, CAM)
    assert view.eye_clear and view.eye_layout_tet == eye_l[0]
    assert view.eye_tet == lay.tet_new2old[eye_l[0]]
    lp, lt = kuhn_lattice(4)
    lattice = TetMesh.from_tets(lp, lt, np.zeros(len(lt), int))
    llay = layout(lattice)
    lpts = llay.points(lattice, "float64")
    calls = []
    modes = WalkLayout.coverage_modes
    for eye in ([1.0, 1.0, 1.0], [1.5, 1.5, 1.0], [1.25, 1.5, 1.75]):
        _, le = origin_tets(llay, lpts, np.array([eye]))
        clear = culls.eye_clear_of_its_tet(llay, lpts, le[0], np.array(eye), "float64")
        assert clear == (eye == [1.25, 1.5, 1.75]), eye
        # the driver's view of that eye asks for the modes exactly when the eye is clear
        cam = Camera(eye, [3.0, 3.5, 3.25], fov_deg=50, width=8, height=8)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(WalkLayout, "coverage_modes",
                       lambda self, t: calls.append(t) or modes(self, t))
            view = culls.camera_view(lattice, cam)
        assert view.eye_clear == clear and view.eye_layout_tet == le[0]
        assert calls == ([le[0]] if clear else []), eye
        calls.clear()


def test_eye_clear_threshold():
    """An eye is clear of its tet when it lies farther than the tolerance (16 times the coverage
    slack, relative to the largest coordinate) from every face's plane: eyes placed at 0.9 and
    1.1 tolerances from one face of random tets (the other faces far) fall on either side of it;
    a flat tet, and one with a degenerate face, is never clear."""
    from deformtet.accel import culls
    from deformtet.accel._kernels.locate import _eye_clear
    from deformtet.accel._kernels.walk_signs import _FVA
    from deformtet.accel.topology import layout

    rng = np.random.default_rng(5)
    rel = 16.0 * culls.COVERAGE_SLACK * 2.0**-53 * 2.0
    for _ in range(100):
        p = rng.normal(size=(4, 3)) * 10.0 ** rng.uniform(-3, 3)
        if np.linalg.det(p[1:] - p[0]) < 0:
            p[[1, 2]] = p[[2, 1]]
        mesh = TetMesh.from_tets(p, np.array([[0, 1, 2, 3]]), np.array([0]))
        lay = layout(mesh)
        pts = lay.points(mesh, "float64")
        v = pts[lay.rec[0, :4]]
        k = rng.integers(4)
        a, b, c = v[_FVA[k]]
        n = np.cross(b - a, c - a)
        n /= np.linalg.norm(n)  # outward
        g = (a + b + c) / 3.0  # the face's centroid, then inwards
        tol = rel * max(np.abs(v).max(), np.abs(g).max())
        for f, want in ((0.9, False), (1.1, True)):
            eye = g - f * tol * n
            if want:  # far enough from the other three faces
                other = v[k]
                eye = g + 1e-3 * (other - g)
                dist = -(eye - a) @ n
                eye = eye + (f * tol - dist) * (-n)
            assert culls.eye_clear_of_its_tet(lay, pts, 0, eye, "float64") == want, (f, k)
    # flat tets, one with three collinear vertices (no mesh holds them: the kernel on their
    # records), with the eye in their plane and beside it
    rec = np.array([[0, 1, 2, 3, -1, -1, -1, -1]], np.int32)
    for p, axis in (([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], 2),
                    ([[1.0, 0, 0], [0, 0, 0], [0, 0, 1], [0, 0, 2]], 1)):
        p = np.array(p)
        for off in (0.0, 0.1, -0.1):
            eye = p.mean(axis=0)
            eye[axis] += off
            assert not _eye_clear(p, rec, 0, eye, rel)


def test_tiles_covered_matches_numpy():
    from deformtet.accel.culls import tiles_covered

    rng = np.random.default_rng(3)
    for h, w, tile in ((64, 64, 8), (37, 50, 8), (5, 3, 4), (40, 48, 16)):
        mask = (rng.random(h * w) < 0.01).astype(np.uint8)
        pad = np.zeros((-(-h // tile) * tile, -(-w // tile) * tile), np.uint8)
        pad[:h, :w] = mask.reshape(h, w)
        want = pad.reshape(pad.shape[0] // tile, tile, pad.shape[1] // tile, tile).any(axis=(1, 3))
        np.testing.assert_array_equal(tiles_covered(mask, h, w, tile), want.ravel())


def test_coverage_in_tile_order_with_prefix_flags():
    """The coverage kernel's tile-order output (as render traces the rays) is the row-major
    mask permuted by ``tile_order``, and its prefix-tile flags are ``tiles_covered``'s, for
    image sizes with partial tiles, with 1 to 4 per-thread images ORed (whatever the threads
    here), and for no triangles or one reaching the eye's plane."""
    from deformtet.accel.culls import coverage_mask, tiles_covered
    from deformtet.accel.tiles import tile_order

    rng = np.random.default_rng(5)
    pts = rng.uniform(-1.0, 1.0, (300, 3))
    faces = rng.integers(0, 300, (60, 3))
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
                  & (faces[:, 0] != faces[:, 2])]
    for h, w, tile, pt in ((40, 48, 16, 8), (37, 50, 16, 8), (5, 3, 16, 8), (1, 1, 16, 8),
                           (33, 17, 8, 4), (64, 64, 16, 16), (21, 30, 16, 0)):
        cam = Camera([0.1, 0.2, 6.0], [0.0, 0.0, 0.0], fov_deg=30, width=w, height=h)
        want = coverage_mask(pts, faces, cam, "float64", chunks=1)  # one image, row-major
        assert 0 < want.sum() <= h * w, (h, w)
        assert h * w == 1 or want.sum() < h * w, (h, w)
        for chunks in (1, 2, 3, 4):  # the triangles split into this many images, ORed
            np.testing.assert_array_equal(
                coverage_mask(pts, faces, cam, "float64", chunks=chunks), want)
            got = coverage_mask(pts, faces, cam, "float64", None, tile, pt, chunks=chunks)
            mask, flags = got if pt else (got, None)
            np.testing.assert_array_equal(mask, want[tile_order(h, w, tile)])
            if pt:
                np.testing.assert_array_equal(flags, tiles_covered(want, h, w, pt))
    with pytest.raises(ValueError, match="multiple of it"):
        coverage_mask(pts, faces, cam, "float64", None, 16, 6)
    cam = Camera([0.0, 0.0, 2.0], [0.0, 0.0, 0.0], fov_deg=40, width=20, height=18)
    mask, flags = coverage_mask(pts, np.empty((0, 3), np.int64), cam, "float64", None, 16, 8)
    assert mask.shape == (360,) and not mask.any() and flags.shape == (9,) and not flags.any()
    straddling = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.0, 0.1, 2.5]])
    assert coverage_mask(straddling, np.array([[0, 1, 2]]), cam, "float64", None, 16,
                         8) == (None, None)


def _pixel_ray_points(cam, rows, cols, depth):
    """Points at distance depth along the rays of pixels (rows, cols)."""
    _, d = cam.rays()
    return cam.eye + depth[:, None] * d[rows * cam.width + cols]


def test_camera_coverage_is_conservative():
    """camera_coverage marks every pixel whose ray meets a triangle, also when the ray meets it
    exactly at a vertex or on an edge, and only pixels near the triangles.  Triangles are built
    around pixel rays: tiny ones touching a pixel's ray at a vertex (the ray is the only one
    near them), and ones whose edge passes through two pixel rays."""
    from deformtet.accel.culls import camera_coverage

    rng = np.random.default_rng(11)
    cam = Camera([0.2, -0.1, 3.0], [0.0, 0.0, 0.0], fov_deg=35, width=48, height=40)
    n = 400
    rows = rng.integers(0, 40, n)
    cols = rng.integers(0, 48, n)
    depth = rng.uniform(1.0, 5.0, n)
    v0 = _pixel_ray_points(cam, rows, cols, depth)
    # tiny triangles with a vertex on the ray, leaning away from it by 1e-3 pixels' width
    side = unit(rng.normal(size=(n, 3)))
    side2 = unit(rng.normal(size=(n, 3)))
    pix = 2 * np.tan(np.radians(35 / 2)) / 40 * depth[:, None]
    tri = np.stack([v0, v0 + 0.3 * pix * side, v0 + 0.3 * pix * side2], axis=1)
    for precision in ("float64", "float32"):
        for k in range(n):
            pts = tri[k]
            mask = camera_coverage(pts, np.array([[0, 1, 2]]), cam, precision)
            assert mask is not None
            mask = mask.reshape(40, 48)
            assert mask[rows[k], cols[k]], (precision, k)
            # and nothing far away: within the pixels around it
            far = np.ones_like(mask, dtype=bool)
            far[max(rows[k] - 1, 0):rows[k] + 2, max(cols[k] - 1, 0):cols[k] + 2] = False
            assert not mask[far].any(), (precision, k)
    # edges exactly through two pixel rays: both pixels marked
    for k in range(100):
        r2, c2 = rng.integers(0, 40), rng.integers(0, 48)
        a = _pixel_ray_points(cam, np.array([rows[k]]), np.array([cols[k]]), depth[k:k + 1])[0]
        b = _pixel_ray_points(cam, np.array([r2]), np.array([c2]), np.array([depth[k]]))[0]
        c = a + (b - a) * 0.5 + 0.01 * unit(rng.normal(size=3)) * np.linalg.norm(b - a)
        mask = camera_coverage(np.stack([a, b, c]), np.array([[0, 1, 2]]), cam).reshape(40, 48)
        assert mask[rows[k], cols[k]] and mask[r2, c2]


def test_camera_coverage_near_and_behind_the_eye():
    """A triangle reaching the eye's plane leaves nothing culled (None); one wholly behind the
    eye marks nothing; one in front marks its pixels."""
    from deformtet.accel.culls import camera_coverage

    cam = Camera([0.0, 0.0, 2.0], [0.0, 0.0, 0.0], fov_deg=40, width=32, height=32)
    faces = np.array([[0, 1, 2]])
    front = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.0, 0.1, 0.0]])
    got = camera_coverage(front, faces, cam)
    assert got is not None and 0 < got.sum() < 32 * 32
    behind = front + [0.0, 0.0, 3.0]
    assert camera_coverage(behind, faces, cam).sum() == 0
    straddling = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.0, 0.1, 2.5]])
    assert camera_coverage(straddling, faces, cam) is None
    in_plane = np.array([[-0.1, -0.1, 2.0], [0.1, -0.1, 2.0], [0.0, 0.1, 2.0]])
    assert camera_coverage(in_plane, faces, cam) is None


def test_tile_certificate_holds_inside_the_cone():
    """_certified's sign holds for the walk's own edge sign on rays inside the corner cone."""
    from deformtet.accel._kernels import tiles as KT
    from deformtet.accel._kernels import walk_signs as K

    rng = np.random.default_rng(5)
    n_cert = 0
    for _ in range(300):
        o = rng.normal(size=3)
        P = np.ascontiguousarray(rng.normal(size=(2, 3)) * rng.uniform(0.1, 3.0))
        axis = unit(rng.normal(size=3))
        spread = rng.uniform(0.001, 0.3)
        C = unit(axis + spread * rng.normal(size=(4, 3)))
        s = KT._certified(P.ravel(), 0, 1, o[0], o[1], o[2], np.ascontiguousarray(C), 0,
                          KT.TILE_MARGIN)
        if s == 0:
            continue
        n_cert += 1
        lam = rng.dirichlet(np.ones(4), size=200)
        for d in unit(lam @ C):
            kx, ky, kz, sx, sy, sz = K._ray_frame(d[0], d[1], d[2])
            ok = (o[kx], o[ky], o[kz])
            Xa, Ya = K._proj(P[0, kx], P[0, ky], P[0, kz], *ok, sx, sy, False)
            Xb, Yb = K._proj(P[1, kx], P[1, ky], P[1, kz], *ok, sx, sy, False)
            assert K._side(0, Xa, Ya, 1, Xb, Yb, False) == s
    assert n_cert > 50


def test_tile_prefix_stops_at_early_exit_bits(scene):
    """A tile's prefix never crosses a face whose early-exit bits a ray of the tile may have:
    with every bit set on every face no step is shared, with none some are."""
    from deformtet.accel import culls
    from deformtet.accel.locate import origin_tets
    from deformtet.accel.tiles import tile_corners
    from deformtet.accel.topology import layout

    lay = layout(scene)
    pts = lay.points(scene, "float64")
    _, d = CAM.rays()
    _, eye_l = origin_tets(lay, pts, CAM.eye[None, :])
    cd = d[tile_corners(64, 64, 8).reshape(-1)]  # the tiles' corner rays, tile by tile
    free, _, _ = culls.tile_prefixes(lay, pts, CAM.eye, eye_l[0], cd, 64, 8,
                                     np.zeros(lay.n_points, np.uint32))
    walled, _, _ = culls.tile_prefixes(lay, pts, CAM.eye, eye_l[0], cd, 64, 8,
                                       np.full(lay.n_points, 2**26 - 1, np.uint32))
    assert free[:, 2].max() > 0
    assert (walled[:, 2] == 0).all() and (walled[:, 0] == eye_l[0]).all()
    # no masks at all (an empty array, as render() passes with the coverage cull): the same
    # prefixes as all-zero masks
    none, _, _ = culls.tile_prefixes(lay, pts, CAM.eye, eye_l[0], cd, 64, 8, culls.NO_MASKS)
    np.testing.assert_array_equal(none, free)


def test_tile_prefix_stops_at_the_first_flagged_face(scene, monkeypatch):
    """The prefix tests a face's early-exit bits as the AND of its three vertices' bits: with
    bits on the vertices far from the eye only, each tile's prefix is its unflagged walk cut
    just before the first face it would enter whose three vertices all carry them (the walk
    itself read step by step from prefixes capped at 1, 2, ... steps)."""
    from deformtet.accel import culls
    from deformtet.accel._kernels import walk_signs as K
    from deformtet.accel.locate import origin_tets
    from deformtet.accel.tiles import tile_corners
    from deformtet.accel.topology import layout

    lay = layout(scene)
    pts = lay.points(scene, "float64")
    _, d = CAM.rays()
    _, eye_l = origin_tets(lay, pts, CAM.eye[None, :])
    cd = d[tile_corners(64, 64, 8).reshape(-1)]
    zero = np.zeros(lay.n_points, np.uint32)

    def prefixes(masks):
        return culls.tile_prefixes(lay, pts, CAM.eye, eye_l[0], cd, 64, 8, masks)[0]

    free = prefixes(zero)
    longest = int(free[:, 2].max())
    assert longest >= 3
    path = []  # path[s - 1][j]: (tet, entry face) of tile j after s shared steps
    for cap in range(1, longest + 1):
        monkeypatch.setattr(culls, "TILE_PREFIX_MAX", cap)
        path.append(prefixes(zero))
    monkeypatch.undo()
    # flag the vertices beyond the median distance at which the free prefixes' last entry
    # faces begin: about half of those faces get all three vertices flagged
    dist = np.linalg.norm(pts - CAM.eye, axis=1)
    ends = free[free[:, 2] > 0]
    fv = lay.rec[:, :4][ends[:, 0]][np.arange(len(ends))[:, None], K._FVA[ends[:, 1]]]
    far = dist > np.median(dist[fv].min(axis=1))
    cut = prefixes(np.where(far, np.uint32(2**26 - 1), np.uint32(0)))
    want = np.zeros(len(free), np.int64)
    for j in range(len(free)):
        for s in range(1, int(free[j, 2]) + 1):
            u, k = path[s - 1][j, 0], path[s - 1][j, 1]
            if far[lay.rec[u, K._FVA[k]]].all():
                break
            want[j] = s
    assert (want < free[:, 2]).sum() > 5 and (want > 0).sum() > 5  # both cases occur
    np.testing.assert_array_equal(cut[:, 2], want)
    stopped = want > 0
    for c in (0, 1):
        np.testing.assert_array_equal(
            cut[stopped, c], [path[w - 1][j, c] for j, w in zip(np.flatnonzero(stopped),
                                                                 want[stopped])])


def test_unconfirmed_prefix_start_falls_back_to_the_eye(scene):
    """A ray whose own signs do not confirm its tile's prefix start walks from the eye instead:
    corrupt every tile's start to the eye's tet entered through face j, 7 tets after the eye.
    Rays that do enter the eye's tet through j (behind the eye) confirm it and walk on from its
    exit (the same walk, 7 tets more); every other ray must fall back: same faces and depths."""
    from deformtet.accel import tetwalk as tr
    from deformtet.accel.tiles import tile_corners

    frame = walk_frame(scene)
    _, d = CAM.rays()
    n = len(d)
    eye_l = start_tets(frame, CAM.eye)
    start = np.full(n, eye_l[0], np.int64)
    tmax = np.full(n, np.inf)
    eye = np.ascontiguousarray(CAM.eye[None, :])
    full = tr._trace_prepared(frame, eye, d, start, tmax, tr.DEFAULT_STEP_CAP, tr.Culls())
    nt = len(tile_corners(64, 64, 8))
    walked = full["steps"] > 0
    confirmed = np.zeros(n, int)
    for j in range(4):
        bad = np.tile(np.array([[eye_l[0], j, 7]], np.int64), (nt, 1))
        prefix = (bad, np.array([64, 8, 8], np.int64), np.empty(0, np.int64))
        got = tr._trace_prepared(frame, eye, d, start, tmax, tr.DEFAULT_STEP_CAP,
                                 tr.Culls(prefix=prefix))
        np.testing.assert_array_equal(got["face"], full["face"])
        np.testing.assert_array_equal(got["t"], full["t"])
        extra = got["steps"] - full["steps"]
        assert set(np.unique(extra[walked])) <= {0, 7}
        confirmed += extra == 7
    # each ray's line enters the eye's tet through exactly one face: one j confirms, three fall
    # back
    assert (confirmed[walked] == 1).all()


def test_render_without_coverage_takes_the_early_exit_only_from_inside_the_kdop():
    """render(coverage=False): for an eye outside the constrained faces' k-DOP the k-DOP cull
    replaces the early exit, so every camera ray's tets are those of a trace with no masks;
    for an eye inside it (the gap between two boxes) the rays take the masks.  The two kinds
    of trace differ there (else this test could not tell), and the faces agree."""
    from deformtet.accel import culls
    from deformtet.accel import tetwalk as tr

    mesh = two_boxes_mesh()
    frame = walk_frame(mesh)
    for eye, target, inside in (((0.6, 7.3, 7.45), (4.0, 4.0, 4.0), False),
                                ((4.1, 3.9, 4.3), (7.9, 0.2, 4.0), True)):
        cam = Camera(list(eye), list(target), fov_deg=70, width=48, height=40)
        r = render(mesh, cam, shadows=False, options=WalkOptions(coverage=False))
        _, d = cam.rays()
        e = np.array(eye)[None, :]
        start = start_tets(frame, e)
        args = (frame, e, np.ascontiguousarray(d), start, np.full(len(d), np.inf),
                tr.DEFAULT_STEP_CAP)
        bare = tr._trace_prepared(*args, tr.Culls(masks=culls.NO_MASKS))
        masked = tr._trace_prepared(*args,
                                    tr.Culls(masks=culls.cull_masks(frame.layout, frame.pts)))
        assert (masked["steps"] < bare["steps"]).sum() > 20
        want = masked if inside else bare
        np.testing.assert_array_equal(r.steps.ravel(), want["steps"])
        np.testing.assert_array_equal(r.face.ravel(), bare["face"])

"""Numerical stability at the extremes: degenerate and grazing rays, slivers, scales, origins on
the mesh, inversion, and the float32 fallback -- all against the brute-force oracle on the same
triangles (``deformtet.accel.bruteforce.brute_force_intersect``)."""
import numpy as np
import pytest

from deformtet import Camera, render
from deformtet.accel.bruteforce import brute_force_intersect
from deformtet.accel.tetwalk import F32_MAX_ROUNDING_REL, WalkOptions, check_float32, intersect
from deformtet.pipeline.study import extremes as E

RAW = WalkOptions(fallback=False)  # the float32 walk without its float64 fallback


def _wrong(mesh, o, d, t, face, precision):
    return E.compare_with_oracle(mesh.points, mesh.surface_faces, o, d, t, face,
                                 precision=precision)


def _summary(res, cmp):
    return (f"lost {res.lost}, step-cap hits {res.step_cap_hits}, wrong {cmp.n_wrong} "
            f"(hit/miss {cmp.n_hitmiss}, face {cmp.n_face}, depth {cmp.n_depth}), "
            f"ties {cmp.n_ties}")


@pytest.fixture(scope="module")
def kuhn():
    return E.kuhn_scene()


@pytest.fixture(scope="module")
def sphere():
    pytest.importorskip("tetgen", reason="the tetgen extra builds the sphere scene")
    return E.sphere_scene(1)


# ----------------------------------------------------------------------------- the oracle rules
def test_comparison_catches_wrong_faces_depths_and_misses(kuhn):
    """The classification must be able to fail: corrupted answers are counted as wrong."""
    rng = np.random.default_rng(3)
    o = rng.uniform(0.3, 5.7, (3000, 3))
    d = E._unit(rng.normal(size=(3000, 3)))
    t, f = brute_force_intersect(kuhn.points, kuhn.surface_faces, o, d)
    assert _wrong(kuhn, o, d, t, f, "float64").n_wrong == 0
    hit = np.flatnonzero(f >= 0)
    assert len(hit) > 1000
    # a depth off by 1e-7 relative (far above 1e-9) on 50 rays
    t2 = t.copy()
    t2[hit[:50]] *= 1 + 1e-7
    c = _wrong(kuhn, o, d, t2, f, "float64")
    assert c.n_depth == 50 and c.n_wrong == 50
    # another face (far away: the one with the next index but not adjacent) on 50 rays
    f3 = f.copy()
    tri = kuhn.points[kuhn.surface_faces]
    cen = tri.mean(axis=1)
    far = np.argmax(np.linalg.norm(cen[f[hit[50:100]], None] - cen[None], axis=2), axis=1)
    f3[hit[50:100]] = far
    c = _wrong(kuhn, o, d, t, f3, "float64")
    assert c.n_face == 50
    # hits reported as misses on 50 rays (clear hits: not near a triangle edge)
    f4, t4 = f.copy(), t.copy()
    f4[hit[100:150]] = -1
    t4[hit[100:150]] = np.inf
    assert _wrong(kuhn, o, d, t4, f4, "float64").n_hitmiss == 50
    # misses reported as hits
    miss = np.flatnonzero(f < 0)[:20]
    f5, t5 = f.copy(), t.copy()
    f5[miss] = 0
    t5[miss] = 1.0
    assert _wrong(kuhn, o, d, t5, f5, "float64").n_hitmiss == 20


def test_point_triangle_distance():
    a, b, c = np.array([[0.0, 0, 0]]), np.array([[2.0, 0, 0]]), np.array([[0.0, 2, 0]])
    p = np.array([[0.5, 0.5, 3.0], [3.0, 0.0, 0.0], [-1.0, -1.0, 0.0], [1.5, 1.5, 0.0],
                  [1.0, -2.0, 0.0]])
    k = len(p)
    dist = E.point_triangle_distance(p, *(np.repeat(x, k, axis=0) for x in (a, b, c)))
    np.testing.assert_allclose(dist, [3.0, 1.0, np.sqrt(2), np.sqrt(0.5), 2.0])


# ----------------------------------------------------------------------------- a: lattice rays
def test_rays_exactly_through_vertices_edges_faces(kuhn, record_property):
    rng = np.random.default_rng(1)
    o, d, fam = E.lattice_rays(rng, 1500)
    assert {"vertex", "edge", "face"} <= set(fam)
    for precision in E.PRECISIONS:
        r = intersect(kuhn, o, d, precision=precision)
        c = _wrong(kuhn, o, d, r.t, r.face, precision)
        record_property(f"{precision}", _summary(r, c))
        assert r.lost == 0 and r.step_cap_hits == 0, _summary(r, c)
        assert c.n_wrong == 0, _summary(r, c)
        assert c.n_ties > 50  # exact ties were exercised
        assert r.start_searches > 0  # origins on edges / faces of tets
        if precision == "float64":
            assert c.max_depth_err < 1e-13


# ----------------------------------------------------------------------------- b: grazing rays
@pytest.mark.parametrize("angle", [0.0, 1e-3, 1e-6, 1e-9, 1e-12])
def test_grazing_a_constrained_face(kuhn, angle, record_property):
    rng = np.random.default_rng(int(angle * 1e12) % 1000 + 7)
    o, d = E.grazing_rays(rng, 600, angle)
    r = intersect(kuhn, o, d)
    c = _wrong(kuhn, o, d, r.t, r.face, "float64")
    record_property("float64", _summary(r, c))
    assert r.lost == 0 and r.step_cap_hits == 0 and c.n_wrong == 0, _summary(r, c)
    if angle > 0:
        # these rays are aimed inside the face: all hit
        assert (r.face >= 0).all()
        # the depth error (relative to the diagonal) is of the order of roundoff / angle
        assert c.max_depth_err <= max(1e-14, 4 * 2.0**-53 / angle)
    raw = intersect(kuhn, o, d, precision="float32", options=RAW)
    craw = _wrong(kuhn, o, d, raw.t, raw.face, "float32")
    record_property("float32 raw", _summary(raw, craw))
    fb = intersect(kuhn, o, d, precision="float32")
    cfb = _wrong(kuhn, o, d, fb.t, fb.face, "float32")
    record_property("float32 fallback", _summary(fb, cfb))
    assert fb.lost == 0 and fb.step_cap_hits == 0 and cfb.n_wrong == 0, _summary(fb, cfb)


# ----------------------------------------------------------------------------- c: slivers
@pytest.fixture(scope="module")
def slivers(sphere):
    return E.sliver_cases(sphere, np.random.default_rng(5), 1500)


def test_sliver_frames_are_valid_and_near_inversion(slivers):
    from deformtet import validate

    ratios = [c.info["min_volume_ratio"] for c in slivers[:2]]
    assert 1e-6 <= ratios[0] < 1.01e-6 and 1e-9 <= ratios[1] < 1.01e-9
    for c in slivers:
        assert validate(c.mesh).ok


@pytest.mark.parametrize("which", [0, 1, 2])
def test_rays_through_slivers(slivers, which, record_property):
    if which >= len(slivers):
        pytest.skip("no frame inverted by float32 rounding was found on this mesh")
    case = slivers[which]
    m, o, d = case.mesh, case.origins, case.directions
    r = intersect(m, o, d)
    c = _wrong(m, o, d, r.t, r.face, "float64")
    record_property("float64", _summary(r, c))
    assert r.lost == 0 and r.step_cap_hits == 0 and c.n_wrong == 0, _summary(r, c)
    raw = intersect(m, o, d, precision="float32", options=RAW)
    record_property("float32 raw", _summary(raw, _wrong(m, o, d, raw.t, raw.face, "float32")))
    fb = intersect(m, o, d, precision="float32")
    cfb = _wrong(m, o, d, fb.t, fb.face, "float32")
    record_property("float32 fallback", _summary(fb, cfb) + f", used {fb.precision_used}")
    assert fb.lost == 0 and fb.step_cap_hits == 0 and cfb.n_wrong == 0, _summary(fb, cfb)
    if case.name == "c sliver inverted by float32 rounding":
        chk = check_float32(m)
        assert not chk.ok and chk.n_nonpositive > 0 and "rounded to float32" in chk.reason
        assert fb.precision_used == "float64" and "inverted" in fb.precision_reason


# ----------------------------------------------------------------------------- d: scale, offset
@pytest.mark.parametrize("scale,offset", [(1e-6, 0.0), (1e6, 0.0), (1.0, 1e6)])
def test_render_at_extreme_scales_and_offsets(sphere, scale, offset, record_property):
    m = E.transformed(sphere, scale, offset)
    cam = Camera(np.array([0.3, 0.4, 1.8]) * scale + offset, np.zeros(3) + offset, fov_deg=60,
                 width=48, height=48)
    light = np.array([1.0, 1.5, 1.2]) * scale + offset
    o, d = cam.rays()
    res = render(m, cam, light=light)
    c = _wrong(m, o, d, res.depth.ravel(), res.face.ravel(), "float64")
    record_property("float64", _summary(res, c))
    assert res.lost == 0 and res.step_cap_hits == 0 and c.n_wrong == 0, _summary(res, c)
    assert (res.face >= 0).mean() > 0.2
    raw = render(m, cam, light=light, precision="float32", options=RAW)
    craw = _wrong(m, o, d, raw.depth.ravel(), raw.face.ravel(), "float32")
    record_property("float32 raw", _summary(raw, craw))
    fb = render(m, cam, light=light, precision="float32")
    cfb = _wrong(m, o, d, fb.depth.ravel(), fb.face.ravel(), "float32")
    record_property("float32 fallback", _summary(fb, cfb) + f", {fb.counters}")
    assert fb.lost == 0 and fb.step_cap_hits == 0 and cfb.n_wrong == 0, _summary(fb, cfb)
    if offset:
        # float32 numbers are 0.06 apart at 1e6: the raw float32 walk is wrong, the check
        # catches it, and the frame is traced in float64
        assert craw.n_wrong > 0.1 * len(o)
        assert fb.counters["precision_used"] == "float64"
        assert "round to float32" in fb.counters["precision_reason"]
        np.testing.assert_array_equal(fb.face, res.face)
        np.testing.assert_array_equal(fb.image, res.image)
    else:
        assert fb.counters["precision_used"] == "float32"


def test_float64_retry_of_lost_float32_rays(sphere, record_property):
    """A small scene at 1e6: float32 rounding wrecks it; the per-ray retry repairs the lost and
    capped rays but not the wrong ones, the frame check repairs everything."""
    m = E.transformed(sphere, 0.1, 1e6)
    rng = np.random.default_rng(4)
    o = rng.uniform(-0.19, 0.19, (3000, 3)) + 1e6
    d = E._unit(rng.normal(size=(3000, 3)))
    raw = intersect(m, o, d, precision="float32", options=RAW)
    rays = intersect(m, o, d, precision="float32", options=WalkOptions(fallback="rays"))
    full = intersect(m, o, d, precision="float32")
    craw = _wrong(m, o, d, raw.t, raw.face, "float32")
    crays = _wrong(m, o, d, rays.t, rays.face, "float32")
    cfull = _wrong(m, o, d, full.t, full.face, "float32")
    record_property("raw", _summary(raw, craw))
    record_property("rays", _summary(rays, crays) + f", retried {rays.retried}")
    record_property("full", _summary(full, cfull))
    assert raw.lost + raw.step_cap_hits > 0
    assert rays.retried == raw.lost + raw.step_cap_hits
    assert rays.lost == 0 and rays.step_cap_hits == 0
    assert rays.precision_used == "float32"
    assert crays.n_wrong > 0  # the retry alone is not enough ...
    assert full.precision_used == "float64" and full.retried == 0
    assert full.lost == 0 and cfull.n_wrong == 0  # ... the frame check is


def test_float32_check_rules(sphere):
    ok = check_float32(sphere)
    assert ok.ok and ok.reason == "" and ok.n_nonpositive == 0
    assert ok.rounding_rel <= F32_MAX_ROUNDING_REL
    # 16 diagonals from the origin is allowed, much farther is not
    diag = float(np.linalg.norm(np.ptp(sphere.points, axis=0)))
    near = check_float32(E.transformed(sphere, 1.0, 10 * diag))
    assert near.ok, near.reason
    far = check_float32(E.transformed(sphere, 1.0, 100 * diag))
    assert not far.ok and "16 diagonals" in far.reason
    with pytest.raises(ValueError, match="fallback"):
        WalkOptions(fallback="sometimes")


# ----------------------------------------------------------------------------- e: origins on mesh
def test_origins_on_vertices_edges_faces(kuhn, record_property):
    rng = np.random.default_rng(2)
    o, d, names = E.origin_rays(rng, 200)
    assert "constrained face" in names and "tet edge" in names
    for precision in E.PRECISIONS:
        r = intersect(kuhn, o, d, precision=precision)
        c = _wrong(kuhn, o, d, r.t, r.face, precision)
        record_property(precision, _summary(r, c))
        assert r.lost == 0 and r.step_cap_hits == 0 and c.n_wrong == 0, _summary(r, c)
        # rays from the surface leaving it through the face they start on are continued
        assert r.origin_on_surface > 0
        assert not ((r.t == 0) & (r.face >= 0)).any()


def test_camera_on_a_constrained_face(kuhn):
    """The eye on the box's face x = 2, looking into the box and away from it: whichever side
    the eye's tet is on, the image is the oracle's (hits need t > 0)."""
    passed = 0
    for target in ((3.5, 2.9, 3.1), (0.5, 2.9, 3.1)):
        cam = Camera((2.0, 2.75, 3.25), target, fov_deg=90, width=40, height=40, up=(0, 0, 1))
        o, d = cam.rays()
        for precision in E.PRECISIONS:
            res = render(kuhn, cam, light=(0.5, 5.0, 5.0), precision=precision)
            c = _wrong(kuhn, o, d, res.depth.ravel(), res.face.ravel(), precision)
            assert res.lost == 0 and c.n_wrong == 0, _summary(res, c)
            assert (res.depth > 0).all()
            passed += res.counters["origin_on_surface"]
        if target[0] > 2:
            assert (res.face >= 0).all()  # inside the closed box
    assert passed > 0


# ----------------------------------------------------------------------------- f: inversion
def test_inversion_is_a_clear_error_not_a_wrong_image(sphere):
    import fields

    from deformtet import InvertedMeshError, advance_frame

    def twist(s):
        return fields.Twist(axis=(0, 0, 1), center=(0, 0, 0), radius=1.8, strength=s)

    cam = Camera((0.3, 0.4, 1.8), (0, 0, 0), fov_deg=60, width=32, height=32)
    o, d = cam.rays()
    outcomes = []
    for s in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0):
        fld = twist(s)
        try:
            step = advance_frame(sphere, lambda p, a, b, n, f=fld: fields.advect(f, p, a, b),
                                 0.0, 1.0, policy="stop", field=fld)
        except InvertedMeshError as exc:
            msg = str(exc)
            assert "tets inverted" in msg and "Fix:" in msg and "field strength" in msg, msg
            assert exc.report.n_inverted > 0
            outcomes.append("error")
            continue
        for precision in E.PRECISIONS:
            res = render(step.mesh, cam, precision=precision)
            c = _wrong(step.mesh, o, d, res.depth.ravel(), res.face.ravel(), precision)
            assert res.lost == 0 and c.n_wrong == 0, (s, precision, _summary(res, c))
        outcomes.append("ok")
    # monotone: valid frames up to the first inversion, errors from it on
    assert outcomes[0] == "ok" and outcomes[-1] == "error"
    first = outcomes.index("error")
    assert all(x == "error" for x in outcomes[first:]), outcomes


# ----------------------------------------------------------------------------- the report
def test_study_tiny_level(tmp_path):
    pytest.importorskip("tetgen", reason="the tetgen extra builds the sphere scene")
    res = E.run("tiny", tmp_path, progress=False)
    rows = res.tables["cases"]
    cases = {r["case"][0] for r in rows}
    assert cases == set("abcdef")
    assert {r["precision"] for r in rows} == {"float64", "float32"}
    for r in rows:
        if r["rays"] == 0:
            assert r["outcome"].startswith("clear error:") and "Fix:" in r["outcome"]
            continue
        if r["precision"] == "float64":
            assert r["lost"] == 0 and r["step_cap_hits"] == 0 and r["wrong_hits"] == 0, r
        assert r["wrong_after_fallback"] == 0, r
        assert r["outcome"].startswith("correct"), r
    assert any(r["outcome"].startswith("correct: frame traced in float64") for r in rows)
    assert res.notes and all(isinstance(n, str) for n in res.notes)

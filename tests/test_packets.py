"""The packet walk (``accel/_kernels/packets.py``) against the scalar walk on the same rays:
every output bit for bit, in float64 and in float32, on scenes that exercise its every path
(ties, start searches, tile prefixes, step caps, t_max, ignored triangles, start faces), and
through render()."""
import itertools

import numpy as np
import pytest

from deformtet import TetMesh, WalkOptions, render
from deformtet.accel import culls
from deformtet.accel import tetwalk as trace
from deformtet.accel.walkframe import WalkFrame
from deformtet.renderer.camera import Camera
from deformtet.pipeline.study.extremes import kuhn_lattice

from _meshes import two_boxes_mesh
from _walk import TO_THE_END, start_tets, walk_frame


def _kuhn_box(n=6, lo=2, hi=4):
    pts, tets = kuhn_lattice(n)
    cen = pts[tets].mean(axis=1)
    return TetMesh.from_tets(pts, tets, ((cen > lo) & (cen < hi)).all(axis=1).astype(int))


def _integer_dirs(comps=(0, 1, -1, 2, -2, 4, -4, 3)):
    d = np.array([v for v in itertools.product(comps, repeat=3) if any(v)], float)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _culls(cull, frame):
    """cull False: every ray walked to its end; None: the early-exit masks and the k-DOP
    (both, explicitly: by default an eye outside the k-DOP takes no masks)."""
    if cull is False:
        return TO_THE_END
    return trace.Culls(masks=culls.cull_masks(frame.layout, frame.pts))


def _trace_both(frame, eye, d, *, t_max=None, ignore_tri=None, start_face=None,
                step_cap=trace.DEFAULT_STEP_CAP, prefix=None, coverage=None, start=None,
                cull=False, precision="float64"):
    """The same rays traced by the packet walk and by the scalar walk: (packets, scalar).
    frame: the float64 frame (float32: its points traced rounded to float32).  cull: see
    ``_culls``."""
    n = len(d)
    if start is None:
        start = start_tets(frame, eye)
    t_max = np.full(n, np.inf) if t_max is None else t_max
    if precision == "float32":
        frame = WalkFrame(frame.layout, frame.pts64, frame.pts64.astype(np.float32), "float32",
                          "", 0.0)
    c = _culls(cull, frame)
    c = trace.Culls(masks=c.masks, kdop=c.kdop, prefix=prefix, coverage=coverage)
    runs = [trace._trace_prepared(frame, eye[None, :].copy(), d, start[:1], t_max, step_cap, c,
                                  start_face=start_face, ignore_tri=ignore_tri, packets=p)
            for p in (True, False)]
    assert runs[0]["packet_ties"] >= 0, "the packet walk did not run"
    assert runs[1]["packet_ties"] == -1
    return runs


def _assert_same(a, b, walked=None):
    """Every output of every ray; tet, local face, barycentrics and vertex ids where they are
    written (walked rays: the coverage cull leaves them unwritten for the others)."""
    w = np.ones(len(a["t"]), bool) if walked is None else walked
    for key in ("t", "face", "steps", "status"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    for key in ("tet", "lface", "bary", "vid"):
        np.testing.assert_array_equal(a[key][w], b[key][w], err_msg=key)
    assert a["searched"] == b["searched"] and a["culled"] == b["culled"]


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("cull", [False, None], ids=["to_the_end", "masks_and_kdop"])
@pytest.mark.parametrize("eye", [(3.0, 3.0, 3.0), (3.5, 3.0, 2.5), (1.0, 1.0, 5.0),
                                 (0.5, 5.5, 3.0), (3.25, 2.75, 4.5)])
def test_packet_walk_is_the_scalar_walk_on_lattice_ties(eye, cull, precision):
    """Eyes on the lattice (a vertex inside the box, an edge midpoint, a vertex outside, a cube
    centre, a generic point) and integer directions: rays through vertices and along edges and
    faces, so that edge signs tie and the packet walk must take the scalar step; an eye on a
    vertex or edge has no exit from its tet, so those rays take the start search."""
    mesh = _kuhn_box()
    frame = walk_frame(mesh)
    pts = frame.pts64
    eye = np.array(eye)
    d = _integer_dirs()
    assert len(d) * trace.EYE_FRAME_RAYS_PER_POINT >= len(pts)  # the eye's frame: packets
    a, b = _trace_both(frame, eye, d, cull=cull, precision=precision)
    _assert_same(a, b)
    assert (a["status"] == 3).sum() == 0 and (a["status"] == 2).sum() == 0  # lost, capped
    assert (a["face"] >= 0).sum() > 10
    if eye[0] == round(eye[0]) and eye[1] == round(eye[1]) and cull is False:
        assert a["packet_ties"] > 0  # axis rays through vertices
    if tuple(eye) == (3.0, 3.0, 3.0):
        assert a["searched"] > 0  # the start search ran (for the scalar walk's rays)


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("cull", [False, None], ids=["to_the_end", "masks_and_kdop"])
def test_packet_walk_ties_in_a_lattice_frame(cull, precision):
    """Many ties on the packet path: an eye inside a tet, (4.25, 3.75, 7.5), and unnormalised
    directions (a, b, -4) with integer a, b, so that the ray frame's shears are dyadic and every
    projected vertex is exact.  A ray then passes exactly through the lattice vertices at
    (4.25 + a t, 3.75 + b t, 7.5 - 4 t) with integer coordinates (at z = 7 for a = 6 and b = 2
    mod 8, for instance), where the vertex projects to (0, 0) and its edge products tie."""
    mesh = _kuhn_box(n=8, lo=2, hi=6)
    frame = walk_frame(mesh)
    eye = np.array([4.25, 3.75, 7.5])
    ab = np.stack(np.meshgrid(np.arange(-16, 17), np.arange(-16, 17), indexing="ij"), -1)
    d = np.column_stack([ab.reshape(-1, 2), np.full(ab.shape[0] * ab.shape[1], -4.0)])
    for cap in (2, 3, 5):  # lanes reaching the cap in a tied step
        a, b = _trace_both(frame, eye, d, cull=cull, step_cap=cap, precision=precision)
        _assert_same(a, b)
        assert a["packet_ties"] > 0 and (a["status"] == 2).sum() > 100
    a, b = _trace_both(frame, eye, d, cull=cull, precision=precision)
    _assert_same(a, b)
    if cull is None:  # the early exit and the k-DOP ended rays that walk on without them
        full = _trace_both(frame, eye, d, precision=precision)[0]
        assert a["culled"] > 0 and a["steps"].sum() < full["steps"].sum()
        assert (a["steps"][a["face"] < 0] > 0).any()
    assert a["searched"] == 0  # every ray on the packet path
    assert a["packet_ties"] > 10 and (a["face"] >= 0).sum() > 50
    assert (a["status"] == 3).sum() == 0 and (a["status"] == 2).sum() == 0


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_packet_walk_early_exits_and_ties_in_one_step(precision):
    """Two constrained boxes, [1, 3]^3 and [5, 7]^3: rays through the gap between them walk
    inside the k-DOP and leave the surfaces' box, so they end by the early exit, while rays
    through lattice vertices tie; with dyadic directions as above, packet steps hold both (the
    scalar step must then take the early exit too)."""
    mesh = two_boxes_mesh()
    frame = walk_frame(mesh)
    eye = np.array([3.75, 4.25, 7.5])
    ab = np.stack(np.meshgrid(np.arange(-12, 13), np.arange(-12, 13), indexing="ij"), -1)
    ab = ab.reshape(-1, 2) / 2.0
    d = np.column_stack([ab, np.full(len(ab), -4.0)])
    a, b = _trace_both(frame, eye, d, cull=None, precision=precision)
    _assert_same(a, b)
    full = _trace_both(frame, eye, d, precision=precision)[0]
    np.testing.assert_array_equal(a["face"], full["face"])
    early = (a["face"] < 0) & (a["steps"] > 0) & (a["steps"] < full["steps"])
    assert early.sum() > 20 and a["packet_ties"] > 0


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("cull", [False, None], ids=["to_the_end", "masks_and_kdop"])
def test_packet_walk_with_per_ray_origins(cull, monkeypatch, precision):
    """Rays with their own origins and start tets (the world-frame variants of the step):
    origins on the half-integer lattice (vertices, edge and face midpoints, cube centres, so
    that some starts need the start search) and integer directions (ties), traced directly
    and through intersect()."""
    mesh = _kuhn_box()
    frame = walk_frame(mesh)
    rng = np.random.default_rng(3)
    g = np.arange(1, 12) / 2.0
    o = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    o = o[~(((o >= 2) & (o <= 4)).all(axis=1) & ((o == 2) | (o == 4)).any(axis=1))]
    d = _integer_dirs()
    pick = rng.integers(0, len(o), 6000)
    o, d = o[pick], d[rng.integers(0, len(d), 6000)]
    start = start_tets(frame, o)
    frame_p = walk_frame(mesh, precision)
    runs = [trace._trace_prepared(frame_p, o, d, start, np.full(len(d), np.inf),
                                  trace.DEFAULT_STEP_CAP,
                                  trace.Culls() if cull is None else TO_THE_END, packets=p)
            for p in (True, False)]
    assert runs[0]["packet_ties"] > 0 and runs[1]["packet_ties"] == -1
    _assert_same(*runs)
    assert runs[0]["searched"] > 0 and (runs[0]["status"] == 3).sum() == 0
    calls = []
    packets = trace._pk._trace_packets
    monkeypatch.setattr(trace._pk, "_trace_packets",
                        lambda *a: calls.append(len(a[5])) or packets(*a))
    got = trace.intersect(mesh, o, d, precision=precision)
    assert calls and calls[0] == len(d)  # intersect took the packet walk
    monkeypatch.setattr(trace, "PACKET_MIN_RAYS", 1 << 62)
    ref = trace.intersect(mesh, o, d, precision=precision)
    assert ref.precision_used == precision
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a, b)
    assert got.lost == ref.lost == 0 and got.start_searches == ref.start_searches


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_packet_walk_caps_tmax_ignored_triangles_and_start_faces(precision):
    """The rest of _trace_chunk's contract on the packet path: step caps at every depth, a
    finite t_max, an ignored triangle (the packet walk hands that ray to the scalar walk) and
    rays entering the start tet through a given face (unconfirmed entries: the scalar walk)."""
    mesh = _kuhn_box(n=8, lo=2, hi=6)
    frame = walk_frame(mesh)
    eye = np.array([0.7, 1.3, 7.4])
    rng = np.random.default_rng(5)
    d = rng.normal(size=(3000, 3)) * [0.3, 0.3, 1.0] + [0.45, 0.4, -1.0]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    full, _ = _trace_both(frame, eye, d, precision=precision)
    hit = full["face"] >= 0
    assert 0.2 < hit.mean() < 0.95
    for cap, cull in itertools.product((1, 2, 5, 9), (False, None)):
        a, b = _trace_both(frame, eye, d, step_cap=cap, cull=cull, precision=precision)
        _assert_same(a, b)
        assert (a["status"] == 2).sum() > 100  # capped rays
    t_max = np.where(rng.random(len(d)) < 0.5, full["t"] * rng.uniform(0.5, 1.5, len(d)), np.inf)
    a, b = _trace_both(frame, eye, d, t_max=t_max, precision=precision)
    _assert_same(a, b)
    assert ((a["face"] < 0) & hit).sum() > 100  # hits beyond t_max became misses
    ign = np.where(hit & (rng.random(len(d)) < 0.5), full["face"], -1)
    a, b = _trace_both(frame, eye, d, ignore_tri=ign, precision=precision)
    _assert_same(a, b)
    passed = ign >= 0
    assert (a["face"][passed] != full["face"][passed]).all()  # they went through
    start = start_tets(frame, eye)
    sf = rng.integers(-1, 4, len(d)).astype(np.int8)
    for cull in (False, None):
        a, b = _trace_both(frame, eye, d, start_face=sf, start=start, cull=cull,
                           precision=precision)
        _assert_same(a, b)


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("coverage", [True, False])
@pytest.mark.parametrize("step_cap", [None, 3, 40])
def test_render_with_packets_is_render_without(step_cap, coverage, monkeypatch, precision):
    """render()'s camera rays (with and without the coverage cull, tile prefixes) and shadow
    rays (their own origins, start faces and ignored triangles) by the packet walk and by the
    scalar walk: the same image, depth, faces, steps, shadows and counters.  A step cap below
    the tile prefixes' length exercises the lanes' cap offsets."""
    mesh = _kuhn_box(n=8, lo=2, hi=6)
    cam = Camera([1.2, 2.1, 7.6], [4.0, 4.0, 4.0], fov_deg=55, width=96, height=80)
    kw = {"options": WalkOptions(coverage=coverage), "precision": precision}
    if step_cap is not None:
        kw["step_cap"] = step_cap
    calls = []
    packets = trace._pk._trace_packets
    monkeypatch.setattr(trace._pk, "_trace_packets",
                        lambda *a: calls.append(len(a[5])) or packets(*a))
    got = render(mesh, cam, **kw)
    assert calls and calls[0] == 96 * 80  # the camera rays took the packet walk
    # and so did the shadow rays (none when a cap of 3 stops every float32 camera ray: its
    # walk has no tile prefixes; those rays' float64 retry is the other call)
    assert got.counters["shadow_rays"] > 0 or (step_cap == 3 and precision == "float32")
    assert got.counters["shadow_rays"] in calls[1:] or got.counters["shadow_rays"] == 0
    n_calls = len(calls)
    monkeypatch.setattr(trace, "PACKET_MIN_RAYS", 1 << 62)  # the scalar walk only
    ref = render(mesh, cam, **kw)
    assert len(calls) == n_calls
    monkeypatch.undo()  # and the switch: WalkOptions(packets=False) takes the scalar walk
    monkeypatch.setattr(trace._pk, "_trace_packets",
                        lambda *a: calls.append(len(a[5])) or packets(*a))
    scalar = render(mesh, cam, **{**kw, "options": WalkOptions(coverage=coverage,
                                                               packets=False)})
    assert len(calls) == n_calls
    for key in ("image", "depth", "face", "steps", "shadowed"):
        np.testing.assert_array_equal(getattr(got, key), getattr(ref, key), err_msg=key)
        np.testing.assert_array_equal(getattr(scalar, key), getattr(ref, key), err_msg=key)
    assert got.counters == ref.counters == scalar.counters
    assert got.counters["precision_used"] == precision
    # (tile prefixes are float64's)
    assert got.lost == 0 and (got.counters["tile_prefix_steps"] > 0) == (precision == "float64")
    if step_cap == 3:  # below the prefixes' length: most rays stop at the cap
        assert got.counters["primary_step_cap_hits"] > 1000
    else:  # (a cap of 40 may stop a float32 ray that misses: no prefixes, no early exit)
        assert (got.face >= 0).mean() > 0.3
        assert got.step_cap_hits == 0 or (step_cap == 40 and precision == "float32")


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_packet_walk_on_rounded_coordinates(precision):
    """Off the lattice: vertices jittered (so every projection rounds, and the float32 path's
    rounding of the origin and shears, and its unfused arithmetic, matter), random directions
    from one eye and from per-ray origins, with and without the masks and the k-DOP: the
    packet walk is the scalar walk bit for bit."""
    pts, tets = kuhn_lattice(8)
    rng = np.random.default_rng(11)
    inner = ((pts > 0) & (pts < 8)).all(axis=1)
    pts = pts + inner[:, None] * rng.uniform(-0.02, 0.02, pts.shape)
    cen = pts[tets].mean(axis=1)
    mesh = TetMesh.from_tets(pts, tets, ((cen > 2) & (cen < 6)).all(axis=1).astype(int))
    frame = walk_frame(mesh)
    eye = np.array([0.7131, 1.3377, 7.4219])
    d = rng.normal(size=(4000, 3)) * [0.3, 0.3, 1.0] + [0.45, 0.4, -1.0]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for cull in (False, None):
        a, b = _trace_both(frame, eye, d, cull=cull, precision=precision)
        _assert_same(a, b)
        assert (a["face"] >= 0).mean() > 0.3 and a["searched"] == 0
    o = np.ascontiguousarray(rng.uniform(0.3, 7.7, d.shape))
    start = start_tets(frame, o)
    frame_p = walk_frame(mesh, precision)
    for cull in (False, None):
        runs = [trace._trace_prepared(frame_p, o, d, start, np.full(len(d), np.inf),
                                      trace.DEFAULT_STEP_CAP,
                                      trace.Culls() if cull is None else TO_THE_END, packets=p)
                for p in (True, False)]
        assert runs[0]["packet_ties"] >= 0 and runs[1]["packet_ties"] == -1
        _assert_same(*runs)
        assert (runs[0]["face"] >= 0).mean() > 0.3

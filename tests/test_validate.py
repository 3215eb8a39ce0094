"""validate(), the inversion policy and the continuous zero-volume check."""
import math
from fractions import Fraction

import numpy as np
import pytest

from deformtet import TetMesh
from deformtet.exact.validate import Validator, first_zero_volume_time, validate
from deformtet.pipeline.policy import (FrameStep, InvalidFrameError, InversionPolicy,
                                       InvertedMeshError, advance_frame)

from _meshes import kuhn_grid, tetgen_scene


# ------------------------------------------------------------------ independent references
def np_volumes(points, tets):
    p = points[tets]
    return np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]),
                     p[:, 3] - p[:, 0]) / 6.0


def frac_sign(p):
    """Exact sign of det[p1-p0, p2-p0, p3-p0] in Fractions."""
    q = [[Fraction(float(x)) for x in r] for r in p]
    u = [q[1][k] - q[0][k] for k in range(3)]
    v = [q[2][k] - q[0][k] for k in range(3)]
    w = [q[3][k] - q[0][k] for k in range(3)]
    d = (u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
         + u[2] * (v[0] * w[1] - v[1] * w[0]))
    return (d > 0) - (d < 0)


def np_scaled_jacobian(points, tets):
    """min over the 4 corners of det of the 3 unit edge vectors there, times sqrt 2."""
    p = points[tets]
    best = np.full(len(tets), np.inf)
    # corner k followed by its three edges' ends: even permutations of (0, 1, 2, 3), so the
    # determinant at every corner has the tet's sign
    for k, (i, j, l) in enumerate([(1, 2, 3), (2, 0, 3), (0, 1, 3), (2, 1, 0)]):
        e = [p[:, x] - p[:, k] for x in (i, j, l)]
        e = [x / np.linalg.norm(x, axis=1)[:, None] for x in e]
        best = np.minimum(best, np.einsum("ij,ij->i", np.cross(e[0], e[1]), e[2]))
    return np.sqrt(2.0) * best


CENTER = np.array([0.5, 0.5, 0.5])


def twist(points, angle):
    """Rotate about the vertical axis through CENTER by angle * (z - 0.5): an exact twist."""
    q = points - CENTER
    th = angle * q[:, 2]
    c, s = np.cos(th), np.sin(th)
    out = q.copy()
    out[:, 0] = c * q[:, 0] - s * q[:, 1]
    out[:, 1] = s * q[:, 0] + c * q[:, 1]
    return out + CENTER


def twist_advect(strength):
    """advect_fn for the twist of angular rate ``strength`` per unit z and time (exact flow)."""
    def advect(points, t0, t1, n_substeps):
        p = np.array(points)
        for _ in range(n_substeps):
            p = twist(p, strength * (t1 - t0) / n_substeps)
        return p
    return advect


def jittered_grid(n=4, amount=0.06, seed=0):
    mesh = kuhn_grid((n, n, n), inner_box=((0.3,) * 3, (0.7,) * 3))
    rng = np.random.default_rng(seed)
    p = mesh.points.copy()
    interior = np.all((p > 1e-9) & (p < 1 - 1e-9), axis=1)
    p[interior] += rng.uniform(-amount, amount, (interior.sum(), 3)) / n
    return TetMesh.from_tets(p, mesh.tets, mesh.labels)


@pytest.fixture(scope="module")
def grid():
    return jittered_grid()


# ------------------------------------------------------------------ validate
def test_valid_mesh_is_ok_and_metrics_match_an_independent_computation(grid):
    pts = twist(grid.points, 1.5)
    rep = validate(grid, pts)
    assert rep.ok and rep.n_inverted == 0 and rep.n_degenerate == 0
    assert rep.inverted.size == 0 and rep.degenerate.size == 0
    assert rep.n_tets == grid.n_tets
    ratio = np_volumes(pts, grid.tets) / np_volumes(grid.rest_points, grid.tets)
    assert rep.min_volume_ratio == pytest.approx(ratio.min(), rel=1e-9)
    sj = np_scaled_jacobian(pts, grid.tets)
    assert rep.min_scaled_jacobian == pytest.approx(sj.min(), rel=1e-9)
    assert 0 < rep.min_scaled_jacobian < 1
    # the rest frame: ratio exactly 1 and the regular-grid Kuhn tets are the known shape
    rest = validate(grid)
    assert rest.min_volume_ratio == pytest.approx(1.0, abs=1e-12)
    assert rest.min_scaled_jacobian == pytest.approx(np_scaled_jacobian(grid.points,
                                                                       grid.tets).min())


def test_one_artificially_inverted_tet_is_reported_exactly(grid):
    k = 37
    tets = np.array(grid.tets)
    tets[k, [2, 3]] = tets[k, [3, 2]]
    bad = TetMesh(grid.points, tets, grid.neighbors, grid.constrained, grid.labels,
                  grid.tri_of_face, grid.surface_faces, grid.surface_ids)
    rep = validate(bad)
    assert not rep.ok
    assert rep.inverted.tolist() == [k]
    assert rep.n_inverted == 1 and rep.n_degenerate == 0
    assert rep.min_volume_ratio <= 0 and rep.min_scaled_jacobian < 0
    corners = grid.points[tets[k]]
    assert np.allclose(rep.bad_bounds, [corners.min(0), corners.max(0)])
    assert np.allclose(rep.bad_centroid, corners.mean(0))
    assert "inverted" in rep.summary() and "box" in rep.where()


def test_moving_a_vertex_through_its_star_matches_exact_orientation(grid):
    # push one interior vertex far past its neighbours: the tets that flip are exactly those
    # an independent exact computation finds negative
    p = grid.points.copy()
    v = int(np.flatnonzero(np.all(np.abs(p - 0.5) < 0.2, axis=1))[0])
    p[v] += np.array([0.31, 0.07, -0.02])
    rep = validate(grid, p)
    exact = np.array([frac_sign(p[t]) for t in grid.tets])
    assert rep.inverted.tolist() == np.flatnonzero(exact < 0).tolist()
    assert rep.degenerate.tolist() == np.flatnonzero(exact == 0).tolist()
    assert rep.n_inverted >= 2
    assert not rep.ok


def test_flattened_tet_is_degenerate_not_inverted():
    a, b, c = np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    d_up = np.array([1.0, 1.0, 1.0])
    pts = np.stack([a, b, c, d_up])
    mesh = TetMesh.from_tets(pts, [[0, 1, 2, 3]], [0])
    flat = mesh.points.copy()
    t = mesh.tets[0]
    # put the 4th vertex exactly on the plane x + y + z = 1 of the other three (dyadic)
    flat[t[3]] = flat[t[0]] * 0.25 + flat[t[1]] * 0.25 + flat[t[2]] * 0.5
    assert frac_sign(flat[t]) == 0
    rep = validate(mesh, flat)
    assert not rep.ok
    assert rep.n_degenerate == 1 and rep.degenerate.tolist() == [0]
    assert rep.n_inverted == 0 and rep.inverted.size == 0
    assert rep.n_fallback == 1  # a tilted plane: only the exact stage can say zero
    assert rep.min_volume_ratio <= 0


def test_squashed_layer_of_a_grid_is_degenerate_not_inverted():
    mesh = kuhn_grid((3, 3, 3))
    p = mesh.points.copy()
    top = np.isclose(p[:, 2], 1.0)
    p[top, 2] = 2.0 / 3.0  # flatten the top layer of cells onto the layer below
    rep = validate(mesh, p)
    flat = np.flatnonzero(np.ptp(p[mesh.tets][:, :, 2], axis=1) == 0)
    assert len(flat) == 6 * 9
    assert rep.degenerate.tolist() == flat.tolist()
    assert rep.n_inverted == 0 and not rep.ok


def test_near_coplanar_tet_soup_matches_fractions():
    rng = np.random.default_rng(11)
    quads = []
    for _ in range(400):
        o = rng.normal(size=3) * 10
        u, v = rng.normal(size=(2, 3))
        q = o + rng.uniform(-1, 1, (4, 2)) @ np.stack([u, v])
        for _ in range(int(rng.integers(0, 4))):
            i, j = rng.integers(0, 4), rng.integers(0, 3)
            q[i, j] = np.nextafter(q[i, j], np.inf if rng.random() < 0.5 else -np.inf)
        quads.append(q)
    pts = np.concatenate(quads)
    tets = np.arange(len(pts)).reshape(-1, 4)
    unit = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])  # positive
    rest = np.concatenate([unit + 3.0 * k for k in range(len(quads))])
    mesh = TetMesh(rest, tets, -np.ones_like(tets), np.zeros_like(tets, bool),
                   np.zeros(len(tets), np.int32), -np.ones_like(tets), np.zeros((0, 3), int),
                   np.zeros(0, int))
    rep = Validator(mesh)(pts)
    exact = np.array([frac_sign(q) for q in quads])
    assert rep.inverted.tolist() == np.flatnonzero(exact < 0).tolist()
    assert rep.degenerate.tolist() == np.flatnonzero(exact == 0).tolist()
    assert rep.n_fallback > 200


def test_bad_points_raise_clear_errors(grid):
    with pytest.raises(ValueError, match="shape"):
        validate(grid, grid.points[:-1])
    with pytest.raises(ValueError, match="float64"):
        validate(grid, grid.points.astype(np.float32))
    p = grid.points.copy()
    p[5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        validate(grid, p)


def test_rest_pose_is_read_only_and_ratio_follows_it():
    from deformtet import TetMesh

    mesh = kuhn_grid((2, 2, 2))
    validate(mesh)
    p = mesh.points.copy()
    with pytest.raises(ValueError):
        mesh.rest_points[:] *= 2.0
    doubled = TetMesh(mesh.points, mesh.tets, mesh.neighbors, mesh.constrained, mesh.labels,
                      mesh.tri_of_face, mesh.surface_faces, mesh.surface_ids,
                      rest_points=mesh.rest_points * 2.0)
    rep = validate(doubled, p)
    assert rep.min_volume_ratio == pytest.approx(1 / 8)


# ------------------------------------------------------------------ real mesh
@pytest.fixture(scope="module")
def elephant():
    pytest.importorskip("tetgen", reason="tetgen extra not installed")
    return tetgen_scene("elephant.off", switches="pq1.5Q")


def test_filter_certifies_a_real_mesh_without_fallback(elephant):
    m = elephant.n_tets
    for angle in (0.0, 1.0, 3.0):
        pts = twist(elephant.points - elephant.points.mean(0) + CENTER, angle)
        rep = validate(elephant, pts)
        vol = np_volumes(pts, elephant.tets)
        sign = np.sign(vol)
        close = np.flatnonzero(np.abs(vol) < 1e-9 * np.abs(vol).max())
        sign[close] = [frac_sign(pts[elephant.tets[i]]) for i in close]
        assert rep.inverted.tolist() == np.flatnonzero(sign < 0).tolist()
        assert rep.degenerate.tolist() == np.flatnonzero(sign == 0).tolist()
        assert rep.n_fallback <= 0.001 * m
        assert rep.certified_fraction >= 0.999
    assert validate(elephant).ok


# ------------------------------------------------------------------ the policy
def twist_frames(mesh, strength, dt, n_frames):
    """Independent ground truth: first frame whose closed-form twist has a negative tet."""
    for i in range(1, n_frames):
        vol = np_volumes(twist(mesh.points, strength * dt * i), mesh.tets)
        # keep the test meaningful: no tet is within float noise of zero at a frame time
        assert np.abs(vol).min() > 1e-9
        if (vol < 0).any():
            return i, np.flatnonzero(vol < 0)
    raise AssertionError("the twist never broke the mesh: raise strength or n_frames")


def test_twist_is_caught_at_the_first_inverted_frame_and_stop_raises_before_writing(grid):
    strength, dt, n_frames = 1.0, 0.25, 60
    first_bad, bad_tets = twist_frames(grid, strength, dt, n_frames)
    assert first_bad > 3
    written = []
    policy = InversionPolicy("stop")
    mesh = grid
    with pytest.raises(InvertedMeshError) as info:
        for i in range(1, n_frames):
            step = advance_frame(mesh, twist_advect(strength), (i - 1) * dt, i * dt, policy,
                                 frame=i, field="twist")
            assert step.report.ok
            written.append(i)  # the writer: called only with validated frames
            mesh = step.mesh
    err = info.value
    assert written == list(range(1, first_bad))
    assert err.frame == first_bad and err.time == pytest.approx(first_bad * dt)
    assert err.cause == "deformation"
    assert err.report.inverted.tolist() == bad_tets.tolist()
    msg = str(err)
    for needle in (f"frame {first_bad}", f"t = {first_bad * dt:g}", "'twist'",
                   f"{len(bad_tets)} of {grid.n_tets} tets inverted", "box", "strength",
                   "refine", "rebuild"):
        assert needle in msg, (needle, msg)
    # the straight-line estimate of when it happened lies inside the failed interval
    assert (first_bad - 1) * dt <= err.first_zero_time <= first_bad * dt
    assert policy.n_frames == first_bad


def noisy_advect(strength, amplitude, seed=1):
    """Exact twist plus a deterministic error that shrinks like 1 / n_substeps (emulating an
    integrator's step error)."""
    exact = twist_advect(strength)

    def advect(points, t0, t1, n_substeps):
        rng = np.random.default_rng(seed)
        err = rng.normal(size=points.shape) * amplitude / n_substeps
        return exact(points, t0, t1, n_substeps) + err
    return advect


def test_substep_recovers_from_step_error(grid):
    adv = noisy_advect(1.0, amplitude=0.06)
    # the first attempt really fails
    rep1 = validate(grid, adv(grid.points, 0.0, 0.5, 1))
    assert not rep1.ok
    policy = InversionPolicy("substep")
    step = advance_frame(grid, adv, 0.0, 0.5, policy, frame=1, field="twist")
    assert isinstance(step, FrameStep) and step.report.ok
    assert step.n_substeps > 1 and step.n_retries >= 1
    assert validate(grid, adv(grid.points, 0.0, 0.5, step.n_substeps)).ok
    assert not validate(grid, adv(grid.points, 0.0, 0.5, step.n_substeps // 2)).ok
    assert policy.n_retries == step.n_retries and policy.n_substepped_frames == 1
    assert np.all(np_volumes(step.mesh.points, grid.tets) > 0)


def test_substep_names_mesh_resolution_when_the_same_tets_invert(grid):
    strength, dt = 1.0, 0.25
    first_bad, bad_tets = twist_frames(grid, strength, dt, 60)
    mesh = grid.with_points(twist(grid.points, strength * dt * (first_bad - 1)))
    calls = []

    def adv(points, t0, t1, n):
        calls.append(n)
        return twist_advect(strength)(points, t0, t1, n)

    with pytest.raises(InvertedMeshError) as info:
        advance_frame(mesh, adv, (first_bad - 1) * dt, first_bad * dt, "substep",
                      frame=first_bad, field="twist")
    err = info.value
    assert err.cause == "resolution"
    assert calls == [1, 2, 4, 8, 16]
    assert "mesh resolution" in str(err) and "refine" in str(err).lower()
    assert err.report.inverted.tolist() == bad_tets.tolist()


def test_substep_names_integration_when_offending_tets_change(grid):
    far = [0, grid.n_tets - 1]  # two tets in opposite corners of the grid

    def adv(points, t0, t1, n):  # inverts a different tet depending on the step count
        p = np.array(points)
        t = grid.tets[far[n > 8]]
        p[t[3]] = 2 * p[t[0]] - p[t[3]]  # reflect a vertex through another: inverts t
        return p

    with pytest.raises(InvertedMeshError) as info:
        advance_frame(grid, adv, 0.0, 1.0, "substep")
    err = info.value
    assert err.cause == "integration"
    assert far[1] in err.report.inverted
    first = validate(grid, adv(grid.points, 0.0, 1.0, 1))
    assert np.intersect1d(first.inverted, err.report.inverted).size == 0
    assert "converged" in str(err)


def fresh_grid_rebuild(n=4):
    """A stand-in for re-tetrahedralizing: a fresh jittered grid over the current bounds."""
    def rebuild(mesh, t):
        lo, hi = mesh.bounds
        g = jittered_grid(n, seed=int(1000 * t) + 3)
        pts = lo + g.points * (hi - lo)
        return TetMesh.from_tets(pts, g.tets, g.labels)
    return rebuild


def test_rebuild_continues_with_a_new_topology_and_counts_it(grid):
    strength, dt, n_frames = 1.0, 0.25, 60
    first_bad, _ = twist_frames(grid, strength, dt, n_frames)
    policy = InversionPolicy("rebuild", fresh_grid_rebuild())
    mesh = grid
    rebuilt_at = []
    for i in range(1, first_bad + 3):
        step = advance_frame(mesh, twist_advect(strength), (i - 1) * dt, i * dt, policy,
                             frame=i, field="twist")
        # every returned frame is valid, checked independently
        assert np.all(np_volumes(step.mesh.points, step.mesh.tets) > 0)
        if step.rebuilt:
            rebuilt_at.append(i)
            assert step.mesh.tets is not mesh.tets
            assert step.rebuild_seconds > 0
        mesh = step.mesh
    assert rebuilt_at and rebuilt_at[0] == first_bad
    assert policy.n_rebuilds == len(rebuilt_at)
    assert policy.rebuild_seconds > 0
    assert policy.stats()["n_rebuilds"] == len(rebuilt_at)


def test_rebuild_below_quality_threshold_rebuilds_before_anything_inverts(grid):
    policy = InversionPolicy("rebuild", fresh_grid_rebuild(),
                             rebuild_below_scaled_jacobian=0.25)
    mesh = grid
    reports = []
    for i in range(1, 40):
        step = policy.advance(mesh, twist_advect(1.0), (i - 1) * 0.25, i * 0.25, frame=i)
        reports.append(step.report)
        mesh = step.mesh
    assert policy.n_rebuilds >= 1
    assert all(r.ok for r in reports)


def test_rebuild_that_does_not_help_is_reported(grid):
    strength, dt = 1.0, 0.25
    first_bad, _ = twist_frames(grid, strength, dt, 60)
    mesh = grid.with_points(twist(grid.points, strength * dt * (first_bad - 1)))
    with pytest.raises(InvertedMeshError) as info:
        advance_frame(mesh, twist_advect(strength), (first_bad - 1) * dt, first_bad * dt,
                      "rebuild", rebuild_fn=lambda m, t: m)
    assert info.value.cause == "rebuild"


def test_policy_arguments_are_checked(grid):
    with pytest.raises(ValueError, match="one of"):
        InversionPolicy("ignore")
    with pytest.raises(ValueError, match="rebuild_fn"):
        InversionPolicy("rebuild")
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        advance_frame(grid, lambda p, a, b, n: p[:-1], 0.0, 1.0)


def test_advect_may_not_modify_the_input_in_place(grid):
    def adv(points, t0, t1, n):
        points += 1.0
        return points

    with pytest.raises(ValueError, match="read-only"):
        advance_frame(grid, adv, 0.0, 1.0)


def test_nonfinite_advection_is_an_invalid_frame(grid):
    def adv(points, t0, t1, n):
        p = np.array(points)
        p[3] = np.inf
        return p

    with pytest.raises(InvalidFrameError, match="NaN or infinite") as info:
        advance_frame(grid, adv, 0.0, 1.0, frame=4, field="vortex")
    assert info.value.frame == 4 and "'vortex'" in str(info.value)


# ------------------------------------------------------------------ continuous check
def test_first_zero_time_linear_case():
    p0 = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.3, 1.0]])
    p1 = p0.copy()
    p1[3, 2] = -3.0  # z goes 1 -> -3: zero at s = 1/4
    s, k = first_zero_volume_time(p0, p1, [[0, 1, 2, 3]])
    assert k == 0 and s == pytest.approx(0.25, abs=1e-14)
    s, k = first_zero_volume_time(p0, p0, [[0, 1, 2, 3]])
    assert s == math.inf and k == -1


def test_first_zero_time_matches_dense_sampling():
    rng = np.random.default_rng(2024)
    m = 400
    base = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    p0 = (base[None] + rng.normal(scale=0.15, size=(m, 4, 3))).reshape(-1, 3)
    p1 = p0 + rng.normal(scale=0.9, size=p0.shape)
    tets = np.arange(4 * m).reshape(m, 4)
    pos = np_volumes(p0, tets) > 0
    tets[~pos] = tets[~pos][:, [0, 1, 3, 2]]
    s_all = first_zero_volume_time(p0, p1, tets, per_tet=True)
    n_s = 4001
    grid_s = np.linspace(0.0, 1.0, n_s)
    vols = np.stack([np_volumes((1 - s) * p0 + s * p1, tets) for s in grid_s])  # (n_s, m)
    scale = np.abs(vols).max(axis=0)
    n_checked = n_root = 0
    for i in range(m):
        v = vols[:, i]
        neg = np.flatnonzero(v <= 0)
        if len(neg) == 0:
            if v.min() > 1e-6 * scale[i]:  # clearly never reaches zero
                assert s_all[i] == math.inf
                n_checked += 1
            continue
        j = neg[0]
        if v[j] < -1e-6 * scale[i] and v[j - 1] > 1e-6 * scale[i]:  # a clean crossing
            assert grid_s[j - 1] - 1e-12 <= s_all[i] <= grid_s[j] + 1e-12, i
            n_root += 1
    assert n_root > 50 and n_checked > 50
    s, k = first_zero_volume_time(p0, p1, tets)
    assert s == s_all.min() and s_all[k] == s

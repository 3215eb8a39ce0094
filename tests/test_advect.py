"""Integration: exact-return tests, convergence orders, volumes, extremes and step control."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

import fields
from deformtet.exact.predicates import orient_tets
from deformtet.mesh.tetmesh import signed_volumes

RNG = np.random.default_rng(77)


def kuhn_grid(n, lo=-0.5, hi=0.5):
    """A Kuhn (Freudenthal) tetrahedralization of an n^3 grid: (points, positive tets)."""
    g = np.linspace(lo, hi, n + 1)
    pts = np.array(list(itertools.product(g, g, g)))
    idx = np.arange((n + 1) ** 3).reshape(n + 1, n + 1, n + 1)
    tets = []
    for i, j, k in itertools.product(range(n), repeat=3):
        for perm in itertools.permutations(range(3)):
            c = np.array([i, j, k])
            path = [c.copy()]
            for axis in perm:
                c = c.copy()
                c[axis] += 1
                path.append(c)
            tets.append([idx[tuple(p)] for p in path])
    tets = np.array(tets, dtype=np.int64)
    neg = signed_volumes(pts, tets) < 0
    tets[neg, 2], tets[neg, 3] = tets[neg, 3].copy(), tets[neg, 2].copy()
    return pts, tets


def _ball(n, r=1.0, rng=RNG):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * (r * rng.uniform(0, 1, n) ** (1 / 3))[:, None]


# ------------------------------------------------------------------ rigid rotation
@pytest.mark.parametrize("axis,center", [((0, 0, 1), (0, 0, 0)), ((1, -2, 0.5), (0.3, 0.1, -0.2))])
def test_rotation_full_period_returns_points(axis, center):
    f = fields.Rotation(axis=axis, center=center, strength=1.3)
    p = _ball(300, 2.0) + center
    T = 2 * math.pi / 1.3
    res = fields.advect(f, p, 0.0, T, max_step=T / 2000, return_info=True)
    assert res.n_steps == 2000
    scale = np.linalg.norm(p - center, axis=1).max()
    err = np.abs(res.points - p).max() / scale
    assert err <= 1e-10
    # a coarse period does NOT return (the test above is not trivially satisfied)
    coarse = fields.advect(f, p, 0.0, T)
    assert np.abs(coarse - p).max() / scale > 1e-4


def test_rotation_scales_tet_volumes_by_the_rk4_factor():
    pts, tets = kuhn_grid(4)
    pts = pts + (0.2, -0.1, 0.05)
    w = 0.9
    f = fields.Rotation(axis=(1, 1, 2), strength=w)
    T = 2 * math.pi / w
    n = 17
    res = fields.advect(f, pts, 0.0, T, n_steps=n, return_info=True)
    theta = w * T / n
    per_step = 1 - theta ** 6 / 72 + theta ** 8 / 576   # |P4(i theta)|^2
    v0 = signed_volumes(pts, tets)
    v1 = signed_volumes(res.points, tets)
    np.testing.assert_allclose(v1 / v0, per_step ** n, rtol=1e-12)
    assert abs(per_step ** n - 1) > 1e-4  # the factor is measurable, not 1
    signs, _, _ = orient_tets(res.points, tets)
    assert (signs > 0).all()


# ------------------------------------------------------------------ LeVeque
def test_leveque_returns_with_fourth_order_error():
    f = fields.LeVeque(radius=0.5, period=3.0)  # the unit cube, centered
    p = RNG.uniform(-0.45, 0.45, (400, 3))
    errs = []
    for n in (60, 120):
        q = fields.advect(f, p, 0.0, 3.0, n_steps=n)
        errs.append(np.abs(q - p).max())
    ratio = errs[0] / errs[1]
    assert errs[1] < 1e-5
    # at least 4th order (2^4 = 16). Measured ~31: at t = T the leading h^4 terms of the two
    # halves cancel (the second half is the time-reversed first half and RK4's principal error
    # is odd under reversal), so the return error is O(h^5).
    assert ratio > 12.0, (errs, ratio)
    # at T / 2 there is no such cancellation: exactly 4th order against a fine reference
    ref = fields.advect(f, p, 0.0, 1.5, n_steps=3000)
    e = [np.abs(fields.advect(f, p, 0.0, 1.5, n_steps=n) - ref).max() for n in (30, 60)]
    assert 12.0 < e[0] / e[1] < 20.0, e
    # the deformation in between is large (so returning is not trivial)
    mid = fields.advect(f, p, 0.0, 1.5, n_steps=60)
    assert np.abs(mid - p).max() > 0.2


def test_leveque_automatic_control_returns():
    f = fields.LeVeque()
    p = RNG.uniform(-0.9, 0.9, (200, 3))
    res = fields.advect(f, p, 0.0, 3.0, return_info=True)
    assert res.max_courant <= 0.5 + 1e-12
    assert np.abs(res.points - p).max() < 1e-2 * 2.0


def test_time_reversal_envelope_returns_any_field():
    f = (fields.Twist() + fields.Bend()).modulated(fields.TimeReversal(2.0))
    p = _ball(200)
    q = fields.advect(f, p, 0.0, 2.0, max_step=2.0 / 400)
    assert np.abs(q - p).max() < 1e-9
    assert np.abs(fields.advect(f, p, 0.0, 1.0) - p).max() > 1e-2


# ------------------------------------------------------------------ ABC and splitting
@pytest.mark.parametrize("method", ["split", "split4"])
def test_abc_split_forward_backward_returns(method):
    f = fields.ABC(radius=0.7) + fields.ABC(1.0, 0.5, 0.2, center=(0.1, 0.2, 0.3), radius=0.4,
                                          strength=0.5)
    p = RNG.uniform(-1, 1, (500, 3))
    q = fields.advect(f, p, 0.0, 2.0, method=method, n_steps=200)
    assert np.abs(q - p).max() > 0.1
    back = fields.advect(f, q, 2.0, 0.0, method=method, n_steps=200)
    assert np.abs(back - p).max() <= 1e-12


def test_split_converges_to_the_rk4_flow_with_its_order():
    """Independent integrators agree: the splitting really integrates the ABC field."""
    f = fields.ABC()
    p = RNG.uniform(-1, 1, (300, 3))
    ref = fields.advect(f, p, 0.0, 1.0, n_steps=2000)  # RK4, error ~ 1e-13
    e2 = [np.abs(fields.advect(f, p, 0, 1, method="split", n_steps=n) - ref).max()
          for n in (20, 40)]
    e4 = [np.abs(fields.advect(f, p, 0, 1, method="split4", n_steps=n) - ref).max()
          for n in (20, 40)]
    assert 3.0 < e2[0] / e2[1] < 5.0      # 2nd order
    assert 12.0 < e4[0] / e4[1] < 20.0    # 4th order
    assert e4[1] < 1e-5


def test_split_refuses_fields_it_cannot_integrate():
    p = RNG.uniform(-1, 1, (10, 3))
    for f in (fields.Twist(), fields.ABC().ramped(fields.BoxRamp()),
              fields.ABC().modulated(fields.Sine())):
        with pytest.raises(ValueError, match="rk4"):
            fields.advect(f, p, 0, 1, method="split")


# ------------------------------------------------------------------ extremes
def test_huge_max_step_is_substepped_not_garbage():
    f = fields.Rotation(strength=2.0)
    p = _ball(100)
    res = fields.advect(f, p, 0.0, 10.0, max_step=1e9, return_info=True)
    assert res.max_courant <= 0.5 + 1e-12
    assert res.n_steps >= math.ceil(10.0 * 2 * math.sqrt(2) / 0.5)
    ang = 20.0
    c, s = math.cos(ang), math.sin(ang)
    exact = p @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
    # inaccurate at cfl 0.5 over 20 rad, but bounded and close: no blow-up
    assert np.abs(res.points - exact).max() < 0.05


def test_steps_beyond_rk4_stability_are_refused():
    f = fields.Rotation(strength=2.0)
    p = _ball(10)
    with pytest.raises(ValueError, match="stability"):
        fields.advect(f, p, 0.0, 10.0, n_steps=1)
    with pytest.raises(ValueError, match="cfl"):
        fields.advect(f, p, 0.0, 10.0, cfl=10.0)
    with pytest.raises(ValueError, match="n_steps >= 29"):
        fields.advect(f, p, 0.0, 10.0, n_steps=12)  # h |J|_F = 0.83 * 2 sqrt 2 = 2.36
    # an unchecked step of that size is stable but shrinks every radius (garbage) ...
    from fields import _kernels as K
    prog = f.program
    q = np.empty_like(p)
    K.rk4_batch(prog.kinds, prog.offsets, prog.data, p, 0.0, 10.0 / 12, 12, q)
    shrink = np.linalg.norm(q[:, :2], axis=1) / np.linalg.norm(p[:, :2], axis=1)
    assert shrink.max() < 0.5
    # ... while the smallest accepted count keeps radii within 3%, as the RK4 factor predicts
    q = fields.advect(f, p, 0.0, 10.0, n_steps=29)
    theta = 2.0 * 10.0 / 29
    amp = math.sqrt(1 - theta ** 6 / 72 + theta ** 8 / 576) ** 29
    ratio = np.linalg.norm(q[:, :2], axis=1) / np.linalg.norm(p[:, :2], axis=1)
    np.testing.assert_allclose(ratio, amp, rtol=1e-12)
    assert amp > 0.97


def test_zero_strength_leaves_points_bit_for_bit():
    p = RNG.uniform(-1, 1, (200, 3))
    p[0] = (-0.0, 0.0, -0.0)
    for f in (0.0 * fields.Twist(), fields.Translate(strength=0.0), fields.Field(),
              fields.ABC(strength=0.0) + fields.LeVeque(strength=0.0)):
        q = fields.advect(f, p, 0.0, 1.0)
        assert np.array_equal(q.view(np.int64), p.view(np.int64))
    # through the kernel: a field that vanishes at these points, and zero-strength terms
    f = fields.Twist(strength=0.0) + fields.Translate(center=(10, 10, 10), radius=1.0)
    q = fields.advect(f, p, 0.0, 1.0, n_steps=3)
    assert np.array_equal(q.view(np.int64), p.view(np.int64))


def test_compact_tools_leave_domain_corners_fixed():
    corners = np.array(list(itertools.product([-1.5, 1.5], repeat=3)))
    inside = _ball(100, 0.9)
    p = np.vstack([corners, inside])
    f = (fields.Translate(radius=1.2) + fields.Twist(radius=1.3) + fields.Bend(radius=1.1)
         + fields.LeVeque(radius=1.5) + fields.CurlNoise(radius=1.5))
    q = fields.advect(f, p, 0.0, 0.5)
    assert np.array_equal(q[:8], corners)
    assert np.abs(q[8:] - inside).max() > 1e-2


@pytest.mark.parametrize("make", [
    lambda c, r: fields.Translate((1, 1, 0), c, r, strength=0.8),
    lambda c, r: fields.Twist((0, 1, 1), c, r, strength=1.5),
    lambda c, r: fields.Bend(center=c, radius=r, strength=0.8),
    lambda c, r: fields.LeVeque(c, r),
    lambda c, r: fields.ABC(center=c, radius=r),
    lambda c, r: fields.TaylorGreen(c, r),
    lambda c, r: fields.CurlNoise(c, r, n_modes=6),
    lambda c, r: fields.Rotation((1, 0, 1), c),
], ids=["translate", "twist", "bend", "leveque", "abc", "taylor_green", "curl_noise", "rotation"])
def test_scene_scale_invariance(make):
    c = np.array([0.3, -0.2, 0.1])
    p = c + _ball(200, 1.0)
    out = {}
    for s in (1.0, 1e-6, 1e6):
        res = fields.advect(make(c * s, s), p * s, 0.0, 1.2, return_info=True)
        out[s] = res
    ref = out[1.0]
    moved = np.abs(ref.points - p).max()
    assert moved > 1e-3
    for s in (1e-6, 1e6):
        assert out[s].n_steps == ref.n_steps
        np.testing.assert_allclose(out[s].points / s, ref.points, rtol=0, atol=1e-12)


# ------------------------------------------------------------------ step control and info
def test_step_count_follows_the_jacobian_bound():
    f = fields.Rotation(strength=3.0)  # |J|_F = 3 sqrt 2 everywhere
    p = _ball(50)
    for cfl in (0.5, 0.25):
        res = fields.advect(f, p, 0.0, 1.0, cfl=cfl, return_info=True)
        assert res.n_steps == math.ceil(3 * math.sqrt(2) / cfl)
        assert res.max_courant <= cfl * (1 + 1e-12)


def test_moving_tool_carries_its_core():
    d = np.array([0.0, 0.6, 0.8])
    f = fields.Translate(d, strength=0.5, center_velocity=0.5 * d)
    p = _ball(50, 0.3)
    res = fields.advect(f, p, 0.0, 2.0, return_info=True)
    np.testing.assert_allclose(res.points, p + 2.0 * 0.5 * d, atol=1e-13)
    assert res.jacobian_bound > 0  # the moving term is counted by its sup, not at the points


def test_backward_integration_inverts_forward():
    f = fields.Twist() + fields.CurlNoise(seed=3)
    p = _ball(200)
    q = fields.advect(f, p, 0.2, 1.0, max_step=0.005)
    back = fields.advect(f, q, 1.0, 0.2, max_step=0.005)
    assert np.abs(back - p).max() < 1e-9


def test_advect_input_checks():
    f = fields.Twist()
    with pytest.raises(ValueError):
        fields.advect(f, np.zeros((3, 2)), 0, 1)
    with pytest.raises(ValueError):
        fields.advect(f, np.zeros((3, 3)), 0, 1, method="euler")
    with pytest.raises(ValueError):
        fields.advect(f, np.zeros((3, 3)), 0, 1, max_step=-1)
    with pytest.raises(ValueError):
        fields.advect("twist", np.zeros((3, 3)), 0, 1)
    p = np.zeros((3, 3))
    assert fields.advect(f, p, 1.0, 1.0) is not p


def test_read_only_points_are_accepted_and_untouched():
    f = fields.Twist()
    p = np.random.default_rng(3).uniform(-0.5, 0.5, (50, 3))
    ro = p.copy()
    ro.setflags(write=False)
    out = fields.advect(f, ro, 0.0, 0.1)
    assert np.array_equal(out, fields.advect(f, p, 0.0, 0.1))
    assert np.array_equal(ro, p)


@pytest.mark.parametrize("scale", [1e5, 1e308])
def test_a_field_too_strong_to_follow_is_a_clear_error(scale):
    """Step control with no cap would take about `scale` steps (practically forever): the call
    stops before stepping and names the field, its strength and the fix."""
    from fields.advect import MAX_STEPS

    p = np.random.default_rng(0).uniform(-1, 1, (2000, 3))
    with pytest.raises(ValueError, match=r"twist\).*strength.*too strong.*Lower the field"):
        fields.advect(fields.Twist() * scale, p, 0.0, 1.0)
    # a strong but followable field still runs to the end
    res = fields.advect(fields.Twist() * 64.0, p, 0.0, 1.0, return_info=True)
    assert 100 < res.n_steps <= MAX_STEPS

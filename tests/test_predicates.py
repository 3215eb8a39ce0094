"""Exact orient3d: the filter, the expansion stage and the integer stage against each other and
against an independent rational 4x4 determinant."""
from fractions import Fraction

import numpy as np
import pytest

from deformtet.exact import predicates as P


# ------------------------------------------------------------------ independent reference
def ref_sign(a, b, c, d):
    """Sign of det[b-a, c-a, d-a] via the homogeneous 4x4 determinant in Fractions.

    det [[a, 1], [b, 1], [c, 1], [d, 1]] = -det[b - a, c - a, d - a] (subtract row a, expand
    along the last column), computed by cofactor expansion of the raw coordinates: no
    differences, no integer scaling, unlike the code under test.
    """
    rows = [[Fraction(float(x)) for x in p] + [Fraction(1)] for p in (a, b, c, d)]

    def det3(m):
        return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))

    total = Fraction(0)
    for i in range(4):
        minor = [rows[r][:3] for r in range(4) if r != i]
        total += (-1) ** (i + 3) * rows[i][3] * det3(minor)
    return (total < 0) - (total > 0)


def near_coplanar(rng, scale, offset_scale, n_ulps):
    """Four points on a random plane, then a few coordinates nudged by +-1 ulp, n_ulps times."""
    o = rng.normal(size=3) * offset_scale
    u, v = rng.normal(size=(2, 3)) * scale
    pts = o + rng.uniform(-1, 1, (4, 2)) @ np.stack([u, v])
    for _ in range(n_ulps):
        i, j = rng.integers(0, 4), rng.integers(0, 3)
        pts[i, j] = np.nextafter(pts[i, j], np.inf if rng.random() < 0.5 else -np.inf)
    return pts


def all_stages(pts):
    flat = [float(x) for x in pts.ravel()]
    _, filt = P._orient_filter_one(*flat)
    expn = P._orient_exact_one(*flat)
    ints = P.orient3d_exact(*pts)
    full = P.orient3d(*pts)
    return int(filt), int(expn), ints, full


# ------------------------------------------------------------------ tests
def test_near_coplanar_quadruples_get_the_exact_sign():
    rng = np.random.default_rng(12345)
    n_uncertain = 0
    n_nonzero_uncertain = 0
    for trial in range(1500):
        scale = 10.0 ** rng.uniform(-6, 6)
        offset = scale * [0.0, 1.0, 1e3][trial % 3]
        pts = near_coplanar(rng, scale, offset, n_ulps=int(rng.integers(0, 5)))
        ref = ref_sign(*pts)
        filt, expn, ints, full = all_stages(pts)
        assert full == ref, pts.tolist()
        assert ints == ref, pts.tolist()
        assert expn == ref, pts.tolist()  # all coordinates in range: expansion stage exact
        # the filter either certifies the right sign or abstains
        if filt in (1, -1):
            assert filt == ref, pts.tolist()
        elif filt == P.SIGN_ZERO_CERTIFIED:
            assert ref == 0
        else:
            n_uncertain += 1
            n_nonzero_uncertain += ref != 0
    # the generator must actually produce cases only the exact stages can decide, of both kinds
    assert n_uncertain > 500
    assert n_nonzero_uncertain > 100


def test_exactly_coplanar_dyadic_points_are_zero():
    rng = np.random.default_rng(7)
    for _ in range(300):
        # a, b, c small integers scaled by a power of two; d = a + s (b - a) + t (c - a) with
        # dyadic s, t: every coordinate exact, so the four points are exactly coplanar
        k = 2.0 ** float(rng.integers(-30, 30))
        a, b, c = (rng.integers(-1000, 1000, (3, 3)) * k)
        s, t = rng.integers(-64, 64, 2) / 64.0
        d = a + s * (b - a) + t * (c - a)
        assert ref_sign(a, b, c, d) == 0
        assert all_stages(np.stack([a, b, c, d]))[1:] == (0, 0, 0)


def test_axis_aligned_flat_tet_is_certified_zero_by_the_filter():
    pts = np.array([[0.1, 0.2, 0.7], [1.3, 0.2, 0.7], [0.4, 2.9, 0.7], [5.0, -3.0, 0.7]])
    filt, expn, ints, full = all_stages(pts)
    assert filt == P.SIGN_ZERO_CERTIFIED
    assert expn == ints == full == ref_sign(*pts) == 0
    # duplicate vertices
    pts = np.array([[0.1, 0.2, 0.3], [0.1, 0.2, 0.3], [1.0, 2.0, 3.0], [4.0, -1.0, 2.0]])
    assert all_stages(pts)[1:] == (0, 0, 0)


def test_extreme_magnitudes_use_the_integer_stage_and_stay_exact():
    rng = np.random.default_rng(99)
    n_big = 0
    for trial in range(600):
        e = [-1074, -1060, -1000, -600, -300, -250, 250, 300, 600, 1000][trial % 10]
        scale = 2.0 ** e * rng.uniform(1, 2)
        if trial % 2:
            pts = near_coplanar(rng, scale, scale, n_ulps=int(rng.integers(0, 3)))
        else:
            pts = rng.integers(-3, 4, (4, 3)).astype(float) * scale
        if trial % 5 == 0:  # one vertex at a wildly different scale
            pts[int(rng.integers(0, 4))] *= 2.0 ** float(rng.integers(-200, 200))
        if not np.isfinite(pts).all():
            continue
        ref = ref_sign(*pts)
        filt, expn, ints, full = all_stages(pts)
        assert full == ints == ref, pts.tolist()
        if filt in (1, -1):
            assert filt == ref, pts.tolist()
        if filt == P.SIGN_ZERO_CERTIFIED:
            assert ref == 0
        if expn == P.SIGN_NEEDS_BIGINT:
            n_big += 1
        else:
            assert expn == ref, pts.tolist()
    assert n_big > 100


def test_underflowing_determinant_is_not_certified_wrongly():
    # differences ~2^-400: the products of three underflow to zero in float64
    base = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    pts = base * 2.0 ** -400
    _, filt = P._orient_filter_one(*pts.ravel())
    assert filt == P.SIGN_UNKNOWN  # the float determinant is 0 but the tet is not flat
    assert P.orient3d(*pts) == 1 == ref_sign(*pts)
    assert P.orient3d(*pts[[0, 2, 1, 3]]) == -1


def test_sign_flips_under_odd_permutations():
    rng = np.random.default_rng(3)
    for _ in range(200):
        pts = near_coplanar(rng, 1.0, 10.0, n_ulps=2)
        s = P.orient3d(*pts)
        assert P.orient3d(*pts[[1, 0, 2, 3]]) == -s
        assert P.orient3d(*pts[[0, 1, 3, 2]]) == -s
        assert P.orient3d(*pts[[1, 2, 0, 3]]) == s  # even permutation
        assert P.orient3d(*pts[[3, 2, 1, 0]]) == s


def test_orient_tets_parallel_serial_and_reference_agree():
    rng = np.random.default_rng(5)
    m = 3000
    quads = []
    for i in range(m):
        if i % 3 == 0:
            quads.append(rng.normal(size=(4, 3)))  # generic: filter decides
        else:
            quads.append(near_coplanar(rng, 1.0, 5.0, n_ulps=int(rng.integers(0, 4))))
    points = np.concatenate(quads)
    tets = np.arange(4 * m).reshape(m, 4)
    sp, dp, nfp = P.orient_tets(points, tets, parallel=True)
    ss, ds, nfs = P.orient_tets(points, tets, parallel=False)
    assert nfp == nfs > m // 3
    assert np.array_equal(sp, ss)
    assert np.array_equal(dp, ds)
    ref = np.array([ref_sign(*q) for q in quads])
    assert np.array_equal(sp, ref)
    # the float determinant is the float determinant
    p = points[tets]
    dnp = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])
    generic = slice(0, m, 3)
    assert np.allclose(dp[generic], dnp[generic], rtol=1e-9, atol=1e-12)


def test_nan_coordinates_raise_a_clear_error():
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, np.nan], [0.0, 0.0, 1.0]])
    with pytest.raises(ValueError, match="NaN"):
        P.orient3d(*pts)
    with pytest.raises(ValueError, match="NaN"):
        P.orient_tets(pts, np.array([[0, 1, 2, 3]]))
    # NaN with a structurally flat rest must not be certified degenerate either
    pts = np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
    with pytest.raises(ValueError, match="NaN"):
        P.orient3d(*pts)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="shape"):
        P.orient_tets(np.zeros((4, 2)), np.array([[0, 1, 2, 3]]))
    with pytest.raises(ValueError, match="range"):
        P.orient_tets(np.zeros((4, 3)), np.array([[0, 1, 2, 4]]))

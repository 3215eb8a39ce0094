"""Exact orientation predicate for tetrahedra.

``orient3d`` decides the sign of ``det[b - a, c - a, d - a]`` exactly, in three stages:

1. **Semi-static floating-point filter** (numba, parallel over tets). Shewchuk's stage-A bound for
   orient3d ("Adaptive Precision Floating-Point Arithmetic and Fast Robust Geometric Predicates",
   Discrete Comput. Geom. 18, 1997, section 4.3): the float determinant has the exact sign when
   ``|det| > (7 + 56 eps) eps * permanent`` (eps = 2^-53, ``permanent`` the determinant expansion
   with every product in absolute value). Shewchuk's analysis assumes no underflow and no
   overflow; this filter adds what makes it hold for every finite input: an absolute slack of
   2^-860 that covers every underflowed operation when all coordinate differences are at most
   2^200 in magnitude (larger differences are never certified), see ``_orient_filter_one``.
   A tet whose determinant is a sum of products that are zero because a factor is exactly zero
   is certified exactly degenerate (float differences are zero only when the coordinates are
   equal, with gradual underflow).
2. **Exact expansion arithmetic** (numba) for the tets the filter could not certify: the
   coordinate differences are computed exactly as two-component expansions (Two-Diff) and the
   determinant is formed exactly with Shewchuk's Scale-Expansion and Fast-Expansion-Sum (with
   zero elimination); when every difference happens to be exact (the usual case for nearly flat
   tets, whose vertices are close) the expansions stay short (at most 24 components instead of
   192). It is valid when every nonzero coordinate of the tet lies in [2^-200, 2^200] in
   magnitude: then every exact intermediate value is a multiple of 2^-756 and at most 2^610, so
   no operation underflows or overflows.
3. **Python integers** for the remaining tets (coordinates outside that range): every float64 is
   an integer times a power of two, so after scaling the twelve coordinates to a common exponent
   the determinant is an exact integer.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

_EPS = 2.0**-53
#: Shewchuk's ``o3derrboundA``.
O3D_ERRBOUND_A = (7.0 + 56.0 * _EPS) * _EPS
#: Differences larger than this are never certified by the filter (keeps the underflow and
#: overflow analysis valid).
_FILTER_MAX_DIFF = 2.0**200
#: Absolute slack added to the filter bound: bounds the total error of every operation that can
#: underflow when all differences are <= 2^200 (each underflow errs by <= 2^-1075 and is then
#: multiplied by at most one difference, so the total is < 16 * 2^-875 < 2^-860).
_FILTER_ABS_SLACK = 2.0**-860
#: Range of nonzero coordinate magnitudes for which the expansion stage is exact.
_EXPANSION_MIN_ABS = 2.0**-200
_EXPANSION_MAX_ABS = 2.0**200
#: Veltkamp's splitter for float64: 2^ceil(53/2) + 1.
_SPLITTER = 134217729.0

#: Codes written by the filter.
SIGN_UNKNOWN = 0
SIGN_ZERO_CERTIFIED = 2
#: Code written by the expansion stage when the tet is outside its exact range.
SIGN_NEEDS_BIGINT = 9


# ---------------------------------------------------------------------------- stage 1: filter
@nb.njit(cache=True, nogil=True)
def _orient_filter_one(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):
    """Return (det, code). det ~ det[b-a, c-a, d-a]; code +1/-1 certified sign, 2 exactly
    zero, 0 uncertain.

    Shewchuk's orient3d is written for rows (a-d, b-d, c-d); det[b-a, c-a, d-a] is minus that.
    Error analysis beyond Shewchuk's (which assumes no underflow): with every |difference| <=
    2^200, products of two differences are <= 2^400 and products of three <= 2^601, so nothing
    overflows; an underflowing product errs by at most 2^-1075 in absolute value, the six
    two-products are then multiplied by one difference (<= 2^200) and the three outer products
    by nothing, and the permanent is affected the same way scaled by O3D_ERRBOUND_A, so the total
    additional error is below 2^-860.
    """
    adx = ax - dx
    bdx = bx - dx
    cdx = cx - dx
    ady = ay - dy
    bdy = by - dy
    cdy = cy - dy
    adz = az - dz
    bdz = bz - dz
    cdz = cz - dz
    bdxcdy = bdx * cdy
    cdxbdy = cdx * bdy
    cdxady = cdx * ady
    adxcdy = adx * cdy
    adxbdy = adx * bdy
    bdxady = bdx * ady
    det = -(adz * (bdxcdy - cdxbdy) + bdz * (cdxady - adxcdy) + cdz * (adxbdy - bdxady))
    perm = (
        (abs(bdxcdy) + abs(cdxbdy)) * abs(adz)
        + (abs(cdxady) + abs(adxcdy)) * abs(bdz)
        + (abs(adxbdy) + abs(bdxady)) * abs(cdz)
    )
    maxdiff = max(max(max(abs(adx), abs(bdx)), max(abs(cdx), abs(ady))),
                  max(max(abs(bdy), abs(cdy)), max(max(abs(adz), abs(bdz)), abs(cdz))))
    bound = O3D_ERRBOUND_A * perm + _FILTER_ABS_SLACK
    # NaN or inf anywhere makes every comparison below False: uncertain, decided later.
    if maxdiff <= _FILTER_MAX_DIFF:
        if det > bound:
            return det, 1
        if -det > bound:
            return det, -1
    # exactly zero when each of the three terms has an exactly zero factor (and no coordinate
    # is NaN or inf: then the float determinant is exactly 0 too, and NaN otherwise)
    z1 = adz == 0.0 or ((bdx == 0.0 or cdy == 0.0) and (cdx == 0.0 or bdy == 0.0))
    z2 = bdz == 0.0 or ((cdx == 0.0 or ady == 0.0) and (adx == 0.0 or cdy == 0.0))
    z3 = cdz == 0.0 or ((adx == 0.0 or bdy == 0.0) and (bdx == 0.0 or ady == 0.0))
    if z1 and z2 and z3 and det == 0.0:
        return det, SIGN_ZERO_CERTIFIED
    return det, SIGN_UNKNOWN


#: The filter stage for one tet, for numba kernels elsewhere in the package (the walk's point
#: location and its float32 check): ``orient_filter_one(ax, ..., dz) -> (det, code)``, code +1 /
#: -1 certified, 2 exactly zero, 0 undecided (then :func:`orient_tets` decides exactly).
orient_filter_one = _orient_filter_one


@nb.njit(cache=True, nogil=True)
def _orient_filter_tets(points, tets, dets, signs):
    """Filtered orientation of every tet (serial). signs: +1, -1 certified; 2 exactly zero;
    0 unknown."""
    m = tets.shape[0]
    for i in range(m):
        a = tets[i, 0]
        b = tets[i, 1]
        c = tets[i, 2]
        d = tets[i, 3]
        det, s = _orient_filter_one(
            points[a, 0], points[a, 1], points[a, 2],
            points[b, 0], points[b, 1], points[b, 2],
            points[c, 0], points[c, 1], points[c, 2],
            points[d, 0], points[d, 1], points[d, 2],
        )
        dets[i] = det
        signs[i] = s


@nb.njit(cache=True, nogil=True, parallel=True)
def _orient_filter_tets_parallel(points, tets, dets, signs, n_chunks, chunk_counts):
    """Parallel filter over chunks of tets. chunk_counts[c] = (#unknown, #negative, #zero)."""
    m = tets.shape[0]
    size = (m + n_chunks - 1) // n_chunks
    for c in nb.prange(n_chunks):
        lo = c * size
        hi = min(m, lo + size)
        n_unk = 0
        n_neg = 0
        n_zero = 0
        for i in range(lo, hi):
            a = tets[i, 0]
            b = tets[i, 1]
            cc = tets[i, 2]
            d = tets[i, 3]
            det, s = _orient_filter_one(
                points[a, 0], points[a, 1], points[a, 2],
                points[b, 0], points[b, 1], points[b, 2],
                points[cc, 0], points[cc, 1], points[cc, 2],
                points[d, 0], points[d, 1], points[d, 2],
            )
            dets[i] = det
            signs[i] = s
            if s == SIGN_UNKNOWN:
                n_unk += 1
            elif s == -1:
                n_neg += 1
            elif s == SIGN_ZERO_CERTIFIED:
                n_zero += 1
        chunk_counts[c, 0] = n_unk
        chunk_counts[c, 1] = n_neg
        chunk_counts[c, 2] = n_zero


# ---------------------------------------------------------------------------- stage 2: expansions
@nb.njit(cache=True, nogil=True)
def _two_sum(a, b):
    x = a + b
    bv = x - a
    av = x - bv
    br = b - bv
    ar = a - av
    return x, ar + br


@nb.njit(cache=True, nogil=True)
def _fast_two_sum(a, b):
    """Requires |a| >= |b| (or a == 0)."""
    x = a + b
    bv = x - a
    return x, b - bv


@nb.njit(cache=True, nogil=True)
def _two_diff(a, b):
    x = a - b
    bv = a - x
    av = x + bv
    br = bv - b
    ar = a - av
    return x, ar + br


@nb.njit(cache=True, nogil=True)
def _split(a):
    c = _SPLITTER * a
    abig = c - a
    ahi = c - abig
    return ahi, a - ahi


@nb.njit(cache=True, nogil=True)
def _two_product_presplit(a, b, bhi, blo):
    x = a * b
    ahi, alo = _split(a)
    err1 = x - ahi * bhi
    err2 = err1 - alo * bhi
    err3 = err2 - ahi * blo
    return x, alo * blo - err3


@nb.njit(cache=True, nogil=True)
def _scale_expansion(elen, e, b, h):
    """h = e * b exactly (Shewchuk's Scale-Expansion-Zeroelim). Returns len(h) (>= 1)."""
    bhi, blo = _split(b)
    q, hh = _two_product_presplit(e[0], b, bhi, blo)
    k = 0
    if hh != 0.0:
        h[k] = hh
        k += 1
    for i in range(1, elen):
        p1, p0 = _two_product_presplit(e[i], b, bhi, blo)
        s, hh = _two_sum(q, p0)
        if hh != 0.0:
            h[k] = hh
            k += 1
        q, hh = _fast_two_sum(p1, s)
        if hh != 0.0:
            h[k] = hh
            k += 1
    if q != 0.0 or k == 0:
        h[k] = q
        k += 1
    return k


@nb.njit(cache=True, nogil=True)
def _expansion_sum(elen, e, flen, f, h, g):
    """h = e + f exactly (Shewchuk's Fast-Expansion-Sum-Zeroelim; g is scratch of size
    elen + flen). Returns len(h) (>= 1)."""
    # merge by nondecreasing magnitude
    i = 0
    j = 0
    n = 0
    while i < elen and j < flen:
        if abs(e[i]) <= abs(f[j]):
            g[n] = e[i]
            i += 1
        else:
            g[n] = f[j]
            j += 1
        n += 1
    while i < elen:
        g[n] = e[i]
        i += 1
        n += 1
    while j < flen:
        g[n] = f[j]
        j += 1
        n += 1
    if n == 1:
        h[0] = g[0]
        return 1
    q, hh = _fast_two_sum(g[1], g[0])
    k = 0
    if hh != 0.0:
        h[k] = hh
        k += 1
    for t in range(2, n):
        q, hh = _two_sum(q, g[t])
        if hh != 0.0:
            h[k] = hh
            k += 1
    if q != 0.0 or k == 0:
        h[k] = q
        k += 1
    return k


@nb.njit(cache=True, nogil=True)
def _diff_expansion(a, b, out):
    """out = a - b as a zero-eliminated expansion of 1 or 2 components; returns its length."""
    x, y = _two_diff(a, b)
    if y != 0.0:
        out[0] = y
        out[1] = x
        return 2
    out[0] = x
    return 1


@nb.njit(cache=True, nogil=True)
def _product_expansion(elen, e, flen, f, h, s1, s2, g):
    """h = e * f exactly for expansions e and f (f of at most 2 components); s1, s2, g scratch."""
    n1 = _scale_expansion(elen, e, f[0], s1)
    if flen == 1:
        h[:n1] = s1[:n1]
        return n1
    n2 = _scale_expansion(elen, e, f[1], s2)
    return _expansion_sum(n1, s1, n2, s2, h, g)


@nb.njit(cache=True, nogil=True)
def _in_expansion_range(x):
    ax = abs(x)
    return x == 0.0 or (_EXPANSION_MIN_ABS <= ax <= _EXPANSION_MAX_ABS)


@nb.njit(cache=True, nogil=True)
def _orient_exact_one(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):
    """Exact sign of det[b-a, c-a, d-a] by expansion arithmetic, or SIGN_NEEDS_BIGINT when a
    coordinate is outside the range where that arithmetic is exact (or not finite)."""
    ok = (_in_expansion_range(ax) and _in_expansion_range(ay) and _in_expansion_range(az)
          and _in_expansion_range(bx) and _in_expansion_range(by) and _in_expansion_range(bz)
          and _in_expansion_range(cx) and _in_expansion_range(cy) and _in_expansion_range(cz)
          and _in_expansion_range(dx) and _in_expansion_range(dy) and _in_expansion_range(dz))
    if not ok:
        return SIGN_NEEDS_BIGINT
    # rows u = b - a, v = c - a, w = d - a; each entry an expansion of <= 2 components
    diff = np.empty((9, 2))
    dlen = np.empty(9, dtype=np.int64)
    dlen[0] = _diff_expansion(bx, ax, diff[0])
    dlen[1] = _diff_expansion(by, ay, diff[1])
    dlen[2] = _diff_expansion(bz, az, diff[2])
    dlen[3] = _diff_expansion(cx, ax, diff[3])
    dlen[4] = _diff_expansion(cy, ay, diff[4])
    dlen[5] = _diff_expansion(cz, az, diff[5])
    dlen[6] = _diff_expansion(dx, ax, diff[6])
    dlen[7] = _diff_expansion(dy, ay, diff[7])
    dlen[8] = _diff_expansion(dz, az, diff[8])
    s1 = np.empty(64)
    s2 = np.empty(64)
    g = np.empty(192)
    p = np.empty(8)
    q = np.empty(8)
    minor = np.empty(16)
    term = np.empty(64)
    acc = np.empty(192)
    acc2 = np.empty(192)
    nacc = 1
    acc[0] = 0.0
    # det = u . (v x w) = sum_k u_k * (v_{k+1} w_{k+2} - v_{k+2} w_{k+1})
    for k in range(3):
        k1 = (k + 1) % 3
        k2 = (k + 2) % 3
        n_p = _product_expansion(dlen[3 + k1], diff[3 + k1], dlen[6 + k2], diff[6 + k2],
                                 p, s1, s2, g)
        n_q = _product_expansion(dlen[3 + k2], diff[3 + k2], dlen[6 + k1], diff[6 + k1],
                                 q, s1, s2, g)
        for t in range(n_q):
            q[t] = -q[t]
        n_m = _expansion_sum(n_p, p, n_q, q, minor, g)
        n_t = _product_expansion(n_m, minor, dlen[k], diff[k], term, s1, s2, g)
        nacc = _expansion_sum(nacc, acc, n_t, term, acc2, g)
        acc[:nacc] = acc2[:nacc]
    top = acc[nacc - 1]
    if top > 0.0:
        return 1
    if top < 0.0:
        return -1
    return 0


#: The exact stage for one tet, for numba kernels elsewhere in the package (the walk's point
#: location): ``orient_exact_one(ax, ..., dz)`` -> the sign of det[b-a, c-a, d-a] (+1, -1, 0) by
#: expansion arithmetic, or ``SIGN_NEEDS_BIGINT`` for coordinates outside its exact range.
orient_exact_one = _orient_exact_one


@nb.njit(cache=True, nogil=True, parallel=True)
def _orient_exact_tets(points, tets, idx, out):
    """Exact stage for the tets idx; out[j] = sign of tet idx[j] or SIGN_NEEDS_BIGINT."""
    for j in nb.prange(idx.shape[0]):
        i = idx[j]
        a = tets[i, 0]
        b = tets[i, 1]
        c = tets[i, 2]
        d = tets[i, 3]
        out[j] = _orient_exact_one(
            points[a, 0], points[a, 1], points[a, 2],
            points[b, 0], points[b, 1], points[b, 2],
            points[c, 0], points[c, 1], points[c, 2],
            points[d, 0], points[d, 1], points[d, 2],
        )


# ---------------------------------------------------------------------------- stage 3: integers
def orient3d_exact(a, b, c, d) -> int:
    """Exact sign of det[b - a, c - a, d - a] for float64 points, in Python integers.

    Every finite float64 is ``n / 2^k`` with integers n, k >= 0; the twelve coordinates are
    scaled by the largest ``2^k`` to integers, which multiplies the determinant by a positive
    factor and keeps its sign.

    Parameters
    ----------
    a, b, c, d : (3,) float64

    Returns
    -------
    int
        +1, -1 or 0.

    Raises
    ------
    ValueError
        If a coordinate is NaN or infinite.
    """
    vals = [float(x) for p in (a, b, c, d) for x in p]
    if len(vals) != 12:
        raise ValueError("orient3d_exact takes four 3-vectors")
    if not all(math.isfinite(x) for x in vals):
        raise ValueError("orient3d_exact: a coordinate is NaN or infinite; the orientation of "
                         "such a tet is undefined (check the deformation for a blow-up)")
    ratios = [x.as_integer_ratio() for x in vals]
    den = max(r[1] for r in ratios)
    ints = [n * (den // dd) for n, dd in ratios]
    a0, a1, a2 = ints[0:3]
    u0, u1, u2 = ints[3] - a0, ints[4] - a1, ints[5] - a2
    v0, v1, v2 = ints[6] - a0, ints[7] - a1, ints[8] - a2
    w0, w1, w2 = ints[9] - a0, ints[10] - a1, ints[11] - a2
    det = u0 * (v1 * w2 - v2 * w1) + u1 * (v2 * w0 - v0 * w2) + u2 * (v0 * w1 - v1 * w0)
    return (det > 0) - (det < 0)


# ---------------------------------------------------------------------------- public layer
def orient3d(a, b, c, d) -> int:
    """Exact sign of ``det[b - a, c - a, d - a]`` (positive: d is on the left of the oriented
    triangle a, b, c seen as in the TetMesh convention).

    Parameters
    ----------
    a, b, c, d : (3,) float64

    Returns
    -------
    int
        +1, -1 or 0, exact for every finite input.
    """
    v = [float(x) for p in (a, b, c, d) for x in p]
    if len(v) != 12:
        raise ValueError("orient3d takes four 3-vectors")
    _, s = _orient_filter_one(*v)
    if s == 1 or s == -1:
        return int(s)
    if s == SIGN_ZERO_CERTIFIED:
        return 0
    s = _orient_exact_one(*v)
    if s != SIGN_NEEDS_BIGINT:
        return int(s)
    return orient3d_exact(a, b, c, d)


def _n_chunks(m: int) -> int:
    return max(1, min(256, m // 8192))


def _resolve_unknown(points, tets, signs, unknown):
    """Exact stages 2 and 3 for the tets ``unknown``; writes their signs in place. Returns the
    number decided by Python integers."""
    if len(unknown) == 0:
        return 0
    out = np.empty(len(unknown), dtype=np.int8)
    _orient_exact_tets(points, tets, unknown.astype(np.int64), out)
    big = np.flatnonzero(out == SIGN_NEEDS_BIGINT)
    for j in big:
        a, b, c, d = points[tets[unknown[j]]]
        out[j] = orient3d_exact(a, b, c, d)
    signs[unknown] = out
    return len(big)


def orient_tets(points: np.ndarray, tets: np.ndarray, *, parallel: bool = True):
    """Exact orientation sign of every tet.

    Parameters
    ----------
    points : (n, 3) float64
    tets : (m, 4) int
    parallel : bool
        Run the filter and the exact stage with numba threads.

    Returns
    -------
    signs : (m,) int8
        +1 positive, -1 inverted, 0 degenerate (exactly zero volume).
    dets : (m,) float64
        The floating-point determinant ``det[p1-p0, p2-p0, p3-p0]`` (6 x signed volume).
    n_fallback : int
        How many tets the filter could not certify (decided by the exact stages).

    Raises
    ------
    ValueError
        If a tet the filter cannot decide has a NaN or infinite coordinate.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    tets = np.ascontiguousarray(tets)
    if tets.dtype not in (np.int32, np.int64):
        tets = tets.astype(np.int64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {points.shape}")
    if tets.ndim != 2 or tets.shape[1] != 4:
        raise ValueError(f"tets must have shape (m, 4), got {tets.shape}")
    m = len(tets)
    if m and (tets.min() < 0 or tets.max() >= len(points)):
        raise ValueError("tets index points out of range")
    dets = np.empty(m, dtype=np.float64)
    signs = np.empty(m, dtype=np.int8)
    if m == 0:
        return signs, dets, 0
    if parallel:
        n_chunks = _n_chunks(m)
        counts = np.zeros((n_chunks, 3), dtype=np.int64)
        _orient_filter_tets_parallel(points, tets, dets, signs, n_chunks, counts)
        n_unknown, _, n_zero = counts.sum(axis=0)
    else:
        _orient_filter_tets(points, tets, dets, signs)
        n_unknown = n_zero = 1
    unknown = np.flatnonzero(signs == SIGN_UNKNOWN) if n_unknown else np.empty(0, np.int64)
    if n_zero:
        signs[signs == SIGN_ZERO_CERTIFIED] = 0
    if parallel:
        _resolve_unknown(points, tets, signs, unknown)
    else:
        for i in unknown:
            a, b, c, d = points[tets[i]]
            signs[i] = orient3d(a, b, c, d)
    return signs, dets, len(unknown)

"""The k-DOP of the constrained faces: the ray cull (a half-line that misses it hits nothing) and
the early-exit masks (a walk beyond one of its planes, moving away, has nothing left to hit)."""
from __future__ import annotations

import numba as nb
import numpy as np
from numba import prange

from .walk_signs import _JIT, _is_f32, _two_sum


# ----------------------------------------------------------------------------- k-DOP ray cull
# A ray whose forward half-line misses a convex bound of the constrained faces hits none of them.
# The bound is the 26-plane k-DOP of their vertices (Klosowski, Held, Mitchell, Sowizral and
# Zikan, "Efficient collision detection using bounding volume hierarchies of k-DOPs", IEEE TVCG
# 4(1), 1998): the slabs lo_p <= n_p . x <= hi_p for the 13 directions below, all with entries
# in {-1, 0, 1}, so n_p . x costs at most two additions.  The test is conservative: the slabs are
# widened by a margin far above every rounding involved (``_kdop_bounds``), a slab the ray is
# nearly parallel to is skipped, and a ray is only culled when the slab intervals are disjoint.
# Culled rays are therefore rays whose true line stays far (relative to the walk's rounding)
# from every constrained face, for which the walk would report a miss too.
N_KDOP = 13
_KDOP_DIRS = np.array(((1, 0, 0), (0, 1, 0), (0, 0, 1),
                       (1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1),
                       (1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1), (0, 1, -1)),
                      dtype=np.float64)
#: a diagonal slab is skipped when |n . d| <= this times |d|_1 (its computed n . d then has a
#: relative error above 2^-40, see ``_kdop_miss``)
_KDOP_PARALLEL = 2.0**-12


@nb.njit(**_JIT)
def _kdop_dot(p, x, y, z):
    """n_p . (x, y, z) for the direction p of ``_KDOP_DIRS`` (at most two roundings)."""
    if p == 0:
        return x
    if p == 1:
        return y
    if p == 2:
        return z
    if p == 3:
        return (x + y) + z
    if p == 4:
        return (x + y) - z
    if p == 5:
        return (x - y) + z
    if p == 6:
        return (y + z) - x
    if p == 7:
        return x + y
    if p == 8:
        return x - y
    if p == 9:
        return x + z
    if p == 10:
        return x - z
    if p == 11:
        return y + z
    return y - z


@nb.njit(cache=True, error_model="numpy")
def _kdop_bounds(pts, sv, rel_margin, origin_scale, out):
    """out[:13] = lo_p - m, out[13:] = hi_p + m over the points sv (layout ids).

    m = rel_margin * max(S, origin_scale) with S = max |x| + |y| + |z| over those points: every
    n_p . x is computed with an absolute error of at most 2^-52 S, far below m.
    """
    S = 0.0
    for p in range(N_KDOP):
        out[p] = np.inf
        out[N_KDOP + p] = -np.inf
    for q in range(len(sv)):
        v = sv[q]
        x = np.float64(pts[v, 0])
        y = np.float64(pts[v, 1])
        z = np.float64(pts[v, 2])
        S = max(S, abs(x) + abs(y) + abs(z))
        for p in range(N_KDOP):
            w = _kdop_dot(p, x, y, z)
            out[p] = min(out[p], w)
            out[N_KDOP + p] = max(out[N_KDOP + p], w)
    m = rel_margin * max(S, origin_scale)
    for p in range(N_KDOP):
        out[p] -= m
        out[N_KDOP + p] += m


@nb.njit(**_JIT)
def _kdop_offsets(ox, oy, oz, KD, AB):
    """AB[p] = lo_p - n_p . o and AB[13 + p] = hi_p - n_p . o: the k-DOP seen from origin o
    (computed once per distinct origin)."""
    for p in range(N_KDOP):
        on = _kdop_dot(p, ox, oy, oz)
        AB[p] = KD[p] - on
        AB[N_KDOP + p] = KD[N_KDOP + p] - on


@nb.njit(**_JIT)
def _kdop_exact_zero(p, x, y, z):
    """Given fl(n_p . (x, y, z)) == 0: whether n_p . (x, y, z) is exactly 0.  A sum of two
    floats rounds to 0 only when it is 0; for three terms, when the first sum is exact."""
    if p < 3 or p >= 7:
        return True
    a = x if p != 6 else y
    b = (y if p == 3 or p == 4 else -y) if p != 6 else z
    _, e = _two_sum(a, b)
    return e == 0.0


@nb.njit(**_JIT)
def _kdop_miss(dx, dy, dz, AB):
    """True when the half-line o + t d (t >= 0) certainly misses the widened k-DOP; AB is that
    k-DOP seen from o (``_kdop_offsets``).

    Per slab, the interval of t inside it is intersected with [0, inf).  Why a cull is safe:
    for an axis slab n . d is exact; for a diagonal one it is used only when |fl(n . d)| >
    2^-12 |d|_1, so its relative error is below 2^-40.  Every computed interval end is then
    within a relative 2^-39 (plus 2^-52 |o|_1 / |n . d| from n . o) of the true one, while a
    ray that meets the unwidened k-DOP at t* lies inside each widened slab over
    [t* - m / |n . d|, t* + m / |n . d|]; with m >= 2^-30 max(S, |o|_1) the errors are below a
    hundredth of that, so such a ray is never culled.  A slab skipped as near-parallel only
    enlarges the bound.  An exactly parallel slab (n . d == 0, which a computed 0 proves for
    sums of two floats, and for three when the first sum is exact) is a plain inside test.
    Cost: its 13 divisions dominate it.
    """
    te = 0.0
    tx = np.inf
    lim = _KDOP_PARALLEL * (abs(dx) + abs(dy) + abs(dz))
    for p in range(N_KDOP):
        dn = _kdop_dot(p, dx, dy, dz)
        a = AB[p]
        b = AB[N_KDOP + p]
        if dn == 0.0 and _kdop_exact_zero(p, dx, dy, dz):
            if a > 0.0 or b < 0.0:
                return True  # exactly parallel to the slab and outside it
            continue
        if p < 3:
            if abs(dn) < 1e-200:
                continue
        elif abs(dn) <= lim:
            continue
        inv = 1.0 / dn
        ta = a * inv
        tb = b * inv
        if ta > tb:
            ta, tb = tb, ta
        if ta > te:
            te = ta
        if tb < tx:
            tx = tb
        if te > tx:
            return True
    return False



# ----------------------------------------------------------------------------- early exit
# A ray that is strictly beyond one of the 26 planes of the constrained faces' k-DOP (the axis
# planes of their bounding box and the 20 diagonal planes, directions ``_KDOP_DIRS``), and does
# not move back towards it, has nothing left to hit.  Per vertex (per frame), bit 2p is set when
# n_p . v lies above the slab p and bit 2p + 1 when below it; per tet face, the AND over its
# three vertices; per ray, bit 2p when n_p . d >= 0 and bit 2p + 1 when n_p . d <= 0 (each only
# when certain).  A walk entering a tet through a face with ``mask & rmask != 0`` pierces that
# face at a convex combination of its vertices, so beyond the plane, and stays beyond it: a
# miss.  The slabs are widened far beyond every rounding (``BOX_MARGIN``), so the rule holds for
# the rays the walk's rounded signs describe, in either precision.
#: widening of the planes of the early-exit masks, relative to the largest |coordinate| (times
#: 3 for the diagonal planes): float64 and float32 walks (their projections round at 2^-53 and
#: 2^-24 of that)
BOX_MARGIN = 2.0**-30
BOX_MARGIN_F32 = 2.0**-16
#: a ray's diagonal bit is set only when |fl(n . d)| exceeds this times |d|_1 (or n . d is
#: exactly 0): the sign of n . d is then certain
_DIR_SIGN_TOL = 2.0**-50


@nb.njit(**_JIT)
def _ray_cull_mask(dx, dy, dz):
    """Bits 2p / 2p + 1: n_p . d >= 0 / <= 0 for the 13 k-DOP directions (certainly)."""
    m = np.uint32(0)
    lim = _DIR_SIGN_TOL * (abs(dx) + abs(dy) + abs(dz))
    for p in range(N_KDOP):
        dn = _kdop_dot(p, dx, dy, dz)
        if p < 3:
            up = dn >= 0.0
            down = dn <= 0.0
        else:
            zero = dn == 0.0 and _kdop_exact_zero(p, dx, dy, dz)
            up = zero or dn > lim
            down = zero or dn < -lim
        if up:
            m |= np.uint32(1) << np.uint32(2 * p)
        if down:
            m |= np.uint32(2) << np.uint32(2 * p)
    return m


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _vertex_masks(pts, sv, vm):
    """vm[v] (n,) uint32: the k-DOP planes vertex v lies beyond (see above); the k-DOP is that of
    the points sv (the vertices of the constrained faces), widened by BOX_MARGIN (f64) or
    BOX_MARGIN_F32 times the largest |coordinate| of pts (3 times that on the diagonals): far
    above the walk's rounding, so a ray the walk's signs send through a face whose three
    vertices share a bit passes far from every constrained face.  A face's bits are the AND of
    its vertices' (the walk forms it from the ids of the face it enters through).  No points:
    all zero."""
    n = pts.shape[0]
    vm[:] = 0
    if len(sv) > 0:
        lo = np.full(N_KDOP, np.inf)
        hi = np.full(N_KDOP, -np.inf)
        for q in range(len(sv)):
            x = np.float64(pts[sv[q], 0])
            y = np.float64(pts[sv[q], 1])
            z = np.float64(pts[sv[q], 2])
            for p in range(N_KDOP):
                w = _kdop_dot(p, x, y, z)
                lo[p] = min(lo[p], w)
                hi[p] = max(hi[p], w)
        amax = 0.0
        for v in range(n):
            for a in range(3):
                amax = max(amax, abs(np.float64(pts[v, a])))
        wid = (BOX_MARGIN_F32 if _is_f32(pts) else BOX_MARGIN) * amax
        for p in range(N_KDOP):
            wp = wid if p < 3 else 3.0 * wid
            lo[p] -= wp
            hi[p] += wp
        for v in prange(n):
            x = np.float64(pts[v, 0])
            y = np.float64(pts[v, 1])
            z = np.float64(pts[v, 2])
            mk = np.uint32(0)
            for p in range(N_KDOP):
                w = _kdop_dot(p, x, y, z)
                if w > hi[p]:
                    mk |= np.uint32(1) << np.uint32(2 * p)
                if w < lo[p]:
                    mk |= np.uint32(2) << np.uint32(2 * p)
            vm[v] = mk

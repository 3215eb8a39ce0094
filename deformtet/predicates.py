"""Exact orientation predicate for tetrahedra.

``orient3d`` decides the sign of ``det[b - a, c - a, d - a]`` exactly. A numba floating-point
filter decides almost every tet; the ones it cannot certify go to an exact fallback in integer
arithmetic (every float64 is an integer times a power of two, so the determinant of the
translated coordinates is computed exactly by Python's arbitrary-precision integers).

The filter is Shewchuk's static error bound for orient3d ("Adaptive Precision Floating-Point
Arithmetic and Fast Robust Geometric Predicates", Discrete Comput. Geom. 18, 1997):
``|det| > (7 + 56 eps) * eps * permanent`` with eps = 2^-53 and ``permanent`` the determinant
expansion with every product taken in absolute value. When it holds, the floating-point sign is
the exact sign.
"""
from __future__ import annotations

from fractions import Fraction

import numba as nb
import numpy as np

_EPS = 2.0**-53
#: Shewchuk's ``o3derrboundA``.
O3D_ERRBOUND_A = (7.0 + 56.0 * _EPS) * _EPS


@nb.njit(cache=True, nogil=True)
def _orient_filter_one(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):
    """Return (det, +1/-1 certified sign or 0 when uncertain). det of [b-a, c-a, d-a]."""
    # Shewchuk's orient3d is written for (a-d, b-d, c-d); det[b-a, c-a, d-a] = -that.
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
    det = adz * (bdxcdy - cdxbdy) + bdz * (cdxady - adxcdy) + cdz * (adxbdy - bdxady)
    perm = (
        (abs(bdxcdy) + abs(cdxbdy)) * abs(adz)
        + (abs(cdxady) + abs(adxcdy)) * abs(bdz)
        + (abs(adxbdy) + abs(bdxady)) * abs(cdz)
    )
    bound = O3D_ERRBOUND_A * perm
    det = -det
    if det > bound:
        return det, 1
    if -det > bound:
        return det, -1
    if perm == 0.0:
        # every product is exactly zero, so the determinant is exactly zero
        return det, 2
    return det, 0


@nb.njit(cache=True, nogil=True)
def _orient_filter_tets(points, tets, dets, signs):
    """Filtered orientation of every tet. signs: +1, -1 certified; 2 exactly zero; 0 unknown."""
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


def orient3d_exact(a, b, c, d) -> int:
    """Exact sign of det[b - a, c - a, d - a] for float64 points, by rational arithmetic.

    Parameters
    ----------
    a, b, c, d : (3,) float64

    Returns
    -------
    int
        +1, -1 or 0.
    """
    fa = [Fraction(float(v)) for v in a]
    u = [Fraction(float(v)) - w for v, w in zip(b, fa)]
    v = [Fraction(float(x)) - w for x, w in zip(c, fa)]
    w = [Fraction(float(x)) - y for x, y in zip(d, fa)]
    det = (
        u[0] * (v[1] * w[2] - v[2] * w[1])
        - u[1] * (v[0] * w[2] - v[2] * w[0])
        + u[2] * (v[0] * w[1] - v[1] * w[0])
    )
    return (det > 0) - (det < 0)


def orient_tets(points: np.ndarray, tets: np.ndarray):
    """Exact orientation sign of every tet.

    Parameters
    ----------
    points : (n, 3) float64
    tets : (m, 4) int

    Returns
    -------
    signs : (m,) int8
        +1 positive, -1 inverted, 0 degenerate (exactly zero volume).
    dets : (m,) float64
        The floating-point determinant (6 x signed volume).
    n_fallback : int
        How many tets the filter could not certify and the exact fallback decided.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    tets = np.ascontiguousarray(tets, dtype=np.int64)
    m = len(tets)
    dets = np.empty(m, dtype=np.float64)
    signs = np.empty(m, dtype=np.int8)
    if m:
        _orient_filter_tets(points, tets, dets, signs)
    unknown = np.flatnonzero(signs == 0)
    signs[signs == 2] = 0  # the filter proved these exactly zero
    for i in unknown:
        a, b, c, d = points[tets[i]]
        signs[i] = orient3d_exact(a, b, c, d)
    return signs, dets, len(unknown)

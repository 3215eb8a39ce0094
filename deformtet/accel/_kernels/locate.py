"""Point location (a visibility walk with a brute-force fallback) and small per-frame kernels:
the float32 orientation codes, points translated to an origin, the eye's clearance of its tet,
bounds."""
from __future__ import annotations

import numba as nb
import numpy as np
from numba import prange

from ...exact.predicates import SIGN_NEEDS_BIGINT
from ...exact.predicates import orient_exact_one as _orient_exact_one
from ...exact.predicates import orient_filter_one as _orient_filter_one
from .walk_signs import _FVA, _JIT, _U1, _U2, _U3, _U8


# ----------------------------------------------------------------------------- point location
@nb.njit(**_JIT)
def _outside_face(pts, R, t, f, qx, qy, qz):
    """1 when q lies strictly on the outer side of local face f of tet t, 0 when not, -1 when
    the exact stage cannot decide (coordinates outside its range).  Exact: the filter first,
    then expansion arithmetic where the filter is not certain, so a point a hair off a face is
    put on its true side (the walk decides with exact signs too)."""
    ia = R[t, _FVA[f, 0]]
    ib = R[t, _FVA[f, 1]]
    ic = R[t, _FVA[f, 2]]
    ax, ay, az = pts[ia, 0], pts[ia, 1], pts[ia, 2]
    bx, by, bz = pts[ib, 0], pts[ib, 1], pts[ib, 2]
    cx, cy, cz = pts[ic, 0], pts[ic, 1], pts[ic, 2]
    _, s = _orient_filter_one(ax, ay, az, bx, by, bz, cx, cy, cz, qx, qy, qz)
    if s == 0:  # undecided by the filter
        s = _orient_exact_one(ax, ay, az, bx, by, bz, cx, cy, cz, qx, qy, qz)
        if s == SIGN_NEEDS_BIGINT:
            return -1
    return 1 if s == 1 else 0


@nb.njit(**_JIT)
def _locate_one(R, NB, pts, qx, qy, qz, t, max_steps, seed):
    """Stochastic visibility walk (Devillers, Pion and Teillaud, "Walking in a triangulation",
    2002) with exact steps.  Returns (tet, status): 0 found, 1 left the domain (through a
    boundary face; in a non-convex, deformed domain the point may still be inside), 2 step cap,
    3 a side the exact stage cannot decide."""
    rng = np.uint64(seed) * np.uint64(6364136223846793005) + np.uint64(1442695040888963407)
    prev = -1
    for _ in range(max_steps):
        rng = rng * np.uint64(6364136223846793005) + np.uint64(1442695040888963407)
        r = np.int64((rng >> np.uint64(33)) & np.uint64(3))
        moved = False
        for kk in range(4):
            f = (r + kk) & 3
            u = NB[t, f]
            if u == prev and u >= 0:
                continue  # q is inside the face we came through
            side = _outside_face(pts, R, t, f, qx, qy, qz)
            if side < 0:
                return t, 3
            if side == 1:
                if u < 0:
                    return t, 1
                prev = t
                t = u
                moved = True
                break
        if not moved:
            return t, 0
    return t, 2


@nb.njit(**_JIT)
def _locate_points(R, NB, pts, q, start, max_steps, out_tet, out_status):
    """Locate points one after another, each walk starting where the previous one ended."""
    t = start
    for i in range(q.shape[0]):
        t2, st = _locate_one(R, NB, pts, q[i, 0], q[i, 1], q[i, 2], t, max_steps, i)
        out_tet[i] = t2
        out_status[i] = st
        if st == 0:
            t = t2


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _contains_all(R, pts, qx, qy, qz, out):
    """out[t] (int8): 1 when q lies in tet t or on its boundary, 0 when strictly outside one of
    its faces, -1 when a side cannot be decided exactly (the brute-force location fallback)."""
    for t in prange(R.shape[0]):
        code = 1
        for f in range(4):
            side = _outside_face(pts, R, t, f, qx, qy, qz)
            if side == 1:
                code = 0
                break
            if side < 0:
                code = -1
        out[t] = code


# ----------------------------------------------------------------------------- float32 check
@nb.njit(**_JIT)
def _orient_codes_f32(R2, P32, codes):
    """codes[t] = filtered orientation code of tet t over the float32 vertices P32.

    The float32 coordinates are exact float64 numbers, so this is the orientation of the mesh the
    float32 walk actually walks: +1 / -1 certified, 2 exactly zero, 0 undecided by the filter
    (``exact.predicates.orient_filter_one``).  Returns the number of tets not certified positive.
    Flat arrays with unsigned indices, as in the walk; serial: a parallel loop paid off only on
    an idle machine (``docs/perf-log.md``).
    """
    R = R2.ravel()
    P = P32.ravel()
    m = R2.shape[0]
    n_bad = 0
    for t in range(m):
        rb = np.uint64(t) * _U8
        a = np.uint64(R[rb]) * _U3
        b = np.uint64(R[rb + _U1]) * _U3
        c = np.uint64(R[rb + _U2]) * _U3
        d = np.uint64(R[rb + _U3]) * _U3
        _, s = _orient_filter_one(
            np.float64(P[a]), np.float64(P[a + _U1]), np.float64(P[a + _U2]),
            np.float64(P[b]), np.float64(P[b + _U1]), np.float64(P[b + _U2]),
            np.float64(P[c]), np.float64(P[c + _U1]), np.float64(P[c + _U2]),
            np.float64(P[d]), np.float64(P[d + _U1]), np.float64(P[d + _U2]))
        codes[t] = s
        if s != 1:
            n_bad += 1
    return n_bad


@nb.njit(cache=True, error_model="numpy")
def _translated(P, o):
    """P - o for points P (m, 3) float64 and a point o (3,): the same rounded differences as
    numpy's broadcast subtraction, without its per-row loop of three."""
    out = np.empty_like(P)
    ox, oy, oz = o[0], o[1], o[2]
    for i in range(P.shape[0]):
        out[i, 0] = P[i, 0] - ox
        out[i, 1] = P[i, 1] - oy
        out[i, 2] = P[i, 2] - oz
    return out


@nb.njit(cache=True, error_model="numpy")
def _eye_clear(P, R2, t, e, rel):
    """Whether point e (3,) lies inside tet t (records R2, points P (m, 3) float64) farther from
    each face's plane than ``rel`` times the largest |coordinate| of e and t's vertices (see
    ``culls.eye_clear_of_its_tet``): the cross product, norm and dot product written out
    (small numpy calls would cost more than the test).  Its roundings may differ from numpy's
    by a few units of roundoff, far below the tolerance."""
    amax = max(abs(e[0]), abs(e[1]), abs(e[2]))
    for q in range(4):
        v = R2[t, q]
        amax = max(amax, abs(P[v, 0]), abs(P[v, 1]), abs(P[v, 2]))
    tol = rel * amax
    for k in range(4):
        a = R2[t, _FVA[k, 0]]
        b = R2[t, _FVA[k, 1]]
        c = R2[t, _FVA[k, 2]]
        ux = P[b, 0] - P[a, 0]
        uy = P[b, 1] - P[a, 1]
        uz = P[b, 2] - P[a, 2]
        vx = P[c, 0] - P[a, 0]
        vy = P[c, 1] - P[a, 1]
        vz = P[c, 2] - P[a, 2]
        nx = uy * vz - uz * vy  # outward
        ny = uz * vx - ux * vz
        nz = ux * vy - uy * vx
        nn = np.sqrt(nx * nx + ny * ny + nz * nz)
        dist = -(nx * (e[0] - P[a, 0]) + ny * (e[1] - P[a, 1]) + nz * (e[2] - P[a, 2])) / nn
        if not nn > 0.0 or dist <= tol:
            return False
    return True


@nb.njit(cache=True, error_model="numpy")
def _bounds_absmax(P):
    """(min corner, max corner, max |coordinate|) of an (n, 3) point array, one pass."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(P.shape[0]):
        for k in range(3):
            x = np.float64(P[i, k])
            if x < lo[k]:
                lo[k] = x
            if x > hi[k]:
                hi[k] = x
    amax = 0.0
    for k in range(3):
        amax = max(amax, abs(lo[k]), abs(hi[k]))
    return lo, hi, amax

"""Private numba kernels of the watertight tet walk (see ``docs/walk.md``).

Geometry of one ray (Woop, Benthin and Wald, "Watertight Ray/Triangle Intersection", JCGT 2(1),
2013): translate every vertex to the ray origin, permute the axes so that the largest direction
component is ``kz`` (swapping ``kx``/``ky`` when it is negative, which keeps the frame
right-handed), and shear so that the ray becomes the +z axis.  The 2D position ``(X, Y)`` of a
vertex is then a deterministic function of that vertex and the ray only, so every tet that shares
a vertex sees bit-identical numbers.

The walk decides everything from the sign of one 2D edge function per edge,
``E(a, b) = X_a * Y_b - Y_a * X_b`` (twice the signed area of the origin and the projected edge),
which is the Plücker side product of the ray and the edge up to a positive factor (a scalar triple
product ``d . ((a - o) x (b - o))`` in the sheared frame):

- it is evaluated with the lower global vertex index first and negated otherwise, so the two tets
  of a face and all tets around an edge use the same value;
- its sign is exact for the projected (floating-point) positions: a floating-point filter
  certifies almost every sign; the rest are decided with error-free products (Dekker / Shewchuk
  expansions) -- for the float32 path the projected coordinates are float32, so the float64
  products are exact and no filter is needed;
- an exactly zero sign (a ray through a vertex or along an edge) is broken by one symbolic
  perturbation of the ray, moving its 2D position to ``(eps, eps^2)``: the sign becomes the sign of
  ``Y_a - Y_b``, then of ``X_b - X_a``; an edge projecting to a single point gets +1 in canonical
  order (no face containing it can be pierced, so that choice never matters).

With these signs every face is either pierced by the (perturbed) ray or not, identically from
both sides, and a tet entered through a pierced face has exactly one other pierced face (the
signed count of projected faces covering a point is zero for any four points).  The exit face
is found from at most two signs of edges from the apex, so the walk cannot get stuck and cannot
step back; a step cap guards against cycles that only a tet inverted by rounding could create.
"""
from __future__ import annotations

import numba as nb
import numpy as np
from numba import prange

from .predicates import _orient_filter_one

#: Static filter bound for the sign of ``fl(a*b - c*d)``: the true value lies within
#: ``ERR_SIDE * (|fl(a*b)| + |fl(c*d)|)`` of the computed one (two product roundings, each at
#: most 2^-53 relative; the factor 3 leaves room for the rounding of the bound itself).
ERR_SIDE = 3.0 * 2.0**-53
_SPLITTER = 134217729.0  # 2^27 + 1, Veltkamp splitting for error-free products

# local vertices of the face opposite each local vertex, outward order (TetMesh.FACE_VERTS)
_FV = ((1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1))
_FVA = np.array(_FV, dtype=np.int64)
# exit role (0 = x, 1 = y, 2 = z) from the bits (sigma(apex, x) < 0) | (sigma(apex, y) < 0) << 1
# | (sigma(apex, z) < 0) << 2; patterns 0 and 7 cannot occur with consistent signs
_EXIT_ROLE = np.array([0, 2, 0, 0, 1, 2, 1, 0], dtype=np.int64)
# _ROLE_SLOT[s, j]: carried slot holding role j of the entry face when slot s holds role x
_ROLE_SLOT = np.array([[(s - j) % 3 for j in range(3)] for s in range(3)], dtype=np.int64)
# _NEXT_SLOTS[s, r]: carried slots of the first two vertices (v, u) of the exit face (v, u, apex)
_NEXT_SLOTS = np.array([[[(s - (r + 2) % 3) % 3, (s - (r + 1) % 3) % 3] for r in range(3)]
                        for s in range(3)], dtype=np.int64)

ST_HIT = 0
ST_MISS = 1
ST_CAP = 2
ST_LOST = 3

_STAR_MAX = 1024  # scratch size of the start search (tets in the stars of four vertices)


# ----------------------------------------------------------------------------- exact 2D sign
@nb.njit(cache=True, inline="always", error_model="numpy")
def _two_prod(a, b):
    x = a * b
    c = _SPLITTER * a
    abig = c - a
    ahi = c - abig
    alo = a - ahi
    c = _SPLITTER * b
    bbig = c - b
    bhi = c - bbig
    blo = b - bhi
    err1 = x - ahi * bhi
    err2 = err1 - alo * bhi
    err3 = err2 - ahi * blo
    return x, alo * blo - err3


@nb.njit(cache=True, inline="always", error_model="numpy")
def _two_sum(a, b):
    x = a + b
    bv = x - a
    av = x - bv
    return x, (a - av) + (b - bv)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _two_diff(a, b):
    x = a - b
    bv = a - x
    av = x + bv
    return x, (a - av) + (bv - b)


@nb.njit(cache=True, error_model="numpy")
def _exact_sign2(ax, ay, bx, by):
    """Exact sign of ax*by - ay*bx (float64 inputs) from a four-term expansion."""
    p1, e1 = _two_prod(ax, by)
    p2, e2 = _two_prod(ay, bx)
    # Shewchuk's Two_Two_Diff: (p1 + e1) - (p2 + e2) = x3 + x2 + x1 + x0, nonoverlapping
    i, x0 = _two_diff(e1, e2)
    j, z0 = _two_sum(p1, i)
    # second Two_One_Diff against p2
    i, x1 = _two_diff(z0, p2)
    x3, x2 = _two_sum(j, i)
    for v in (x3, x2, x1, x0):
        if v > 0.0:
            return 1
        if v < 0.0:
            return -1
    return 0


@nb.njit(cache=True, inline="always", error_model="numpy")
def _perturbed(ax, ay, bx, by):
    """Sign of E(a, b) for the ray moved to (eps, eps^2) when E(a, b) is exactly zero."""
    if ay != by:
        return 1 if ay > by else -1
    if bx != ax:
        return 1 if bx > ax else -1
    return 1


@nb.njit(cache=True, inline="always", error_model="numpy")
def _orient_sign(ax, ay, bx, by, exact32):
    """Never-zero sign of E(a, b) = ax*by - ay*bx for a in canonical (lower-id) position."""
    p1 = ax * by
    p2 = ay * bx
    e = p1 - p2
    if exact32:
        # float32 coordinates: both products are exact in float64 and a single subtraction
        # keeps the exact sign
        if e > 0.0:
            return 1
        if e < 0.0:
            return -1
        return _perturbed(ax, ay, bx, by)
    bound = ERR_SIDE * (abs(p1) + abs(p2))
    if e > bound:
        return 1
    if e < -bound:
        return -1
    s = _exact_sign2(ax, ay, bx, by)
    if s != 0:
        return s
    return _perturbed(ax, ay, bx, by)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _side(ia, ax, ay, ib, bx, by, exact32):
    """sigma(a, b): consistent, antisymmetric, never-zero sign of the ray against edge a->b."""
    if ia < ib:
        return _orient_sign(ax, ay, bx, by, exact32)
    return -_orient_sign(bx, by, ax, ay, exact32)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _side_bl(ia, ax, ay, ib, bx, by, exact32):
    """_side with the canonical swap as selects and one rarely taken branch."""
    sw = ia > ib
    ux = bx if sw else ax
    uy = by if sw else ay
    vx = ax if sw else bx
    vy = ay if sw else by
    p1 = ux * vy
    p2 = uy * vx
    e = p1 - p2
    bound = 0.0 if exact32 else ERR_SIDE * (abs(p1) + abs(p2))
    s = np.int64(e > bound) - np.int64(e < -bound)
    if s == 0:
        s = _orient_sign(ux, uy, vx, vy, exact32)
    return -s if sw else s


@nb.njit(cache=True, inline="always", error_model="numpy")
def _edge_value(ia, ax, ay, ib, bx, by):
    """E(a, b) evaluated in canonical order (the value the hit distance is built from)."""
    if ia < ib:
        return ax * by - ay * bx
    return -(bx * ay - by * ax)


# ----------------------------------------------------------------------------- ray frame
@nb.njit(cache=True, inline="always", error_model="numpy")
def _ray_frame(ox, oy, oz, dx, dy, dz):
    """(kx, ky, kz, sx, sy, sz): Woop et al.'s permutation and shear for direction d."""
    ax = abs(dx)
    ay = abs(dy)
    az = abs(dz)
    if ax > ay and ax > az:
        kz = 0
    elif ay > az:
        kz = 1
    else:
        kz = 2
    kx = kz + 1
    if kx == 3:
        kx = 0
    ky = kx + 1
    if ky == 3:
        ky = 0
    dkz = dx if kz == 0 else (dy if kz == 1 else dz)
    if dkz < 0.0:
        kx, ky = ky, kx
    dkx = dx if kx == 0 else (dy if kx == 1 else dz)
    dky = dx if ky == 0 else (dy if ky == 1 else dz)
    return kx, ky, kz, dkx / dkz, dky / dkz, 1.0 / dkz


@nb.njit(cache=True, inline="always", error_model="numpy")
def _xf(pts, v, okx, oky, okz, kx, ky, kz, sx, sy, exact32):
    """Projected 2D position (X, Y) of vertex v in the frame of the ray."""
    az = np.float64(pts[v, kz]) - okz
    X = (np.float64(pts[v, kx]) - okx) - sx * az
    Y = (np.float64(pts[v, ky]) - oky) - sy * az
    if exact32:
        X = np.float64(np.float32(X))
        Y = np.float64(np.float32(Y))
    return X, Y


@nb.njit(cache=True, inline="always", error_model="numpy")
def _zf(pts, v, okz, kz, sz):
    return sz * (np.float64(pts[v, kz]) - okz)


# ----------------------------------------------------------------------------- hit distance
@nb.njit(cache=True, inline="always", error_model="numpy")
def _face_hit(pts, okz, kz, sz, ip, Xp, Yp, iq, Xq, Yq, ir, Xr, Yr):
    """Distance and barycentrics (of p, q, r) of the ray on a pierced face, from edge values."""
    U = _edge_value(iq, Xq, Yq, ir, Xr, Yr)
    V = _edge_value(ir, Xr, Yr, ip, Xp, Yp)
    W = _edge_value(ip, Xp, Yp, iq, Xq, Yq)
    det = U + V + W
    zp = _zf(pts, ip, okz, kz, sz)
    zq = _zf(pts, iq, okz, kz, sz)
    zr = _zf(pts, ir, okz, kz, sz)
    if det == 0.0:  # a face of (numerically) zero projected area: any vertex depth will do
        return (zp + zq + zr) / 3.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0
    inv = 1.0 / det
    t = (U * zp + V * zq + W * zr) * inv
    return t, U * inv, V * inv, W * inv


# ----------------------------------------------------------------------------- start of a ray
@nb.njit(cache=True, inline="always", error_model="numpy")
def _tet_faces(R, pts, t, okx, oky, okz, kx, ky, kz, sx, sy, exact32):
    """Pierced faces of tet t: (exit local face or -1, entry local face or -1, ids, X, Y).

    Six edge signs; a face is pierced when its three edges (outward order) agree: +1 is an
    exit face (its outward normal points along the ray), -1 an entry face.
    """
    i0 = np.int64(R[t, 0])
    i1 = np.int64(R[t, 1])
    i2 = np.int64(R[t, 2])
    i3 = np.int64(R[t, 3])
    X0, Y0 = _xf(pts, i0, okx, oky, okz, kx, ky, kz, sx, sy, exact32)
    X1, Y1 = _xf(pts, i1, okx, oky, okz, kx, ky, kz, sx, sy, exact32)
    X2, Y2 = _xf(pts, i2, okx, oky, okz, kx, ky, kz, sx, sy, exact32)
    X3, Y3 = _xf(pts, i3, okx, oky, okz, kx, ky, kz, sx, sy, exact32)
    s01 = _side(i0, X0, Y0, i1, X1, Y1, exact32)
    s02 = _side(i0, X0, Y0, i2, X2, Y2, exact32)
    s03 = _side(i0, X0, Y0, i3, X3, Y3, exact32)
    s12 = _side(i1, X1, Y1, i2, X2, Y2, exact32)
    s13 = _side(i1, X1, Y1, i3, X3, Y3, exact32)
    s23 = _side(i2, X2, Y2, i3, X3, Y3, exact32)
    ex = -1
    en = -1
    # face 0 = (1, 2, 3), 1 = (0, 3, 2), 2 = (0, 1, 3), 3 = (0, 2, 1)
    if s12 == s23 and s23 == -s13:
        if s12 > 0:
            ex = 0
        else:
            en = 0
    if s03 == -s23 and s03 == -s02:
        if s03 > 0:
            ex = 1
        else:
            en = 1
    if s01 == s13 and s01 == -s03:
        if s01 > 0:
            ex = 2
        else:
            en = 2
    if s02 == -s12 and s02 == -s01:
        if s02 > 0:
            ex = 3
        else:
            en = 3
    return ex, en, (i0, i1, i2, i3), (X0, X1, X2, X3), (Y0, Y1, Y2, Y3)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _face_t(pts, ids, X, Y, f, okz, kz, sz):
    a, b, c = _FV[f]
    t, _, _, _ = _face_hit(pts, okz, kz, sz, ids[a], X[a], Y[a], ids[b], X[b], Y[b],
                           ids[c], X[c], Y[c])
    return t


@nb.njit(cache=True, error_model="numpy")
def _start_search(R, NB, pts, t0, okx, oky, okz, kx, ky, kz, sx, sy, sz, exact32):
    """A tet pierced by the ray whose [t_entry, t_exit] contains 0 (or comes closest).

    Searches the stars of the four vertices of t0 (every tet that shares a vertex with it).
    Returns (tet, exit local face) or (-1, -1).
    """
    cand = np.empty(_STAR_MAX, np.int64)
    nc = 0
    vis = np.empty(_STAR_MAX, np.int64)
    for j in range(4):
        v = R[t0, j]
        # depth-first over the tets containing v, across faces containing v; vis[:nv] is both
        # the visited set and the stack (entries past ``top`` are still to be expanded)
        vis[0] = t0
        nv = 1
        top = 0
        while top < nv:
            t = vis[top]
            top += 1
            for f in range(4):
                if R[t, f] == v:
                    continue  # the face opposite v does not contain v
                u = NB[t, f]
                if u < 0:
                    continue
                if not (R[u, 0] == v or R[u, 1] == v or R[u, 2] == v or R[u, 3] == v):
                    continue
                seen = False
                for q in range(nv):
                    if vis[q] == u:
                        seen = True
                        break
                if seen or nv >= _STAR_MAX:
                    continue
                vis[nv] = u
                nv += 1
        for q in range(nv):
            u = vis[q]
            seen = False
            for r in range(nc):
                if cand[r] == u:
                    seen = True
                    break
            if not seen and nc < _STAR_MAX:
                cand[nc] = u
                nc += 1
    best = -1
    best_f = -1
    best_score = np.inf
    for q in range(nc):
        t = cand[q]
        ex, en, ids, X, Y = _tet_faces(R, pts, t, okx, oky, okz, kx, ky, kz, sx, sy, exact32)
        if ex < 0 or en < 0:
            continue
        t_out = _face_t(pts, ids, X, Y, ex, okz, kz, sz)
        t_in = _face_t(pts, ids, X, Y, en, okz, kz, sz)
        score = max(t_in, 0.0) + max(-t_out, 0.0)
        if score < best_score:
            best_score = score
            best = t
            best_f = ex
            if score == 0.0:
                break
    return best, best_f


# ----------------------------------------------------------------------------- the walk
@nb.njit(cache=True, inline="always", error_model="numpy")
def _walk(R, NB, pts, exact32, okx, oky, okz, kx, ky, kz, sx, sy, sz,
          t, f, steps, step_cap, ignore_tri, cid, cX, cY):
    """Walk from tet t, leaving through its local face f (already known to be the exit).

    cid, cX, cY : (3,) scratch for the carried face.
    Returns (status, tri, tet, local face, t_hit, bary p, q, r, ids p, q, r, steps) where the
    hit face is (p, q, r) in the outward order of ``tet``.
    """
    for j in range(3):
        v = np.int64(R[t, _FVA[f, j]])
        cid[j] = v
        cX[j], cY[j] = _xf(pts, v, okx, oky, okz, kx, ky, kz, sx, sy, exact32)
    code = np.int64(R[t, 4 + f])
    while True:
        # carried (cid[0], cid[1], cid[2]) is the exit face of tet t in t's outward order
        if code < 0:
            tri = -2 - code
            if code == -1:
                return (ST_MISS, -1, t, f, np.inf, 0.0, 0.0, 0.0, cid[0], cid[1], cid[2],
                        steps)
            if tri != ignore_tri:
                th, bp, bq, br = _face_hit(pts, okz, kz, sz, cid[0], cX[0], cY[0], cid[1],
                                           cX[1], cY[1], cid[2], cX[2], cY[2])
                return ST_HIT, tri, t, f, th, bp, bq, br, cid[0], cid[1], cid[2], steps
            # pass through the ignored face: find the tet behind it and our face index there
            u = np.int64(NB[t, f])
            if u < 0:
                return (ST_MISS, -1, t, f, np.inf, 0.0, 0.0, 0.0, cid[0], cid[1], cid[2],
                        steps)
            k = 0
            for q in range(4):
                if NB[u, q] == t:
                    k = q
            t = u
        else:
            t = code >> 2
            k = code & 3
        if steps >= step_cap:
            return ST_CAP, -1, t, k, np.inf, 0.0, 0.0, 0.0, cid[0], cid[1], cid[2], steps
        steps += 1
        # entry face of t: local face k, outward order (x, y, z) = a rotation of the reversed
        # carried face; slot s holds x
        g0 = R[t, _FVA[k, 0]]
        s = np.int64(g0 == cid[1]) + 2 * np.int64(g0 == cid[2])
        px = _ROLE_SLOT[s, 0]
        py = _ROLE_SLOT[s, 1]
        pz = _ROLE_SLOT[s, 2]
        ai = np.int64(R[t, k])
        aX, aY = _xf(pts, ai, okx, oky, okz, kx, ky, kz, sx, sy, exact32)
        # the entry face is pierced with sign -1 in t's outward order; the exit face is
        # (v, u, apex) for the entry edge (u, v) with sigma(apex, u) = -1, sigma(apex, v) = +1
        bx = _side_bl(ai, aX, aY, cid[px], cX[px], cY[px], exact32) < 0
        by = _side_bl(ai, aX, aY, cid[py], cX[py], cY[py], exact32) < 0
        bz = _side_bl(ai, aX, aY, cid[pz], cX[pz], cY[pz], exact32) < 0
        r = _EXIT_ROLE[np.int64(bx) + 2 * np.int64(by) + 4 * np.int64(bz)]
        f = _FVA[k, r]
        p0 = _NEXT_SLOTS[s, r, 0]
        p1 = _NEXT_SLOTS[s, r, 1]
        i0 = cid[p0]
        X0 = cX[p0]
        Y0 = cY[p0]
        i1 = cid[p1]
        X1 = cX[p1]
        Y1 = cY[p1]
        cid[0] = i0
        cX[0] = X0
        cY[0] = Y0
        cid[1] = i1
        cX[1] = X1
        cY[1] = Y1
        cid[2] = ai
        cX[2] = aX
        cY[2] = aY
        code = np.int64(R[t, 4 + f])


@nb.njit(cache=True, inline="always", error_model="numpy")
def _trace_one(R, NB, pts, exact32, ox, oy, oz, dx, dy, dz, t0, step_cap, ignore_tri,
               entry_face, cid, cX, cY):
    """Trace one ray starting in tet t0.

    ``entry_face >= 0``: the ray starts on that local face of t0 and enters t0 through it (shadow
    rays); otherwise the origin is inside (or on the boundary of) t0.
    Returns the tuple of ``_walk`` plus the number of start searches (0/1).
    """
    kx, ky, kz, sx, sy, sz = _ray_frame(ox, oy, oz, dx, dy, dz)
    o = (ox, oy, oz)
    okx = o[kx]
    oky = o[ky]
    okz = o[kz]
    searched = 0
    f = -1
    t = t0
    if entry_face >= 0:
        ex, en, ids, X, Y = _tet_faces(R, pts, t0, okx, oky, okz, kx, ky, kz, sx, sy, exact32)
        if en == entry_face and ex >= 0:
            f = ex
    else:
        ex, en, ids, X, Y = _tet_faces(R, pts, t0, okx, oky, okz, kx, ky, kz, sx, sy, exact32)
        if ex >= 0 and en >= 0:
            f = ex
    if f < 0:
        searched = 1
        t, f = _start_search(R, NB, pts, t0, okx, oky, okz, kx, ky, kz, sx, sy, sz, exact32)
        if t < 0:
            return (ST_LOST, -1, t0, -1, np.inf, 0.0, 0.0, 0.0, np.int64(-1), np.int64(-1),
                    np.int64(-1), np.int64(1)), searched
    res = _walk(R, NB, pts, exact32, okx, oky, okz, kx, ky, kz, sx, sy, sz, t, f,
                np.int64(1), step_cap, ignore_tri, cid, cX, cY)
    return res, searched


_CHUNK = 64  # rays per task: neighbouring pixels walk the same tets (cache reuse)


@nb.njit(cache=True, error_model="numpy")
def _trace_chunk(R, NB, pts, exact32, origins, dirs, start, start_face, ignore_tri, t_max,
                 step_cap, lo, hi, out_t, out_face, out_steps, out_status, out_tet, out_lface,
                 out_bary, out_vid):
    """Rays lo..hi-1 (a plain loop: no array crosses a call inside it, so no refcounting)."""
    cid = np.empty(3, np.int64)
    cX = np.empty(3, np.float64)
    cY = np.empty(3, np.float64)
    searched = 0
    for i in range(lo, hi):
        res, s = _trace_one(R, NB, pts, exact32, origins[i, 0], origins[i, 1], origins[i, 2],
                            dirs[i, 0], dirs[i, 1], dirs[i, 2], np.int64(start[i]), step_cap,
                            np.int64(ignore_tri[i]), np.int64(start_face[i]), cid, cX, cY)
        searched += s
        st, tri, t, f, th, bp, bq, br, ip, iq, ir, steps = res
        if st == ST_HIT:
            if th < 0.0:
                th = 0.0  # the origin lies on the surface (within rounding)
            if th > t_max[i]:
                st = ST_MISS
                tri = -1
                th = np.inf
        out_t[i] = th
        out_face[i] = tri
        out_steps[i] = steps
        out_status[i] = st
        out_tet[i] = t
        out_lface[i] = f
        out_bary[i, 0] = bp
        out_bary[i, 1] = bq
        out_bary[i, 2] = br
        out_vid[i, 0] = ip
        out_vid[i, 1] = iq
        out_vid[i, 2] = ir
    return searched


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _trace_rays(R, NB, pts, exact32, origins, dirs, start, start_face, ignore_tri, t_max,
                step_cap, out_t, out_face, out_steps, out_status, out_tet, out_lface, out_bary,
                out_vid):
    """Trace every ray (prange over chunks of rays writing disjoint outputs).

    start (n,): tet of each origin.  start_face (n,): -1, or the local face of ``start`` the ray
    starts on and enters through (shadow rays).  ignore_tri (n,): a surface triangle the ray
    passes through (its own face for shadow rays), or -1.  t_max (n,): farther hits become
    misses.  out_tet / out_lface: tet (layout index) and local face of the last exit (the hit
    face); out_bary / out_vid: barycentrics and vertex ids of the hit face in that tet's outward
    order.  Returns the number of start searches.
    """
    n = dirs.shape[0]
    nchunk = (n + _CHUNK - 1) // _CHUNK
    searched = np.zeros(nchunk, np.int64)
    for c in prange(nchunk):
        lo = c * _CHUNK
        hi = min(n, lo + _CHUNK)
        searched[c] = _trace_chunk(R, NB, pts, exact32, origins, dirs, start, start_face,
                                   ignore_tri, t_max, step_cap, lo, hi, out_t, out_face,
                                   out_steps, out_status, out_tet, out_lface, out_bary, out_vid)
    return searched.sum()


# ----------------------------------------------------------------------------- point location
@nb.njit(cache=True, error_model="numpy")
def _outside_face(pts, R, t, f, qx, qy, qz):
    """True when q is certainly on the outer side of local face f of tet t."""
    a, b, c = _FV[f]
    ia = R[t, a]
    ib = R[t, b]
    ic = R[t, c]
    _, s = _orient_filter_one(pts[ia, 0], pts[ia, 1], pts[ia, 2], pts[ib, 0], pts[ib, 1],
                              pts[ib, 2], pts[ic, 0], pts[ic, 1], pts[ic, 2], qx, qy, qz)
    return s == 1


@nb.njit(cache=True, error_model="numpy")
def _locate_one(R, NB, pts, qx, qy, qz, t, max_steps, seed):
    """Stochastic visibility walk (Devillers, Pion and Teillaud, "Walking in a triangulation",
    2002).  Returns (tet, status): 0 found, 1 outside the domain, 2 step cap."""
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
            if _outside_face(pts, R, t, f, qx, qy, qz):
                if u < 0:
                    return t, 1
                prev = t
                t = u
                moved = True
                break
        if not moved:
            return t, 0
    return t, 2


@nb.njit(cache=True, error_model="numpy")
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
    """out[t] = q is not certainly outside any face of t (brute-force location fallback)."""
    for t in prange(R.shape[0]):
        ok = True
        for f in range(4):
            if _outside_face(pts, R, t, f, qx, qy, qz):
                ok = False
                break
        out[t] = ok

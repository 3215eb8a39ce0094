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

- it is the same number for the two tets of a face and for all tets around an edge: the
  floating-point stage is exactly antisymmetric (``fl(X_a Y_b) = fl(Y_b X_a)``), so it equals
  the evaluation with the lower global vertex index first, negated otherwise; so are the exact
  stage and the perturbation below (only an edge that projects to one point uses the canonical
  order explicitly);
- its sign is exact for the projected (floating-point) positions: when the two rounded
  products differ, their order is that of the exact ones (rounding is monotonic); when they
  are equal, Kahan's 2x2 determinant with fused multiply-adds (three FMAs, inlined) decides --
  for the float32 path the projected coordinates are float32, so the float64 products are
  exact and equal products mean a zero;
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
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic, overload



# local vertices of the face opposite each local vertex, outward order (TetMesh.FACE_VERTS)
_FVA = np.array(((1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)), dtype=np.int64)
# the same table as 2-bit fields, so the walk reads it without a memory access:
# FV[k][1] = (_FV1 >> 2k) & 3 and FV[k][2] = (_FV2 >> 2k) & 3 (FV[k][0] = (k == 0))
_FV1 = 2 | 3 << 2 | 1 << 4 | 2 << 6
_FV2 = 3 | 2 << 2 | 3 << 4 | 1 << 6

ST_HIT = 0
ST_MISS = 1
ST_CAP = 2
ST_LOST = 3

_STAR_MAX = 1024  # scratch size of the start search (tets in the stars of four vertices)
_JIT = dict(cache=True, error_model="numpy", nogil=True)


def _is_f32(a):
    """True for a float32 array; inside jitted code a compile-time constant (see overload)."""
    return a.dtype == np.float32


@overload(_is_f32)
def _is_f32_jit(a):
    is32 = isinstance(a, types.Array) and a.dtype == types.float32
    return lambda a: is32


@intrinsic
def _fma(typingctx, a, b, c):
    """a * b + c with a single rounding (``llvm.fma``: one instruction where the CPU has FMA, a
    correctly rounded library call otherwise, so the value is the same on every machine)."""
    sig = a(a, b, c)

    def codegen(context, builder, signature, args):
        t = args[0].type
        fn = builder.module.declare_intrinsic("llvm.fma", [t], ir.FunctionType(t, [t, t, t]))
        return builder.call(fn, args)

    return sig, codegen


def _eye_frame(origins):
    """True for a 1-D origins array: one origin (3,) for every ray, with the points already
    translated to it; inside jitted code a compile-time constant (see overload), so the walk's
    projections subtract nothing."""
    return origins.ndim == 1


@overload(_eye_frame)
def _eye_frame_jit(origins):
    rel = isinstance(origins, types.Array) and origins.ndim == 1
    return lambda origins: rel


def _ray_origin(origins, i):
    """The origin of ray i in the frame of the points: (0, 0, 0) in the eye's frame (a 1-D
    origins array), else row i of origins, or its one row when shared."""
    if origins.ndim == 1:
        return 0.0, 0.0, 0.0
    o = origins[0 if origins.shape[0] == 1 else i]
    return float(o[0]), float(o[1]), float(o[2])


@overload(_ray_origin)
def _ray_origin_jit(origins, i):
    if isinstance(origins, types.Array) and origins.ndim == 1:
        return lambda origins, i: (0.0, 0.0, 0.0)

    def impl(origins, i):
        io = 0 if origins.shape[0] == 1 else i
        return origins[io, 0], origins[io, 1], origins[io, 2]
    return impl


def _world_eye(origins):
    """The shared origin in world coordinates (for the k-DOP, which is not translated)."""
    o = origins if origins.ndim == 1 else origins[0]
    return float(o[0]), float(o[1]), float(o[2])


@overload(_world_eye)
def _world_eye_jit(origins):
    if isinstance(origins, types.Array) and origins.ndim == 1:
        return lambda origins: (origins[0], origins[1], origins[2])
    return lambda origins: (origins[0, 0], origins[0, 1], origins[0, 2])


# ----------------------------------------------------------------------------- exact 2D sign
@nb.njit(**_JIT)
def _two_sum(a, b):
    x = a + b
    bv = x - a
    av = x - bv
    return x, (a - av) + (b - bv)


@nb.njit(inline="always", **_JIT)
def _exact_sign2(ax, ay, bx, by):
    """Exact sign (-1, 0 or +1) of ax*by - ay*bx for float64 inputs, by Kahan's algorithm with
    fused multiply-adds: with w = fl(ay bx), e = fma(ay, bx, -w) = ay bx - w exactly, and
    x = fl(fma(ax, by, -w) - e), the relative error of x is at most 2^-52 (Jeannerod, Louvet and
    Muller, "Further analysis of Kahan's algorithm for the accurate computation of 2x2
    determinants", Math. Comp. 2013), so x has the exact sign, and x = 0 exactly when the
    determinant is 0.  Three FMAs and no branch: inlined into the walk, it adds no call to the
    loop (a call there makes LLVM spill the carried face's registers on the fast path).  Assumes
    no underflow (products above 2^-1022 / 2^-53), far below scene units."""
    w = ay * bx
    e = _fma(ay, bx, -w)
    x = _fma(ax, by, -w) - e
    return 1 if x > 0.0 else (-1 if x < 0.0 else 0)


@nb.njit(inline="always", **_JIT)
def _side(ia, ax, ay, ib, bx, by, exact32):
    """sigma(a, b): exact, never-zero sign of the ray against the edge a -> b; antisymmetric.

    Fast stage: with p1 = fl(a_x b_y) and p2 = fl(a_y b_x), whenever p1 != p2 the sign of E is
    that of p1 - p2, exactly: rounding is monotonic, so a_x b_y <= a_y b_x would give
    p1 <= p2.  (float32 coordinates: the float64 products are exact anyway.)  Swapping a and b
    swaps p1 and p2, so this stage needs no canonical order; the walk's unpredictable branch
    waits for the two products only.  When p1 == p2, the exact sign
    (``_exact_sign2``, antisymmetric too), and for an exact zero the symbolic perturbation of
    the ray to (eps, eps^2) in the projection plane,
    E_eps(a, b) = E(a, b) + eps (a_y - b_y) - eps^2 (a_x - b_x): the sign of a_y - b_y, then of
    b_x - a_x, both antisymmetric as computed.  Only an edge that projects to one point needs
    the canonical order (+1 with the lower global vertex id first, -1 otherwise); no face
    containing it can be pierced, so the choice never matters.  Inlined at numba's level
    (``inline="always"``), the exact stage included: LLVM does not inline it into the walk's
    loop by itself, as it has many callers, and any call in the loop costs the fast path
    spills.
    """
    p1 = ax * by
    p2 = ay * bx
    if p1 != p2:
        return 1 if p1 > p2 else -1
    if not exact32:  # equal rounded products, perhaps unequal exact ones
        s = _exact_sign2(ax, ay, bx, by)
        if s != 0:
            return s
    if ay != by:
        return 1 if ay > by else -1
    if bx != ax:
        return 1 if bx > ax else -1
    return 1 if ia < ib else -1


@nb.njit(**_JIT)
def _edge_value(ia, ax, ay, ib, bx, by):
    """E(a, b) evaluated in canonical order (the value the hit distance is built from)."""
    if ia < ib:
        return ax * by - ay * bx
    return -(bx * ay - by * ax)


# ----------------------------------------------------------------------------- ray frame
@nb.njit(**_JIT)
def _ray_frame(dx, dy, dz):
    """(kx, ky, kz, sx, sy, sz): Woop et al.'s axis permutation and shear for direction d."""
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


@nb.njit(**_JIT)
def _pick(k, x, y, z):
    return x if k == 0 else (y if k == 1 else z)


@nb.njit(**_JIT)
def _proj(px, py, pz, okx, oky, okz, sx, sy, exact32):
    """Projected 2D position of vertex p (coordinates permuted to kx, ky, kz) for the ray.

    float64: ``X = (p_x - o_x) - s_x (p_z - o_z)`` with the product and the last subtraction
    fused (one rounding: an FMA, which also shortens the walk's dependent chain from a loaded
    vertex to its edge signs).  float32 (exact32): the same in float32
    arithmetic on the float32 vertex, with the ray origin and shear rounded to float32 (a
    deterministic function of vertex and ray, as consistency requires), so X and Y are float32
    numbers whose float64 products are exact.
    """
    if exact32:
        az = np.float32(pz) - np.float32(okz)
        X = (np.float32(px) - np.float32(okx)) - np.float32(sx) * az
        Y = (np.float32(py) - np.float32(oky)) - np.float32(sy) * az
        return np.float64(X), np.float64(Y)
    az = pz - okz
    return _fma(-sx, az, px - okx), _fma(-sy, az, py - oky)


@nb.njit(**_JIT)
def _proj_at(P, v, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32):
    """``_proj`` of vertex v (uint64 id) of the flat point array P, axes permuted to (ukx, uky,
    ukz) (uint64)."""
    b = v * _U3
    return _proj(P[b + ukx], P[b + uky], P[b + ukz], okx, oky, okz, sx, sy, exact32)


@nb.njit(**_JIT)
def _hit(ip, Xp, Yp, zp, iq, Xq, Yq, zq, ir, Xr, Yr, zr):
    """Distance and barycentrics (of p, q, r) on a pierced face, from its three edge values."""
    U = _edge_value(iq, Xq, Yq, ir, Xr, Yr)
    V = _edge_value(ir, Xr, Yr, ip, Xp, Yp)
    W = _edge_value(ip, Xp, Yp, iq, Xq, Yq)
    det = U + V + W
    if det == 0.0:  # a face of (numerically) zero projected area: any vertex depth will do
        return (zp + zq + zr) / 3.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0
    inv = 1.0 / det
    return (U * zp + V * zq + W * zr) * inv, U * inv, V * inv, W * inv


@nb.njit(**_JIT)
def _pierced(i0, X0, Y0, i1, X1, Y1, i2, X2, Y2, i3, X3, Y3, exact32):
    """(exit local face or -1, entry local face or -1) of a tet for the ray.

    Six edge signs; a face is pierced when its three edges (outward order) agree: +1 is an exit
    face (its outward normal points along the ray), -1 an entry face.
    """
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
    return ex, en


@nb.njit(**_JIT)
def _tet_pierced(R, pts, t, okx, oky, okz, kx, ky, kz, sx, sy, sz, exact32):
    """Pierced faces of tet t and the distances to them: (exit, entry, t_exit, t_entry)."""
    i0 = np.int64(R[t, 0])
    i1 = np.int64(R[t, 1])
    i2 = np.int64(R[t, 2])
    i3 = np.int64(R[t, 3])
    X0, Y0 = _proj(pts[i0, kx], pts[i0, ky], pts[i0, kz], okx, oky, okz, sx, sy,
                   exact32)
    X1, Y1 = _proj(pts[i1, kx], pts[i1, ky], pts[i1, kz], okx, oky, okz, sx, sy,
                   exact32)
    X2, Y2 = _proj(pts[i2, kx], pts[i2, ky], pts[i2, kz], okx, oky, okz, sx, sy,
                   exact32)
    X3, Y3 = _proj(pts[i3, kx], pts[i3, ky], pts[i3, kz], okx, oky, okz, sx, sy,
                   exact32)
    ex, en = _pierced(i0, X0, Y0, i1, X1, Y1, i2, X2, Y2, i3, X3, Y3, exact32)
    ts = np.empty(2)
    for q in range(2):
        f = ex if q == 0 else en
        if f < 0:
            ts[q] = np.nan
            continue
        a = _FVA[f, 0]
        b = _FVA[f, 1]
        c = _FVA[f, 2]
        ia = np.int64(R[t, a])
        ib = np.int64(R[t, b])
        ic = np.int64(R[t, c])
        Xa = _pick(a, X0, X1, _pick(a - 2, X2, X3, X3))
        Ya = _pick(a, Y0, Y1, _pick(a - 2, Y2, Y3, Y3))
        Xb = _pick(b, X0, X1, _pick(b - 2, X2, X3, X3))
        Yb = _pick(b, Y0, Y1, _pick(b - 2, Y2, Y3, Y3))
        Xc = _pick(c, X0, X1, _pick(c - 2, X2, X3, X3))
        Yc = _pick(c, Y0, Y1, _pick(c - 2, Y2, Y3, Y3))
        th, _, _, _ = _hit(ia, Xa, Ya, sz * (pts[ia, kz] - okz), ib, Xb, Yb,
                           sz * (pts[ib, kz] - okz), ic, Xc, Yc, sz * (pts[ic, kz] - okz))
        ts[q] = th
    return ex, en, ts[0], ts[1]


@nb.njit(**_JIT)
def _start_search(R, NB, pts, t0, okx, oky, okz, kx, ky, kz, sx, sy, sz, exact32):
    """A tet pierced by the ray whose [t_entry, t_exit] contains 0 (or comes closest).

    Used when the origin lies on the boundary of its located tet (within rounding) and the
    perturbed ray misses that tet.  Searches the stars of the four vertices of t0 (every tet
    sharing a vertex with it).  Returns (tet, exit local face) or (-1, -1).
    """
    # the usual case: the origin lies on a face of t0, and the tet across it is the start
    for f in range(4):
        u = NB[t0, f]
        if u < 0:
            continue
        ex, en, t_out, t_in = _tet_pierced(R, pts, u, okx, oky, okz, kx, ky, kz, sx, sy, sz,
                                           exact32)
        if ex >= 0 and en >= 0 and t_in <= 0.0 <= t_out:
            return u, ex
    cand = np.empty(_STAR_MAX, np.int64)
    nc = 0
    vis = np.empty(_STAR_MAX, np.int64)
    for j in range(4):
        v = R[t0, j]
        # breadth-first over the tets containing v, across faces containing v; vis[:nv] is the
        # visited set and the queue (entries from ``top`` on are still to be expanded)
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
        ex, en, t_out, t_in = _tet_pierced(R, pts, t, okx, oky, okz, kx, ky, kz, sx, sy, sz,
                                           exact32)
        if ex < 0 or en < 0:
            continue
        score = max(t_in, 0.0) + max(-t_out, 0.0)
        if score < best_score:
            best_score = score
            best = t
            best_f = ex
            if score == 0.0:
                break
    return best, best_f



_U0 = np.uint64(0)
_U1 = np.uint64(1)
_U2 = np.uint64(2)
_U3 = np.uint64(3)
_U4 = np.uint64(4)
_U8 = np.uint64(8)
_UFV1 = np.uint64(_FV1)
_UFV2 = np.uint64(_FV2)

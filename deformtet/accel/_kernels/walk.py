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
from numba import prange
from numba.core import types
from numba.extending import intrinsic, overload

from ...exact.predicates import _orient_filter_one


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
#: Rays per parallel task of ``_trace_rays`` (``_chunk_size``): at most this many, halved down
#: to ``_CHUNK_MIN`` while the rays would give fewer than ``_CHUNKS_PER_THREAD`` tasks per
#: thread.  Each task is a call of ``_trace_chunk`` (about 120-230 ns of its own); on the
#: benchmark's frame, 1,024 rays per task took 0.96x the trace time of 64 on one and on two
#: threads (256 tasks against 4,096; scratch, the kernel's variants alternated, medians of
#: 15-21).
_CHUNK = 1024
_CHUNK_MIN = 64
_CHUNKS_PER_THREAD = 8


def _chunk_size(n, threads):
    """Rays per parallel task for n rays on this many threads (see ``_CHUNK``)."""
    ch = _CHUNK
    while ch > _CHUNK_MIN and n < ch * _CHUNKS_PER_THREAD * threads:
        ch //= 2
    return ch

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
    Cost: the 13 divisions bound it (about 20 ns per ray that is not culled).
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


# ----------------------------------------------------------------------------- the walk
_U0 = np.uint64(0)
_U1 = np.uint64(1)
_U2 = np.uint64(2)
_U3 = np.uint64(3)
_U4 = np.uint64(4)
_U8 = np.uint64(8)
_UFV1 = np.uint64(_FV1)
_UFV2 = np.uint64(_FV2)


@nb.njit(inline="always", **_JIT)
def _walk(R, NB, P, exact32, okx, oky, okz, ukx, uky, ukz, sx, sy, code, steps, ut, uf, i0, X0,
          Y0, i1, X1, Y1, i2, X2, Y2, ign, step_cap, early, TM, rmask):
    """Walk on from the face code ``code`` (the tet entered and the local face it is entered
    through, or a constrained or boundary code), having visited ``steps`` tets, the last of them
    ut, left through its local face uf: the face (i0, i1, i2) in ut's outward order, with its
    projected coordinates (the carried face).

    R and P are the flat record and point arrays.  early: whether the walk takes the early exit
    (a constant at each call site: without it the test and TM's loads are not compiled in, and
    TM may be empty); TM (per vertex) and rmask (the ray's) are the early-exit masks
    (``_vertex_masks``, ``_ray_cull_mask``): a ray entering a tet through a face (the carried
    face) with ``TM[i0] & TM[i1] & TM[i2] & rmask`` is beyond a plane of the
    constrained faces' box that it moves away from, so nothing is left to hit (a miss).
    Returns (status, tri, tet, local face, steps, i0, X0, Y0, i1, X1, Y1, i2, X2, Y2) where
    (i0, i1, i2) is the last exit face in the outward order of ``tet`` with its projected
    coordinates.  Inlined at numba's level into the ray loop, so that
    the ray's origin, a constant 0 in the eye's frame (``_eye_frame``), folds away.
    """
    exact32 = _is_f32(P)  # compile-time constant
    status = ST_MISS
    tri = -1
    while True:
        while code >= 0 and steps < step_cap:
            uc = np.uint64(code)
            ut = uc >> _U2
            k = uc & _U3
            steps += 1
            if early and TM[i0] & TM[i1] & TM[i2] & rmask:
                code = -1  # entered beyond the constrained faces' box for good: a miss
                break
            # entry face of ut = local face k; its outward order (x, y, z) is a rotation of the
            # reversed carried face (i0, i2, i1)
            l0 = np.uint64(k == _U0)
            l1 = (_UFV1 >> (k + k)) & _U3
            l2 = (_UFV2 >> (k + k)) & _U3
            rb = ut * _U8
            g0 = np.uint64(R[rb + l0])
            if g0 == i0:
                xi, xX, xY, yi, yX, yY, zi, zX, zY = i0, X0, Y0, i2, X2, Y2, i1, X1, Y1
            elif g0 == i2:
                xi, xX, xY, yi, yX, yY, zi, zX, zY = i2, X2, Y2, i1, X1, Y1, i0, X0, Y0
            else:
                xi, xX, xY, yi, yX, yY, zi, zX, zY = i1, X1, Y1, i0, X0, Y0, i2, X2, Y2
            ai = np.uint64(R[rb + k])
            b = ai * _U3
            aX, aY = _proj(P[b + ukx], P[b + uky], P[b + ukz], okx, oky, okz, sx, sy,
                           exact32)
            # the entry face is pierced with sign -1 in ut's outward order, so the exit face is
            # (v, u, apex) for the entry edge (u, v) with sigma(apex, u) = -1 and
            # sigma(apex, v) = +1: at most two signs decide it
            if _side(ai, aX, aY, xi, xX, xY, exact32) < 0:
                if _side(ai, aX, aY, yi, yX, yY, exact32) > 0:
                    uf = l2  # opposite z: (y, x, apex)
                    i0, X0, Y0, i1, X1, Y1 = yi, yX, yY, xi, xX, xY
                else:
                    uf = l0  # opposite x: (z, y, apex)
                    i0, X0, Y0, i1, X1, Y1 = zi, zX, zY, yi, yX, yY
            else:
                if _side(ai, aX, aY, zi, zX, zY, exact32) < 0:
                    uf = l1  # opposite y: (x, z, apex)
                    i0, X0, Y0, i1, X1, Y1 = xi, xX, xY, zi, zX, zY
                else:
                    uf = l0
                    i0, X0, Y0, i1, X1, Y1 = zi, zX, zY, yi, yX, yY
            i2, X2, Y2 = ai, aX, aY
            code = np.int64(R[rb + _U4 + uf])
        if code >= 0:
            status = ST_CAP
            break
        if code == -1:
            break  # domain boundary: a miss
        tri = -2 - code
        if tri != ign:
            status = ST_HIT
            break
        tri = -1
        # pass through the ignored face: the tet behind it and our face index there
        u = np.int64(NB[np.int64(ut), np.int64(uf)])
        if u < 0:
            break
        kk = 0
        for q in range(4):
            if NB[u, q] == np.int64(ut):
                kk = q
        code = 4 * u + kk
    return status, tri, ut, uf, steps, i0, X0, Y0, i1, X1, Y1, i2, X2, Y2


@nb.njit(inline="always", **_JIT)
def _write_ray(i, th, tri, steps, status, tet, lface, bp, bq, br, v0, v1, v2, out_t, out_face,
               out_steps, out_status, out_tet, out_lface, out_bary, out_vid):
    """Store ray i's outputs.  Straight-line on purpose: numba's inlining binds each array
    argument to a new variable (a reference-count increment, and a decrement after its last
    use), and its pruning pass removes such pairs only within one basic block.  The helper
    this replaced branched (on a hit) before its stores, and the packet kernel's retirement of
    a ray then called numba's runtime after each store (about 20 calls a ray)."""
    out_t[i] = th
    out_face[i] = tri
    out_steps[i] = steps
    out_status[i] = status
    out_tet[i] = tet
    out_lface[i] = lface
    out_bary[i, 0] = bp
    out_bary[i, 1] = bq
    out_bary[i, 2] = br
    out_vid[i, 0] = v0
    out_vid[i, 1] = v1
    out_vid[i, 2] = v2


@nb.njit(inline="always", **_JIT)
def _end_unwalked(i, status, steps, tet, out_t, out_face, out_steps, out_status, out_tet,
                  out_lface, out_bary, out_vid):
    """Outputs of ray i that ends without walking (culled, lost at its start, or starting
    beyond the box): no hit face, zero barycentrics and vertex ids."""
    _write_ray(i, np.inf, -1, steps, status, tet, -1, 0.0, 0.0, 0.0, 0, 0, 0, out_t, out_face,
               out_steps, out_status, out_tet, out_lface, out_bary, out_vid)


@nb.njit(inline="always", **_JIT)
def _hit_values(i0, X0, Y0, z0, i1, X1, Y1, z1, i2, X2, Y2, z2, t_max_i):
    """(status, t, barycentrics) of a walk that reached a constrained face (i0, i1, i2), from
    its projected coordinates and its vertices' depths along the ray (z = s_z (p_kz - o_kz)):
    its distance and barycentrics from the face's edge values; beyond t_max_i a miss at
    infinity (its barycentrics kept, as before this helper).  No array arguments (see
    ``_write_ray``)."""
    th, bp, bq, br = _hit(i0, X0, Y0, z0, i1, X1, Y1, z1, i2, X2, Y2, z2)
    if th < 0.0:
        th = 0.0  # the origin lies on the surface (within rounding)
    if th > t_max_i:
        return ST_MISS, np.inf, bp, bq, br
    return ST_HIT, th, bp, bq, br


@nb.njit(**_JIT)
def _trace_chunk(R2, NB, pts2, exact32, origins, dirs, start, start_face, ignore_tri, t_max,
                 step_cap, seq, TM, KD, PT, PG, PX, CV, lo, hi, out_t, out_face, out_steps,
                 out_status, out_tet, out_lface, out_bary, out_vid):
    """Rays seq[lo:hi], one after another (see ``_trace_rays``).  Returns (start searches,
    rays culled by the k-DOP).

    Flat views with unsigned indices in the hot loop: no negative-index wraparound, shifts
    instead of stride multiplies.
    """
    R = R2.ravel()
    P = pts2.ravel()
    exact32 = _is_f32(pts2)  # compile-time: float32 points take the filter-free exact path
    searched = 0
    culled = 0
    use_kd = KD.shape[0] == 2 * N_KDOP
    use_pre = PT.shape[0] > 0
    pw = PG[0]  # tile prefixes: image width, tile side, tiles per row
    ptile = PG[1]
    pnt = PG[2]
    use_px = PX.shape[0] > 0
    use_cv = CV.shape[0] > 0
    use_tm = TM.shape[0] > 0  # early exit (an empty TM: every ray walks to its end)
    shared_start = start.shape[0] == 1  # one start tet for every ray (a pinhole camera's)
    # one origin for every ray (a pinhole camera); in the eye's frame (compile-time) the points
    # are already translated to it
    shared = _eye_frame(origins) or origins.shape[0] == 1
    AB = np.empty(2 * N_KDOP)
    if use_kd and shared:
        ex, ey, ez = _world_eye(origins)
        _kdop_offsets(ex, ey, ez, KD, AB)
    for ii in range(lo, hi):
        i = seq[ii]
        if use_cv and CV[i] == 0:  # no constrained triangle covers the ray's pixel: a miss
            # (only the outputs a miss is read for: these are most of the camera rays, and the
            # other four arrays' writes cost about 1 ms per 180,000 rays)
            out_t[i] = np.inf
            out_face[i] = -1
            out_steps[i] = 0
            out_status[i] = ST_MISS
            continue
        ox, oy, oz = _ray_origin(origins, i)
        kx, ky, kz, sx, sy, sz = _ray_frame(dirs[i, 0], dirs[i, 1], dirs[i, 2])
        okx = _pick(kx, ox, oy, oz)
        oky = _pick(ky, ox, oy, oz)
        okz = _pick(kz, ox, oy, oz)
        ukx = np.uint64(kx)
        uky = np.uint64(ky)
        ukz = np.uint64(kz)
        t0 = np.int64(start[0] if shared_start else start[i])
        ef = np.int64(start_face[i])
        npre = 0
        if use_pre:  # the ray's tile (given, or from its row-major pixel) and its prefix
            if use_px:
                tl = PX[i]
            else:
                tl = ((i // pw) // ptile) * pnt + (i % pw) // ptile
            if PT[tl, 2] > 0:
                t0 = PT[tl, 0]
                ef = PT[tl, 1]
                npre = PT[tl, 2]
        # a ray starting on a face (ef >= 0, not a tile-prefix start) starts on the surface,
        # inside the k-DOP
        at_origin = ef < 0 or npre > 0
        if use_kd and at_origin and not shared:
            _kdop_offsets(ox, oy, oz, KD, AB)
        if use_kd and at_origin and _kdop_miss(dirs[i, 0], dirs[i, 1], dirs[i, 2], AB):
            culled += 1
            _end_unwalked(i, ST_MISS, 0, t0, out_t, out_face, out_steps, out_status, out_tet,
                          out_lface, out_bary, out_vid)
            continue

        # ---- start: the ray enters tet t0 through its face ef (a tile-prefix start, or a ray
        # starting on a face), or starts inside t0 and leaves it through its exit face
        f = -1
        t = t0
        entered = False
        for attempt in range(2):
            rb = np.uint64(t0) * _U8
            if ef >= 0:
                # t0 is entered through ef when the face's three edge signs, in t0's outward
                # order, are all -1 (``_pierced``); the walk's step into t0 then finds the exit
                a = np.uint64(R[rb + np.uint64(_FVA[ef, 0])])
                b = np.uint64(R[rb + np.uint64(_FVA[ef, 1])])
                c = np.uint64(R[rb + np.uint64(_FVA[ef, 2])])
                Xa, Ya = _proj_at(P, a, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                Xb, Yb = _proj_at(P, b, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                Xc, Yc = _proj_at(P, c, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                entered = (_side(a, Xa, Ya, b, Xb, Yb, exact32) < 0
                           and _side(b, Xb, Yb, c, Xc, Yc, exact32) < 0
                           and _side(c, Xc, Yc, a, Xa, Ya, exact32) < 0)
            else:
                j0 = np.uint64(R[rb])
                j1 = np.uint64(R[rb + _U1])
                j2 = np.uint64(R[rb + _U2])
                j3 = np.uint64(R[rb + _U3])
                X0, Y0 = _proj_at(P, j0, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                X1, Y1 = _proj_at(P, j1, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                X2, Y2 = _proj_at(P, j2, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                X3, Y3 = _proj_at(P, j3, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                ex, en = _pierced(j0, X0, Y0, j1, X1, Y1, j2, X2, Y2, j3, X3, Y3, exact32)
                if ex >= 0 and en >= 0:
                    f = ex
            t = t0
            if entered or f >= 0 or npre == 0:
                break
            # a tile-prefix start its own signs do not confirm (not expected: the prefix is
            # certified): walk from the origin's tet instead
            t0 = np.int64(start[0] if shared_start else start[i])
            ef = np.int64(start_face[i])
            npre = 0
        found = entered or f >= 0
        if not found:
            searched += 1
            t, f = _start_search(R2, NB, pts2, t0, okx, oky, okz, kx, ky, kz, sx, sy, sz,
                                 exact32)
        rmask = _ray_cull_mask(dirs[i, 0], dirs[i, 1], dirs[i, 2]) if use_tm else np.uint32(0)
        if entered:
            # the carried face: ef as the face the tet across it leaves through, (a, c, b)
            ut = np.uint64(t0)
            uf = np.uint64(ef)
            code = 4 * t0 + ef
            steps = 0
            i0, X0, Y0, i1, X1, Y1, i2, X2, Y2 = a, Xa, Ya, c, Xc, Yc, b, Xb, Yb
        else:
            done = -1  # a ray that ends before walking: lost, or a start tet wholly beyond the box
            if t < 0:
                done = ST_LOST
                t = t0
            elif use_tm and TM[R2[t, 0]] & TM[R2[t, 1]] & TM[R2[t, 2]] & TM[R2[t, 3]] & rmask:
                # the whole start tet is beyond, moving away
                done = ST_MISS
            if done >= 0:
                _end_unwalked(i, done, 1, t, out_t, out_face, out_steps, out_status, out_tet,
                              out_lface, out_bary, out_vid)
                continue
            # the carried face: the exit face of t in its outward order
            ut = np.uint64(t)
            uf = np.uint64(f)
            rb = ut * _U8
            q0 = _FVA[f, 0]
            q1 = _FVA[f, 1]
            q2 = _FVA[f, 2]
            i0 = np.uint64(R[rb + np.uint64(q0)])
            i1 = np.uint64(R[rb + np.uint64(q1)])
            i2 = np.uint64(R[rb + np.uint64(q2)])
            if found:  # t is t0, whose four vertices are projected: no projection again
                X0, Y0, X1, Y1, X2, Y2 = (
                    _pick(q0, X0, X1, _pick(q0 - 2, X2, X3, X3)),
                    _pick(q0, Y0, Y1, _pick(q0 - 2, Y2, Y3, Y3)),
                    _pick(q1, X0, X1, _pick(q1 - 2, X2, X3, X3)),
                    _pick(q1, Y0, Y1, _pick(q1 - 2, Y2, Y3, Y3)),
                    _pick(q2, X0, X1, _pick(q2 - 2, X2, X3, X3)),
                    _pick(q2, Y0, Y1, _pick(q2 - 2, Y2, Y3, Y3)))
            else:
                X0, Y0 = _proj_at(P, i0, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                X1, Y1 = _proj_at(P, i1, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                X2, Y2 = _proj_at(P, i2, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
            code = np.int64(R[rb + _U4 + uf])
            steps = 1
        # two inlined copies of the walk: the second has no early exit (its test and the
        # three mask loads per step are not compiled in: 3-5% of render()'s primary trace,
        # whose walked rays almost all hit)
        if use_tm:
            (status, tri, ut, uf, steps, i0, X0, Y0, i1, X1, Y1, i2, X2,
             Y2) = _walk(R, NB, P, exact32, okx, oky, okz, ukx, uky, ukz, sx, sy, code, steps,
                         ut, uf, i0, X0, Y0, i1, X1, Y1, i2, X2, Y2, np.int64(ignore_tri[i]),
                         max(1, step_cap - npre), True, TM, rmask)
        else:
            (status, tri, ut, uf, steps, i0, X0, Y0, i1, X1, Y1, i2, X2,
             Y2) = _walk(R, NB, P, exact32, okx, oky, okz, ukx, uky, ukz, sx, sy, code, steps,
                         ut, uf, i0, X0, Y0, i1, X1, Y1, i2, X2, Y2, np.int64(ignore_tri[i]),
                         max(1, step_cap - npre), False, TM, np.uint32(0))
        th = np.inf
        bp = bq = br = 0.0
        if status == ST_HIT:
            status, th, bp, bq, br = _hit_values(
                i0, X0, Y0, sz * (P[i0 * _U3 + ukz] - okz), i1, X1, Y1,
                sz * (P[i1 * _U3 + ukz] - okz), i2, X2, Y2, sz * (P[i2 * _U3 + ukz] - okz),
                t_max[i])
            if status != ST_HIT:
                tri = -1
        _write_ray(i, th, tri, steps + npre, status, np.int64(ut), np.int64(uf), bp, bq, br,
                   np.int64(i0), np.int64(i1), np.int64(i2), out_t, out_face, out_steps,
                   out_status, out_tet, out_lface, out_bary, out_vid)
    return searched, culled


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _trace_rays(R, NB, pts, exact32, origins, dirs, start, start_face, ignore_tri, t_max,
                step_cap, seq, TM, KD, PT, PG, PX, CV, ch, out_t, out_face, out_steps,
                out_status, out_tet, out_lface, out_bary, out_vid):
    """Trace every ray (prange over chunks of ch rays, ``_chunk_size``, writing disjoint
    outputs).

    origins (n, 3); (1, 3): one origin shared by all rays; or (3,): one shared origin, with
    float64 pts already translated to it (``pts - origin``: the walk's numbers are then the
    same and its projections subtract nothing).  seq (n,): the order in which the rays are
    traced (a permutation of 0..n-1, e.g. image tiles so that neighbouring rays walk
    the same tets one after another); every output is indexed by ray, not by position in seq.
    TM (n_points,) uint32: early-exit masks per vertex (``_vertex_masks``; a face's are the AND
    of its vertices'; all zero, or an empty array, walks every ray to its end: the empty array
    also skips the rays' direction masks and the test per step).  KD (26,) float64: the widened
    k-DOP of the constrained faces (``_kdop_bounds``), or an empty array for no k-DOP cull; a
    ray whose half-line misses it ends as a miss after 0 steps.  PT (nt, 3) int64: per image
    tile (``_tile_prefixes``) the tet its rays start their own walks in, the local face they
    entered it through and the tets visited before it (added to their steps; 0: no prefix), or
    an empty array for none; PG: (image width, tile side, tiles per row); PX (n,): the tile of
    each ray, or empty when ray i is pixel i (its tile is then computed from PG).  A prefixed
    ray whose own signs do not confirm its tile's start (not expected) starts at start[i]
    instead.  CV (n,) uint8: 0 for a ray that no
    constrained triangle can be hit by (the camera coverage cull, ``trace.camera_coverage``): it
    ends as a miss after 0 steps, and only its out_t, out_face, out_steps and out_status are
    written (its out_tet, out_lface, out_bary and out_vid are left as they were: they are read
    for hits only); or an empty array for no such cull.
    start (n,): tet of each origin, or (1,): one start tet for every ray.  start_face (n,): -1,
    or the local face of ``start`` the ray starts on and enters through (shadow rays).
    ignore_tri (n,): a surface triangle the ray passes through (its own face, for shadow rays),
    or -1.  t_max (n,): farther hits become
    misses.  out_tet / out_lface: tet and local face of the last exit (the hit face);
    out_bary / out_vid: barycentrics and vertex ids of the hit face in that tet's outward order.
    Returns (start searches, rays culled by the k-DOP).
    """
    n = dirs.shape[0]
    nchunk = (n + ch - 1) // ch
    searched = np.zeros(nchunk, np.int64)
    culled = np.zeros(nchunk, np.int64)
    for c in prange(nchunk):
        lo = c * ch
        hi = min(n, lo + ch)
        searched[c], culled[c] = _trace_chunk(R, NB, pts, exact32, origins, dirs, start,
                                              start_face, ignore_tri, t_max, step_cap, seq, TM,
                                              KD, PT, PG, PX, CV, lo, hi, out_t, out_face,
                                              out_steps, out_status, out_tet, out_lface,
                                              out_bary, out_vid)
    return searched.sum(), culled.sum()


# ----------------------------------------------------------------------------- tile prefixes
# Rays from one eye through one image tile lie in the cone of the tile's four corner rays, and
# the walk's edge sign for apex p and vertex q is the sign of g(d) = ((p - o) x (q - o)) . d
# (the sheared 2D edge function is g(d) / d_kz, d_kz > 0 by the frame's choice), which is
# linear in d.  If g(c) >= m |c|_1 at the four corners c, then g(d) >= m |d|_1 for every d in
# their cone (d is a positive combination of them; triangle inequality), so every ray of the
# tile gets that sign from the walk, provided m exceeds the walk's rounding: with
# m = TILE_MARGIN |p - o|_1 |q - o|_1 the walk's projected 2D value differs from g(d) / d_kz by
# about 2^-47 |p - o|_1 |q - o|_1, and the corner values are computed to about 2^-49 of that
# product, both far below m.  Where every sign a step needs is certified, every ray of the tile
# takes that step; the first step that is not is where each ray's own walk starts (float64 only:
# the float32 walk's own rounding is too coarse for this margin near the eye).
TILE_MARGIN = 2.0**-30


@nb.njit(**_JIT)
def _certified(P, p, q, ox, oy, oz, C, c0, m0):
    """+1 or -1 when the walk's sign of edge (R-vertex p, vertex q) is certainly that for every
    ray in the cone of corners C[c0:c0 + 4], else 0."""
    px = P[p * 3] - ox
    py = P[p * 3 + 1] - oy
    pz = P[p * 3 + 2] - oz
    qx = P[q * 3] - ox
    qy = P[q * 3 + 1] - oy
    qz = P[q * 3 + 2] - oz
    nx = py * qz - pz * qy
    ny = pz * qx - px * qz
    nz = px * qy - py * qx
    m = m0 * (abs(px) + abs(py) + abs(pz)) * (abs(qx) + abs(qy) + abs(qz))
    sgn = 0
    for c in range(c0, c0 + 4):
        dx = C[c, 0]
        dy = C[c, 1]
        dz = C[c, 2]
        g = nx * dx + ny * dy + nz * dz
        lim = m * (abs(dx) + abs(dy) + abs(dz))
        sc = 1 if g > lim else (-1 if g < -lim else 0)
        if sc == 0 or (sgn != 0 and sc != sgn):
            return 0
        sgn = sc
    return sgn


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _tile_prefixes(R2, pts, ox, oy, oz, t0, C, TM, A, max_steps, out):
    """Per tile j (corner rays C[4 j:4 j + 4]): the tets every ray of the tile walks in common.

    From the eye's tet t0, step while each sign the walk's step uses is certified for the whole
    tile (``_certified``) and the face stepped through is interior with no early-exit bits.
    out[j] = (tet, face, pre): the tet where the tile's rays start their own walks, the local
    face they entered it through and the tets visited before it (TM as for ``_trace_rays``:
    empty when the rays take no early exit); (t0, -1, 0) when no step is shared (the rays start
    at t0), and for the tiles with A[j] == 0 (A: (nt,) uint8, or empty for every tile): tiles
    whose rays are not walked.
    """
    R = R2.ravel()
    P = pts.ravel()
    nt = C.shape[0] // 4
    use_tm = TM.shape[0] > 0  # TM empty: no early exit (the rays' walks take none)
    for j in prange(nt):
        c0 = 4 * j
        out[j, 0] = t0
        out[j, 1] = -1
        out[j, 2] = 0
        if A.shape[0] > 0 and A[j] == 0:
            continue
        # the exit face of t0: its three edges, in outward order, certified +1
        f = -1
        for ff in range(4):
            a = np.int64(R[8 * t0 + _FVA[ff, 0]])
            b = np.int64(R[8 * t0 + _FVA[ff, 1]])
            c = np.int64(R[8 * t0 + _FVA[ff, 2]])
            if (_certified(P, a, b, ox, oy, oz, C, c0, TILE_MARGIN) == 1
                    and _certified(P, b, c, ox, oy, oz, C, c0, TILE_MARGIN) == 1
                    and _certified(P, c, a, ox, oy, oz, C, c0, TILE_MARGIN) == 1):
                f = ff
                break
        if f < 0:
            continue
        # the early-exit bits any ray of the tile may have (``_ray_cull_mask``): bit 2p unless
        # every corner has n_p . d < 0 by a margin (then so has every ray of the cone), 2p + 1
        # unless every corner has n_p . d > 0
        tmask = np.uint32(0)
        for p in range(N_KDOP if use_tm else 0):
            neg = True
            pos = True
            for c in range(c0, c0 + 4):
                lim = 1e-9 * (abs(C[c, 0]) + abs(C[c, 1]) + abs(C[c, 2]))
                dn = _kdop_dot(p, C[c, 0], C[c, 1], C[c, 2])
                neg = neg and dn < -lim
                pos = pos and dn > lim
            if not neg:
                tmask |= np.uint32(1) << np.uint32(2 * p)
            if not pos:
                tmask |= np.uint32(2) << np.uint32(2 * p)
        t = t0
        pre = 0
        while pre < max_steps:
            code = np.int64(R[8 * t + 4 + f])
            if code < 0:
                break  # a constrained or boundary face: each ray decides
            u = code >> 2
            k = code & 3
            l0 = np.int64(k == 0)
            l1 = (_FV1 >> (k + k)) & 3
            l2 = (_FV2 >> (k + k)) & 3
            ai = np.int64(R[8 * u + k])
            xi = np.int64(R[8 * u + l0])
            yi = np.int64(R[8 * u + l1])
            zi = np.int64(R[8 * u + l2])
            if use_tm and (TM[xi] & TM[yi] & TM[zi] & tmask) != 0:
                break  # an early exit some ray of the tile may take: each ray decides
            # the walk's decision in u (see _walk): sigma(apex, x), then sigma(apex, y) or z
            s1 = _certified(P, ai, xi, ox, oy, oz, C, c0, TILE_MARGIN)
            if s1 == 0:
                nf = -1
            elif s1 < 0:
                s2 = _certified(P, ai, yi, ox, oy, oz, C, c0, TILE_MARGIN)
                nf = -1 if s2 == 0 else (l2 if s2 > 0 else l0)
            else:
                s3 = _certified(P, ai, zi, ox, oy, oz, C, c0, TILE_MARGIN)
                nf = -1 if s3 == 0 else (l1 if s3 < 0 else l0)
            # every ray of the tile enters u through k (t is visited before it)
            pre += 1
            out[j, 0] = u
            out[j, 1] = k
            out[j, 2] = pre
            if nf < 0:
                break  # u's exit is not the same for every ray: they start in u
            t = u
            f = nf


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


# ----------------------------------------------------------------------------- point location
@nb.njit(**_JIT)
def _outside_face(pts, R, t, f, qx, qy, qz):
    """True when q is certainly on the outer side of local face f of tet t."""
    ia = R[t, _FVA[f, 0]]
    ib = R[t, _FVA[f, 1]]
    ic = R[t, _FVA[f, 2]]
    _, s = _orient_filter_one(pts[ia, 0], pts[ia, 1], pts[ia, 2], pts[ib, 0], pts[ib, 1],
                              pts[ib, 2], pts[ic, 0], pts[ic, 1], pts[ic, 2], qx, qy, qz)
    return s == 1


@nb.njit(**_JIT)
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
    """out[t] = q is not certainly outside any face of t (brute-force location fallback)."""
    for t in prange(R.shape[0]):
        ok = True
        for f in range(4):
            if _outside_face(pts, R, t, f, qx, qy, qz):
                ok = False
                break
        out[t] = ok


# ----------------------------------------------------------------------------- float32 check
@nb.njit(**_JIT)
def _orient_codes_f32(R2, P32, codes):
    """codes[t] = filtered orientation code of tet t over the float32 vertices P32.

    The float32 coordinates are exact float64 numbers, so this is the orientation of the mesh the
    float32 walk actually walks: +1 / -1 certified, 2 exactly zero, 0 undecided by the filter
    (``predicates._orient_filter_one``).  Returns the number of tets not certified positive.
    Flat arrays with unsigned indices, as in the walk; serial: one pass over the layout costs
    about 4 ms for 300,000 tets, and a parallel loop only paid off on an idle machine.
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
    numpy's broadcast subtraction, without its per-row loop of three (for 40,056 points, the
    two alternated with fresh outputs: 0.20-0.22 against 0.36-0.38 ms)."""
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
    ``trace._eye_clear_of_its_tet``): the formula of the numpy code it replaced, without its
    small-array calls (about 0.1 ms a frame); not bit for bit, since numpy's norm and dot may
    round differently by a few units of roundoff, far below the tolerance."""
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

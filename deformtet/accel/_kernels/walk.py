"""The tet walk of a batch of rays: ``_walk`` steps one ray from face to face, ``_trace_chunk``
sets up and finishes the rays of one parallel task, ``_trace_rays`` splits a batch into tasks.
The signs it decides from are those of ``walk_signs``."""
from __future__ import annotations

import numba as nb
import numpy as np
from numba import prange

from .walk_signs import (ST_CAP, ST_HIT, ST_LOST, ST_MISS, _FVA, _JIT, _U0, _U1, _U2, _U3, _U4,
                         _U8, _UFV1, _UFV2, _eye_frame, _hit, _is_f32, _pick, _pierced, _proj,
                         _proj_at, _ray_frame, _ray_origin, _side, _start_search, _world_eye)
from .kdop import N_KDOP, _kdop_miss, _kdop_offsets, _ray_cull_mask


#: Rays per parallel task of ``_trace_rays`` (``_chunk_size``): at most this many, halved down
#: to ``_CHUNK_MIN`` while the rays would give fewer than ``_CHUNKS_PER_THREAD`` tasks per
#: thread.  Each task is a call of ``_trace_chunk`` with a fixed cost of its own, so large
#: tasks win while every thread still gets several (chosen on ``bench/bench_walk.py``,
#: ``docs/perf-log.md``).
_CHUNK = 1024
_CHUNK_MIN = 64
_CHUNKS_PER_THREAD = 8


def _chunk_size(n, threads):
    """Rays per parallel task for n rays on this many threads (see ``_CHUNK``)."""
    ch = _CHUNK
    while ch > _CHUNK_MIN and n < ch * _CHUNKS_PER_THREAD * threads:
        ch //= 2
    return ch


# ----------------------------------------------------------------------------- the walk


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
    infinity (its barycentrics kept).  No array arguments (see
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

    Long by necessity: each ray's start (the shared or located start tet, the k-DOP test, the
    tile prefix, the entry face, the first exit), its walk and the writing of its outputs form
    one loop body whose state lives in registers; moving the start into helpers made both this
    kernel and the packet kernel slower on ``bench/bench_walk.py`` (``docs/perf-log.md``).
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
            # (only the outputs a miss is read for: these are most of the camera rays, and
            # writing the other four arrays would cost a pass over them)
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

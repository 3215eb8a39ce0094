"""Walk prefixes shared by the camera rays of an image tile, certified for the tile's whole cone
of rays."""
from __future__ import annotations

import numba as nb
import numpy as np
from numba import prange

from .walk_signs import _FV1, _FV2, _FVA, _JIT
from .kdop import N_KDOP, _kdop_dot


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

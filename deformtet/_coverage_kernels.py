"""Private numba kernel of the camera coverage cull (see ``trace.camera_coverage``).

A pinhole camera's ray through pixel (i, j) can only hit a constrained triangle whose central
projection from the eye covers the pixel's centre.  Every triangle in front of the eye is
projected and the pixel centres within a margin of its projection are marked; a ray whose pixel
no triangle marks cannot hit anything, and the walk does not start for it.  The margin exceeds
every rounding between the walk's decision and this test (``_coverage``'s docstring), so the cull
changes no result: the tests compare every render against one without it.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba import prange

#: A triangle with a vertex within this fraction of its largest eye distance of the eye's plane
#: (or behind it, while another vertex is in front) projects to an unbounded region: the frame is
#: then traced without the cull.
NEAR_PLANE_REL = 2.0**-20
#: Margin, in pixels, beyond the rounding terms of ``_coverage``.
PIXEL_MARGIN = 1e-6
#: Projected coordinates beyond this many pixels are not edge-tested (their rounding would
#: approach the margin); the box is marked instead.
EDGE_TEST_MAX = 2.0**20
_EPS = 2.0**-52


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _coverage(P, F, eye, B, tx, ty, w, h, rel, nth, out):
    """Mark in out (h * w, uint8; row-major pixels) every pixel whose centre lies within the
    margin of the projection of a triangle F (k, 3) of the points P (m, 3), 0 elsewhere; the
    camera is eye (3,), B (3, 3) the rows forward, right, up, tx / ty the tangents of the half
    angles.  Returns 1 when a triangle reaches the eye's plane (nothing may be culled; out is
    then meaningless).  One chunk of triangles per thread, each marking its own image, then an
    OR of the images (no two threads write one byte); nth: the number of chunks.
    """
    k = F.shape[0]
    buf = np.zeros((nth, h * w), np.uint8)
    full = np.zeros(nth, np.int64)
    for c in prange(nth):
        full[c] = _coverage_chunk(P, F, c * k // nth, (c + 1) * k // nth, eye, B, tx, ty, w, h,
                                  rel, buf[c])
    for q in prange(h * w):
        v = np.uint8(0)
        for c in range(nth):
            v |= buf[c, q]
        out[q] = v
    return 1 if full.sum() > 0 else 0


@nb.njit(cache=True, error_model="numpy", nogil=True)
def _coverage_chunk(P, F, f0, f1, eye, B, tx, ty, w, h, rel, out):
    """``_coverage`` for the triangles F[f0:f1] (out zeroed), without threads.  Returns 1 when
    one of them reaches the eye's plane.

    Why no ray the walk would send into a triangle is culled: the walk reports a hit on a
    triangle when the signs of its three edges, exact for the computed 2D projections of its
    vertices, put the ray's origin inside it.  Each computed projection is within a few units of
    roundoff u of (|p| + |o|) of the exact one (u = 2^-53 or 2^-24: float32 vertices, origin,
    shear and arithmetic), and a parallel projection along the ray moves no distance up, so the
    true ray passes within ``slack = rel (max |p| + |o|)`` of the triangle (rel = 128 u,
    ``trace.COVERAGE_SLACK``).  A point moved by delta at depth z >= zmin moves its
    tangent-plane position (x / z, y / z) by at most delta (1 + tx + ty) / zmin when it
    projects into the view (|x / z| <= tx, |y / z| <= ty).  Pixel directions are rounded (and
    the camera basis is orthonormal) to a few units of 2^-52, and the pixel coordinates c of the
    vertices computed here to a few units of 2^-52 |c|.  The margin, in pixels, is therefore
    ``PIXEL_MARGIN + 16 * 2^-52 max|c| + w / (2 tx) (1 + tx + ty) (64 * 2^-52 + slack / zmin)``,
    and a pixel is marked when its centre lies within the margin of the projected triangle (its
    box, then the three edge lines, each edge's function scaled by its length): every point
    within that distance of the triangle passes all three tests.  A triangle wholly behind the
    eye's plane by more than the slack cannot be reached by the walk, which moves forward.
    """
    sc = w / (2.0 * tx)  # pixels per tangent-plane unit (the same vertically: tx / ty = w / h)
    # (so pixel coordinates are (x / z) sc + w / 2 and h / 2 - (y / z) sc)
    angle = 1.0 + tx + ty
    ex, ey, ez = eye[0], eye[1], eye[2]
    eye_max = max(abs(ex), abs(ey), abs(ez))
    for f in range(f0, f1):
        z0, x0, y0, q0 = _cam(P, F[f, 0], ex, ey, ez, B)
        z1, x1, y1, q1 = _cam(P, F[f, 1], ex, ey, ez, B)
        z2, x2, y2, q2 = _cam(P, F[f, 2], ex, ey, ez, B)
        zmin = min(z0, z1, z2)
        qmax = max(q0, q1, q2)
        slack = rel * (qmax + 2.0 * eye_max)  # rel times max |p| + |eye| over the triangle
        near = NEAR_PLANE_REL * qmax + slack
        if max(z0, z1, z2) < -near:
            continue  # wholly behind the eye: no forward ray comes within slack of it
        if zmin <= near:
            return 1
        # continuous pixel coordinates: pixel (i, j)'s centre is at (i + 0.5, j + 0.5)
        iz0 = 1.0 / z0
        iz1 = 1.0 / z1
        iz2 = 1.0 / z2
        c0 = x0 * iz0 * sc + 0.5 * w
        c1 = x1 * iz1 * sc + 0.5 * w
        c2 = x2 * iz2 * sc + 0.5 * w
        r0 = 0.5 * h - y0 * iz0 * sc
        r1 = 0.5 * h - y1 * iz1 * sc
        r2 = 0.5 * h - y2 * iz2 * sc
        cmin = min(c0, c1, c2)
        cmax = max(c0, c1, c2)
        rmin = min(r0, r1, r2)
        rmax = max(r0, r1, r2)
        big = max(abs(cmin), abs(cmax), abs(rmin), abs(rmax))
        m = (PIXEL_MARGIN + 16.0 * _EPS * big
             + sc * angle * (64.0 * _EPS + slack * max(iz0, iz1, iz2)))
        j0 = max(0.0, math.ceil(cmin - m - 0.5))
        j1 = min(w - 1.0, math.floor(cmax + m - 0.5))
        i0 = max(0.0, math.ceil(rmin - m - 0.5))
        i1 = min(h - 1.0, math.floor(rmax + m - 0.5))
        if j0 > j1 or i0 > i1:
            continue
        ja, jb, ia, ib = int(j0), int(j1), int(i0), int(i1)
        area = (c1 - c0) * (r2 - r0) - (r1 - r0) * (c2 - c0)
        e01 = math.sqrt((c1 - c0) ** 2 + (r1 - r0) ** 2)
        e12 = math.sqrt((c2 - c1) ** 2 + (r2 - r1) ** 2)
        e20 = math.sqrt((c0 - c2) ** 2 + (r0 - r2) ** 2)
        emax = max(e01, e12, e20)
        if (big > EDGE_TEST_MAX
                or abs(area) <= 1e-9 * emax * emax):
            for i in range(ia, ib + 1):
                for j in range(ja, jb + 1):
                    out[i * w + j] = 1
            continue
        s = 1.0 if area > 0.0 else -1.0
        # edge (a, b) keeps the pixel centres p with s * cross(b - a, p - a) >= -m |b - a|,
        # written as A pr + Bc pc + C >= 0 (rounding: about 2^-52 * 2^22 |b - a|, far below
        # the margin's m |b - a|); evaluated without branches, the tests being unpredictable
        A0, B0, C0 = _edge(c0, r0, c1, r1, s, m * e01)
        A1, B1, C1 = _edge(c1, r1, c2, r2, s, m * e12)
        A2, B2, C2 = _edge(c2, r2, c0, r0, s, m * e20)
        for i in range(ia, ib + 1):
            pr = i + 0.5
            u0 = A0 * pr + C0
            u1 = A1 * pr + C1
            u2 = A2 * pr + C2
            for j in range(ja, jb + 1):
                pc = j + 0.5
                inside = (u0 + B0 * pc >= 0.0) & (u1 + B1 * pc >= 0.0) & (u2 + B2 * pc >= 0.0)
                out[i * w + j] |= np.uint8(inside)
    return 0


@nb.njit(cache=True, error_model="numpy", inline="always")
def _edge(ca, ra, cb, rb, s, me):
    """(A, Bc, C) with A pr + Bc pc + C = s * cross(b - a, p - a) + me for p = (pr, pc)."""
    ex = cb - ca
    ey = rb - ra
    return s * ex, -s * ey, s * (ey * ca - ex * ra) + me


@nb.njit(cache=True, error_model="numpy", inline="always")
def _cam(P, v, ex, ey, ez, B):
    """Camera coordinates (depth, right, up) of point v and its largest |coordinate| from the
    eye."""
    qx = P[v, 0] - ex
    qy = P[v, 1] - ey
    qz = P[v, 2] - ez
    return (qx * B[0, 0] + qy * B[0, 1] + qz * B[0, 2],
            qx * B[1, 0] + qy * B[1, 1] + qz * B[1, 2],
            qx * B[2, 0] + qy * B[2, 1] + qz * B[2, 2],
            max(abs(qx), abs(qy), abs(qz)))


@nb.njit(cache=True, error_model="numpy")
def _tiles_covered(mask, h, w, tile, out):
    """out[tile row * tiles per row + tile column] = 1 when a pixel of that tile of mask
    (h * w, row-major) is set (out zeroed; tiles of tile x tile pixels, row by row)."""
    ntj = (w + tile - 1) // tile
    for i in range(h):
        base = (i // tile) * ntj
        for tj in range(ntj):
            if out[base + tj]:
                continue
            for j in range(tj * tile, min(w, (tj + 1) * tile)):
                if mask[i * w + j]:
                    out[base + tj] = 1
                    break

"""Private numba kernel of the camera coverage cull (see ``trace.camera_coverage``).

A pinhole camera's ray through pixel (i, j) can only hit a constrained triangle whose central
projection from the eye covers the pixel's centre.  Every triangle in front of the eye is
projected and the pixel centres within a margin of its projection are marked; a ray whose pixel
no triangle marks cannot hit anything, and the walk does not start for it.  The margin exceeds
every rounding between the walk's decision and this test (``_coverage``'s docstring), so the cull
changes no result: the tests compare every render against one without it.

Triangles a walk from the eye cannot reach first are left out: a walk crosses only
unconstrained faces before its hit, so it reaches a triangle from a tet of the eye's component
(``_components``); a triangle with no such tet beside it is skipped, and one reached from one
side only is skipped when the eye lies beyond its plane on the other side by more than the
walk's rounding could make up for (``_beyond``): the back faces of a closed surface seen from
outside, about half the triangles.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba import prange

from .walk_signs import _FVA  # the local faces' vertices, outward order

#: A triangle with a vertex within this fraction of its largest eye distance of the eye's plane
#: (or behind it, while another vertex is in front) projects to an unbounded region: the frame is
#: then traced without the cull.
NEAR_PLANE_REL = 2.0**-20
#: Margin, in pixels, beyond the rounding terms of ``_coverage``.
PIXEL_MARGIN = 1e-6
#: Pixel coordinates or margins above this mark the whole image (``_coverage_chunk``).
_FINITE_MAX = 2.0**100
#: Projected coordinates beyond this many pixels are not edge-tested (their rounding would
#: approach the margin); the box is marked instead.
EDGE_TEST_MAX = 2.0**20
_EPS = 2.0**-52


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _coverage(P, F, M, eye, B, tx, ty, w, h, rel, nth, tile, ptile, out, act):
    """Mark every pixel whose centre lies within the margin of the projection of a triangle F
    (k, 3) of the points P (m, 3) with 1 in out ((h * w,) uint8), 0 elsewhere.  The camera is
    eye (3,), B (3, 3) the rows forward, right, up, tx / ty the tangents of the half angles; M
    (k,) int8, or empty for 0 everywhere: per triangle 2 to skip it, +1 / -1 to skip it when
    the eye lies beyond its plane on the side its normal (in F's order, times M) points to, by
    more than the margin of ``_beyond`` (see ``trace.camera_coverage``), 0 to keep it.  Returns
    1 when a kept triangle reaches the eye's plane (nothing may be culled; out is then
    meaningless).

    out's order: tile 0, row-major pixels; otherwise the render driver's tile order of the rays
    (``accel.tiles.tile_order``: tile x tile tiles row by row, pixels row by row inside a tile).
    With ptile > 0 (tile a multiple of it), act (zeroed, one entry per ptile x ptile tile, row
    by row) gets 1 for the tiles holding a marked pixel.

    One chunk of triangles per thread (every nth triangle, so that the chunks share the back
    faces the mode test skips and the front faces it keeps alike, which beat contiguous runs on
    ``bench/bench_walk.py``), each marking its own row-major image, then an OR of the images,
    copied in out's order by bands of tile rows in parallel: the tile order's positions
    and the ptile flags come from the loop counters (no index array to read, and no two threads
    write one byte of out or act; a gather through an index array cost a pass over it); nth:
    the number of chunks.
    """
    k = F.shape[0]
    buf = np.zeros((nth, h * w), np.uint8)
    full = np.zeros(nth, np.int64)
    for c in prange(nth):
        full[c] = _coverage_chunk(P, F, M, c, k, nth, eye, B, tx, ty, w, h, rel, buf[c])
    if full.sum() > 0:
        return 1  # out is meaningless: nothing to OR or copy
    img = buf[0]
    if nth > 1:
        for q in prange(h * w):
            v = img[q]
            for c in range(1, nth):
                v |= buf[c, q]
            img[q] = v
    if tile <= 0:
        out[:] = img
        return 0
    npj = (w + ptile - 1) // ptile if ptile > 0 else 0
    for tb in prange((h + tile - 1) // tile):
        i0 = tb * tile
        i1 = min(h, i0 + tile)
        rows = i1 - i0
        if ptile > 0:  # the flags: the OR of each band of ptile rows, tested per ptile columns
            orow = np.empty(w, np.uint8)
            for pb in range(i0, i1, ptile):
                orow[:] = img[pb * w:(pb + 1) * w]
                for i in range(pb + 1, min(i1, pb + ptile)):
                    for j in range(w):
                        orow[j] |= img[i * w + j]
                for js in range(0, w, ptile):
                    for j in range(js, min(w, js + ptile)):
                        if orow[j]:
                            act[(pb // ptile) * npj + js // ptile] = 1
                            break
        for j0 in range(0, w, tile):
            j1 = min(w, j0 + tile)
            # tile order: every earlier band of tiles is full (i0 w pixels), then this band's
            # earlier tiles (j0 columns of `rows` rows each)
            q = i0 * w + j0 * rows
            for i in range(i0, i1):
                out[q:q + j1 - j0] = img[i * w + j0:i * w + j1]
                q += j1 - j0
    return 0


@nb.njit(cache=True, error_model="numpy", nogil=True)
def _coverage_chunk(P, F, M, f0, f1, fs, eye, B, tx, ty, w, h, rel, out):
    """``_coverage`` for the triangles F[f0:f1:fs] (out zeroed), without threads.  Returns 1
    when one of them reaches the eye's plane.

    Why no ray the walk would send into a triangle is culled: the walk reports a hit on a
    triangle when the signs of its three edges, exact for the computed 2D projections of its
    vertices, put the ray's origin inside it.  Each computed projection is within a few units of
    roundoff u of (|p| + |o|) of the exact one (u = 2^-53 or 2^-24: float32 vertices, origin,
    shear and arithmetic), and a parallel projection along the ray moves no distance up, so the
    true ray passes within ``slack = rel (max |p| + |o|)`` of the triangle (rel = 128 u,
    ``trace.COVERAGE_SLACK``).  A point moved by delta at depth z >= zmin moves its
    tangent-plane position (x / z, y / z) by at most delta (1 + tx + ty) / zmin when it
    projects into the view (|x / z| <= tx, |y / z| <= ty).  Pixel directions are rounded (and
    the camera basis is orthonormal) to a few units of 2^-52, which moves a pixel's tangent
    position by a few units of 2^-52 (1 + tx + ty)^2.  The pixel coordinates c of the vertices
    computed here are accurate to a few units of 2^-52 |c| for vertices in the view; for a
    vertex far outside it the error is about 2^-52 |x / z| sc, but radial (along the ray from
    the image centre through the vertex), so the triangle's edges move by no more near the
    image.  The margin, in pixels, is therefore
    ``PIXEL_MARGIN + 16 * 2^-52 max|c| + w / (2 tx) ((1 + tx + ty)^2 64 * 2^-52 + (1 + tx + ty)
    slack / zmin)``,
    and a pixel is marked when its centre lies within the margin of the projected triangle (its
    box, then the three edge lines, each edge's function scaled by its length): every point
    within that distance of the triangle passes all three tests; coordinates or margins beyond
    2^100 pixels mark the whole image.  A triangle wholly behind the eye's plane by more than
    ``2^-20 qmax + slack`` cannot be reached by the walk, which moves forward.
    """
    sc = w / (2.0 * tx)  # pixels per tangent-plane unit (the same vertically: tx / ty = w / h)
    # (so pixel coordinates are (x / z) sc + w / 2 and h / 2 - (y / z) sc)
    angle = 1.0 + tx + ty
    ex, ey, ez = eye[0], eye[1], eye[2]
    eye_max = max(abs(ex), abs(ey), abs(ez))
    use_m = M.shape[0] > 0
    for f in range(f0, f1, fs):
        if use_m and M[f] == 2:
            continue  # no side of it is in the eye's component: the walk never reaches it
        if use_m and M[f] != 0:  # (before the projection: about half the triangles go here)
            qmax = max(_qmax(P, F[f, 0], ex, ey, ez), _qmax(P, F[f, 1], ex, ey, ez),
                       _qmax(P, F[f, 2], ex, ey, ez))
            if _beyond(P, F[f, 0], F[f, 1], F[f, 2], ex, ey, ez, np.float64(M[f]),
                       rel * (qmax + 2.0 * eye_max)):
                continue  # reached only from the side the eye is not on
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
             + sc * (angle * angle * 64.0 * _EPS + angle * slack * max(iz0, iz1, iz2)))
        if not (big < _FINITE_MAX and m < _FINITE_MAX):
            # coordinates beyond float range (a telephoto camera, a vertex near the eye's
            # plane): its projection is not computed well enough to bound; mark every pixel
            ja, jb, ia, ib = 0, w - 1, 0, h - 1
            big = _FINITE_MAX
        else:
            # the box in floating point, clamped to the image before any integer conversion
            j0 = np.ceil(max(cmin - m - 0.5, -1.0))
            j1 = np.floor(min(cmax + m - 0.5, float(w)))
            i0 = np.ceil(max(rmin - m - 0.5, -1.0))
            i1 = np.floor(min(rmax + m - 0.5, float(h)))
            j0 = max(j0, 0.0)
            j1 = min(j1, w - 1.0)
            i0 = max(i0, 0.0)
            i1 = min(i1, h - 1.0)
            if j0 > j1 or i0 > i1:
                continue
            ja, jb, ia, ib = int(j0), int(j1), int(i0), int(i1)
            big = max(big, m)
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
def _beyond(P, ia, ib, ic, ex, ey, ez, sign, slack):
    """Whether the eye lies on the side of the triangle's plane its normal sign * (b - a) x
    (c - a) points to, farther than a walk's rounding could make up for: s = sign n . (eye - a)
    above ``16 slack L (|eye - a| + L) + 16 * 2^-52 L^2 |eye - a|`` (L: its longest edge).

    Why: the walk leaves a tet through a face only when the face's three edge signs, exact for
    the computed projections, are +1 in the tet's outward order: the computed projection of the
    face has positive area, and the true ray passes within slack of the face.  Each computed
    projected vertex is within slack of the exact one and projected edges are at most sqrt(3)
    times longer than in 3D, so the exact projected area, area * (d . n_out) / d_kz with d a
    unit vector and d_kz <= 1, exceeds -(2 sqrt(3) slack L + 2 slack^2): d . n_out > -(3.5 slack
    L + 2 slack^2) / area.  With the eye at distance delta = s / |n| on the side n_out points
    to, the ray's distance to the plane, delta + t d . n_out, is within slack of 0 at the face,
    where t <= D = |eye - a| + L + slack: impossible when delta > slack (2 + (3.5 L + 2 slack)
    D / area), which the bound implies (s = 2 area delta, 2 area <= 0.87 L^2 and D >= L); the
    last term bounds the rounding of s itself.
    """
    ax = P[ia, 0]
    ay = P[ia, 1]
    az = P[ia, 2]
    ux = P[ib, 0] - ax
    uy = P[ib, 1] - ay
    uz = P[ib, 2] - az
    vx = P[ic, 0] - ax
    vy = P[ic, 1] - ay
    vz = P[ic, 2] - az
    qx = ex - ax
    qy = ey - ay
    qz = ez - az
    s = sign * ((uy * vz - uz * vy) * qx + (uz * vx - ux * vz) * qy + (ux * vy - uy * vx) * qz)
    if s <= 0.0:
        return False  # the bound is not negative (the front faces end here, without a root)
    # one root for the longest edge (a correctly rounded root is monotone: the same L)
    L = math.sqrt(max(ux * ux + uy * uy + uz * uz, vx * vx + vy * vy + vz * vz,
                      (vx - ux) ** 2 + (vy - uy) ** 2 + (vz - uz) ** 2))
    Q = math.sqrt(qx * qx + qy * qy + qz * qz)
    return s > 16.0 * slack * L * (Q + L) + 16.0 * _EPS * L * L * Q


@nb.njit(cache=True, error_model="numpy", inline="always")
def _edge(ca, ra, cb, rb, s, me):
    """(A, Bc, C) with A pr + Bc pc + C = s * cross(b - a, p - a) + me for p = (pr, pc)."""
    ex = cb - ca
    ey = rb - ra
    return s * ex, -s * ey, s * (ey * ca - ex * ra) + me


@nb.njit(cache=True, error_model="numpy", inline="always")
def _qmax(P, v, ex, ey, ez):
    """The largest |coordinate| of point v from the eye (as ``_cam`` computes it)."""
    return max(abs(P[v, 0] - ex), abs(P[v, 1] - ey), abs(P[v, 2] - ez))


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
            _qmax(P, v, ex, ey, ez))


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


@nb.njit(cache=True, error_model="numpy")
def _components(R2, comp):
    """comp[t]: the connected component of tet t across unconstrained faces (R2: the walk's
    records, codes >= 0 for an interior unconstrained face); a walk from a tet visits only tets
    of its component before it reaches a constrained face."""
    m = R2.shape[0]
    comp[:] = -1
    stack = np.empty(m, np.int64)
    nc = 0
    for s in range(m):
        if comp[s] >= 0:
            continue
        comp[s] = nc
        top = 0
        stack[0] = s
        while top >= 0:
            t = stack[top]
            top -= 1
            for f in range(4):
                code = R2[t, 4 + f]
                if code >= 0:
                    u = code >> 2
                    if comp[u] < 0:
                        comp[u] = nc
                        top += 1
                        stack[top] = u
        nc += 1
    return nc


@nb.njit(cache=True, error_model="numpy")
def _face_sides(R2, SF, side_tet, side_sign):
    """For each constrained triangle q (SF (k, 3): its vertices in layout ids, in the order of
    ``mesh.surface_faces``): the tets on its sides (side_tet (k, 2), -1 for none) and whether
    SF's order is that tet's outward order of the face (side_sign +1) or the reverse (-1)."""
    side_tet[:] = -1
    side_sign[:] = 0
    for t in range(R2.shape[0]):
        for f in range(4):
            code = R2[t, 4 + f]
            if code > -2:
                continue
            q = -2 - code
            s = 0 if side_tet[q, 0] < 0 else 1
            side_tet[q, s] = t
            a = R2[t, _FVA[f, 0]]
            b = R2[t, _FVA[f, 1]]
            same = ((a == SF[q, 0] and b == SF[q, 1]) or (a == SF[q, 1] and b == SF[q, 2])
                    or (a == SF[q, 2] and b == SF[q, 0]))
            side_sign[q, s] = 1 if same else -1

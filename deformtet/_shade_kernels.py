"""Per-pixel kernels (private; flat arrays): camera directions, normals, light directions, the
lit mask, shadow-ray starts, hit points and Lambert shading.

One pass per quantity over all pixels in ``prange``, instead of numpy expressions that each
allocate and sweep the (r, 3) arrays: at 512 x 512 the numpy version cost about 50 ms of a
frame, as much as a third of the walk.
"""
import math

import numba as nb
import numpy as np


@nb.njit(parallel=True, cache=True)
def facing_normals(points, faces, face, dirs, out):
    """out[i]: unit normal of triangle face[i] turned against dirs[i] (0 for a miss)."""
    for i in nb.prange(len(face)):
        f = face[i]
        if f < 0:
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            out[i, 2] = 0.0
            continue
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        ux = points[b, 0] - points[a, 0]
        uy = points[b, 1] - points[a, 1]
        uz = points[b, 2] - points[a, 2]
        vx = points[c, 0] - points[a, 0]
        vy = points[c, 1] - points[a, 1]
        vz = points[c, 2] - points[a, 2]
        nx = uy * vz - uz * vy
        ny = uz * vx - ux * vz
        nz = ux * vy - uy * vx
        ln = math.sqrt(nx * nx + ny * ny + nz * nz)
        if ln > 0.0:
            nx /= ln
            ny /= ln
            nz /= ln
        else:
            nx = 0.0
            ny = 0.0
            nz = 0.0
        if nx * dirs[i, 0] + ny * dirs[i, 1] + nz * dirs[i, 2] > 0.0:
            nx = -nx
            ny = -ny
            nz = -nz
        out[i, 0] = nx
        out[i, 1] = ny
        out[i, 2] = nz


@nb.njit(cache=True)
def _toward(light, p, i, ldir, dist, k):
    """ldir[k], dist[k]: unit direction and distance from point p[i] to the light (0, 0 when
    the point is the light or not finite)."""
    vx = light[0] - p[i, 0]
    vy = light[1] - p[i, 1]
    vz = light[2] - p[i, 2]
    d = math.sqrt(vx * vx + vy * vy + vz * vz)
    dist[k] = d
    if d > 0.0:
        ldir[k, 0] = vx / d
        ldir[k, 1] = vy / d
        ldir[k, 2] = vz / d
    else:
        ldir[k, 0] = 0.0
        ldir[k, 1] = 0.0
        ldir[k, 2] = 0.0


@nb.njit(parallel=True, cache=True)
def light_directions(hitp, light, ldir, dist):
    """ldir[i], dist[i]: unit direction and distance from hitp[i] to the light (0, 0 when the
    point is the light or not finite)."""
    for i in nb.prange(len(hitp)):
        _toward(light, hitp, i, ldir, dist, i)


def encode_thresholds(gamma):
    """(255,) float64: T[k] = ((k + 0.5) / 255) ** gamma, the linear values at which the 8-bit
    gamma encoding round(255 v ** (1 / gamma)) steps from k to k + 1."""
    return ((np.arange(255) + 0.5) / 255.0) ** float(gamma)


@nb.njit(cache=True)
def _encode(v, thr):
    """round(255 v ** (1 / gamma)) for v in [0, 1] by binary search of the thresholds (no pow
    per channel; equal to the direct formula except within rounding of a threshold)."""
    lo = 0
    hi = 255  # answer in [lo, hi]: the number of thresholds <= v
    while lo < hi:
        mid = (lo + hi) >> 1
        if v >= thr[mid]:
            lo = mid + 1
        else:
            hi = mid
    return np.uint8(lo)


@nb.njit(parallel=True, cache=True)
def shade(face, normals, ldir, visible, use_visible, sid, use_sid, palette, intensity, ambient,
          background, thr, out):
    """out[i] (uint8 RGB): Lambert with ambient, gamma-encoded (thresholds thr,
    :func:`encode_thresholds`); background for a miss."""
    npal = palette.shape[0]
    bg = np.empty(3, np.uint8)  # the same for every miss: encoded once
    for k in range(3):
        bg[k] = _encode(min(max(background[k], 0.0), 1.0), thr)
    for i in nb.prange(len(face)):
        f = face[i]
        if f < 0:
            for k in range(3):
                out[i, k] = bg[k]
            continue
        p = 0
        if use_sid:
            p = (max(sid[f], 1) - 1) % npal
        lam = normals[i, 0] * ldir[i, 0] + normals[i, 1] * ldir[i, 1] + normals[i, 2] * ldir[i, 2]
        lam = max(0.0, lam) * intensity
        if use_visible and not visible[i]:
            lam = 0.0
        s = ambient + (1.0 - ambient) * lam
        for k in range(3):
            out[i, k] = _encode(min(max(palette[p, k] * s, 0.0), 1.0), thr)


@nb.njit(parallel=True, cache=True)
def hit_points(face, bary, vid, pts, out):
    """out[i] = sum_k bary[i, k] pts[vid[i, k]] for a hit (face >= 0), NaN for a miss."""
    for i in nb.prange(len(face)):
        if face[i] < 0:
            out[i, 0] = np.nan
            out[i, 1] = np.nan
            out[i, 2] = np.nan
            continue
        for c in range(3):
            out[i, c] = (bary[i, 0] * pts[vid[i, 0], c] + bary[i, 1] * pts[vid[i, 1], c]
                         + bary[i, 2] * pts[vid[i, 2], c])


@nb.njit(parallel=True, cache=True)
def pinhole_directions(fwd, right, up, xs, ys, out):
    """out[i * w + j]: unit vector along fwd + xs[j] right + ys[i] up (row-major pixels)."""
    w = len(xs)
    for i in nb.prange(len(ys)):
        y = ys[i]
        for j in range(w):
            x = xs[j]
            dx = (fwd[0] + x * right[0]) + y * up[0]
            dy = (fwd[1] + x * right[1]) + y * up[1]
            dz = (fwd[2] + x * right[2]) + y * up[2]
            ln = math.sqrt(dx * dx + dy * dy + dz * dz)
            r = i * w + j
            out[r, 0] = dx / ln
            out[r, 1] = dy / ln
            out[r, 2] = dz / ln


@nb.njit(parallel=True, cache=True)
def lit_mask(face, normals, ldir, out):
    """out[i]: ray i hit a surface whose (viewer-facing) normal faces the light."""
    for i in nb.prange(len(face)):
        out[i] = face[i] >= 0 and (normals[i, 0] * ldir[i, 0] + normals[i, 1] * ldir[i, 1]
                                   + normals[i, 2] * ldir[i, 2]) > 0.0


@nb.njit(parallel=True, cache=True)
def shadow_starts(idx, bary, vid, pts, light, bary_min, out_o, out_d, out_dist):
    """Shadow ray k of pixel idx[k]: origin on its hit triangle with every barycentric at least
    bary_min (renormalised), unit direction and distance to the light."""
    for k in nb.prange(len(idx)):
        i = idx[k]
        b0 = max(bary[i, 0], bary_min)
        b1 = max(bary[i, 1], bary_min)
        b2 = max(bary[i, 2], bary_min)
        s = b0 + b1 + b2
        b0 /= s
        b1 /= s
        b2 /= s
        a = vid[i, 0]
        b = vid[i, 1]
        c = vid[i, 2]
        for q in range(3):
            out_o[k, q] = b0 * pts[a, q] + b1 * pts[b, q] + b2 * pts[c, q]
        _toward(light, out_o, k, out_d, out_dist, k)


@nb.njit(parallel=True, cache=True)
def to_pixel_order(order, rgb, t, face, steps, shadowed, use_shadowed, o_rgb, o_t, o_face,
                   o_steps, o_shadowed):
    """o_x[order[k]] = x[k] for the per-ray results of a render traced in tile order (one pass
    over the rays instead of one scattered numpy assignment per array)."""
    for k in nb.prange(len(order)):
        i = order[k]
        o_t[i] = t[k]
        o_face[i] = face[k]
        o_steps[i] = steps[k]
        o_rgb[i, 0] = rgb[k, 0]
        o_rgb[i, 1] = rgb[k, 1]
        o_rgb[i, 2] = rgb[k, 2]
        if use_shadowed:
            o_shadowed[i] = shadowed[k]


@nb.njit(parallel=True, cache=True)
def gather_rows(order, src, out):
    """out[k] = src[order[k]] for (n, 3) rows (the camera rays in tile order)."""
    for k in nb.prange(len(order)):
        i = order[k]
        out[k, 0] = src[i, 0]
        out[k, 1] = src[i, 1]
        out[k, 2] = src[i, 2]

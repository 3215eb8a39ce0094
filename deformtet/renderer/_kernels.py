"""Per-pixel kernels (private; flat arrays): camera directions, normals, light directions and
Lambert shading; for the render driver, the surface terms of every accelerator's hits in one
pass, and the shading fused with the return from tile order to pixel order.

One pass per quantity over all pixels in ``prange``, instead of numpy expressions that each
allocate and sweep the (r, 3) arrays (which cost as much as the walk itself at 512 x 512).
"""
import math

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def _facing_normal(points, faces, f, dx, dy, dz):
    """Unit normal of triangle f turned against the direction d (0 for a degenerate one)."""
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
    if nx * dx + ny * dy + nz * dz > 0.0:
        nx = -nx
        ny = -ny
        nz = -nz
    return nx, ny, nz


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
        out[i, 0], out[i, 1], out[i, 2] = _facing_normal(points, faces, f, dirs[i, 0],
                                                         dirs[i, 1], dirs[i, 2])


@nb.njit(cache=True)
def _toward(light, p, i, ldir, dist, k):
    """ldir[k], dist[k]: unit direction and distance from point p[i] to the light (direction 0
    when the point is the light or NaN)."""
    ldir[k, 0], ldir[k, 1], ldir[k, 2], dist[k] = _unit(light[0] - p[i, 0], light[1] - p[i, 1],
                                                        light[2] - p[i, 2])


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
    """round(255 v ** (1 / gamma)) for v in [0, 1]: the number of thresholds thr[k] <= v
    (:func:`encode_thresholds`), by a binary search of eight steps whose tests are added, not
    branched on (the pixels' values are unpredictable; no pow per channel).  Equal to the
    direct formula except within rounding of a threshold."""
    lo = 0  # thr[:lo] <= v
    step = 128
    while step > 0:  # constant trip count: unrolled; reads thr[0..254] (lo + step <= 255)
        lo += step * np.int64(v >= thr[lo + step - 1])
        step >>= 1
    return np.uint8(lo)


@nb.njit(cache=True, inline="always")
def _shade_one(normals, ldir, i, f, lit_k, sid, use_sid, palette, intensity, ambient, thr,
               bg, out, o):
    """out[o] (uint8 RGB): Lambert with ambient of ray i, which hit triangle f, gamma-encoded
    (lit_k: the light is not occluded); bg for a miss (f < 0)."""
    if f < 0:
        for k in range(3):
            out[o, k] = bg[k]
        return
    p = 0
    if use_sid:
        p = (max(sid[f], 1) - 1) % palette.shape[0]
    lam = normals[i, 0] * ldir[i, 0] + normals[i, 1] * ldir[i, 1] + normals[i, 2] * ldir[i, 2]
    lam = max(0.0, lam) * intensity
    if not lit_k:
        lam = 0.0
    s = ambient + (1.0 - ambient) * lam
    for k in range(3):
        out[o, k] = _encode(min(max(palette[p, k] * s, 0.0), 1.0), thr)


@nb.njit(cache=True)
def _background(background, thr):
    """(3,) uint8: the encoded colour of a miss (the same for every miss: encoded once)."""
    bg = np.empty(3, np.uint8)
    for k in range(3):
        bg[k] = _encode(min(max(background[k], 0.0), 1.0), thr)
    return bg


@nb.njit(parallel=True, cache=True)
def shade(face, normals, ldir, visible, use_visible, sid, use_sid, palette, intensity, ambient,
          background, thr, out):
    """out[i] (uint8 RGB): Lambert with ambient, gamma-encoded (thresholds thr,
    :func:`encode_thresholds`); background for a miss."""
    bg = _background(background, thr)
    for i in nb.prange(len(face)):
        _shade_one(normals, ldir, i, face[i], (not use_visible) or visible[i], sid, use_sid,
                   palette, intensity, ambient, thr, bg, out, i)


@nb.njit(parallel=True, cache=True)
def shade_to_pixels(order, face, normals, ldir, lit, visible, use_visible, sid, use_sid,
                    palette, intensity, ambient, background, thr, t, steps, o_rgb, o_t, o_face,
                    o_steps, o_shadowed):
    """:func:`shade` of the rays of a render traced in tile order, written at their pixels
    (``order[k]``: the pixel of ray k) together with the depth, face and steps, and, with
    use_visible, o_shadowed = lit and not visible: one pass, no RGB array in tile order."""
    bg = _background(background, thr)
    for k in nb.prange(len(order)):
        i = order[k]
        f = face[k]
        o_t[i] = t[k]
        o_face[i] = f
        o_steps[i] = steps[k]
        if use_visible:
            o_shadowed[i] = lit[k] and not visible[k]
        _shade_one(normals, ldir, k, f, (not use_visible) or visible[k], sid, use_sid, palette,
                   intensity, ambient, thr, bg, o_rgb, i)


@nb.njit(parallel=True, cache=True)
def surface_terms(face, bary, vid, pts, points, faces, dirs, light, normals, ldir, lit):
    """Per ray i: normals[i] (:func:`facing_normals`) and ldir[i] (the unit direction
    from the hit point, sum_k bary[i, k] pts[vid[i, k]], to the light) and lit[i] (a hit whose
    viewer-facing normal faces the light), in one pass.  For a miss only lit[i] (False) is
    written: its normals and ldir rows are never read (``shade_to_pixels`` gives it the
    background), and most camera rays miss (their rows' writes were a third of the pass)."""
    for i in nb.prange(len(face)):
        f = face[i]
        if f < 0:
            lit[i] = False
            continue
        nx, ny, nz = _facing_normal(points, faces, f, dirs[i, 0], dirs[i, 1], dirs[i, 2])
        normals[i, 0] = nx
        normals[i, 1] = ny
        normals[i, 2] = nz
        vx = light[0] - _bary_point(bary, vid, pts, i, 0)
        vy = light[1] - _bary_point(bary, vid, pts, i, 1)
        vz = light[2] - _bary_point(bary, vid, pts, i, 2)
        lx, ly, lz, _ = _unit(vx, vy, vz)
        ldir[i, 0] = lx
        ldir[i, 1] = ly
        ldir[i, 2] = lz
        lit[i] = nx * lx + ny * ly + nz * lz > 0.0


@nb.njit(cache=True, inline="always")
def _bary_point(bary, vid, pts, i, c):
    """Coordinate c of sum_k bary[i, k] pts[vid[i, k]]."""
    return (bary[i, 0] * pts[vid[i, 0], c] + bary[i, 1] * pts[vid[i, 1], c]
            + bary[i, 2] * pts[vid[i, 2], c])


@nb.njit(cache=True, inline="always")
def _unit(vx, vy, vz):
    """(v / |v|, |v|), with 0 for the direction when v = 0 or NaN (a miss's hit point)."""
    d = math.sqrt(vx * vx + vy * vy + vz * vz)
    if d > 0.0:
        return vx / d, vy / d, vz / d, d
    return 0.0, 0.0, 0.0, d


@nb.njit(cache=True, inline="always")
def _pinhole(fwd, right, up, x, y):
    """Unit vector along fwd + x right + y up."""
    dx = (fwd[0] + x * right[0]) + y * up[0]
    dy = (fwd[1] + x * right[1]) + y * up[1]
    dz = (fwd[2] + x * right[2]) + y * up[2]
    ln = math.sqrt(dx * dx + dy * dy + dz * dz)
    return dx / ln, dy / ln, dz / ln


@nb.njit(parallel=True, cache=True)
def pinhole_directions(fwd, right, up, xs, ys, out):
    """out[i * w + j]: unit vector along fwd + xs[j] right + ys[i] up (row-major pixels)."""
    w = len(xs)
    for i in nb.prange(len(ys)):
        y = ys[i]
        for j in range(w):
            r = i * w + j
            out[r, 0], out[r, 1], out[r, 2] = _pinhole(fwd, right, up, xs[j], y)


@nb.njit(parallel=True, cache=True)
def pinhole_directions_at(fwd, right, up, xs, ys, pixels, out):
    """out[k]: :func:`pinhole_directions`' direction of the row-major pixel pixels[k] (the
    same values, in that order)."""
    w = len(xs)
    for k in nb.prange(len(pixels)):
        i = pixels[k] // w
        j = pixels[k] - i * w
        out[k, 0], out[k, 1], out[k, 2] = _pinhole(fwd, right, up, xs[j], ys[i])

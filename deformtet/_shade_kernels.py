"""Per-pixel shading kernels (private; flat arrays): normals, light directions, Lambert.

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


@nb.njit(parallel=True, cache=True)
def light_directions(hitp, light, ldir, dist):
    """ldir[i], dist[i]: unit direction and distance from hitp[i] to the light (0, 0 when the
    point is the light or not finite)."""
    for i in nb.prange(len(hitp)):
        vx = light[0] - hitp[i, 0]
        vy = light[1] - hitp[i, 1]
        vz = light[2] - hitp[i, 2]
        d = math.sqrt(vx * vx + vy * vy + vz * vz)
        dist[i] = d
        if d > 0.0:
            ldir[i, 0] = vx / d
            ldir[i, 1] = vy / d
            ldir[i, 2] = vz / d
        else:
            ldir[i, 0] = 0.0
            ldir[i, 1] = 0.0
            ldir[i, 2] = 0.0


@nb.njit(parallel=True, cache=True)
def shade(face, normals, ldir, visible, use_visible, sid, use_sid, palette, intensity, ambient,
          background, inv_gamma, out):
    """out[i] (uint8 RGB): Lambert with ambient, gamma-encoded; background for a miss."""
    npal = palette.shape[0]
    for i in nb.prange(len(face)):
        f = face[i]
        if f < 0:
            for k in range(3):
                v = min(max(background[k], 0.0), 1.0)
                out[i, k] = np.uint8(round(v ** inv_gamma * 255.0))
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
            v = min(max(palette[p, k] * s, 0.0), 1.0)
            out[i, k] = np.uint8(round(v ** inv_gamma * 255.0))


@nb.njit(parallel=True, cache=True)
def scatter(order, src, dst):
    """dst[order[i]] = src[i] (rows), e.g. tile order back to pixel order."""
    for i in nb.prange(len(order)):
        dst[order[i]] = src[i]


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

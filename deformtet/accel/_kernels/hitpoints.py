"""Private numba kernels on hit points: barycentric coordinates of ``o + t d`` on the hit
triangle (the generic accelerators' hits in the walk's form) and the starts of shadow rays,
on the hit face for the walk and offset along the normal for the others."""
import math

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def _to_light(light, px, py, pz):
    """(unit direction from p to the light, distance); direction 0 when p is the light."""
    vx = light[0] - px
    vy = light[1] - py
    vz = light[2] - pz
    d = math.sqrt(vx * vx + vy * vy + vz * vz)
    if d > 0.0:
        return vx / d, vy / d, vz / d, d
    return 0.0, 0.0, 0.0, d


@nb.njit(parallel=True, cache=True)
def hit_barycentrics(points, faces, face, origins, dirs, t, out_bary, out_vid):
    """For each ray i with face[i] >= 0: the barycentric coordinates (out_bary[i], summing to 1)
    of the point o_i + t[i] d_i projected into the plane of triangle face[i], whose vertices
    are out_vid[i] = faces[face[i]].  origins is (n, 3) or (1, 3) (shared).  Misses are not
    written.  A degenerate triangle gets (1, 0, 0)."""
    shared = origins.shape[0] == 1
    for i in nb.prange(len(face)):
        f = face[i]
        if f < 0:
            continue
        j = np.int64(0) if shared else np.int64(i)
        px = origins[j, 0] + t[i] * dirs[i, 0]
        py = origins[j, 1] + t[i] * dirs[i, 1]
        pz = origins[j, 2] + t[i] * dirs[i, 2]
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        out_vid[i, 0] = a
        out_vid[i, 1] = b
        out_vid[i, 2] = c
        # areas of the sub-triangles, measured along the triangle's normal n = (b-a) x (c-a)
        ux = points[b, 0] - points[a, 0]
        uy = points[b, 1] - points[a, 1]
        uz = points[b, 2] - points[a, 2]
        vx = points[c, 0] - points[a, 0]
        vy = points[c, 1] - points[a, 1]
        vz = points[c, 2] - points[a, 2]
        nx = uy * vz - uz * vy
        ny = uz * vx - ux * vz
        nz = ux * vy - uy * vx
        nn = nx * nx + ny * ny + nz * nz
        if not nn > 0.0:
            out_bary[i, 0] = 1.0
            out_bary[i, 1] = 0.0
            out_bary[i, 2] = 0.0
            continue
        wx = px - points[a, 0]
        wy = py - points[a, 1]
        wz = pz - points[a, 2]
        # beta = n . (w x v) / |n|^2, gamma = n . (u x w) / |n|^2
        beta = (nx * (wy * vz - wz * vy) + ny * (wz * vx - wx * vz)
                + nz * (wx * vy - wy * vx)) / nn
        gamma = (nx * (uy * wz - uz * wy) + ny * (uz * wx - ux * wz)
                 + nz * (ux * wy - uy * wx)) / nn
        out_bary[i, 0] = 1.0 - beta - gamma
        out_bary[i, 1] = beta
        out_bary[i, 2] = gamma


@nb.njit(parallel=True, cache=True)
def shadow_starts(idx, bary, vid, pts, light, bary_min, out_o, out_d, out_dist):
    """Shadow ray k of ray idx[k] of the walk: origin on its hit triangle with every barycentric
    coordinate at least bary_min (renormalised), unit direction and distance to the light."""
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
        out_d[k, 0], out_d[k, 1], out_d[k, 2], out_dist[k] = _to_light(
            light, out_o[k, 0], out_o[k, 1], out_o[k, 2])


@nb.njit(parallel=True, cache=True)
def offset_shadow_rays(idx, bary, vid, pts, normals, light, eps, out_o, out_d, out_dist):
    """Shadow ray k of ray idx[k] for accelerators without ray connectivity: origin at the hit
    point sum_q bary[i, q] pts[vid[i, q]] moved by eps along normals[i], unit direction and
    distance from there to the light."""
    for k in nb.prange(len(idx)):
        i = idx[k]
        for q in range(3):
            out_o[k, q] = (bary[i, 0] * pts[vid[i, 0], q] + bary[i, 1] * pts[vid[i, 1], q]
                           + bary[i, 2] * pts[vid[i, 2], q]) + eps * normals[i, q]
        out_d[k, 0], out_d[k, 1], out_d[k, 2], out_dist[k] = _to_light(
            light, out_o[k, 0], out_o[k, 1], out_o[k, 2])

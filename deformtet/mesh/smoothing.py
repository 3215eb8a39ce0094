"""Sliver removal by optimization-based smoothing of the free vertices (no topology change).

Delaunay refinement (TetGen's ``-q``) bounds the radius-edge ratio but leaves slivers: flat tets
with well-shaped faces. A sliver inverts under a tiny non-affine motion (a strain of the order of
its smallest dihedral angle in radians), so a deforming scene needs them gone. Each free vertex
(not on a scene surface or the domain box) is moved, one at a time, towards the point that
maximises the minimum quality of the tets around it; a move is kept only when that minimum
improves and every tet stays positively oriented (Freitag and Ollivier-Gooch, "Tetrahedral mesh
improvement using swapping and smoothing", IJNME 40, 1997, smoothing part, with a simple
line search instead of their active-set solver).

Quality of a tet: the volume-length ratio ``q = 6 sqrt(2) V / l_rms^3`` (1 for the regular tet,
0 for a flat one; Parthasarathy, Graichen, Hathaway, Finite Elem. Anal. Des. 15, 1994), which is
small for every kind of bad tet, slivers included. Surface and box vertices never move, so the
constrained faces stay exactly the input triangles.
"""
from __future__ import annotations

import numba as nb
import numpy as np

_SQRT2x6 = 6.0 * np.sqrt(2.0)


@nb.njit(cache=True, nogil=True)
def _tet_quality(p0, p1, p2, p3):
    ax = p1[0] - p0[0]
    ay = p1[1] - p0[1]
    az = p1[2] - p0[2]
    bx = p2[0] - p0[0]
    by = p2[1] - p0[1]
    bz = p2[2] - p0[2]
    cx = p3[0] - p0[0]
    cy = p3[1] - p0[1]
    cz = p3[2] - p0[2]
    vol6 = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
    s = ax * ax + ay * ay + az * az + bx * bx + by * by + bz * bz + cx * cx + cy * cy + cz * cz
    dx = p2[0] - p1[0]
    dy = p2[1] - p1[1]
    dz = p2[2] - p1[2]
    s += dx * dx + dy * dy + dz * dz
    dx = p3[0] - p1[0]
    dy = p3[1] - p1[1]
    dz = p3[2] - p1[2]
    s += dx * dx + dy * dy + dz * dz
    dx = p3[0] - p2[0]
    dy = p3[1] - p2[1]
    dz = p3[2] - p2[2]
    s += dx * dx + dy * dy + dz * dz
    lrms = np.sqrt(s / 6.0)
    return np.sqrt(2.0) * vol6 / (lrms * lrms * lrms)  # = 6 sqrt(2) V / l_rms^3


@nb.njit(cache=True, nogil=True)
def _star_min_quality(points, tets, star, a, b, v, pos):
    q = 1e300
    for j in range(a, b):
        t = star[j]
        p = np.empty((4, 3))
        for k in range(4):
            u = tets[t, k]
            if u == v:
                p[k, 0] = pos[0]
                p[k, 1] = pos[1]
                p[k, 2] = pos[2]
            else:
                p[k, 0] = points[u, 0]
                p[k, 1] = points[u, 1]
                p[k, 2] = points[u, 2]
        qq = _tet_quality(p[0], p[1], p[2], p[3])
        if qq < q:
            q = qq
    return q


@nb.njit(cache=True)
def _smooth(points, tets, star_ptr, star, free, n_passes, target):
    """Greedy smoothing passes; returns the number of accepted moves."""
    moved = 0
    pos = np.empty(3)
    cand = np.empty(3)
    for _ in range(n_passes):
        moved_pass = 0
        for v in free:
            a = star_ptr[v]
            b = star_ptr[v + 1]
            if b == a:
                continue
            pos[0] = points[v, 0]
            pos[1] = points[v, 1]
            pos[2] = points[v, 2]
            q0 = _star_min_quality(points, tets, star, a, b, v, pos)
            if q0 >= target:
                continue
            # candidate: the mean of the centroids of the star's opposite faces, which pulls the
            # vertex away from the planes it is nearly on
            c = np.zeros(3)
            for j in range(a, b):
                t = star[j]
                for k in range(4):
                    u = tets[t, k]
                    if u != v:
                        c[0] += points[u, 0]
                        c[1] += points[u, 1]
                        c[2] += points[u, 2]
            c /= 3.0 * (b - a)
            best_q = q0
            best = pos.copy()
            # line search towards the centroid, then small axis probes around the best point
            for alpha in (1.0, 0.5, 0.25, 0.125):
                for d in range(3):
                    cand[d] = pos[d] + alpha * (c[d] - pos[d])
                q = _star_min_quality(points, tets, star, a, b, v, cand)
                if q > best_q:
                    best_q = q
                    best[:] = cand
            h = 0.0
            for d in range(3):
                h += (c[d] - pos[d]) ** 2
            h = 0.1 * np.sqrt(h) + 1e-300
            for it in range(3):
                improved = False
                for d in range(3):
                    for sgn in (-1.0, 1.0):
                        cand[:] = best
                        cand[d] += sgn * h
                        q = _star_min_quality(points, tets, star, a, b, v, cand)
                        if q > best_q:
                            best_q = q
                            best[:] = cand
                            improved = True
                if not improved:
                    h *= 0.5
            if best_q > q0 and best_q > 0.0:
                points[v, 0] = best[0]
                points[v, 1] = best[1]
                points[v, 2] = best[2]
                moved_pass += 1
        moved += moved_pass
        if moved_pass == 0:
            break
    return moved


def smooth_free_vertices(points, tets, fixed_mask, n_passes: int = 6, target: float = 0.4):
    """Move the free vertices to raise the worst tet quality around each; return new points.

    Parameters
    ----------
    points : (n, 3) float64
    tets : (m, 4) int, positively oriented
    fixed_mask : (n,) bool
        Vertices that must not move (surface and domain-box vertices).
    n_passes : int
    target : float
        Vertices whose worst adjacent tet already has quality >= target are left alone.

    Returns
    -------
    points : (n, 3) float64
        A copy with the free vertices moved; every tet stays positively oriented (each accepted
        move keeps the minimum quality, hence every volume, positive).
    n_moves : int
    """
    points = np.array(points, dtype=np.float64, copy=True)
    tets = np.ascontiguousarray(tets, dtype=np.int64)
    n = len(points)
    flat = tets.reshape(-1)
    order = np.argsort(flat, kind="stable")
    star = (order // 4).astype(np.int64)
    counts = np.bincount(flat, minlength=n)
    star_ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=star_ptr[1:])
    free = np.flatnonzero(~np.asarray(fixed_mask, dtype=bool)).astype(np.int64)
    moved = _smooth(points, tets, star_ptr, star, free, int(n_passes), float(target))
    return points, int(moved)

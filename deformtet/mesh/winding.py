"""Generalized winding numbers of triangle meshes, exact and hierarchical.

The winding number of a closed, consistently oriented surface is 1 inside and 0 outside; for an
open or dirty surface it varies smoothly and thresholding it at 1/2 gives a robust inside test
(Jacobson, Kavan, Sorkine-Hornung, "Robust Inside-Outside Segmentation using Generalized Winding
Numbers", SIGGRAPH 2013). Each triangle contributes its signed solid angle divided by 4 pi, by
the formula of Van Oosterom and Strackee (IEEE Trans. Biomed. Eng. 30, 1983).

For many query points a tree over the triangles replaces far clusters by their dipole term
(Barill, Dickson, Schmidt, Levin, Jacobson, "Fast Winding Numbers for Soups and Clouds",
SIGGRAPH 2018, first-order expansion): w ~= N . (c - q) / (4 pi |c - q|^3), with N the sum of the
cluster's area-weighted normals and c its area-weighted centroid, used when |c - q| > beta * r
(r the cluster's radius). Only the 0/1 decision is used, so first order suffices.
"""
from __future__ import annotations

import numba as nb
import numpy as np

_LEAF_SIZE = 8
_BETA = 2.0


@nb.njit(cache=True, nogil=True)
def _solid_angle(qx, qy, qz, a, b, c):
    ax = a[0] - qx
    ay = a[1] - qy
    az = a[2] - qz
    bx = b[0] - qx
    by = b[1] - qy
    bz = b[2] - qz
    cx = c[0] - qx
    cy = c[1] - qy
    cz = c[2] - qz
    la = np.sqrt(ax * ax + ay * ay + az * az)
    lb = np.sqrt(bx * bx + by * by + bz * bz)
    lc = np.sqrt(cx * cx + cy * cy + cz * cz)
    det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
    den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
           + (bx * cx + by * cy + bz * cz) * la + (cx * ax + cy * ay + cz * az) * lb)
    return 2.0 * np.arctan2(det, den)


@nb.njit(cache=True, parallel=True)
def _winding_exact(vertices, faces, queries, out):
    inv4pi = 1.0 / (4.0 * np.pi)
    for i in nb.prange(queries.shape[0]):
        qx = queries[i, 0]
        qy = queries[i, 1]
        qz = queries[i, 2]
        s = 0.0
        for f in range(faces.shape[0]):
            s += _solid_angle(qx, qy, qz, vertices[faces[f, 0]], vertices[faces[f, 1]],
                              vertices[faces[f, 2]])
        out[i] = s * inv4pi


@nb.njit(cache=True)
def _build_tree(vertices, faces, leaf_size):
    """Median-split binary tree over triangle centroids.

    Returns node arrays: start, count, left, right (child ids or -1), N (k,3), c (k,3), r (k,),
    and the permutation of triangles.
    """
    nf = faces.shape[0]
    cen = np.empty((nf, 3))
    nrm = np.empty((nf, 3))
    area = np.empty(nf)
    for f in range(nf):
        a = vertices[faces[f, 0]]
        b = vertices[faces[f, 1]]
        c = vertices[faces[f, 2]]
        for d in range(3):
            cen[f, d] = (a[d] + b[d] + c[d]) / 3.0
        ux = b[0] - a[0]
        uy = b[1] - a[1]
        uz = b[2] - a[2]
        vx = c[0] - a[0]
        vy = c[1] - a[1]
        vz = c[2] - a[2]
        nrm[f, 0] = 0.5 * (uy * vz - uz * vy)
        nrm[f, 1] = 0.5 * (uz * vx - ux * vz)
        nrm[f, 2] = 0.5 * (ux * vy - uy * vx)
        area[f] = np.sqrt(nrm[f, 0] ** 2 + nrm[f, 1] ** 2 + nrm[f, 2] ** 2)
    perm = np.arange(nf)
    cap = 2 * (nf // max(leaf_size // 2, 1) + 1) + 1
    start = np.empty(cap, np.int64)
    count = np.empty(cap, np.int64)
    left = np.full(cap, -1, np.int64)
    right = np.full(cap, -1, np.int64)
    n_nodes = 1
    start[0] = 0
    count[0] = nf
    stack = [0]
    while len(stack) > 0:
        node = stack.pop()
        s = start[node]
        n = count[node]
        if n <= leaf_size:
            continue
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for j in range(s, s + n):
            for d in range(3):
                v = cen[perm[j], d]
                lo[d] = min(lo[d], v)
                hi[d] = max(hi[d], v)
        axis = np.argmax(hi - lo)
        if hi[axis] - lo[axis] <= 0.0:
            continue
        keys = np.empty(n)
        for j in range(n):
            keys[j] = cen[perm[s + j], axis]
        order = np.argsort(keys, kind="mergesort")
        seg = perm[s:s + n].copy()
        for j in range(n):
            perm[s + j] = seg[order[j]]
        half = n // 2
        l = n_nodes
        r = n_nodes + 1
        n_nodes += 2
        start[l] = s
        count[l] = half
        start[r] = s + half
        count[r] = n - half
        left[node] = l
        right[node] = r
        stack.append(l)
        stack.append(r)
    nn = np.zeros((n_nodes, 3))
    cc = np.zeros((n_nodes, 3))
    rr = np.zeros(n_nodes)
    for node in range(n_nodes):
        s = start[node]
        n = count[node]
        atot = 0.0
        for j in range(s, s + n):
            f = perm[j]
            for d in range(3):
                nn[node, d] += nrm[f, d]
                cc[node, d] += area[f] * cen[f, d]
            atot += area[f]
        if atot > 0.0:
            for d in range(3):
                cc[node, d] /= atot
        else:
            for d in range(3):
                cc[node, d] = cen[perm[s], d]
        rad = 0.0
        for j in range(s, s + n):
            f = perm[j]
            for k in range(3):
                v = vertices[faces[f, k]]
                dd = np.sqrt((v[0] - cc[node, 0]) ** 2 + (v[1] - cc[node, 1]) ** 2
                             + (v[2] - cc[node, 2]) ** 2)
                rad = max(rad, dd)
        rr[node] = rad
    return (start[:n_nodes].copy(), count[:n_nodes].copy(), left[:n_nodes].copy(),
            right[:n_nodes].copy(), nn, cc, rr, perm)


@nb.njit(cache=True, parallel=True)
def _winding_tree(vertices, faces, start, count, left, right, nn, cc, rr, perm, beta, queries,
                  out):
    inv4pi = 1.0 / (4.0 * np.pi)
    for i in nb.prange(queries.shape[0]):
        qx = queries[i, 0]
        qy = queries[i, 1]
        qz = queries[i, 2]
        s = 0.0
        stack = np.empty(128, np.int64)
        top = 0
        stack[top] = 0
        top += 1
        while top > 0:
            top -= 1
            node = stack[top]
            dx = cc[node, 0] - qx
            dy = cc[node, 1] - qy
            dz = cc[node, 2] - qz
            dist = np.sqrt(dx * dx + dy * dy + dz * dz)
            if dist > beta * rr[node]:
                s += (nn[node, 0] * dx + nn[node, 1] * dy + nn[node, 2] * dz) / (
                    dist * dist * dist)
                continue
            if left[node] < 0:
                for j in range(start[node], start[node] + count[node]):
                    f = perm[j]
                    s += _solid_angle(qx, qy, qz, vertices[faces[f, 0]], vertices[faces[f, 1]],
                                      vertices[faces[f, 2]])
                continue
            stack[top] = left[node]
            top += 1
            stack[top] = right[node]
            top += 1
        out[i] = s * inv4pi


class WindingNumber:
    """Fast generalized winding number of one triangle mesh.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (f, 3) int
    beta : float
        Far-field acceptance ratio: a cluster of radius r at distance d > beta * r is replaced by
        its dipole.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, beta: float = _BETA):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        self.beta = float(beta)
        self._tree = _build_tree(self.vertices, self.faces, _LEAF_SIZE)

    def __call__(self, queries: np.ndarray, refine_band: float = 0.15) -> np.ndarray:
        """Winding number at each query, (q,) float64 for queries (q, 3) float64.

        Where the fast value lies within ``refine_band`` of +-1/2 (where the inside decision is
        made) it is recomputed exactly, so the 0/1 decision does not depend on the far-field
        approximation (whose error measured on the armadillo is below 0.07 at beta = 2).
        """
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
        out = np.empty(len(q))
        if len(q):
            _winding_tree(self.vertices, self.faces, *self._tree, self.beta, q, out)
            near = np.flatnonzero(np.abs(np.abs(out) - 0.5) < refine_band)
            if len(near):
                exact = np.empty(len(near))
                _winding_exact(self.vertices, self.faces, q[near], exact)
                out[near] = exact
        return out


def winding_number_exact(vertices: np.ndarray, faces: np.ndarray,
                         queries: np.ndarray) -> np.ndarray:
    """Winding number by summing every triangle's solid angle (O(q f)), (q,) float64."""
    q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(q))
    if len(q):
        _winding_exact(np.ascontiguousarray(vertices, dtype=np.float64),
                       np.ascontiguousarray(faces, dtype=np.int64), q, out)
    return out

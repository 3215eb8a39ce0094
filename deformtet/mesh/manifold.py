"""Make the labelled regions' boundary a 2-manifold by filling pinches.

Labelling tets by a winding number (as for fTetWild output) can leave a region whose boundary
touches itself along an edge (four boundary triangles around it) or at a vertex (two fans). Each
such edge or vertex is resolved by giving the empty-space (label 0) tets around it the region's
label, which fills the pinch; the change is local (the tets touch the surface) and is repeated
until no pinch is left. The number of relabelled tets is reported.
"""
from __future__ import annotations

import numpy as np

from .tetmesh import FACE_VERTS, _match_faces

_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def _boundary_faces(tets, neighbors, inside):
    nb_in = np.where(neighbors >= 0, inside[np.maximum(neighbors, 0)], False)
    ti, tk = np.nonzero(inside[:, None] & ~nb_in)
    return tets[ti[:, None], FACE_VERTS[tk]]


def _pinched_vertices(faces, n_points):
    """Vertices whose surrounding boundary faces form more than one fan."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    nf = len(faces)
    if nf == 0:
        return np.zeros(0, dtype=np.int64)
    # corner id = 3 * face + local corner; link corners of adjacent faces at shared vertices
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    fid = np.tile(np.arange(nf), 3)
    loc = np.repeat(np.arange(3), nf)
    key = np.sort(e, axis=1)
    k = key[:, 0] * n_points + key[:, 1]
    order = np.argsort(k, kind="stable")
    ks = k[order]
    same = np.flatnonzero(ks[1:] == ks[:-1])
    a, b = order[same], order[same + 1]  # two directed edges of the same undirected edge
    rows, cols = [], []
    for x, y in ((a, b),):
        fa, fb = fid[x], fid[y]
        va0, va1 = e[x, 0], e[x, 1]
        # corner of face fa at vertex v: find local index
        for v in (va0, va1):
            ca = 3 * fa + np.argmax(faces[fa] == v[:, None], axis=1)
            cb = 3 * fb + np.argmax(faces[fb] == v[:, None], axis=1)
            rows.append(ca)
            cols.append(cb)
    rows = np.concatenate(rows)
    cols = np.concatenate(cols)
    g = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(3 * nf, 3 * nf))
    _, comp = connected_components(g, directed=False)
    vert = faces.reshape(-1)
    pairs = np.unique(np.stack([vert, comp], axis=1), axis=0)
    v, counts = np.unique(pairs[:, 0], return_counts=True)
    del loc
    return v[counts > 1]


def make_manifold(points, tets, labels, max_rounds: int = 20):
    """Relabel empty-space tets so every label's boundary is a closed 2-manifold.

    Parameters
    ----------
    points : (n, 3) float64
    tets : (m, 4) int
    labels : (m,) int

    Returns
    -------
    labels : (m,) int32
        The repaired labels.
    relabelled : (k,) int64
        Indices of the tets whose label was changed.
    """
    tets = np.asarray(tets, dtype=np.int64)
    labels = np.array(labels, dtype=np.int32, copy=True)
    neighbors, _, _ = _match_faces(tets)
    n = len(points)
    te = np.sort(tets[:, _EDGES], axis=2)  # (m, 6, 2)
    tekey = (te[..., 0] * n + te[..., 1])
    original = labels.copy()
    for s in np.unique(labels[labels > 0]):
        for _ in range(max_rounds):
            inside = labels == s
            faces = _boundary_faces(tets, neighbors, inside).astype(np.int64)
            if len(faces) == 0:
                break
            e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]),
                        axis=1)
            ek, ec = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
            bad_edges = ek[ec > 2]
            fix = np.zeros(len(tets), dtype=bool)
            if len(bad_edges):
                fix |= np.isin(tekey, bad_edges).any(axis=1)
            else:
                pv = _pinched_vertices(faces, n)
                if len(pv) == 0:
                    break
                fix |= np.isin(tets, pv).any(axis=1)
            fix &= labels == 0
            if not fix.any():
                break  # the pinch is between two labelled regions: leave it
            labels[fix] = s
    return labels, np.flatnonzero(labels != original)

"""Mesh measurements: surface error against the input, dihedral angles and slivers."""
from __future__ import annotations

import numba as nb
import numpy as np

from .tetmesh import FACE_VERTS

#: A tet with a dihedral angle below this (degrees) is counted as a sliver.
SLIVER_DIHEDRAL_DEG = 5.0


@nb.njit(cache=True, nogil=True)
def _point_triangle_dist2(p, a, b, c):
    """Squared distance from p to triangle abc (Ericson, Real-Time Collision Detection, 5.1.5)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = ab @ ap
    d2 = ac @ ap
    if d1 <= 0.0 and d2 <= 0.0:
        q = a
    else:
        bp = p - b
        d3 = ab @ bp
        d4 = ac @ bp
        if d3 >= 0.0 and d4 <= d3:
            q = b
        else:
            vc = d1 * d4 - d3 * d2
            if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
                q = a + (d1 / (d1 - d3)) * ab
            else:
                cp = p - c
                d5 = ab @ cp
                d6 = ac @ cp
                if d6 >= 0.0 and d5 <= d6:
                    q = c
                else:
                    vb = d5 * d2 - d1 * d6
                    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
                        q = a + (d2 / (d2 - d6)) * ac
                    else:
                        va = d3 * d6 - d5 * d4
                        if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
                            q = b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b)
                        else:
                            den = 1.0 / (va + vb + vc)
                            q = a + ab * (vb * den) + ac * (vc * den)
    d = p - q
    return d @ d


@nb.njit(cache=True, parallel=True)
def _min_dist_candidates(points, vertices, faces, cand, out):
    for i in nb.prange(points.shape[0]):
        best = np.inf
        for j in range(cand.shape[1]):
            f = cand[i, j]
            d = _point_triangle_dist2(points[i], vertices[faces[f, 0]], vertices[faces[f, 1]],
                                      vertices[faces[f, 2]])
            best = min(best, d)
        out[i] = np.sqrt(best)


def _samples(vertices, faces, n, rng):
    p = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    f = rng.choice(len(faces), size=n, p=area / area.sum())
    r1 = np.sqrt(rng.random(n))[:, None]
    r2 = rng.random(n)[:, None]
    pts = (1 - r1) * p[f, 0] + r1 * (1 - r2) * p[f, 1] + r1 * r2 * p[f, 2]
    return np.concatenate([vertices[np.unique(faces)], pts])


def distance_to_mesh(points, vertices, faces, k: int = 16) -> np.ndarray:
    """Distance from each point to the nearest of its ``k`` candidate triangles.

    Candidates are the triangles with the nearest centroids (scipy cKDTree); for points near the
    mesh (as here, where the two surfaces are within an envelope of each other) the nearest
    triangle is among them unless triangles are very uneven in size.

    Returns
    -------
    (p,) float64
    """
    from scipy.spatial import cKDTree

    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    cen = vertices[faces].mean(axis=1)
    k = min(k, len(faces))
    _, cand = cKDTree(cen).query(points, k=k)
    cand = np.ascontiguousarray(np.asarray(cand, dtype=np.int64).reshape(len(points), k))
    out = np.empty(len(points))
    _min_dist_candidates(np.ascontiguousarray(points, dtype=np.float64), vertices, faces, cand,
                         out)
    return out


def surface_error(mesh, surfaces, n_samples: int = 50_000, seed: int = 0) -> dict:
    """Geometric error of the mesh's constrained surface against the input surfaces.

    Both surfaces are sampled (all their vertices plus ``n_samples`` area-weighted random points)
    and each sample's exact distance to the other surface's triangles is taken; the symmetric
    Hausdorff distance and the mean distance are reported relative to the input's bbox diagonal.
    A sampled estimate: the true Hausdorff distance may exceed it between samples.

    Returns
    -------
    dict
        hausdorff_rel, mean_rel, hausdorff_in_to_out_rel, hausdorff_out_to_in_rel, n_samples.
    """
    rng = np.random.default_rng(seed)
    iv = np.concatenate([s.vertices for s in surfaces])
    offs = np.cumsum([0] + [len(s.vertices) for s in surfaces])
    fi = np.concatenate([s.faces + o for s, o in zip(surfaces, offs)])
    diag = float(np.linalg.norm(iv.max(axis=0) - iv.min(axis=0)))
    ov, of = mesh.points, mesh.surface_faces
    if len(of) == 0:
        return {"hausdorff_rel": float("inf"), "mean_rel": float("inf"), "n_samples": 0}
    a = distance_to_mesh(_samples(iv, fi, n_samples, rng), ov, of)
    b = distance_to_mesh(_samples(ov, of, n_samples, rng), iv, fi)
    return {
        "hausdorff_rel": float(max(a.max(), b.max()) / diag),
        "mean_rel": float(0.5 * (a.mean() + b.mean()) / diag),
        "hausdorff_in_to_out_rel": float(a.max() / diag),
        "hausdorff_out_to_in_rel": float(b.max() / diag),
        "n_samples": int(n_samples),
    }


def dihedral_angles(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """The six interior dihedral angles (degrees) of every tet, (m, 6) float64."""
    p = points[tets]
    normals = []
    for k in range(4):
        a, b, c = (p[:, FACE_VERTS[k, i]] for i in range(3))
        n = np.cross(b - a, c - a)
        normals.append(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300))
    out = []
    for k in range(4):
        for l in range(k + 1, 4):
            cosang = np.clip(np.einsum("ij,ij->i", normals[k], normals[l]), -1.0, 1.0)
            out.append(180.0 - np.degrees(np.arccos(cosang)))
    return np.stack(out, axis=1)


def dihedral_stats(mesh) -> dict:
    """min_dihedral_deg, max_dihedral_deg and n_slivers (min dihedral below 5 degrees)."""
    ang = dihedral_angles(mesh.points, mesh.tets)
    mn = ang.min(axis=1)
    return {
        "min_dihedral_deg": float(mn.min()),
        "max_dihedral_deg": float(ang.max()),
        "n_slivers": int((mn < SLIVER_DIHEDRAL_DEG).sum()),
        "sliver_dihedral_deg": SLIVER_DIHEDRAL_DEG,
    }

"""Independent validity checks of a TetMesh, used by the build tests.

Written without the builder's helpers: orientation by the exact predicate (filter + rational
fallback), neighbours by brute-force face matching, inside/outside by ray casting (trimesh with
Embree when installed) or an exact winding-number sum.
"""
import numpy as np

from deformtet import FACE_VERTS
from deformtet.exact.predicates import orient_tets


def check_orientation(mesh):
    signs, _, _ = orient_tets(mesh.points, mesh.tets)
    assert (signs == 1).all(), f"{int((signs != 1).sum())} tets not positively oriented"


def check_neighbors(mesh):
    faces = np.sort(mesh.tets[:, FACE_VERTS].reshape(-1, 3), axis=1)
    order = np.lexsort(faces.T[::-1])
    sf = faces[order]
    same = np.flatnonzero((sf[1:] == sf[:-1]).all(axis=1))
    expect = np.full(len(faces), -1)
    expect[order[same]] = order[same + 1] // 4
    expect[order[same + 1]] = order[same] // 4
    assert np.array_equal(expect.reshape(-1, 4), mesh.neighbors), "neighbors are wrong"
    # symmetry with the same three vertices
    i, k = np.nonzero(mesh.neighbors >= 0)
    j = mesh.neighbors[i, k]
    back = mesh.neighbors[j] == i[:, None]
    assert (back.sum(axis=1) == 1).all(), "neighbors not symmetric"
    kk = np.argmax(back, axis=1)
    fa = np.sort(mesh.tets[i[:, None], FACE_VERTS[k]], axis=1)
    fb = np.sort(mesh.tets[j[:, None], FACE_VERTS[kk]], axis=1)
    assert np.array_equal(fa, fb), "neighbours do not share the face's three vertices"


def check_closed_manifold(faces):
    """Every directed edge once and its reverse once; no vertex with a pinched fan."""
    f = np.asarray(faces)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = e[:, 0].astype(np.int64) * (f.max() + 1) + e[:, 1]
    rkey = e[:, 1].astype(np.int64) * (f.max() + 1) + e[:, 0]
    u, c = np.unique(key, return_counts=True)
    assert (c == 1).all(), f"{int((c > 1).sum())} directed edges used twice (non-manifold)"
    assert np.isin(rkey, u).all(), "open edges: the constrained surface is not closed"
    # vertex manifoldness: the faces around each vertex form one fan (one cycle)
    import collections

    nxt = collections.defaultdict(dict)
    for a, b, cc in f:
        nxt[a][b] = cc
        nxt[b][cc] = a
        nxt[cc][a] = b
    for v, ring in nxt.items():
        start = next(iter(ring))
        x, n = start, 0
        while True:
            x = ring[x]
            n += 1
            if x == start or n > len(ring):
                break
        assert n == len(ring), f"vertex {v} is non-manifold (its faces form several fans)"


def inside(vertices, faces, points):
    """Independent inside test: ray casting (trimesh) or an exact winding-number sum."""
    import trimesh

    tm = trimesh.Trimesh(vertices, faces, process=False)
    if trimesh.ray.has_embree:
        return tm.contains(points)
    from deformtet.mesh.winding import winding_number_exact

    return np.abs(winding_number_exact(vertices, faces, points)) > 0.5


def check_labels(mesh, surfaces, n_sample=3000, seed=0, min_agree=1.0):
    rng = np.random.default_rng(seed)
    idx = rng.choice(mesh.n_tets, size=min(n_sample, mesh.n_tets), replace=False)
    cen = mesh.points[mesh.tets[idx]].mean(axis=1)
    expect = np.zeros(len(idx), dtype=int)
    for s, surf in enumerate(surfaces):
        expect[inside(surf.vertices, surf.faces, cen)] = s + 1
    # tets relabelled to fill a pinch of the winding-number surface are recorded by the builder
    skip = np.isin(idx, mesh.stats.get("relabelled_for_manifold", []))
    assert skip.mean() < 0.01, "more than 1% of tets relabelled to make the surface manifold"
    agree = (expect == mesh.labels[idx])[~skip].mean()
    assert agree >= min_agree, f"labels agree with ray casting on only {agree:.4%} of tets"
    return agree

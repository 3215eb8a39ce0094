"""Small test meshes built without a mesher."""
from __future__ import annotations

import itertools

import numpy as np

from deformtet import TetMesh


def kuhn_grid(n=(4, 4, 4), lo=(0.0, 0.0, 0.0), hi=(1.0, 1.0, 1.0), inner_box=None):
    """TetMesh of a Kuhn (Freudenthal) subdivision of an n[0] x n[1] x n[2] cell grid.

    Each cell is split into 6 tets along its main diagonal; tets whose centroid lies inside
    ``inner_box`` ((lo, hi) corners) get label 1, the rest 0.
    """
    nx, ny, nz = n
    xs = [np.linspace(lo[k], hi[k], n[k] + 1) for k in range(3)]
    gx, gy, gz = np.meshgrid(*xs, indexing="ij")
    points = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)

    def vid(i, j, k):
        return (i * (ny + 1) + j) * (nz + 1) + k

    unit = np.eye(3, dtype=int)
    tets = []
    for i, j, k in itertools.product(range(nx), range(ny), range(nz)):
        base = np.array([i, j, k])
        for perm in itertools.permutations(range(3)):
            c = base.copy()
            tet = [vid(*c)]
            for ax in perm:
                c = c + unit[ax]
                tet.append(vid(*c))
            tets.append(tet)
    tets = np.array(tets, dtype=np.int64)
    labels = np.zeros(len(tets), dtype=np.int64)
    if inner_box is not None:
        cen = points[tets].mean(axis=1)
        blo, bhi = np.asarray(inner_box[0]), np.asarray(inner_box[1])
        labels[np.all((cen > blo) & (cen < bhi), axis=1)] = 1
    return TetMesh.from_tets(points, tets, labels)


def tetgen_scene(off_name="elephant.off", pad=0.75, switches="pq1.5Q", max_volume=None):
    """TetMesh of a shipped surface plus a cube domain box, meshed by TetGen directly.

    The surface is labelled 1 (tets whose region is not the one touching the box), empty space 0.
    """
    from pathlib import Path

    import tetgen
    import trimesh

    path = Path(__file__).resolve().parents[1] / "deformtet" / "data" / off_name
    surf = trimesh.load(path, process=False)
    lo, hi = surf.bounds
    c = (lo + hi) / 2
    h = (hi - lo).max() * pad
    box = trimesh.creation.box(extents=[2 * h] * 3)
    box.apply_translation(c)
    v = np.vstack([surf.vertices, box.vertices])
    f = np.vstack([surf.faces, box.faces + len(surf.vertices)])
    sw = switches + "A" + (f"a{max_volume:.6g}" if max_volume else "")
    nodes, elems, attr, _ = tetgen.TetGen(v, f).tetrahedralize(switches=sw)
    attr = np.asarray(attr).reshape(-1)
    # the region that touches the box is empty space
    on_box = np.isclose(nodes[elems], c - h).any(axis=(1, 2)) | np.isclose(
        nodes[elems], c + h).any(axis=(1, 2))
    outside = np.bincount(attr[on_box].astype(np.int64)).argmax()
    labels = (attr != outside).astype(np.int64)
    return TetMesh.from_tets(nodes, elems, labels, stats={"backend": "tetgen"})


def two_boxes_mesh():
    """Constrained boxes [1, 3]^3 and [5, 7]^3 in a Kuhn lattice of [0, 8]^3: their k-DOP holds
    the gap between them (rays through it leave the constrained faces' box by the early exit)."""
    from deformtet.pipeline.study.extremes import kuhn_lattice

    pts, tets = kuhn_lattice(8)
    cen = pts[tets].mean(axis=1)
    labels = (((cen > 1) & (cen < 3)).all(axis=1) | ((cen > 5) & (cen < 7)).all(axis=1))
    return TetMesh.from_tets(pts, tets, labels.astype(int))

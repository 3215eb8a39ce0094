"""Region labels of tets: which surface's inside each tet lies in (0: empty space).

A tet's label is the highest-numbered surface whose generalized winding number at the tet's
centroid exceeds 1/2 (:mod:`.winding`), which works for open and dirty surfaces too. When the
constrained faces separate the mesh into regions (TetGen keeps every input triangle), a region
has one label throughout, so one winding-number test per region labels all of its tets.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .winding import WindingNumber

if TYPE_CHECKING:
    from .surfaces import Surface
    from .tetmesh import TetMesh


def region_labels(surfaces: list[Surface], centroids: np.ndarray) -> np.ndarray:
    """Label of each query point: the highest-numbered surface whose winding number exceeds 1/2."""
    labels = np.zeros(len(centroids), dtype=np.int32)
    for k, s in enumerate(surfaces):
        w = WindingNumber(s.vertices, s.faces)(centroids)
        labels[np.abs(w) > 0.5] = k + 1  # abs: an inside-out surface still encloses
    return labels


def flood_fill_labels(mesh: TetMesh, surfaces: list[Surface]) -> np.ndarray:
    """Label the regions separated by constrained faces: one winding test per region."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    i, k = np.nonzero((mesh.neighbors >= 0) & ~mesh.constrained)
    j = mesh.neighbors[i, k]
    m = mesh.n_tets
    graph = coo_matrix((np.ones(len(i), dtype=np.int8), (i, j)), shape=(m, m))
    _, region = connected_components(graph, directed=False)
    # representative: the largest tet of each region (its centroid is far from the surface)
    vol = mesh.volumes()
    order = np.lexsort((-vol, region))
    first = order[np.r_[0, np.flatnonzero(np.diff(region[order])) + 1]]
    cen = mesh.points[mesh.tets[first]].mean(axis=1)
    region_label = region_labels(surfaces, cen)
    return region_label[region]

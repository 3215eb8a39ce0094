"""The tet walk's flat layout of a TetMesh topology, built once per tetrahedralization.

Tets and vertices are renumbered along a Morton curve of the rest positions, so that tets a ray
visits one after another tend to share cache lines; the renumbering is private (every result is
mapped back to the mesh's indices).  The layout is derived from the topology and the rest points
only, so it is stored in the mesh's topology cache and shared by every frame that
``TetMesh.with_points`` makes.
"""
from __future__ import annotations

import numpy as np

from ..mesh.tetmesh import morton_order
from ._kernels import coverage as _ck

#: The walk's records hold tet ids in 30 bits (a face code is 4 * tet + local face).
MAX_TETS = 2**29


class WalkLayout:
    """Flat walk layout of a TetMesh topology (shared by every frame of a deforming mesh).

    Attributes
    ----------
    rec : (m, 8) int32
        Per tet: 4 vertex ids, then per local face a code: ``4 * neighbour + face index in the
        neighbour`` (>= 0), -1 on an unconstrained domain-boundary face, ``-2 - tri`` on a
        constrained face (``tri`` indexes ``mesh.surface_faces``).
    nbr : (m, 4) int32
        Plain neighbours (-1 on the boundary), for point location and start searches.
    tet_old2new, tet_new2old, vert_old2new, vert_new2old : int64 permutations
    surf_verts : (k,) int64
        Layout ids of the constrained faces' vertices (their box bounds every hit).
    """

    def __init__(self, mesh, reorder: bool = True):
        tets = np.asarray(mesh.tets, dtype=np.int64)
        nbr = np.asarray(mesh.neighbors, dtype=np.int64)
        m = len(tets)
        n = len(mesh.points)
        if m >= MAX_TETS:
            raise ValueError(f"{m} tets is more than the walk layout holds ({MAX_TETS}); "
                             "split the scene")
        rest = np.asarray(mesh.rest_points, dtype=np.float64)
        if reorder:
            v_n2o = morton_order(rest)
            t_n2o = morton_order(rest[tets].mean(axis=1))
        else:
            v_n2o = np.arange(n)
            t_n2o = np.arange(m)
        v_o2n = np.empty(n, np.int64)
        v_o2n[v_n2o] = np.arange(n)
        t_o2n = np.empty(m, np.int64)
        t_o2n[t_n2o] = np.arange(m)
        tets_n = v_o2n[tets[t_n2o]]
        nb_old = nbr[t_n2o]
        nb_n = np.where(nb_old >= 0, t_o2n[np.maximum(nb_old, 0)], -1)
        i = np.repeat(np.arange(m), 4)
        j = nb_n.reshape(-1)
        valid = j >= 0
        back = np.argmax(nb_n[j[valid]] == i[valid, None], axis=1)
        code = np.full(m * 4, -1, dtype=np.int64)
        code[valid] = 4 * j[valid] + back
        con = np.asarray(mesh.constrained)[t_n2o].reshape(-1)
        tri = np.asarray(mesh.tri_of_face, dtype=np.int64)[t_n2o].reshape(-1)
        code[con] = -2 - tri[con]
        self.rec = np.ascontiguousarray(np.hstack([tets_n, code.reshape(m, 4)]), dtype=np.int32)
        self.nbr = np.ascontiguousarray(nb_n, dtype=np.int32)
        self.tet_old2new, self.tet_new2old = t_o2n, t_n2o
        self.vert_old2new, self.vert_new2old = v_o2n, v_n2o
        self.n_tets = m
        self.n_points = n
        sf = np.asarray(mesh.surface_faces, dtype=np.int64)
        self.surf_verts = np.ascontiguousarray(v_o2n[np.unique(sf.reshape(-1))], dtype=np.int64)
        self._surface_faces = np.ascontiguousarray(v_o2n[sf])
        self._sides = None  # (components, side tets, side signs) for coverage_modes, lazily
        self._modes = (-1, None)  # (eye component, its modes)
        #: constant per-ray arrays the walk's traces read (kept per topology, see
        #: ``tetwalk._constant_rays``)
        self.scratch = {}

    def coverage_modes(self, eye_tet: int) -> np.ndarray:
        """(k,) int8 per constrained triangle, for the coverage cull of an eye in layout tet
        eye_tet (``culls.camera_coverage``): 2 when no tet beside it is in the eye's component
        (tets joined across unconstrained faces: a walk from the eye reaches the triangle only
        from that component), +1 / -1 when one side is (the triangle's normal, in
        ``mesh.surface_faces`` order times this sign, points away from that side), 0 when both
        are.  The components and sides are computed once per topology, the modes once per eye
        component."""
        if self._sides is None:
            comp = np.empty(self.n_tets, np.int64)
            _ck._components(self.rec, comp)
            sf = self._surface_faces
            side_tet = np.empty((len(sf), 2), np.int64)
            side_sign = np.empty((len(sf), 2), np.int8)
            _ck._face_sides(self.rec, sf, side_tet, side_sign)
            self._sides = (comp, side_tet, side_sign)
        comp, side_tet, side_sign = self._sides
        c = int(comp[eye_tet])
        if self._modes[0] != c:
            ins = (side_tet >= 0) & (comp[np.maximum(side_tet, 0)] == c)
            modes = np.where(ins[:, 0] & ins[:, 1], 0,
                             np.where(ins[:, 0], side_sign[:, 0],
                                      np.where(ins[:, 1], side_sign[:, 1], 2))).astype(np.int8)
            self._modes = (c, modes)
        return self._modes[1]

    def points(self, mesh, precision: str) -> np.ndarray:
        """(n, 3) current points of ``mesh`` in layout order, float64 or float32."""
        dt = np.float32 if precision == "float32" else np.float64
        return np.ascontiguousarray(np.asarray(mesh.points)[self.vert_new2old], dtype=dt)


def layout(mesh) -> WalkLayout:
    """The walk layout of ``mesh``'s topology, from the mesh's topology cache (built on first
    use and shared by every ``with_points`` frame)."""
    return mesh.topology_cache("walk_layout", WalkLayout)

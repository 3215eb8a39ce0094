"""TetMesh: a static tetrahedral topology with moving points.

Conventions (see ``docs/design.md``):

- ``tets[i] = (v0, v1, v2, v3)`` is positively oriented: ``det[p1 - p0, p2 - p0, p3 - p0] > 0``.
- Local face ``k`` of a tet is the face opposite local vertex ``k``; ``FACE_VERTS[k]`` lists its
  three local vertices in the order whose right-hand normal points out of the tet.
- ``neighbors[i, k]`` is the tet across local face ``k`` (``-1`` on the domain boundary).
- ``constrained[i, k]`` is True when local face ``k`` lies on a scene surface; then
  ``tri_of_face[i, k]`` indexes ``surface_faces`` (the same index from both sides), else -1.
- ``labels[i]``: 0 for empty space, ``s >= 1`` for a tet inside closed surface ``s`` (1-based).
"""
from __future__ import annotations

import json
import os
import uuid
from pathlib import Path

import numpy as np

#: Local vertices of the face opposite each local vertex, outward-oriented for a positive tet.
FACE_VERTS = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.int64)

_ARRAYS = ("points", "tets", "neighbors", "constrained", "labels", "tri_of_face",
           "surface_faces", "surface_ids")
_FORMAT_VERSION = 1


class TetMeshError(ValueError):
    """A tetrahedral mesh that breaks the TetMesh invariants."""


def _face_keys(tets: np.ndarray) -> np.ndarray:
    """(m*4, 3) sorted global vertex triples of every local face, tet-major."""
    faces = tets[:, FACE_VERTS]  # (m, 4, 3)
    return np.sort(faces.reshape(-1, 3), axis=1)


def _match_faces(tets: np.ndarray):
    """Pair up the local faces of ``tets``.

    Returns
    -------
    neighbors : (m, 4) int32
    face_id : (m, 4) int64, index of the unique face
    n_faces : int
    """
    m = len(tets)
    keys = _face_keys(tets).astype(np.int64)
    n = int(keys.max()) + 1 if len(keys) else 1
    # a collision-free scalar key when it fits in int64 (it does for n < 2**21)
    if n < 2**21:
        scalar = (keys[:, 0] * n + keys[:, 1]) * n + keys[:, 2]
        uniq, inv, counts = np.unique(scalar, return_inverse=True, return_counts=True)
    else:  # pragma: no cover - very large meshes
        uniq, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    if counts.max(initial=0) > 2:
        bad = int(np.flatnonzero(counts > 2)[0])
        raise TetMeshError(
            f"a triangle is shared by {counts[bad]} tets (a valid tetrahedralization shares each "
            "face by at most 2); the mesher produced a non-manifold mesh"
        )
    order = np.argsort(inv, kind="stable")
    sinv = inv[order]
    neighbors = np.full(m * 4, -1, dtype=np.int64)
    same = np.flatnonzero(sinv[1:] == sinv[:-1])
    a = order[same]
    b = order[same + 1]
    neighbors[a] = b // 4
    neighbors[b] = a // 4
    return neighbors.reshape(m, 4).astype(np.int32), inv.reshape(m, 4), len(uniq)


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """Spread the low 21 bits of v so that two zero bits separate each (for Morton codes)."""
    v = v.astype(np.uint64) & np.uint64(0x1FFFFF)
    v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
    return v


def morton_order(xyz: np.ndarray) -> np.ndarray:
    """Permutation sorting points (n, 3) along a Morton (Z-order) curve of their bounding box."""
    lo = xyz.min(axis=0)
    ext = np.maximum(xyz.max(axis=0) - lo, 1e-300)
    q = np.clip(((xyz - lo) / ext * (2**21 - 1)).astype(np.int64), 0, 2**21 - 1)
    code = (_spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1))
            | (_spread_bits(q[:, 2]) << np.uint64(2)))
    return np.argsort(code, kind="stable")


def signed_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volume of every tet, (m,) float64 (positive for the TetMesh orientation)."""
    p = points[tets]
    return np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]),
                     p[:, 3] - p[:, 0]) / 6.0


def _face_areas(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    p = points[tri]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


class TetMesh:
    """A tetrahedralization of a scene: static topology over (moving) points.

    Build one with :func:`deformtet.tetrahedralize` or :meth:`TetMesh.from_tets`.

    Attributes
    ----------
    points : (n, 3) float64
        Current vertex positions (the only thing a deformation changes).
    rest_points : (n, 3) float64
        Positions at build time.
    tets : (m, 4) int32
        Positively oriented tets.
    neighbors : (m, 4) int32
        Tet across each local face, -1 on the domain boundary.
    constrained : (m, 4) bool
        Local face lies on a scene surface.
    labels : (m,) int32
        0 = empty space, s >= 1 = inside closed surface s.
    tri_of_face : (m, 4) int32
        Index into ``surface_faces`` of each constrained local face, -1 elsewhere.
    surface_faces : (f, 3) int32
        Point indices of the constrained triangles, each oriented with its normal pointing out of
        the region of higher label.
    surface_ids : (f,) int32
        Which input surface (1-based) each constrained triangle belongs to.
    stats : dict
        n_points, n_tets, n_faces, n_constrained_faces, weight (sum of all face areas), and what
        the builder adds (build_seconds, backend, options, ...).
    """

    def __init__(self, points, tets, neighbors, constrained, labels, tri_of_face,
                 surface_faces, surface_ids, stats=None, rest_points=None):
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.tets = np.ascontiguousarray(tets, dtype=np.int32)
        self.neighbors = np.ascontiguousarray(neighbors, dtype=np.int32)
        self.constrained = np.ascontiguousarray(constrained, dtype=bool)
        self.labels = np.ascontiguousarray(labels, dtype=np.int32)
        self.tri_of_face = np.ascontiguousarray(tri_of_face, dtype=np.int32)
        self.surface_faces = np.ascontiguousarray(surface_faces, dtype=np.int32)
        self.surface_ids = np.ascontiguousarray(surface_ids, dtype=np.int32)
        self.rest_points = (self.points.copy() if rest_points is None
                            else np.ascontiguousarray(rest_points, dtype=np.float64))
        self.rest_points.setflags(write=False)
        self.stats = dict(stats or {})
        for name in ("tets", "neighbors", "constrained", "labels", "tri_of_face",
                     "surface_faces", "surface_ids"):
            getattr(self, name).setflags(write=False)
        self._points32 = None
        # data derived from the topology and the rest points only (the walk's layout, the
        # validator's rest volumes), shared with every frame made by with_points
        self._topology_cache = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_tets(cls, points, tets, labels, *, constrained_faces=None, constrained_ids=None,
                  stats=None, reorder: bool = False) -> "TetMesh":
        """Assemble a TetMesh from raw arrays.

        Parameters
        ----------
        points : (n, 3) float64
        tets : (m, 4) int
            Any orientation; negatively oriented tets are flipped. Zero-volume tets are an error.
        labels : (m,) int
            Region of each tet (0 = empty space, s >= 1 inside surface s).
        constrained_faces : (k, 3) int, optional
            Explicit constrained triangles (point indices, any order). When omitted, a face is
            constrained where the labels on its two sides differ (and a boundary face where its
            tet's label is not 0).
        constrained_ids : (k,) int, optional
            Surface id of each explicit constrained triangle (default: the larger label beside it).
        stats : dict, optional
            Extra entries for ``stats``.
        reorder : bool
            Sort points and tets along a Morton curve, so that tets and vertices that are close
            in space are close in memory (the walk and the validation touch far fewer cache
            lines). ``mesh.tet_order[i]`` is then the input index of tet ``i`` and
            ``mesh.point_order[j]`` that of point ``j``.
        """
        from ..exact.predicates import orient_tets

        points = np.ascontiguousarray(points, dtype=np.float64)
        tets = np.array(tets, dtype=np.int64, copy=True)
        labels = np.asarray(labels, dtype=np.int64).reshape(-1)
        if points.ndim != 2 or points.shape[1] != 3:
            raise TetMeshError(f"points must have shape (n, 3), got {points.shape}")
        if tets.ndim != 2 or tets.shape[1] != 4 or len(tets) == 0:
            raise TetMeshError(f"tets must have shape (m, 4) with m > 0, got {tets.shape}")
        if len(labels) != len(tets):
            raise TetMeshError(f"labels has {len(labels)} entries for {len(tets)} tets")
        if tets.min() < 0 or tets.max() >= len(points):
            raise TetMeshError("tets index points out of range")
        if not np.isfinite(points).all():
            raise TetMeshError("points contain NaN or inf")
        signs, _, _ = orient_tets(points, tets)
        if (signs == 0).any():
            raise TetMeshError(
                f"{int((signs == 0).sum())} tets have exactly zero volume; the mesher emitted "
                "flat tets (try the other backend or a larger envelope)"
            )
        neg = signs < 0
        tets[neg, 2], tets[neg, 3] = tets[neg, 3].copy(), tets[neg, 2].copy()
        point_order = tet_order = None
        if reorder:
            point_order = morton_order(points)
            inv = np.empty(len(points), dtype=np.int64)
            inv[point_order] = np.arange(len(points))
            points = points[point_order]
            tets = inv[tets]
            if constrained_faces is not None:
                constrained_faces = inv[np.asarray(constrained_faces, dtype=np.int64)]
            tet_order = morton_order(points[tets].mean(axis=1))
            tets = tets[tet_order]
            labels = labels[tet_order]

        neighbors, face_id, n_faces = _match_faces(tets)
        m = len(tets)
        nb_lab = np.where(neighbors >= 0, labels[np.maximum(neighbors, 0)], 0)
        own = labels[:, None]
        if constrained_faces is None:
            constrained = own != nb_lab
            ids_face = np.maximum(own, nb_lab)
        else:
            cf = np.sort(np.asarray(constrained_faces, dtype=np.int64).reshape(-1, 3), axis=1)
            keys = _face_keys(tets)
            n = int(max(points.shape[0], 1))
            kc = (cf[:, 0] * n + cf[:, 1]) * n + cf[:, 2]
            kt = (keys[:, 0] * n + keys[:, 1]) * n + keys[:, 2]
            order = np.argsort(kc)
            pos = np.clip(np.searchsorted(kc[order], kt), 0, max(len(kc) - 1, 0))
            hit = (kc[order][pos] == kt) if len(kc) else np.zeros(len(kt), bool)
            constrained = hit.reshape(m, 4)
            if constrained_ids is None:
                ids_face = np.maximum(own, nb_lab)
            else:
                cid = np.asarray(constrained_ids, dtype=np.int64)[order]
                ids_face = np.where(hit, cid[pos], 0).reshape(m, 4)

        # one surface triangle per constrained face, oriented out of the higher-label side
        ci, ck = np.nonzero(constrained)
        fid = face_id[ci, ck]
        nbr = neighbors[ci, ck]
        nbr_label = np.where(nbr >= 0, labels[np.maximum(nbr, 0)], -1)
        # the representative side: higher label, ties broken by the lower tet index
        rep = (labels[ci] > nbr_label) | ((labels[ci] == nbr_label) & (ci < nbr))
        rep |= nbr < 0
        uniq_f, first = np.unique(fid[rep], return_index=True)
        rci, rck = ci[rep][first], ck[rep][first]
        surface_faces = tets[rci[:, None], FACE_VERTS[rck]]
        surface_ids = ids_face[rci, rck]
        tri_of_face = np.full((m, 4), -1, dtype=np.int64)
        tri_of_face[ci, ck] = np.searchsorted(uniq_f, fid)

        mesh = cls(points, tets, neighbors, constrained, labels, tri_of_face, surface_faces,
                   surface_ids)
        mesh.point_order = point_order
        mesh.tet_order = tet_order
        mesh.stats.update(mesh._basic_stats(face_id, n_faces))
        mesh.stats.update(stats or {})
        return mesh

    def _basic_stats(self, face_id, n_faces):
        first = np.unique(face_id.reshape(-1), return_index=True)[1]
        tri = self.tets[first // 4][np.arange(len(first))[:, None], FACE_VERTS[first % 4]]
        return {
            "n_points": int(len(self.points)),
            "n_tets": int(len(self.tets)),
            "n_faces": int(n_faces),
            "n_constrained_faces": int(len(self.surface_faces)),
            "weight": float(_face_areas(self.points, tri).sum()),
        }

    # ------------------------------------------------------------------ views
    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def n_tets(self) -> int:
        return len(self.tets)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64: min and max corner of the current points."""
        return np.stack([self.points.min(axis=0), self.points.max(axis=0)])

    @property
    def points32(self) -> np.ndarray:
        """(n, 3) float32 copy of the current points (for the float32 walk)."""
        if self._points32 is None:
            self._points32 = self.points.astype(np.float32)
        return self._points32

    def with_points(self, points: np.ndarray) -> "TetMesh":
        """The same topology over new positions (no arrays copied but ``points``).

        Parameters
        ----------
        points : (n, 3) float64
        """
        points = np.asarray(points, dtype=np.float64)
        if points.shape != self.points.shape:
            raise TetMeshError(f"points must have shape {self.points.shape}, got {points.shape}")
        new = TetMesh(points, self.tets, self.neighbors, self.constrained, self.labels,
                      self.tri_of_face, self.surface_faces, self.surface_ids, self.stats,
                      rest_points=self.rest_points)
        new._topology_cache = self._topology_cache
        return new

    def topology_cache(self, key: str, build):
        """``build(self)``, computed once per topology and cached under ``key``.

        For data that depends on the topology and the rest points only (never on the current
        ``points``): every frame made by :meth:`with_points` shares the cache, so such data is
        built once per tetrahedralization, not per frame.
        """
        cache = self._topology_cache
        if key not in cache:
            cache[key] = build(self)
        return cache[key]

    @property
    def surface_points(self) -> np.ndarray:
        """(k, 3) float64: the current positions of the constrained triangles' vertices (what a
        camera frames: ``Camera.framing(mesh.surface_points, inside=mesh)``)."""
        ids = self.topology_cache("surface_vertices",
                                  lambda m: np.unique(np.asarray(m.surface_faces).reshape(-1)))
        return self.points[ids]

    def surface(self):
        """The constrained triangles over the CURRENT points, as a ``trimesh.Trimesh``.

        Face ``f`` of the result is ``surface_faces[f]``: the index every renderer reports.
        """
        import trimesh

        return trimesh.Trimesh(self.points, self.surface_faces, process=False, validate=False)

    def volumes(self, points: np.ndarray | None = None) -> np.ndarray:
        """Signed volume of every tet at ``points`` (default: current), (m,) float64."""
        return signed_volumes(self.points if points is None else points, self.tets)

    def to_pyvista(self, points: np.ndarray | None = None):
        """A ``pyvista.UnstructuredGrid`` of the tets with ``labels`` as cell data."""
        import pyvista as pv

        pts = self.points if points is None else points
        grid = pv.UnstructuredGrid({pv.CellType.TETRA: self.tets.astype(np.int64)}, pts)
        grid.cell_data["labels"] = self.labels
        return grid

    def __repr__(self) -> str:
        s = self.stats
        return (f"TetMesh(n_points={self.n_points}, n_tets={self.n_tets}, "
                f"n_constrained_faces={len(self.surface_faces)}, backend={s.get('backend')!r})")

    # ------------------------------------------------------------------ persistence
    def save(self, path) -> None:
        """Write the mesh to ``path`` (npz). Atomic: a temp file is renamed into place."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        # a name of this process's own: two processes saving one path never share a temp file
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp.npz")
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        arrays["rest_points"] = self.rest_points
        arrays["stats_json"] = np.array(json.dumps(self.stats, sort_keys=True, default=str))
        arrays["format_version"] = np.array(_FORMAT_VERSION)
        try:
            np.savez(tmp, **arrays)
            tmp.replace(path)
        finally:
            tmp.unlink(missing_ok=True)

    @classmethod
    def load(cls, path) -> "TetMesh":
        """Read a mesh written by :meth:`save`. Raises ``TetMeshError`` if it is malformed."""
        try:
            with np.load(path, allow_pickle=False) as z:
                if int(z["format_version"]) != _FORMAT_VERSION:
                    raise TetMeshError(f"{path}: unsupported format version")
                arrays = {name: z[name] for name in _ARRAYS}
                rest = z["rest_points"]
                stats = json.loads(str(z["stats_json"]))
        except TetMeshError:
            raise
        except Exception as exc:  # zip, key or json errors: the file is not a TetMesh
            raise TetMeshError(f"{path} is not a readable TetMesh file: {exc}") from exc
        mesh = cls(**arrays, stats=stats, rest_points=rest)
        mesh.check_structure()
        return mesh

    def check_structure(self) -> None:
        """Cheap consistency checks of shapes, index ranges and neighbour symmetry.

        Raises
        ------
        TetMeshError
        """
        m = len(self.tets)
        n = len(self.points)
        shapes = {"tets": (m, 4), "neighbors": (m, 4), "constrained": (m, 4), "labels": (m,),
                  "tri_of_face": (m, 4)}
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise TetMeshError(f"{name} has shape {getattr(self, name).shape}, expected {shape}")
        if self.points.shape != (n, 3) or self.rest_points.shape != (n, 3):
            raise TetMeshError("points must have shape (n, 3)")
        if m and (self.tets.min() < 0 or self.tets.max() >= n):
            raise TetMeshError("tets index points out of range")
        nb = self.neighbors
        if m and (nb.min() < -1 or nb.max() >= m):
            raise TetMeshError("neighbors index tets out of range")
        i, k = np.nonzero(nb >= 0)
        j = nb[i, k]
        back = (self.neighbors[j] == i[:, None]).any(axis=1)
        if not back.all():
            raise TetMeshError("neighbors are not symmetric")
        f = len(self.surface_faces)
        if (self.tri_of_face >= 0).sum() != self.constrained.sum() or (
                self.tri_of_face.max(initial=-1) >= f):
            raise TetMeshError("tri_of_face does not match constrained")

"""Ray and triangle-mesh input checks, and the brute-force oracle behind the accelerator
interface: every ray against every triangle with the watertight test of Woop, Benthin and Wald
(JCGT 2013), the reference the other accelerators are checked against (O(rays x triangles)).
"""
from __future__ import annotations

import time

import numpy as np

from ._kernels.raytri import _brute_force_kernel, _check_rays, _face_distance_kernel
from .base import Accelerator, Hits, TraversalCounters


def as_rays(origins, directions, t_max=None):
    """Validate and convert a ray batch.

    Parameters
    ----------
    origins : (r, 3) float
    directions : (r, 3) float, nonzero (unit for ``t`` to be a distance)
    t_max : None, float or (r,) float
        Hits need ``t < t_max``; ``None`` means ``inf``.

    Returns
    -------
    origins, directions : (r, 3) float64, C-contiguous
    t_max : (r,) float64
    """
    o = np.ascontiguousarray(origins, dtype=np.float64)
    d = np.ascontiguousarray(directions, dtype=np.float64)
    # a read-only view that is already contiguous (one ray of a camera's broadcast origins) is
    # returned as it is; the kernels take writable arrays
    o = o if o.flags.writeable else o.copy()
    d = d if d.flags.writeable else d.copy()
    if o.ndim != 2 or o.shape[1] != 3:
        raise ValueError(f"origins must have shape (r, 3), got {o.shape}; reshape to (-1, 3)")
    if d.shape != o.shape:
        raise ValueError(f"directions must have the same shape as origins {o.shape}, got {d.shape}")
    bad = _check_rays(o, d)
    if bad == 1:
        raise ValueError("origins and directions must be finite; drop or fix the NaN/inf rays")
    if bad == 2:
        raise ValueError("every direction must be nonzero; normalize the directions first")
    if t_max is None:
        tm = np.full(len(o), np.inf)
    else:
        tm = np.ascontiguousarray(np.broadcast_to(np.asarray(t_max, dtype=np.float64), (len(o),)))
        if np.isnan(tm).any():
            raise ValueError("t_max must not be NaN; use inf for an unbounded ray")
    return o, d, tm


def as_mesh(vertices, faces):
    """Validate and convert a triangle mesh.

    Returns
    -------
    vertices : (n, 3) float64, C-contiguous
    faces : (f, 3) int64, C-contiguous
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (n, 3), got {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError("vertices must be finite; the mesh has NaN or inf coordinates")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (f, 3) (triangles), got {f.shape}; "
                         "triangulate the mesh first (e.g. trimesh)")
    if f.size and not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be integer vertex indices, got dtype {f.dtype}")
    f = np.ascontiguousarray(f, dtype=np.int64)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"faces index vertices outside 0..{len(v) - 1}; "
                         "the face array does not belong to this vertex array")
    return v, f


def brute_force_intersect(vertices, faces, origins, directions, t_max=None):
    """Closest hit of every ray against every triangle (the oracle; O(r * f)).

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (f, 3) int
    origins : (r, 3) float64
    directions : (r, 3) float64, unit
    t_max : None, float or (r,) float64
        Only hits with ``0 < t < t_max`` count (``None``: unbounded).

    Returns
    -------
    t : (r,) float64
        Distance to the closest hit, ``inf`` for a miss.
    face : (r,) int64
        Index of the hit face, ``-1`` for a miss. Exact ties keep the lowest index.
    """
    v, f = as_mesh(vertices, faces)
    o, d, tm = as_rays(origins, directions, t_max)
    t = np.empty(len(o))
    face = np.empty(len(o), dtype=np.int64)
    _brute_force_kernel(v, f, o, d, tm, t, face)
    return t, face


def ray_face_distance(vertices, faces, origins, directions, face):
    """Float64 distance along each ray to its given face, from the watertight test.

    Used to refine a float32 hit distance reported by another backend.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (f, 3) int
    origins, directions : (r, 3) float64
    face : (r,) int, ``-1`` for a miss

    Returns
    -------
    t : (r,) float64
        The watertight hit distance when the float64 test accepts the face; otherwise the
        distance to the face's plane (so a near-edge hit keeps a precise depth); ``inf`` where
        ``face == -1``.
    inside : (r,) bool
        True where the float64 watertight test accepts the face.
    """
    v, f = as_mesh(vertices, faces)
    o, d, _ = as_rays(origins, directions)
    fc = np.ascontiguousarray(face, dtype=np.int64)
    if fc.shape != (len(o),):
        raise ValueError(f"face must have shape ({len(o)},), got {fc.shape}")
    t = np.empty(len(o))
    inside = np.empty(len(o), dtype=np.bool_)
    _face_distance_kernel(v, f, o, d, fc, t, inside)
    return t, inside


class BruteForce(Accelerator):
    """Every ray against every constrained triangle: the oracle (slow; for tests and checks).

    Parameters
    ----------
    mesh : TetMesh
        Or any object with ``points`` (n, 3) and ``surface_faces`` (f, 3).
    """

    name = "brute force"

    def __init__(self, mesh):
        super().__init__(mesh)
        self.update(mesh)

    def update(self, mesh) -> None:
        """Take the new frame's points (nothing to build)."""
        t0 = time.perf_counter()
        self.mesh = mesh
        self._v, self._f = as_mesh(mesh.points, mesh.surface_faces)
        self.timings["update"] = time.perf_counter() - t0

    def bounds(self) -> np.ndarray:
        """(2, 3) float64 bounds of the triangles' vertices (zeros when there are none)."""
        if len(self._f) == 0:
            return np.zeros((2, 3))
        used = self._v[np.unique(self._f)]
        return np.stack([used.min(axis=0), used.max(axis=0)])

    def intersect(self, origins, directions, t_max=None) -> Hits:
        """Nearest hit of each ray with ``0 < t < t_max`` (ties keep the lowest face index)."""
        o, d = broadcast_origins(origins, directions)
        t0 = time.perf_counter()
        t, face = brute_force_intersect(self._v, self._f, o, d, t_max)
        return Hits(t=t, face=face, cost=None,
                    counters=TraversalCounters(rays=len(t), seconds=time.perf_counter() - t0))


def broadcast_origins(origins, directions):
    """(origins, directions) with one shared origin ((3,) or (1, 3)) repeated for every
    direction; other shapes are left to :func:`as_rays` to check."""
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim == 2 and (o.shape == (3,) or o.shape == (1, 3)):
        o = np.broadcast_to(o.reshape(1, 3), d.shape)
    return o, d

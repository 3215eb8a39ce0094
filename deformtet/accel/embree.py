"""Embree (through embreex) over the same triangles and rays: the industry anchor.

Optional: needs the ``embree`` extra (``pip install deformtet[embree]``, which installs embreex).
This module always imports; building an :class:`EmbreeBVH` without embreex raises an
ImportError that names the extra.

embreex exposes no way to update the vertices of a committed scene, so ``update`` builds a new
scene every frame; its timings are split into the mesh copy (to float32/int32) and the BVH
build (forced by a first one-ray query, because Embree commits lazily).

Embree works in float32 and reports a float32 ``t``. :meth:`EmbreeBVH.intersect` refines it:
``t`` is recomputed in float64 with the same watertight test the kd-tree and the tet walk use,
on the face Embree reported, so depths can be compared to 1e-9 relative.  Shadow rays use
Embree's own occlusion query (any hit, no refinement needed).
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .base import Accelerator, Hits, TraversalCounters
from .bruteforce import as_mesh, as_rays, broadcast_origins, ray_face_distance

try:  # soft import: the extra is optional
    from embreex import rtcore_scene as _rtcs
    from embreex.mesh_construction import TriangleMesh as _TriangleMesh
    HAS_EMBREE = True
    _IMPORT_ERROR = None
except ImportError as _exc:  # pragma: no cover - exercised only without embreex
    HAS_EMBREE = False
    _IMPORT_ERROR = _exc

_EMBREE_MISS_T = 1e37   # embreex's tfar for a miss (and the t_max it uses when none is given)
_MIN_RAYS_PER_THREAD = 4096


def has_embree() -> bool:
    """True when embreex (the ``embree`` extra) is importable."""
    return HAS_EMBREE


def _require_embree():
    if not HAS_EMBREE:
        raise ImportError(
            "deformtet.embree needs embreex, which is not installed; install the extra with "
            "`pip install deformtet[embree]` (or `pip install embreex`)") from _IMPORT_ERROR


def _default_threads() -> int:
    try:
        import numba
        return int(numba.get_num_threads())
    except Exception:  # pragma: no cover
        return 1


class EmbreeBVH(Accelerator):
    """An Embree BVH over a TetMesh's constrained triangles.

    Parameters
    ----------
    mesh : TetMesh
        Its ``surface_faces`` over the current ``points``; face ``i`` is the index reported.
    robust : bool
        Build with Embree's robust flag (``RTC_SCENE_FLAG_ROBUST``: watertight traversal and
        triangle tests, somewhat slower); on by default so that comparisons are fair.
    refine : bool
        Recompute ``t`` in float64 on the reported face (see the module docstring).
    n_threads : int, optional
        Trace with this many threads (chunks of rays; embreex releases the GIL). Default: the
        numba thread count, so ``numba.set_num_threads`` controls every backend alike.

    Attributes
    ----------
    timings : dict
        ``update`` (copy and build), ``copy`` (seconds to make the float32/int32 copies),
        ``build`` (scene creation and the commit forced by a first query), and after each
        :meth:`intersect` call ``trace`` (Embree's query, with the float32 copy of the rays)
        and ``refine`` (the float64 re-evaluation of ``t``).
    """

    name = "embree"

    def __init__(self, mesh, *, robust: bool = True, refine: bool = True,
                 n_threads: int | None = None):
        _require_embree()
        super().__init__(mesh)
        self.robust = bool(robust)
        self.refine = bool(refine)
        if n_threads is not None and int(n_threads) < 1:
            raise ValueError(f"n_threads must be >= 1, got {n_threads}")
        self.n_threads = n_threads
        self.update(mesh)

    @classmethod
    def from_triangles(cls, vertices, faces, **options) -> "EmbreeBVH":
        """An Embree BVH over the triangles ``vertices[faces]`` (no TetMesh)."""
        from .kdtree import _Triangles

        return cls(_Triangles(vertices, faces), **options)

    def update(self, mesh) -> None:
        """Build a new Embree scene over ``mesh``'s current triangles (embreex cannot move the
        vertices of a committed scene)."""
        t0 = time.perf_counter()
        self.mesh = mesh
        v, f = as_mesh(mesh.points, mesh.surface_faces)
        self.vertices = v
        self.faces = f
        v32 = np.ascontiguousarray(v, dtype=np.float32)
        f32 = np.ascontiguousarray(f, dtype=np.int32)
        t1 = time.perf_counter()
        self._scene = _rtcs.EmbreeScene(robust=self.robust)
        self._mesh = _TriangleMesh(self._scene, v32, f32)
        if len(f):
            # Embree builds the BVH lazily at the first query: force it here
            probe = np.zeros((1, 3), dtype=np.float32)
            probe_d = np.array([[0.0, 0.0, 1.0]], dtype=np.float32)
            self._scene.run(probe, probe_d)
        t2 = time.perf_counter()
        self._v32 = v32
        self._f32 = f32
        self._bounds = None
        self.timings.update(copy=t1 - t0, build=t2 - t1, update=t2 - t0)

    def bounds(self) -> np.ndarray:
        """(2, 3) float64: min and max corner of the triangles' bounding box."""
        if self._bounds is None:
            if len(self.faces):
                used = self.vertices[np.unique(self.faces)]
                self._bounds = np.stack([used.min(axis=0), used.max(axis=0)])
            else:
                self._bounds = np.zeros((2, 3))
        return self._bounds.copy()

    def _threads(self, n) -> int:
        threads = _default_threads() if self.n_threads is None else int(self.n_threads)
        return max(1, min(threads, n // _MIN_RAYS_PER_THREAD))

    def _run(self, o32, d32, tm32, query):
        """embreex's query in chunks on the threads: (primID, tfar) for "INTERSECT", the
        occluded ids (0 occluded, -1 free) for "OCCLUDED"."""
        n = len(o32)

        def one(ab):
            a, b = ab
            if query == "OCCLUDED":
                return self._scene.run(o32[a:b], d32[a:b], dists=tm32[a:b], query="OCCLUDED")
            res = self._scene.run(o32[a:b], d32[a:b], dists=tm32[a:b], output=1)
            return res["primID"], res["tfar"]

        threads = self._threads(n)
        if threads == 1:
            return one((0, n))
        bounds = np.linspace(0, n, threads + 1).astype(int)
        with ThreadPoolExecutor(threads) as ex:
            parts = list(ex.map(one, zip(bounds[:-1], bounds[1:])))
        if query == "OCCLUDED":
            return np.concatenate(parts)
        return np.concatenate([p for p, _ in parts]), np.concatenate([t for _, t in parts])

    def _rays32(self, origins, directions, t_max):
        o, d, tm = as_rays(*broadcast_origins(origins, directions), t_max)
        return o, d, (np.ascontiguousarray(o, dtype=np.float32),
                      np.ascontiguousarray(d, dtype=np.float32),
                      np.minimum(tm, _EMBREE_MISS_T).astype(np.float32))

    def intersect(self, origins, directions, t_max=None) -> Hits:
        """Closest hit of every ray; Embree's bound is inclusive (``t <= t_max``) and in
        float32.

        Returns
        -------
        Hits
            ``cost`` None: Embree does not report its traversal.
        """
        t0 = time.perf_counter()  # the trace time includes the float32 copy of the rays
        o, d, rays32 = self._rays32(origins, directions, t_max)
        n = len(o)
        if n == 0 or len(self.faces) == 0:
            self.timings.update(trace=0.0, refine=0.0)
            return Hits(t=np.full(n, np.inf), face=np.full(n, -1, dtype=np.int64), cost=None,
                        counters=TraversalCounters(rays=n, precision_used="float32"))
        prim, tfar = self._run(*rays32, "INTERSECT")
        t1 = time.perf_counter()
        face = prim.astype(np.int64)
        face[face < 0] = -1
        hit = face >= 0
        if self.refine:
            t, _ = ray_face_distance(self.vertices, self.faces, o, d, face)
        else:
            t = np.where(hit, tfar.astype(np.float64), np.inf)
        t[~hit] = np.inf
        t2 = time.perf_counter()
        self.timings.update(trace=t1 - t0, refine=t2 - t1)
        return Hits(t=t, face=face, cost=None,
                    counters=TraversalCounters(rays=n, precision_used="float32",
                                               seconds=t2 - t0))

    def occluded(self, origins, directions, t_max) -> np.ndarray:
        """Whether each ray hits anything with ``t <= t_max`` (Embree's any-hit query)."""
        o, _, rays32 = self._rays32(origins, directions, t_max)
        if len(o) == 0 or len(self.faces) == 0:
            return np.zeros(len(o), dtype=bool)
        return self._run(*rays32, "OCCLUDED") >= 0

    def __repr__(self) -> str:
        return f"EmbreeBVH({len(self.faces)} triangles, robust={self.robust})"

"""Embree (through embreex) over the same triangles and rays: the anchor.

Optional: needs the ``embree`` extra (``pip install deformtet[embree]``, which installs embreex).
This module always imports; using :class:`EmbreeScene` without embreex raises an ImportError that
names the extra.

embreex exposes no way to update the vertices of a committed scene, so rendering a deforming
mesh with Embree means building a new scene every frame: :class:`EmbreeScene` is cheap to
construct and its timings are split into mesh copy (to float32/int32), BVH build (forced by a
first one-ray query, because Embree commits lazily) and trace.

Embree works in float32 and reports a float32 ``t``. :meth:`EmbreeScene.intersect` refines it by
default: ``t`` is recomputed in float64 with the same watertight test the kd-tree and the tet
walk use, on the face Embree reported, so depths can be compared to 1e-9 relative.
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ._kernels.raytri import as_mesh, as_rays, ray_face_distance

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


class EmbreeScene:
    """An Embree BVH over ``vertices[faces]`` with the kd-tree's ``intersect`` interface.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (f, 3) int
        Face ``i`` is the index reported by :meth:`intersect`.
    robust : bool
        Build with Embree's robust flag (``RTC_SCENE_FLAG_ROBUST``: watertight traversal and
        triangle tests, somewhat slower); on by default so that comparisons are fair.

    Attributes
    ----------
    timings : dict
        ``copy`` (seconds to make the float32/int32 copies), ``build`` (scene creation and the
        commit forced by a first query), and after each :meth:`intersect` call ``trace``
        (Embree's query, with the float32 copy of the rays) and ``refine`` (the float64
        re-evaluation of ``t``).
    """

    def __init__(self, vertices, faces, *, robust: bool = True):
        _require_embree()
        v, f = as_mesh(vertices, faces)
        self.vertices = v
        self.faces = f
        self.robust = bool(robust)
        t0 = time.perf_counter()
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
        self.timings = {"copy": t1 - t0, "build": t2 - t1}
        self._bounds = None

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64: min and max corner of the triangles' bounding box."""
        if self._bounds is None:
            if len(self.faces):
                used = self.vertices[np.unique(self.faces)]
                self._bounds = np.stack([used.min(axis=0), used.max(axis=0)])
            else:
                self._bounds = np.zeros((2, 3))
        return self._bounds.copy()

    def _run(self, o32, d32, tm32):
        res = self._scene.run(o32, d32, dists=tm32, output=1)
        return res["primID"], res["tfar"]

    def intersect(self, origins, directions, t_max=None, *, refine: bool = True,
                  n_threads: int | None = None, return_stats: bool = False):
        """Closest hit of every ray.

        Parameters
        ----------
        origins : (r, 3) float64
        directions : (r, 3) float64, unit
        t_max : None, float or (r,) float64
            Only hits with ``t <= t_max`` count (``None``: unbounded); Embree's bound is
            inclusive and in float32.
        refine : bool
            Recompute ``t`` in float64 on the reported face (watertight test; the distance to the
            face's plane where the float64 test puts the point just outside the face).
        n_threads : int, optional
            Trace with this many threads (chunks of rays; embreex releases the GIL). Default: the
            numba thread count, so ``numba.set_num_threads`` controls all backends alike.
        return_stats : bool
            Also return a :class:`deformtet.kdtree.TraversalCounters`, for interface parity with
            the kd-tree: Embree does not report its traversal, so both counters are ``-1``.

        Returns
        -------
        t : (r,) float64
            Distance to the closest hit, ``inf`` for a miss.
        face : (r,) int64
            Index into ``faces`` of the hit triangle, ``-1`` for a miss.
        counters : TraversalCounters
            Only with ``return_stats=True`` (all ``-1``: not available from Embree).
        """
        o, d, tm = as_rays(origins, directions, t_max)
        t, face = self._intersect(o, d, tm, refine, n_threads)
        if return_stats:
            from .kdtree import TraversalCounters
            unknown = np.full(len(o), -1, dtype=np.int32)
            return t, face, TraversalCounters(unknown, unknown.copy())
        return t, face

    def _intersect(self, o, d, tm, refine, n_threads):
        n = len(o)
        if n == 0 or len(self.faces) == 0:
            self.timings["trace"] = 0.0
            self.timings["refine"] = 0.0
            return np.full(n, np.inf), np.full(n, -1, dtype=np.int64)
        threads = _default_threads() if n_threads is None else int(n_threads)
        threads = max(1, min(threads, n // _MIN_RAYS_PER_THREAD))
        t0 = time.perf_counter()  # the trace time includes the float32 copy of the rays
        o32 = np.ascontiguousarray(o, dtype=np.float32)
        d32 = np.ascontiguousarray(d, dtype=np.float32)
        tm32 = np.minimum(tm, _EMBREE_MISS_T).astype(np.float32)
        if threads == 1:
            prim, tfar = self._run(o32, d32, tm32)
        else:
            bounds = np.linspace(0, n, threads + 1).astype(int)
            with ThreadPoolExecutor(threads) as ex:
                parts = list(ex.map(lambda ab: self._run(o32[ab[0]:ab[1]], d32[ab[0]:ab[1]],
                                                         tm32[ab[0]:ab[1]]),
                                    zip(bounds[:-1], bounds[1:])))
            prim = np.concatenate([p for p, _ in parts])
            tfar = np.concatenate([t for _, t in parts])
        t1 = time.perf_counter()
        face = prim.astype(np.int64)
        face[face < 0] = -1
        hit = face >= 0
        if refine:
            t, _ = ray_face_distance(self.vertices, self.faces, o, d, face)
        else:
            t = np.where(hit, tfar.astype(np.float64), np.inf)
        t[~hit] = np.inf
        self.timings["trace"] = t1 - t0
        self.timings["refine"] = time.perf_counter() - t1
        return t, face

    def __repr__(self) -> str:
        return f"EmbreeScene({len(self.faces)} triangles, robust={self.robust})"

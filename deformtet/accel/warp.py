"""NVIDIA Warp's BVH over the same triangles, refit every frame: the baseline a user ray tracing
deforming meshes in Python picks today.

Optional: needs the ``warp`` extra (``pip install deformtet[warp]``, which installs
``warp-lang``). This module always imports; building a :class:`WarpBVH` without warp raises an
ImportError that names the extra.  Everything runs on Warp's CPU device (no GPU is assumed).

``update`` copies the frame's points into the Warp mesh and refits its BVH (the boxes grow and
shrink with the triangles; the tree's topology is kept), or builds a new tree every
``rebuild_every`` frames, or every frame with ``refit=False``.  Warp's closest-hit query
(``wp.mesh_query_ray``) and its any-hit query (``wp.mesh_query_ray_anyhit``) trace in float32;
like the Embree baseline, :meth:`WarpBVH.intersect` recomputes ``t`` in float64 with the
watertight test the other accelerators use, on the face Warp reported.
"""
from __future__ import annotations

import time

import numpy as np

from .base import Accelerator, Hits, TraversalCounters
from .bruteforce import as_mesh, as_rays, broadcast_origins, ray_face_distance

try:  # soft import: the extra is optional
    import warp as wp
    HAS_WARP = True
    _IMPORT_ERROR = None
except ImportError as _exc:  # pragma: no cover - exercised only without warp
    wp = None
    HAS_WARP = False
    _IMPORT_ERROR = _exc

#: Warp's CPU BVH builders (``"lbvh"`` falls back to ``"sah"`` on the CPU).
BUILDERS = ("sah", "median")
#: t_max handed to Warp for an unbounded ray (float32).
_FAR = 1e30


def has_warp() -> bool:
    """True when warp (the ``warp`` extra) is importable."""
    return HAS_WARP


def _require_warp():
    if not HAS_WARP:
        raise ImportError(
            "deformtet.accel.warp needs NVIDIA Warp, which is not installed; install the extra "
            "with `pip install deformtet[warp]` (or `pip install warp-lang`)") from _IMPORT_ERROR


if HAS_WARP:
    wp.config.log_level = 40  # errors only: no initialisation banner on stdout

    @wp.kernel
    def _closest(mesh: wp.uint64, origins: wp.array(dtype=wp.vec3),
                 dirs: wp.array(dtype=wp.vec3), t_max: wp.array(dtype=float),
                 out_t: wp.array(dtype=float), out_face: wp.array(dtype=int)):
        i = wp.tid()
        q = wp.mesh_query_ray(mesh, origins[i], dirs[i], t_max[i])
        if q.result:
            out_t[i] = q.t
            out_face[i] = q.face
        else:
            out_face[i] = -1

    @wp.kernel
    def _closest_shared(mesh: wp.uint64, origin: wp.vec3, dirs: wp.array(dtype=wp.vec3),
                        t_max: wp.array(dtype=float), out_t: wp.array(dtype=float),
                        out_face: wp.array(dtype=int)):
        i = wp.tid()
        q = wp.mesh_query_ray(mesh, origin, dirs[i], t_max[i])
        if q.result:
            out_t[i] = q.t
            out_face[i] = q.face
        else:
            out_face[i] = -1

    @wp.kernel
    def _anyhit(mesh: wp.uint64, origins: wp.array(dtype=wp.vec3),
                dirs: wp.array(dtype=wp.vec3), t_max: wp.array(dtype=float),
                out: wp.array(dtype=int)):
        i = wp.tid()
        out[i] = int(wp.mesh_query_ray_anyhit(mesh, origins[i], dirs[i], t_max[i]))


class WarpBVH(Accelerator):
    """A Warp BVH over a TetMesh's constrained triangles, on Warp's CPU device.

    Parameters
    ----------
    mesh : TetMesh
        Its ``surface_faces`` over the current ``points``; face ``i`` is the index reported.
    builder : {"sah", "median"}
        Warp's BVH construction.
    refit : bool
        ``update`` refits the tree to the new points (default); False builds a new one.
    rebuild_every : int, optional
        With ``refit``: build a new tree instead of refitting on every k-th update.
    refine : bool
        Recompute ``t`` in float64 on the reported face (see the module docstring).

    Attributes
    ----------
    timings : dict
        ``update`` (copy and refit or build), ``copy`` (the float32 points into Warp's array),
        ``refit`` or ``build`` (the last update's), and after each :meth:`intersect` call
        ``trace`` (Warp's query, with the float32 copy of the rays) and ``refine``.
    n_updates, n_rebuilds : int
        Updates so far, and those that built a new tree.
    """

    name = "warp"

    def __init__(self, mesh, *, builder: str = "sah", refit: bool = True,
                 rebuild_every: int | None = None, refine: bool = True):
        _require_warp()
        if builder not in BUILDERS:
            raise ValueError(f"builder must be one of {BUILDERS}, got {builder!r}")
        if rebuild_every is not None and int(rebuild_every) < 1:
            raise ValueError(f"rebuild_every must be >= 1, got {rebuild_every!r}")
        super().__init__(mesh)
        wp.init()
        self.builder = builder
        self.refit = bool(refit)
        self.rebuild_every = None if rebuild_every is None else int(rebuild_every)
        self.refine = bool(refine)
        self.n_updates = 0
        self.n_rebuilds = 0
        self._wmesh = None
        self._build(mesh)

    @classmethod
    def from_triangles(cls, vertices, faces, **options) -> "WarpBVH":
        """A Warp BVH over the triangles ``vertices[faces]`` (no TetMesh)."""
        from .kdtree import _Triangles

        return cls(_Triangles(vertices, faces), **options)

    # ------------------------------------------------------------------ build and update
    def _used(self, mesh):
        """(float64 points, faces) of the triangles, the faces renumbered onto the vertices
        they use (Warp builds over every point it is given)."""
        v, f = as_mesh(mesh.points, mesh.surface_faces)
        return v, f

    def _build(self, mesh):
        t0 = time.perf_counter()
        v, f = self._used(mesh)
        self.mesh = mesh
        self.vertices, self.faces = v, f
        used = np.unique(f.reshape(-1)) if len(f) else np.zeros(0, np.int64)
        remap = np.full(len(v), -1, np.int64)
        remap[used] = np.arange(len(used))
        self._used_ids = used
        pts32 = np.ascontiguousarray(v[used], dtype=np.float32)
        t1 = time.perf_counter()
        self._wmesh = None
        if len(f):
            self._points = wp.array(pts32, dtype=wp.vec3, device="cpu")
            self._indices = wp.array(remap[f].reshape(-1).astype(np.int32), dtype=wp.int32,
                                     device="cpu")
            self._wmesh = wp.Mesh(points=self._points, indices=self._indices,
                                  bvh_constructor=self.builder)
        t2 = time.perf_counter()
        self.n_rebuilds += 1
        self.timings.update(copy=t1 - t0, build=t2 - t1, refit=0.0, update=t2 - t0)

    def update(self, mesh) -> None:
        """Take ``mesh``'s points: refit the tree (or rebuild it, see ``refit`` and
        ``rebuild_every``).  A mesh with other surface triangles gets a new tree."""
        self.n_updates += 1
        same = (mesh.surface_faces is self.mesh.surface_faces
                or np.array_equal(mesh.surface_faces, self.mesh.surface_faces))
        rebuild = (not self.refit or not same or self._wmesh is None
                   or (self.rebuild_every is not None
                       and self.n_updates % self.rebuild_every == 0))
        if rebuild:
            self._build(mesh)
            return
        t0 = time.perf_counter()
        v, _ = self._used(mesh)
        self.mesh = mesh
        self.vertices = v
        self._points.assign(np.ascontiguousarray(v[self._used_ids], dtype=np.float32))
        t1 = time.perf_counter()
        self._wmesh.refit()
        t2 = time.perf_counter()
        self.timings.update(copy=t1 - t0, build=0.0, refit=t2 - t1, update=t2 - t0)

    def bounds(self) -> np.ndarray:
        """(2, 3) float64: min and max corner of the triangles' vertices."""
        if len(self.faces) == 0:
            return np.zeros((2, 3))
        used = self.vertices[self._used_ids]
        return np.stack([used.min(axis=0), used.max(axis=0)])

    # ------------------------------------------------------------------ queries
    def _launch(self, kernel, n, inputs, outputs):
        wp.launch(kernel, dim=n, inputs=inputs, outputs=outputs, device="cpu")

    def intersect(self, origins, directions, t_max=None) -> Hits:
        """Closest hit of every ray with ``0 < t < t_max`` (decided in float32 by Warp).

        Returns
        -------
        Hits
            ``cost`` None: Warp does not report its traversal.
        """
        t0 = time.perf_counter()
        shared = np.asarray(origins).reshape(-1, 3).shape[0] == 1
        o, d, tm = as_rays(*broadcast_origins(origins, directions), t_max)
        n = len(o)
        face = np.full(n, -1, dtype=np.int64)
        t = np.full(n, np.inf)
        if n and self._wmesh is not None:
            dirs = wp.array(np.ascontiguousarray(d, dtype=np.float32), dtype=wp.vec3,
                            device="cpu")
            tmax = wp.array(np.minimum(tm, _FAR).astype(np.float32), dtype=float, device="cpu")
            out_t = wp.zeros(n, dtype=float, device="cpu")
            out_f = wp.zeros(n, dtype=int, device="cpu")
            if shared:
                eye = wp.vec3(*np.asarray(o[0], dtype=np.float32).tolist())
                self._launch(_closest_shared, n, [self._wmesh.id, eye, dirs, tmax],
                             [out_t, out_f])
            else:
                orig = wp.array(np.ascontiguousarray(o, dtype=np.float32), dtype=wp.vec3,
                                device="cpu")
                self._launch(_closest, n, [self._wmesh.id, orig, dirs, tmax], [out_t, out_f])
            face = out_f.numpy().astype(np.int64)
            t32 = out_t.numpy()
        t1 = time.perf_counter()
        hit = face >= 0
        if n and self._wmesh is not None:
            if self.refine:
                t, _ = ray_face_distance(self.vertices, self.faces, o, d, face)
            else:
                t = np.where(hit, t32.astype(np.float64), np.inf)
            t[~hit] = np.inf
        t2 = time.perf_counter()
        self.timings.update(trace=t1 - t0, refine=t2 - t1)
        return Hits(t=t, face=face, cost=None,
                    counters=TraversalCounters(rays=n, precision_used="float32",
                                               seconds=t2 - t0))

    def occluded(self, origins, directions, t_max) -> np.ndarray:
        """Whether each ray hits anything with ``t < t_max`` (Warp's any-hit query, float32)."""
        o, d, tm = as_rays(*broadcast_origins(origins, directions), t_max)
        n = len(o)
        if n == 0 or self._wmesh is None:
            return np.zeros(n, dtype=bool)
        orig = wp.array(np.ascontiguousarray(o, dtype=np.float32), dtype=wp.vec3, device="cpu")
        dirs = wp.array(np.ascontiguousarray(d, dtype=np.float32), dtype=wp.vec3, device="cpu")
        tmax = wp.array(np.minimum(tm, _FAR).astype(np.float32), dtype=float, device="cpu")
        out = wp.zeros(n, dtype=int, device="cpu")
        self._launch(_anyhit, n, [self._wmesh.id, orig, dirs, tmax], [out])
        return out.numpy().astype(bool)

    def __repr__(self) -> str:
        mode = "refit" if self.refit else "rebuild"
        if self.refit and self.rebuild_every:
            mode += f", rebuild every {self.rebuild_every}"
        return f"WarpBVH({len(self.faces)} triangles, {self.builder}, {mode})"

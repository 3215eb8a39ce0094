"""The accelerator interface: one way to build, update and query every ray tracer.

Every accelerator is built from a TetMesh, ``X(mesh, **options)``, and traces the mesh's
constrained triangles (``mesh.surface_faces`` over the current ``mesh.points``): a hit face is
an index into ``mesh.surface_faces`` whatever the method, so the results of two accelerators can
be compared ray by ray.  The interface follows pbrt-v4's aggregates (a constructor, bounds,
Intersect, IntersectP) and trimesh's ``RayMeshIntersector`` (several backends, one result
type):

``update(mesh)``
    A new frame's points, same topology: a no-op for the tet walk, a rebuild for the kd-tree and
    Embree, a refit where the backend can.
``intersect(origins, directions, t_max=None) -> Hits``
    The nearest hit of every ray with ``0 < t < t_max``.
``occluded(origins, directions, t_max) -> (n,) bool``
    Whether anything is hit with ``0 < t < t_max`` (shadow rays).
``bounds() -> (2, 3)``
    The box the accelerator answers for.

The render driver (:func:`deformtet.render`) calls two more methods, ``trace_camera``
and ``trace_shadows``, whose defaults here are built on ``intersect`` and ``occluded``; an
accelerator overrides them only with what is its own method (the tet walk's tile prefixes, and
its shadow rays that start in the tet the primary ray ended in).
"""
from __future__ import annotations

import abc
import time
from dataclasses import dataclass, field

import numpy as np

from ._kernels import hitpoints as _hp

#: Shadow-ray origins of accelerators without ray connectivity are offset along the normal by
#: this fraction of the domain diagonal, so that their ray/triangle tests leave the surface.
SHADOW_OFFSET_REL_DIAG = 1e-7


@dataclass(frozen=True)
class TraversalCounters:
    """What one query cost and what it could not do, counted (never silently dropped).

    Attributes
    ----------
    rays : int
        Rays traced.
    lost : int
        Rays the accelerator could not trace to a decision (reported as misses).
    step_cap_hits : int
        Rays stopped by a step cap (reported as misses).
    retried : int
        Rays traced again another way after a failure (the walk's float32 rays retried in
        float64).
    start_searches : int
        Rays whose start needed a search (the walk: an origin on the boundary of its tet).
    culled : int
        Rays decided without a traversal (a bounding-volume test).
    origin_on_surface : int
        Rays whose origin lay exactly on the first triangle they reached (continued past it).
    steps : int
        Traversal steps (tets or nodes visited) summed over the rays, -1 when not counted.
    tri_tests : (n,) int32 or None
        Ray/triangle tests per ray, for accelerators that count them.
    precision_used : str
        The arithmetic of the traversal (``"float64"``, ``"float32"``).
    precision_reason : str
        Why a precision other than the one asked for was used ('' otherwise).
    seconds : float
        Wall time of the traversal.
    """

    rays: int = 0
    lost: int = 0
    step_cap_hits: int = 0
    retried: int = 0
    start_searches: int = 0
    culled: int = 0
    origin_on_surface: int = 0
    steps: int = -1
    tri_tests: np.ndarray | None = field(default=None, repr=False, compare=False)
    precision_used: str = "float64"
    precision_reason: str = ""
    seconds: float = 0.0

    @property
    def mean_tri_tests(self) -> float:
        """Mean ray/triangle tests per ray (nan when not counted)."""
        if self.tri_tests is None or not len(self.tri_tests):
            return float("nan")
        return float(self.tri_tests.mean())


@dataclass(frozen=True, eq=False)
class Hits:
    """The result of :meth:`Accelerator.intersect`, the same type for every accelerator.

    Attributes
    ----------
    t : (n,) float64
        Distance to the nearest hit, inf for a miss.
    face : (n,) int64
        Index into ``mesh.surface_faces`` of the hit triangle, -1 for a miss.
    cost : (n,) int32 or None
        Traversal steps per ray: tets visited by the walk, nodes visited by a tree; None when
        the backend does not report them.
    counters : TraversalCounters
    """

    t: np.ndarray
    face: np.ndarray
    cost: np.ndarray | None
    counters: TraversalCounters

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class CameraRays:
    """A frame's camera rays as the render driver hands them to an accelerator.

    Attributes
    ----------
    camera : Camera
    eye : (3,) float64
    directions : (n, 3) float64
        Unit directions in tile order (``order[k]`` is the row-major pixel of ray k).
    order : (n,) int64
    covered : (n,) uint8 or None
        The coverage cull's mask in the same order: 0 for a ray no constrained triangle can be
        hit by (a miss, not traced); None when nothing is culled.
    active_tiles : (nt,) uint8 or None
        Per prefix tile (``render.tiles.PREFIX_TILE`` pixels), 1 when it holds a covered ray.
    eye_tet : int
        The mesh tet holding the eye.
    eye_clear : bool
        The eye lies inside ``eye_tet`` clear of its faces by far more than any rounding.
    """

    camera: object
    eye: np.ndarray
    directions: np.ndarray
    order: np.ndarray
    covered: np.ndarray | None
    active_tiles: np.ndarray | None
    eye_tet: int
    eye_clear: bool


@dataclass(eq=False)
class SurfaceHits:
    """Hits of a frame's rays as the driver shades them (:meth:`Accelerator.trace_camera`).

    Every hit point is ``sum_k bary[i, k] * points[vid[i, k]]``, a point of the hit triangle.

    Attributes
    ----------
    t, face : (n,) float64, int64
    cost : (n,) int32 or None
    bary : (n, 3) float64
    vid : (n, 3) int64
        Rows of ``points``; read for hits only.
    points : (m, 3) float64
    counters : TraversalCounters
    extra : dict
        What the accelerator keeps for its own shadow rays (the walk: the tets the rays ended
        in and their entry faces).
    """

    t: np.ndarray
    face: np.ndarray
    cost: np.ndarray | None
    bary: np.ndarray
    vid: np.ndarray
    points: np.ndarray
    counters: TraversalCounters
    extra: dict = field(default_factory=dict)


def merge_counters(*cs: TraversalCounters) -> TraversalCounters:
    """The sums of several queries' counters (the first one's precision)."""
    if not cs:
        return TraversalCounters()
    return TraversalCounters(
        rays=sum(c.rays for c in cs), lost=sum(c.lost for c in cs),
        step_cap_hits=sum(c.step_cap_hits for c in cs), retried=sum(c.retried for c in cs),
        start_searches=sum(c.start_searches for c in cs), culled=sum(c.culled for c in cs),
        origin_on_surface=sum(c.origin_on_surface for c in cs),
        steps=-1 if any(c.steps < 0 for c in cs) else sum(c.steps for c in cs),
        precision_used=cs[0].precision_used, precision_reason=cs[0].precision_reason,
        seconds=sum(c.seconds for c in cs))


class Accelerator(abc.ABC):
    """Base class of the ray tracers over a TetMesh's constrained triangles.

    Subclasses implement :meth:`update`, :meth:`intersect` and :meth:`bounds`; :meth:`occluded`,
    :meth:`trace_camera` and :meth:`trace_shadows` have generic versions here.

    Attributes
    ----------
    name : str
        Short name used in reports ("tets", "kd-tree", "embree", ...).
    mesh : TetMesh
        The frame the accelerator currently answers for.
    timings : dict
        ``update``: seconds of the last :meth:`update` (or of the build); subclasses add their
        own entries.
    """

    name = "accelerator"

    def __init__(self, mesh):
        self.mesh = mesh
        self.timings = {"update": 0.0}

    # ------------------------------------------------------------------ the interface
    @abc.abstractmethod
    def update(self, mesh) -> None:
        """Answer for ``mesh`` (a new frame of the same topology) from now on."""

    @abc.abstractmethod
    def intersect(self, origins, directions, t_max=None) -> Hits:
        """Nearest hit of each ray.

        Parameters
        ----------
        origins : (n, 3) float64, or (3,) / (1, 3) shared by every ray
        directions : (n, 3) float64
            Unit vectors.
        t_max : float or (n,) float64, optional
            Hits need ``0 < t < t_max`` (default unbounded).

        Returns
        -------
        Hits
        """

    @abc.abstractmethod
    def bounds(self) -> np.ndarray:
        """(2, 3) float64: min and max corner of what this accelerator answers for."""

    def occluded(self, origins, directions, t_max) -> np.ndarray:
        """Whether each ray hits anything with ``0 < t < t_max`` (decided in the accelerator's
        own arithmetic: Embree's float32 query counts a hit within its rounding of ``t_max``).

        Returns
        -------
        (n,) bool
        """
        return self.intersect(origins, directions, t_max).face >= 0

    # ------------------------------------------------------------------ render driver hooks
    def coverage_precision(self) -> str:
        """The arithmetic whose rounding the camera coverage cull's margin must exceed for this
        frame: "float64" unless the accelerator decides hits in coarser arithmetic that must
        not be culled (the float32 walk).  A float64 margin also serves float32 backends whose
        hits are checked in float64 (Embree): a ray it culls misses every triangle in exact
        arithmetic."""
        return "float64"

    def trace_camera(self, rays: CameraRays) -> SurfaceHits:
        """The nearest hits of a frame's camera rays (those ``rays.covered`` keeps).

        The generic version traces the covered rays with :meth:`intersect` from the eye and
        puts the hit points in barycentric form on their triangles.
        """
        n = len(rays.directions)
        sel = (np.arange(n) if rays.covered is None
               else np.flatnonzero(rays.covered))
        t = np.full(n, np.inf)
        face = np.full(n, -1, np.int64)
        cost = None
        counters = TraversalCounters(rays=0)
        if len(sel):
            d = rays.directions if rays.covered is None else rays.directions[sel]
            h = self.intersect(rays.eye, d, None)
            t[sel] = h.t
            face[sel] = h.face
            if h.cost is not None:
                cost = np.zeros(n, np.int32)
                cost[sel] = h.cost
            counters = h.counters
        elif self._reports_cost():
            cost = np.zeros(n, np.int32)
        return self._surface_hits(t, face, cost, rays.eye, rays.directions, counters)

    def trace_shadows(self, hits: SurfaceHits, idx, normals, light):
        """Whether the light is visible from the hit points ``idx`` (rows of ``hits``).

        The generic version starts each shadow ray at the hit point offset along the facing
        normal by ``SHADOW_OFFSET_REL_DIAG`` of the domain diagonal (ray/triangle tests need
        the offset to leave the surface) and asks :meth:`occluded` up to the light.  The offset
        is the classic method's own error: an occluder closer to the hit point than the offset
        (inside a sharp concave crease) is missed, which the walk, starting on the hit face,
        does not miss.

        Parameters
        ----------
        hits : SurfaceHits
        idx : (k,) int64
        normals : (n, 3) float64
            Unit normals facing the camera rays.
        light : (3,) float64
            The point light's position.

        Returns
        -------
        visible : (k,) bool
        counters : TraversalCounters
        """
        k = len(idx)
        lo, hi = self.mesh.bounds
        eps = SHADOW_OFFSET_REL_DIAG * float(np.linalg.norm(hi - lo))
        so = np.empty((k, 3))
        sd = np.empty((k, 3))
        dist = np.empty(k)
        _hp.offset_shadow_rays(np.ascontiguousarray(idx, np.int64), hits.bary, hits.vid,
                               hits.points, normals, np.asarray(light, np.float64), eps, so, sd,
                               dist)
        t0 = time.perf_counter()
        occ = self.occluded(so, sd, dist)
        return ~occ, TraversalCounters(rays=k, seconds=time.perf_counter() - t0)

    # ------------------------------------------------------------------ helpers
    def _reports_cost(self) -> bool:
        """Whether :meth:`intersect` reports per-ray cost (subclasses say)."""
        return False

    def _surface_hits(self, t, face, cost, origins, directions, counters) -> SurfaceHits:
        """SurfaceHits of ``intersect`` results: hit points ``o + t d`` put in barycentric
        form on the mesh's hit triangles."""
        n = len(t)
        bary = np.empty((n, 3))
        vid = np.empty((n, 3), np.int64)
        pts = np.ascontiguousarray(self.mesh.points, np.float64)
        o = np.ascontiguousarray(np.asarray(origins, np.float64).reshape(-1, 3))
        _hp.hit_barycentrics(pts, np.ascontiguousarray(self.mesh.surface_faces, np.int64),
                             np.ascontiguousarray(face, np.int64), o,
                             np.ascontiguousarray(directions, np.float64),
                             np.ascontiguousarray(t, np.float64), bary, vid)
        return SurfaceHits(t=t, face=face, cost=cost, bary=bary, vid=vid, points=pts,
                           counters=counters)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.mesh!r})"

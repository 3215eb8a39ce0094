"""Ray tracing by walking the tets of a constrained tetrahedralization: the method.

A ray starts in the tet that contains its origin and steps to the neighbour across its exit face
until it leaves through a constrained face (a hit) or through the domain boundary (a miss).  The
exit face is decided from exact, consistently oriented edge signs (see ``docs/walk.md`` and
``_kernels/walk_signs.py``), so no ray is lost between tets, none loops and none steps back.

Public
------
TetWalk(mesh)                           the walk behind the accelerator interface
intersect(mesh, origins, directions)    (t, face, steps) for arbitrary rays, plus counters
locate(mesh, points)                    tet containing each point (``locate.py``)
check_float32(mesh)                     whether the float32 walk may trace this frame
WalkOptions                             the switches measurements and tests turn off
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numba
import numpy as np

from ..exact.predicates import orient_tets
from ._kernels import hitpoints as _hp
from ._kernels import locate as _kl
from ._kernels import packets as _pk
from ._kernels import walk as _kw
from ._kernels.walk_signs import ST_CAP, ST_LOST, ST_MISS
from .base import Accelerator, CameraRays, Hits, SurfaceHits, TraversalCounters
from .culls import (NO_KDOP, NO_MASKS, check_precision, default_masks, kdop_bounds,
                    tile_prefixes)
from .locate import as_points, locate, origin_tets
from .tiles import PREFIX_TILE, prefix_tile_of_ray, tile_corners
from .walkframe import (F32_MAX_ROUNDING_REL, Float32Check, WalkFrame, check_fallback,
                        check_float32)

__all__ = ["TetWalk", "WalkOptions", "TraceResult", "intersect", "locate", "check_float32",
           "Float32Check", "F32_MAX_ROUNDING_REL", "DEFAULT_STEP_CAP", "Culls", "trace_rays"]

#: Guard against cycles (only a tet inverted by rounding could create one).  A ray through a
#: mesh of m well-shaped tets visits on the order of m**(1/3) of them.
DEFAULT_STEP_CAP = 100_000
#: float64 rays sharing one origin are traced with the points translated to it (one subtraction
#: less per projected vertex, the same numbers) when there are at least 1/8 as many rays as
#: points; below that the translation costs more than it saves (``bench/bench_walk.py``,
#: ``docs/perf-log.md``).  Not in float32, whose hit distances subtract the float64 origin from
#: the float32 vertex.
EYE_FRAME_RAYS_PER_POINT = 8
#: Rays per trace from which the packet walk (``_kernels/packets.py``) is taken, and its least
#: rays per parallel task: a task's last rays walk with idle lanes beside them, so a few rays
#: gain nothing (the crossover measured with ``bench/bench_walk.py``, ``docs/perf-log.md``).
PACKET_MIN_RAYS = 256
PACKET_MIN_CHUNK = 256
#: Shadow-ray origins of the walk are moved inside the hit triangle so that no barycentric
#: coordinate is below this (a relative quantity of the triangle, not a distance): the origin
#: then projects strictly inside the hit face for every light direction but grazing ones.
SHADOW_BARY_MIN = 1e-7

_RAY_KEYS = ("t", "face", "steps", "status", "tet", "lface", "bary", "vid")
_NO_COVERAGE = np.empty(0, np.uint8)
_NO_PREFIX = (np.empty((0, 3), np.int64), np.zeros(3, np.int64), np.empty(0, np.int64))
AUTO = "auto"
OFF = "off"


@dataclass(frozen=True)
class WalkOptions:
    """Switches of the walk that exist for measurements and tests; the defaults are what a user
    wants, and no switch changes a result (images, depths, faces), only the work.

    Attributes
    ----------
    coverage : bool
        The render driver's camera coverage cull (applies to every accelerator a render uses).
    tile_prefix : bool
        Camera rays of each 8 x 8 pixel tile walk their certified common first tets once per tile
        (float64 only).
    kdop : bool
        Rays whose half-line misses the k-DOP of the constrained faces are misses without a
        walk (``culled``).
    early_exit : bool
        A walk beyond a plane of that k-DOP, moving away, ends as a miss; False also turns
        ``kdop`` off and walks every ray to its end (the seed paper's count of tets per ray).
    fallback : {True, False, "rays"}
        float32: trace the frame in float64 when :func:`check_float32` fails, and trace rays
        that end lost or at the step cap again in float64 (True); "rays" only retries rays;
        False gives the raw float32 walk.
    packets : bool
        Traces of at least ``PACKET_MIN_RAYS`` rays take the packet walk (bit for bit the
        scalar walk's results).
    """

    coverage: bool = True
    tile_prefix: bool = True
    kdop: bool = True
    early_exit: bool = True
    fallback: bool | str = True
    packets: bool = True

    def __post_init__(self):
        object.__setattr__(self, "fallback", check_fallback(self.fallback))
        for name in ("coverage", "tile_prefix", "kdop", "early_exit", "packets"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"WalkOptions.{name} must be True or False, got "
                                 f"{getattr(self, name)!r}")


DEFAULT_OPTIONS = WalkOptions()


@dataclass(frozen=True, eq=False)
class Culls:
    """How one trace culls: the early-exit masks and the k-DOP (each AUTO, OFF or given), the
    tile prefixes and the camera coverage mask (or None)."""

    masks: object = AUTO
    kdop: object = AUTO
    prefix: tuple | None = None
    coverage: np.ndarray | None = None

    @classmethod
    def of(cls, options: WalkOptions) -> "Culls":
        """The culls a trace asks for with these switches."""
        if not options.early_exit:
            return cls(masks=OFF, kdop=OFF)
        return cls(kdop=AUTO if options.kdop else OFF)

    def resolve(self, frame: WalkFrame, origins, n_rays):
        """(masks, kdop) arrays for a trace of n_rays rays from origins (empty: none)."""
        masks, kdop = self.masks, self.kdop
        if isinstance(masks, str) and masks == OFF:
            kd = NO_KDOP
        elif isinstance(kdop, str):
            kd = (kdop_bounds(frame.layout, frame.pts, frame.precision, origins) if kdop == AUTO
                  else NO_KDOP)
        else:
            kd = kdop
        if isinstance(masks, str):
            ms = (default_masks(frame.layout, frame.pts, n_rays, kd, origins) if masks == AUTO
                  else NO_MASKS)
        else:
            ms = masks
        return ms, kd

    def for_retry(self) -> "Culls":
        """The culls of the float64 retry of failed float32 rays: the same switches, computed
        again (no prefixes, no coverage)."""
        masks_off = isinstance(self.masks, str) and self.masks == OFF
        kdop_off = masks_off or (isinstance(self.kdop, str) and self.kdop == OFF)
        return Culls(masks=OFF if masks_off else AUTO, kdop=OFF if kdop_off else AUTO)


# ----------------------------------------------------------------------------- the trace
class TraceResult(tuple):
    """``(t, face, steps)`` of :func:`intersect`, with the failure counters as attributes.

    Unpacks as a 3-tuple: ``t, face, steps = intersect(...)``.

    Attributes
    ----------
    t : (n,) float64
        Distance to the hit, inf for a miss.
    face : (n,) int64
        Index into ``mesh.surface_faces``, -1 for a miss.
    steps : (n,) int32
        Tets visited by each ray (all attempts of a retried ray).
    lost : int
        Rays for which no start tet pierced by the ray was found (reported as misses), after
        the float64 retry.
    step_cap_hits : int
        Rays stopped by the step cap (reported as misses), after the float64 retry.
    start_searches : int
        Rays whose origin lies on the boundary of its located tet, so that a neighbourhood
        search picked the start tet (not a failure; a diagnostic).
    seconds : float
        Wall time of the trace kernel (all attempts).
    status : (n,) int8
        Final kernel status per ray (``_kernels.walk_signs.ST_*``).
    retried : int
        float32 rays that ended lost or at the step cap and were traced again in float64 from
        their start (0 for float64, or without the fallback).
    precision_used : str
        ``"float64"`` when float32 was asked for but the frame failed :func:`check_float32`
        (then every ray was traced in float64), else the precision asked for.
    precision_reason : str
        Why the frame was traced in float64 ('' otherwise).
    origin_on_surface : int
        Rays whose origin lies exactly on the first surface triangle they reached (a hit at
        t = 0); hits need t > 0, so they were continued past it.
    culled : int
        Rays whose half-line misses the k-DOP bound of the constrained faces: misses decided
        before any walk (0 tets visited).
    """

    def __new__(cls, t, face, steps, *, lost=0, step_cap_hits=0, start_searches=0, seconds=0.0,
                status=None, retried=0, precision_used="float64", precision_reason="",
                origin_on_surface=0, culled=0):
        self = super().__new__(cls, (t, face, steps))
        self.lost = int(lost)
        self.step_cap_hits = int(step_cap_hits)
        self.start_searches = int(start_searches)
        self.seconds = float(seconds)
        self.status = status
        self.retried = int(retried)
        self.precision_used = str(precision_used)
        self.precision_reason = str(precision_reason)
        self.origin_on_surface = int(origin_on_surface)
        self.culled = int(culled)
        return self

    t = property(lambda self: self[0])
    face = property(lambda self: self[1])
    steps = property(lambda self: self[2])

    def counters(self) -> TraversalCounters:
        """The counters in the accelerator interface's type."""
        return TraversalCounters(
            rays=len(self.t), lost=self.lost, step_cap_hits=self.step_cap_hits,
            retried=self.retried, start_searches=self.start_searches, culled=self.culled,
            origin_on_surface=self.origin_on_surface, precision_used=self.precision_used,
            precision_reason=self.precision_reason, seconds=self.seconds)


def _check_dirs(d: np.ndarray) -> None:
    nrm = np.linalg.norm(d, axis=1)
    bad = np.abs(nrm - 1.0) > 1e-6
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"directions must be unit vectors; direction {i} has length {nrm[i]:.6g} "
            "(normalize them: d / np.linalg.norm(d, axis=1, keepdims=True))"
        )


def _take(origins, idx):
    """origins[idx] as a contiguous array; origins may be one (1, 3) row shared by all rays."""
    if len(origins) == 1:
        return np.ascontiguousarray(np.broadcast_to(origins, (len(idx), 3)))
    return np.ascontiguousarray(origins[idx])


def _t_max_array(t_max, n):
    if t_max is None:
        return np.full(n, np.inf)
    tm = np.broadcast_to(np.asarray(t_max, dtype=np.float64), (n,))
    if np.isnan(tm).any():
        raise ValueError("t_max contains NaN; use inf for 'no limit'")
    return np.ascontiguousarray(tm)


def _constant_rays(frame: WalkFrame, n, value, dtype):
    """(n,) array of ``value`` (value "iota": 0, 1, ..., n - 1), a view of a buffer kept with
    the mesh's layout (so a frame does not fill new constant arrays for every trace).  Never
    written: only the kernels read it (they take writable arrays)."""
    cache = frame.layout.scratch
    key = (value, np.dtype(dtype).str)
    buf = cache.get(key)
    if buf is None or len(buf) < n:
        m = max(n, 2 * (0 if buf is None else len(buf)))
        buf = (np.arange(m, dtype=dtype) if value == "iota" else np.full(m, value, dtype=dtype))
        cache[key] = buf
    return buf[:n]


def _trace_prepared(frame: WalkFrame, origins, dirs, start, t_max, step_cap, culls: Culls,
                    start_face=None, ignore_tri=None, seq=None, packets=True):
    """Run the walk kernel once.  origins (n, 3) or (1, 3) (shared; float64 rays with one
    origin are traced in its frame, ``EYE_FRAME_RAYS_PER_POINT``); start (n,) or (1,) (one start
    tet for every ray); seq: the tracing order, None for 0..n-1; culls: see :class:`Culls` (the
    prefixes need the rays to be the pixels they were computed for: in pixel order, or given
    their tiles; a ray the coverage mask drops leaves its "tet", "lface", "bary" and "vid"
    entries unwritten, as they are read for hits only); packets: take the packet walk for a
    trace of at least ``PACKET_MIN_RAYS`` rays (its outputs are the scalar walk's, bit for
    bit)."""
    n = len(dirs)
    if len(start) not in (1, n):  # the kernel reads start[0] or start[i] unchecked
        raise ValueError(f"start must hold one tet or one per ray ({n}), got {len(start)}")
    if seq is None:
        seq = _constant_rays(frame, n, "iota", np.int64)
    elif len(seq) != n:  # the kernel reads seq[0:n] unchecked
        raise ValueError(f"seq must be a permutation of the {n} rays, got {len(seq)} entries")
    masks, kdop = culls.resolve(frame, origins, n)
    if start_face is None:
        start_face = _constant_rays(frame, n, -1, np.int8)
    if ignore_tri is None:
        ignore_tri = _constant_rays(frame, n, -1, np.int64)
    out_t = np.empty(n, np.float64)
    out_face = np.empty(n, np.int64)
    out_steps = np.empty(n, np.int32)
    out_status = np.empty(n, np.int8)
    out_tet = np.empty(n, np.int64)
    out_lface = np.empty(n, np.int64)
    out_bary = np.empty((n, 3), np.float64)
    out_vid = np.empty((n, 3), np.int64)
    t0 = time.perf_counter()
    pt, pg, px = _NO_PREFIX if culls.prefix is None else culls.prefix
    pts = frame.pts
    if (frame.precision == "float64" and origins.shape[0] == 1
            and n * EYE_FRAME_RAYS_PER_POINT >= len(pts)):
        # one origin: trace in its frame (the same numbers, one subtraction less per vertex)
        origins = np.ascontiguousarray(origins[0], dtype=np.float64)
        pts = _kl._translated(pts, origins)
    use_packets = packets and n >= PACKET_MIN_RAYS
    ch = _kw._chunk_size(n, numba.get_num_threads())
    lay = frame.layout
    args = (lay.rec, lay.nbr, pts, frame.precision == "float32", origins, dirs, start,
            start_face, ignore_tri, t_max, int(step_cap), seq, masks, kdop, pt, pg, px,
            _NO_COVERAGE if culls.coverage is None else culls.coverage,
            max(ch, PACKET_MIN_CHUNK) if use_packets else ch, out_t, out_face, out_steps,
            out_status, out_tet, out_lface, out_bary, out_vid)
    tied = -1  # packet steps redone by the scalar step for a tie; -1: the scalar walk traced
    if use_packets:
        searched, culled, tied = _pk._trace_packets(*args)
    else:
        searched, culled = _kw._trace_rays(*args)
    sec = time.perf_counter() - t0
    return dict(t=out_t, face=out_face, steps=out_steps, status=out_status, tet=out_tet,
                lface=out_lface, bary=out_bary, vid=out_vid, searched=int(searched),
                culled=int(culled), packet_ties=int(tied), masks=masks, seconds=sec)


def _put(r, idx, sub):
    """Write the results of a re-trace of rays idx into r (steps accumulate)."""
    for key in _RAY_KEYS:
        if key == "steps":
            r[key][idx] += sub[key]
        else:
            r[key][idx] = sub[key]
    r["searched"] += sub["searched"]
    r["culled"] += sub["culled"]
    r["seconds"] += sub["seconds"]


def _pass_surfaces_at_origin(frame: WalkFrame, r, origins, dirs, t_max, step_cap, masks,
                             packets=True, max_rounds=8):
    """Continue rays whose hit lies exactly at their origin, past that triangle.

    A ray from an origin exactly on a constrained face starts in a tet on either side of it
    (whichever the location walk returned); from the far side it leaves through that face at
    t = 0.  Hits need t > 0 (as for every ray/triangle oracle), so such a ray is restarted in the
    tet across the face, entering it through the face.  "Exactly" is decided by the exact
    orientation of the origin and the hit triangle (in the walk's coordinates); rays lying in the
    triangle's plane are left alone (their hit, if any, is at t > 0).  Returns the number of
    continuations.
    """
    pts = frame.pts
    nbr = frame.layout.nbr
    n_passed = 0
    lo, hi, _ = _kl._bounds_absmax(pts)
    diag = float(np.linalg.norm(hi - lo))
    for _ in range(max_rounds):
        cand = np.flatnonzero((r["face"] >= 0) & (r["t"] <= 1e-3 * diag))
        if len(cand) == 0:
            break
        tri = pts[r["vid"][cand]].astype(np.float64)  # (k, 3, 3)
        k = len(cand)
        p = np.concatenate([tri.reshape(-1, 3), _take(origins, cand)])
        tets = np.column_stack([3 * np.arange(k), 3 * np.arange(k) + 1, 3 * np.arange(k) + 2,
                                3 * k + np.arange(k)])
        signs, _, _ = orient_tets(p, tets)
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        along = np.abs(np.einsum("ij,ij->i", nrm, dirs[cand])) <= 1e-12 * np.linalg.norm(nrm,
                                                                                      axis=1)
        sel = cand[(signs == 0) & ~along]
        if len(sel) == 0:
            break
        n_passed += len(sel)
        tet = r["tet"][sel]
        nxt = nbr[tet, r["lface"][sel]].astype(np.int64)
        # a constrained face on the domain boundary: the ray leaves the domain at its origin
        gone = sel[nxt < 0]
        r["t"][gone] = np.inf
        r["face"][gone] = -1
        r["status"][gone] = ST_MISS
        go = nxt >= 0
        sel, tet, nxt = sel[go], tet[go], nxt[go]
        if len(sel) == 0:
            break
        back = np.argmax(nbr[nxt] == tet[:, None], axis=1).astype(np.int8)
        sub = _trace_prepared(frame, _take(origins, sel), np.ascontiguousarray(dirs[sel]), nxt,
                              t_max[sel], step_cap, Culls(masks=masks, kdop=OFF),
                              start_face=back, packets=packets)
        _put(r, sel, sub)
    return n_passed


def trace_rays(frame: WalkFrame, origins, dirs, start, t_max, step_cap, culls: Culls, *,
               fallback=True, start_face=None, ignore_tri=None, pass_origin=True, seq=None,
               packets=True):
    """Trace, continue past surfaces at the origin, retry float32 failures in float64.

    origins (n, 3) or (1, 3) (one origin shared by all rays); seq: the tracing order (see
    ``_kernels.walk._trace_rays``), None for 0..n-1; culls: :class:`Culls` (prefixes in float64
    only); fallback: retry the float32 rays that end lost or at the step cap in float64.
    Returns (result dict, rays retried in float64, continuations past a surface at the origin).
    """
    if culls.prefix is not None and frame.precision != "float64":
        raise ValueError("tile-prefix starts are certified for the float64 walk only")
    r = _trace_prepared(frame, origins, dirs, start, t_max, step_cap, culls,
                        start_face=start_face, ignore_tri=ignore_tri, seq=seq, packets=packets)
    passed = 0
    if pass_origin:
        passed = _pass_surfaces_at_origin(frame, r, origins, dirs, t_max, step_cap, r["masks"],
                                          packets=packets)
    retried = 0
    if frame.precision == "float32" and fallback:
        idx = np.flatnonzero((r["status"] == ST_LOST) | (r["status"] == ST_CAP))
        if len(idx):
            sub, _, p2 = trace_rays(
                frame.in_float64(), _take(origins, idx), np.ascontiguousarray(dirs[idx]),
                start if len(start) == 1 else start[idx], t_max[idx], step_cap,
                culls.for_retry(), fallback=False,
                start_face=None if start_face is None else start_face[idx],
                ignore_tri=None if ignore_tri is None else ignore_tri[idx],
                pass_origin=pass_origin, packets=packets)
            _put(r, idx, sub)  # steps: the float32 attempt's are kept in the count
            retried = len(idx)
            passed += p2
    return r, retried, passed


def _broadcast_rays(origins, directions):
    o = as_points(origins, "origins")
    d = as_points(directions, "directions")
    if len(o) == 1 and len(d) > 1:
        o = np.broadcast_to(o, d.shape)
    if o.shape != d.shape:
        raise ValueError(f"origins {o.shape} and directions {d.shape} must have the same shape")
    _check_dirs(d)
    return np.ascontiguousarray(o), d


def intersect(mesh, origins, directions, *, precision="float64", t_max=None, step_cap=None,
              start_tet=None, options: WalkOptions | None = None) -> TraceResult:
    """Trace rays through the tet mesh to the first constrained face.

    Each distinct origin is located once (visibility walk); every ray then walks from its
    origin's tet.  Hits need t > 0: a ray whose origin lies exactly on a surface triangle is
    continued past it (``origin_on_surface``).

    Parameters
    ----------
    mesh : TetMesh
    origins : (n, 3) float64 or (3,) float64
        Inside the domain.
    directions : (n, 3) float64
        Unit vectors.
    precision : {"float64", "float32"}
        float32 walks float32 vertex positions (exact signs for the float32 projection).
    t_max : float or (n,) float64, optional
        Hits farther than this are reported as misses.
    step_cap : int, optional
        Maximum tets per ray (default ``DEFAULT_STEP_CAP``); hits of the cap are counted.  A
        miss walks on to the domain boundary where the k-DOP cull replaces the early exit (rays
        sharing one origin outside the k-DOP): with a small cap it may count as a cap hit (and
        in float32 be traced again in float64, ``retried``).
    start_tet : int, optional
        Where the location walk starts (e.g. the previous frame's origin tet).
    options : WalkOptions, optional
        Measurement switches (``kdop``, ``early_exit``, ``fallback``, ``packets``); the
        results are the same with any of them.

    Returns
    -------
    TraceResult
        ``(t (n,) float64 inf = miss, face (n,) int64 -1 = miss, steps (n,) int32)`` with
        ``lost``, ``step_cap_hits``, ``start_searches``, ``retried``, ``precision_used``,
        ``origin_on_surface``, ``culled`` and ``seconds`` attributes.
    """
    opts = DEFAULT_OPTIONS if options is None else options
    precision = check_precision(precision)
    o, d = _broadcast_rays(origins, directions)
    if len(as_points(origins, "origins")) == 1:
        o = o[:1]  # one origin, shared by every ray (as render() passes a camera's)
    frame = WalkFrame.of(mesh, precision, opts.fallback)
    start, _ = origin_tets(frame.layout, frame.pts64, o, start_tet)
    tm = _t_max_array(t_max, len(d))
    cap = DEFAULT_STEP_CAP if step_cap is None else int(step_cap)
    r, retried, passed = trace_rays(frame, o, d, start, tm, cap, Culls.of(opts),
                                    fallback=bool(opts.fallback), packets=opts.packets)
    st = r["status"]
    return TraceResult(r["t"], r["face"], r["steps"], lost=int((st == ST_LOST).sum()),
                       step_cap_hits=int((st == ST_CAP).sum()), start_searches=r["searched"],
                       seconds=r["seconds"], status=st, retried=retried,
                       precision_used=frame.precision, precision_reason=frame.reason,
                       origin_on_surface=passed, culled=r["culled"])


# ----------------------------------------------------------------------------- the accelerator
class TetWalk(Accelerator):
    """The tet walk behind the accelerator interface (the method of Lagae and Dutre 2008).

    ``update`` is a no-op but for taking the new frame's points: the topology never changes.

    Parameters
    ----------
    mesh : TetMesh
    precision : {"float64", "float32"}
    step_cap : int, optional
        Tets per ray before a ray is stopped and counted (default ``DEFAULT_STEP_CAP``).
    options : WalkOptions, optional

    Attributes
    ----------
    last : TraceResult or None
        The walk's own result of the last :meth:`intersect` (statuses, retries).
    """

    name = "tets"

    def __init__(self, mesh, *, precision="float64", step_cap=None,
                 options: WalkOptions | None = None):
        super().__init__(mesh)
        self.precision = check_precision(precision)
        self.step_cap = DEFAULT_STEP_CAP if step_cap is None else int(step_cap)
        if self.step_cap < 1:
            raise ValueError(f"step_cap must be >= 1, got {step_cap!r}")
        self.options = DEFAULT_OPTIONS if options is None else options
        if not isinstance(self.options, WalkOptions):
            raise ValueError(f"options must be a WalkOptions, got {type(options).__name__}")
        self.last = None
        self._frame = None
        self.timings.update(float32_check=0.0)

    def update(self, mesh) -> None:
        """Take ``mesh``'s points (a new frame of the same or another tetrahedralization: the
        layout is cached on each topology)."""
        t0 = time.perf_counter()
        self.mesh = mesh
        self._frame = None
        self.timings["update"] = time.perf_counter() - t0

    def frame(self) -> WalkFrame:
        """The current frame's points as the kernels read them (built once per frame; with
        float32, checked by :func:`check_float32`)."""
        if self._frame is None:
            self._frame = WalkFrame.of(self.mesh, self.precision, self.options.fallback)
            self.timings["float32_check"] = self._frame.check_seconds
        return self._frame

    def bounds(self) -> np.ndarray:
        """(2, 3) float64 bounds of the domain (the walk answers for every point inside it)."""
        return self.mesh.bounds

    def coverage_precision(self) -> str:
        """The precision this frame is walked in (the coverage cull's margin follows it)."""
        return self.frame().precision

    def _reports_cost(self) -> bool:
        return True

    def intersect(self, origins, directions, t_max=None) -> Hits:
        """Nearest hit of each ray (see :func:`intersect`).

        Returns
        -------
        Hits
            ``cost``: tets visited per ray.
        """
        r = intersect(self.mesh, origins, directions, precision=self.precision, t_max=t_max,
                      step_cap=self.step_cap, options=self.options)
        self.last = r
        return Hits(t=r.t, face=r.face, cost=r.steps, counters=r.counters())

    # ------------------------------------------------------------------ render driver hooks
    def trace_camera(self, rays: CameraRays) -> SurfaceHits:
        """The camera rays of a frame, walked from the eye's tet in tile order; the tets every
        ray of a prefix tile walks in common are walked once per tile (float64)."""
        frame = self.frame()
        lay = frame.layout
        cam = rays.camera
        h, w = cam.shape
        n = h * w
        eye = np.ascontiguousarray(rays.eye[None, :], dtype=np.float64)
        eye_l = int(lay.tet_old2new[rays.eye_tet])
        start = np.full(1, eye_l, dtype=np.int64)  # every camera ray starts in the eye's tet
        opts = self.options
        timings = {"tile_prefix": 0.0, "float32_check": self.timings["float32_check"]}
        shadow_masks = AUTO  # what the shadow rays will use
        if rays.covered is None:
            # no coverage cull: the k-DOP ray cull, and the early-exit masks unless the k-DOP
            # replaces them (an eye outside it); the shadow rays reuse masks once made
            culls = Culls.of(opts)
            masks, kdop = culls.resolve(frame, eye, n)
            culls = Culls(masks=masks, kdop=kdop)
            if len(masks):
                shadow_masks = masks
        else:
            # the rays the coverage cull keeps almost all hit: the early exit would only cost
            # them its test, and the coverage cull subsumes the k-DOP's
            culls = Culls(masks=NO_MASKS, kdop=OFF, coverage=rays.covered)
        if not opts.early_exit:
            shadow_masks = OFF
        prefix = None
        if frame.precision == "float64" and opts.tile_prefix:
            t0 = time.perf_counter()
            corners = tile_corners(h, w, PREFIX_TILE)
            prefix = tile_prefixes(lay, frame.pts, rays.eye, eye_l,
                                   cam.directions(corners.reshape(-1)), w, PREFIX_TILE,
                                   culls.resolve(frame, eye, n)[0],
                                   tiles=prefix_tile_of_ray(h, w), active=rays.active_tiles)
            timings["tile_prefix"] = time.perf_counter() - t0
            culls = Culls(masks=culls.masks, kdop=culls.kdop, prefix=prefix,
                          coverage=culls.coverage)
        # an eye clear of its tet lies on no constrained face: no float64 camera ray hits a
        # surface at its origin (the float32 walk's rounded eye may lie in a triangle's plane)
        pass_origin = not (rays.eye_clear and frame.precision == "float64")
        r, retried, passed = trace_rays(
            frame, eye, rays.directions, start, _constant_rays(frame, n, np.inf, np.float64),
            self.step_cap, culls, fallback=bool(opts.fallback), pass_origin=pass_origin,
            packets=opts.packets)
        st = r["status"]
        prefix_steps = 0
        if prefix is not None:  # the rays the k-DOP culls never take their tile's prefix
            walked = np.bincount(prefix_tile_of_ray(h, w)[r["steps"] > 0],
                                 minlength=len(prefix[0]))
            prefix_steps = int(walked @ prefix[0][:, 2])
        counters = TraversalCounters(
            rays=n if rays.covered is None else int(np.count_nonzero(rays.covered)),
            lost=int((st == ST_LOST).sum()), step_cap_hits=int((st == ST_CAP).sum()),
            retried=retried, start_searches=r["searched"], culled=r["culled"],
            origin_on_surface=passed, precision_used=frame.precision,
            precision_reason=frame.reason, seconds=r["seconds"])
        return SurfaceHits(t=r["t"], face=r["face"], cost=r["steps"], bary=r["bary"],
                           vid=r["vid"], points=frame.pts64, counters=counters,
                           extra={"walk": r, "shadow_masks": shadow_masks,
                                  "tile_prefix_steps": prefix_steps, "timings": timings})

    def trace_shadows(self, hits: SurfaceHits, idx, normals, light):
        """Shadow rays by ray connectivity (Lagae and Dutre 2008, section 5): each starts on its
        hit face, in the tet the primary ray reached the face from, entering that tet through
        the face, so it needs no point location and cannot hit its own face again."""
        frame = self.frame()
        r = hits.extra["walk"]
        k = len(idx)
        so = np.empty((k, 3))
        sd = np.empty((k, 3))
        sdist = np.empty(k)
        _hp.shadow_starts(idx, r["bary"], r["vid"], frame.pts64,
                          np.asarray(light, dtype=np.float64), SHADOW_BARY_MIN, so, sd, sdist)
        face = hits.face
        sr, sretried, _ = trace_rays(
            frame, so, sd, r["tet"][idx], sdist, self.step_cap,
            Culls(masks=hits.extra["shadow_masks"], kdop=OFF),
            fallback=bool(self.options.fallback),
            start_face=r["lface"][idx].astype(np.int8), ignore_tri=face[idx], pass_origin=False,
            packets=self.options.packets)
        st = sr["status"]
        counters = TraversalCounters(
            rays=k, lost=int((st == ST_LOST).sum()), step_cap_hits=int((st == ST_CAP).sum()),
            retried=sretried, start_searches=sr["searched"], culled=sr["culled"],
            steps=int(sr["steps"].sum()), precision_used=frame.precision, seconds=sr["seconds"])
        return sr["face"] < 0, counters

"""Ray tracing by walking the tets of a constrained tetrahedralization.

A ray starts in the tet that contains its origin and steps to the neighbour across its exit face
until it leaves through a constrained face (a hit) or through the domain boundary (a miss).  The
exit face is decided from exact, consistently oriented edge signs (see ``docs/walk.md`` and
``deformtet._walk_kernels``), so no ray is lost between tets, none loops and none steps back.

Public functions
----------------
locate(mesh, points, start=None)        tet containing each point (visibility walk)
intersect(mesh, origins, directions)    (t, face, steps) for arbitrary rays, plus counters
check_float32(mesh)                     whether the float32 walk may trace this frame
TetWalk(mesh)                           the walk behind the accelerator interface
                                        ``intersect(origins, directions, t_max) -> (t, face)``
"""
from __future__ import annotations

import time
import weakref
from dataclasses import dataclass

import numba
import numpy as np

from ._kernels import packets as _pk
from ._kernels import walk as _k

#: Guard against cycles (only a tet inverted by rounding could create one).  A ray through a
#: mesh of m well-shaped tets visits on the order of m**(1/3) of them.
DEFAULT_STEP_CAP = 100_000

PRECISIONS = ("float64", "float32")

#: The float32 walk traces a frame only when rounding the coordinates to float32 moves them by at
#: most this fraction of the domain diagonal: ``2**-24 * max|p| <= F32_MAX_ROUNDING_REL * diag``,
#: i.e. the domain lies within 16 diagonals of the coordinate origin.  Farther out (a unit scene
#: at 1e6, where float32 numbers are 0.06 apart) float32 cannot hold the geometry, and the frame
#: is traced in float64 (see ``docs/walk.md``, "float32 and its fallback").
F32_MAX_ROUNDING_REL = 2.0**-20

#: Widening of the k-DOP ray cull's slabs, relative to the scene's coordinate scale (see
#: ``kdop_bounds``): 2^-30 (about 1e-9) in float64, 2^-16 (about 1.5e-5) in float32, far above
#: the walk's rounding in either precision and far below anything that changes which rays cull.
KDOP_MARGIN = {"float64": 2.0**-30, "float32": 2.0**-16}

#: Longest tile prefix (tets shared by a tile's rays from the eye; see ``tile_prefixes``).
TILE_PREFIX_MAX = 4096

#: float64 rays sharing one origin are traced with the points translated to it (one subtraction
#: less per projected vertex, the same numbers) when there are at least 1/8 as many rays as
#: points: below that the translation costs more than it saves (measured when it was numpy's
#: subtraction; ``_walk_kernels._translated`` is about 1.8x cheaper, so the break-even is lower,
#: not re-measured).  Not in float32, whose hit distances subtract the float64 origin from the
#: float32 vertex.
EYE_FRAME_RAYS_PER_POINT = 8

#: Rays per trace from which ``_trace_prepared`` takes the packet walk
#: (``_packet_kernels._trace_packets``), and its least rays per parallel task: a task's last
#: rays walk with idle lanes beside them, so a few rays gain nothing.  Measured (scratch, the
#: benchmark's hit rays in tile order, one thread, medians of 61, packets / scalar): 64 rays
#: 1.09-1.10x, 256 rays 0.98-1.04x, 512 rays 0.95-1.05x, 2,048 rays 0.76-0.80x; tasks of at
#: least 256 rays gave the lower figures at 256-1,024 rays.
PACKET_MIN_RAYS = 256
PACKET_MIN_CHUNK = 256

# id(mesh.tets) -> (weak reference to that array, _Topology); frames made by mesh.with_points share
# the tets array, so they share the layout
_TOPOLOGY_CACHE: dict = {}


def _check_precision(precision) -> str:
    p = np.dtype(precision).name if not isinstance(precision, str) else precision
    if p not in PRECISIONS:
        raise ValueError(f"precision must be 'float64' or 'float32', got {precision!r}")
    return p


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """Insert two zero bits between the low 21 bits of v (for 3D Morton codes)."""
    v = v.astype(np.uint64) & np.uint64(0x1FFFFF)
    v = (v | v << np.uint64(32)) & np.uint64(0x1F00000000FFFF)
    v = (v | v << np.uint64(16)) & np.uint64(0x1F0000FF0000FF)
    v = (v | v << np.uint64(8)) & np.uint64(0x100F00F00F00F00F)
    v = (v | v << np.uint64(4)) & np.uint64(0x10C30C30C30C30C3)
    v = (v | v << np.uint64(2)) & np.uint64(0x1249249249249249)
    return v


def _morton_order(p: np.ndarray) -> np.ndarray:
    """Permutation sorting points along a Morton (Z-order) curve of their bounding box."""
    lo = p.min(axis=0)
    span = np.maximum(p.max(axis=0) - lo, 1e-300)
    q = np.clip(((p - lo) / span * (2**21 - 1)).astype(np.int64), 0, 2**21 - 1)
    key = _spread_bits(q[:, 0]) | _spread_bits(q[:, 1]) << np.uint64(1) | \
        _spread_bits(q[:, 2]) << np.uint64(2)
    return np.argsort(key, kind="stable")


class _Topology:
    """Flat walk layout of a TetMesh topology (shared by every frame of a deforming mesh).

    Tets and vertices are renumbered along a Morton curve of the positions at layout time, so
    that tets a ray visits one after another tend to share cache lines; the renumbering is
    private (results are mapped back to mesh indices).

    rec : (m, 8) int32
        Per tet: 4 vertex ids, then per local face a code: ``4 * neighbour + face index in the
        neighbour`` (>= 0), -1 on an unconstrained domain-boundary face, ``-2 - tri`` on a
        constrained face (``tri`` indexes ``mesh.surface_faces``).
    nbr : (m, 4) int32
        Plain neighbours (-1 on the boundary), for point location and start searches.
    tet_old2new, tet_new2old, vert_old2new, vert_new2old : int64 permutations
    """

    def __init__(self, mesh, reorder: bool = True):
        tets = np.asarray(mesh.tets, dtype=np.int64)
        nbr = np.asarray(mesh.neighbors, dtype=np.int64)
        m = len(tets)
        n = len(mesh.points)
        if m >= 2**29:
            raise ValueError(f"{m} tets is more than the walk layout holds (2**29); "
                             "split the scene")
        pts = np.asarray(mesh.points, dtype=np.float64)
        if reorder:
            v_n2o = _morton_order(pts)
            t_n2o = _morton_order(pts[tets].mean(axis=1))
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
        sf = np.asarray(mesh.surface_faces, dtype=np.int64).reshape(-1)
        #: layout ids of the constrained faces' vertices (their box bounds every hit)
        self.surf_verts = np.ascontiguousarray(v_o2n[np.unique(sf)], dtype=np.int64)
        self._sides = None  # coverage_modes: (components, side tets, side signs), built lazily
        self._modes = (-1, None)  # (eye component, its modes)

    def coverage_modes(self, mesh, eye_tet: int) -> np.ndarray:
        """(k,) int8 per constrained triangle, for the coverage cull of an eye in layout tet
        eye_tet (``camera_coverage``): 2 when no tet beside it is in the eye's component (tets
        joined across unconstrained faces: a walk from the eye reaches the triangle only from
        that component), +1 / -1 when one side is (the triangle's normal, in
        ``mesh.surface_faces`` order times this sign, points away from that side), 0 when both
        are.  The components and sides are computed once per topology, the modes once per eye
        component."""
        from ._kernels import coverage as _ck

        if self._sides is None:
            comp = np.empty(self.n_tets, np.int64)
            _ck._components(self.rec, comp)
            sf = np.ascontiguousarray(
                self.vert_old2new[np.asarray(mesh.surface_faces, dtype=np.int64)])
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
        """(n, 3) current points in layout order, float64 or float32."""
        dt = np.float32 if precision == "float32" else np.float64
        return np.ascontiguousarray(np.asarray(mesh.points)[self.vert_new2old], dtype=dt)


def _topology(mesh) -> _Topology:
    """The cached layout of mesh's topology (built on first use, shared by with_points frames)."""
    arrays = (mesh.tets, mesh.neighbors, mesh.constrained, mesh.tri_of_face)
    key = id(mesh.tets)
    entry = _TOPOLOGY_CACHE.get(key)
    if entry is not None:
        refs, topo = entry
        if all(r() is a for r, a in zip(refs, arrays)) and topo.n_points == len(mesh.points):
            return topo
    topo = _Topology(mesh)
    drop = lambda _r, k=key: _TOPOLOGY_CACHE.pop(k, None)  # noqa: E731
    _TOPOLOGY_CACHE[key] = (tuple(weakref.ref(a, drop) for a in arrays), topo)
    return topo


def _as_points(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1 and a.shape == (3,):
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3) or (3,), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contain NaN or inf; pass finite coordinates")
    return np.ascontiguousarray(a)


# ----------------------------------------------------------------------------- location
def _locate_layout(topo: _Topology, pts64: np.ndarray, q: np.ndarray, start: int) -> np.ndarray:
    n = len(q)
    out = np.empty(n, dtype=np.int64)
    status = np.empty(n, dtype=np.int64)
    max_steps = max(1000, 4 * topo.n_tets)
    _k._locate_points(topo.rec, topo.nbr, pts64, q, int(start), max_steps, out, status)
    outside = np.flatnonzero(status == 1)
    # a capped walk (possible in a non-Delaunay mesh only in theory): brute force instead
    for i in np.flatnonzero(status == 2):
        inside = np.empty(topo.n_tets, dtype=np.bool_)
        _k._contains_all(topo.rec, pts64, q[i, 0], q[i, 1], q[i, 2], inside)
        hit = np.flatnonzero(inside)
        if len(hit):
            out[i] = hit[0]
        else:
            outside = np.append(outside, i)
    if len(outside):
        i = int(outside[0])
        lo, hi = pts64.min(axis=0), pts64.max(axis=0)
        raise ValueError(
            f"{len(outside)} point(s) lie outside the tetrahedralized domain, e.g. {q[i].tolist()} "
            f"(domain bounds {lo.tolist()} .. {hi.tolist()}); move the camera / ray origins "
            "inside the domain or build the mesh with a larger domain box"
        )
    return out


def locate(mesh, points, start=None):
    """Tet containing each point, by a stochastic visibility walk from ``start``.

    Parameters
    ----------
    mesh : TetMesh
    points : (k, 3) float64 or (3,) float64
    start : int, optional
        Tet to start walking from (e.g. last frame's answer); default the middle tet.

    Returns
    -------
    (k,) int64 tet indices, or an int for a single (3,) point.  A point on a shared face, edge or
    vertex gets one of the tets around it.

    Raises
    ------
    ValueError
        If a point lies outside the domain.
    """
    single = np.asarray(points).shape == (3,)
    q = _as_points(points, "points")
    topo = _topology(mesh)
    if start is None:
        start = topo.n_tets // 2
    if not 0 <= int(start) < topo.n_tets:
        raise ValueError(f"start tet {start} is out of range [0, {topo.n_tets})")
    out = _locate_layout(topo, topo.points(mesh, "float64"), q,
                         int(topo.tet_old2new[int(start)]))
    out = topo.tet_new2old[out]
    return int(out[0]) if single else out


# ----------------------------------------------------------------------------- tracing
class TraceResult(tuple):
    """``(t, face, steps)`` of :func:`intersect`, with the failure counters as attributes.

    Unpacks as a 3-tuple: ``t, face, steps = intersect(...)``.

    Attributes
    ----------
    t : (n,) float64
        Distance to the hit, inf for a miss.
    face : (n,) int64
        Index into ``mesh.surface().faces`` (``mesh.surface_faces``), -1 for a miss.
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
        Final kernel status per ray (``_walk_kernels.ST_*``).
    retried : int
        float32 rays that ended lost or at the step cap and were traced again in float64 from
        their start (0 for float64, or with ``fallback=False``).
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
        before any walk (0 tets visited; see ``kdop_bounds``).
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


_NO_MASKS = np.empty(0, np.uint32)


def _no_cull(topo) -> np.ndarray:
    """No early-exit masks: an empty array (the kernels then compile the test out, see
    ``_walk_kernels._trace_rays``), the same for every topology (topo is not read)."""
    return _NO_MASKS


def _auto_cull(topo, pts, n_rays):
    """The early-exit masks when the rays can repay their cost (a pass over the vertices),
    otherwise none: a handful of rays on a big mesh walks to the end."""
    return cull_masks(topo, pts) if 16 * n_rays >= len(pts) else _no_cull(topo)


def _kdop_replaces_masks(hull, origins) -> bool:
    """Whether a trace with the k-DOP ray cull ``hull`` (``kdop_bounds``; empty: none) from
    origins (m, 3) leaves the early-exit masks out: when every ray shares one origin outside the
    k-DOP.  Such a ray either misses the k-DOP, and the cull decides it without a walk, or
    walks through it; the masks then save only the steps from where it leaves the k-DOP to the
    domain boundary, and the masked step costs more than that: camera rays of the benchmark's
    view and of three animations (eyes outside the k-DOP), one thread, took 5-11 % longer by
    the packet walk with the masks than without them, and 1-3 % longer by the scalar walk,
    with the same results (docs/walk.md, "Ray ends without reference counts, the k-DOP cull
    without the early exit, float32 packets").  An origin
    inside the k-DOP keeps them: the cull then decides nothing, and the masks are the only
    early exit.  (A test on the widened k-DOP in floating point: it only chooses an
    optimisation.)"""
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    if len(hull) != 2 * _k.N_KDOP or len(o) != 1:
        return False
    dots = _k._KDOP_DIRS @ o[0]
    return bool(np.any(dots < hull[:_k.N_KDOP]) or np.any(dots > hull[_k.N_KDOP:]))


def _default_cull(topo, pts, n_rays, hull, origins):
    """The early-exit masks of a trace that asks for the default (cull=None), given its k-DOP
    ``hull`` (``kdop_bounds``, or empty for none) and origins: none when the k-DOP cull
    replaces them (``_kdop_replaces_masks``), else ``_auto_cull``."""
    if _kdop_replaces_masks(hull, origins):
        return _no_cull(topo)
    return _auto_cull(topo, pts, n_rays)


def cull_masks(topo, pts) -> np.ndarray:
    """(n_points,) uint32 early-exit masks per vertex for these points (layout order).

    Bit 2p (2p + 1) of a vertex's entry is set when it lies above (below) the slab p of the
    constrained faces' 26-plane k-DOP (directions ``_walk_kernels._KDOP_DIRS``: p < 3 are the
    bounding box's axes), the slabs widened by ``_walk_kernels.BOX_MARGIN`` of the largest
    coordinate (float32: ``BOX_MARGIN_F32``) so that no rounding can mark a face beyond that
    is not.  A face's bits are the AND of its three vertices': a walk entering a tet through a
    face with bit 2p (2p + 1) while moving away from that plane (or parallel to it) has nothing
    left to hit and ends as a miss.  The walk forms the face's bits from the ids of the face it
    enters through, so the per-frame cost is one pass over the vertices.
    """
    out = np.empty(len(pts), np.uint32)
    _k._vertex_masks(pts, topo.surf_verts, out)
    return out


def kdop_bounds(topo, pts, precision, origins) -> np.ndarray:
    """(26,) float64: the widened 26-plane k-DOP of the constrained faces (layout points pts),
    for the k-DOP ray cull of ``_walk_kernels._trace_rays``; empty when there is no constrained
    face.

    The slabs are widened by ``KDOP_MARGIN[precision]`` times the larger of the largest
    ``|x| + |y| + |z|`` over the constrained vertices and over the ray origins: far above the
    rounding of the walk's projections (2^-53 in float64, 2^-24 in float32, relative), so a
    culled ray passes far from every constrained face.
    """
    if len(topo.surf_verts) == 0:
        return np.empty(0, np.float64)
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    oscale = float(np.abs(o).sum(axis=1).max()) if len(o) else 0.0
    out = np.empty(2 * _k.N_KDOP, np.float64)
    _k._kdop_bounds(pts, topo.surf_verts, KDOP_MARGIN[precision], oscale, out)
    return out


_NO_KDOP = np.empty(0, np.float64)
#: constant per-ray inputs of the kernels, kept across calls (``_constant_rays``)
_CONSTANT_RAYS: dict = {}
_NO_COVERAGE = np.empty(0, np.uint8)
_NO_COVERAGE_MODES = np.empty(0, np.int8)
_NO_FLAGS = np.empty(0, np.uint8)
_NO_PREFIX = (np.empty((0, 3), np.int64), np.zeros(3, np.int64), np.empty(0, np.int64))


def tile_prefixes(topo, pts, eye, eye_tet, dirs, corners, width, tile, cull, tiles=None,
                  active=None):
    """The walk prefixes shared per image tile by rays from one eye (float64 walk only).

    dirs (n, 3): the rays' directions, row-major pixels of an image ``width`` wide; corners
    (nt, 4) int64: the ray indices of each tile's four corner rays (tiles of ``tile`` x ``tile``
    pixels, row by row).  Every ray of a tile walks, from eye_tet (layout index), the tets its
    tile's cone certainly walks (``_walk_kernels._tile_prefixes``), then its own.  tiles (n,)
    int64: when the rays to trace are not in pixel order, the tile of each (dirs stays in pixel
    order).  active (nt,) uint8: 0 for the tiles none of whose rays is walked (the coverage
    cull), which get no prefix; None for every tile.  cull: the early-exit masks the rays
    will be traced with (``cull_masks``), or ``_no_cull(topo)`` for none (a prefix then never
    stops at a face where some ray of its tile would exit early).  Returns the ``prefix``
    argument of ``_trace_prepared``: ((nt, 3) int64 (start tet, entry face, tets before it) per
    tile, (width, tile, tiles per row), tiles or empty).
    """
    out = np.empty((len(corners), 3), np.int64)
    c = np.ascontiguousarray(dirs[corners.reshape(-1)], dtype=np.float64)
    act = _NO_COVERAGE if active is None else np.ascontiguousarray(active, np.uint8)
    _k._tile_prefixes(topo.rec, pts, float(eye[0]), float(eye[1]), float(eye[2]),
                      int(eye_tet), c, cull, act, TILE_PREFIX_MAX, out)
    tl = np.empty(0, np.int64) if tiles is None else np.ascontiguousarray(tiles, np.int64)
    return out, np.array([width, tile, -(-width // tile)], np.int64), tl


#: The camera coverage cull's slack (``camera_coverage``): this many times the walk's unit
#: roundoff (2^-53 or 2^-24) times the scene's largest coordinate, a 3D distance above every
#: rounding of the walk's vertices, origin and projections.
COVERAGE_SLACK = 128.0
#: At most this many threads share the coverage cull's triangles (each marks its own copy of
#: the image, which are then ORed: the scratch grows with the chunks).
COVERAGE_CHUNKS = 4
_UNIT_ROUNDOFF = {"float64": 2.0**-53, "float32": 2.0**-24}


def _eye_clear_of_its_tet(topo, pts64, eye_tet, eye, precision) -> bool:
    """Whether the eye lies inside its tet (layout id) farther from every face than 16 times the
    coverage slack: then every camera ray starts in that tet without a start search, so every
    walk reaches its first constrained face from a tet of the eye's component, which the
    coverage modes assume.  The eye then lies on no constrained face, so no float64 camera ray
    hits a surface at its origin and ``render`` skips that continuation (the float32 walk's
    rounded eye may lie exactly in a triangle's plane, and it is run for it)."""
    return bool(_k._eye_clear(np.ascontiguousarray(pts64, dtype=np.float64), topo.rec,
                              int(eye_tet), np.ascontiguousarray(eye, dtype=np.float64),
                              16.0 * COVERAGE_SLACK * _UNIT_ROUNDOFF[precision] * 2.0))


def camera_coverage(points, faces, camera, precision="float64", modes=None):
    """The pixels whose camera rays may hit one of the triangles: the camera coverage cull.

    Every triangle in front of the eye is projected into the image and the pixel centres within
    a margin of its projection are marked.  The margin exceeds every rounding between this test
    and the walk's decisions in ``precision`` (``_coverage_kernels._coverage``), so a ray whose
    pixel is not marked is a miss for the walk too: ``render`` does not walk it.

    Parameters
    ----------
    points : (m, 3) float64
    faces : (k, 3) int64
        The constrained triangles (``mesh.surface_faces``).
    camera : deformtet.camera.Camera
    precision : {"float64", "float32"}
        The walk's precision (float32 needs a wider margin).
    modes : (k,) int8, optional
        Which triangles a walk from the eye can reach, and from which side
        (``_Topology.coverage_modes``): a triangle reached only from the side the eye is not
        on (by more than the walk's rounding: ``_coverage_kernels._beyond``), such as the back
        faces of a closed surface seen from outside, or from no side, is left out.  None: every
        triangle counts.

    Returns
    -------
    (height * width,) uint8 or None
        1 for the pixels (row-major) whose rays may hit a triangle; None when a triangle reaches
        the eye's plane (its projection is unbounded), so that every ray must be walked.

    Raises
    ------
    ValueError
        Points not finite or not of shape (m, 3), faces not (k, 3) indices into them, or
        ``modes`` not one per face.
    """
    from ._kernels.raytri import as_mesh

    precision = _check_precision(precision)
    P, F = as_mesh(points, faces)
    if modes is not None and len(modes) != len(F):
        raise ValueError(f"modes has {len(modes)} entries for {len(F)} triangles")
    return _camera_coverage(P, F, camera, precision, modes)


def _camera_coverage(points, faces, camera, precision, modes=None, tile=0, prefix_tile=0,
                     chunks=None):
    """``camera_coverage`` without its input checks (render's frames are valid).  tile > 0:
    the mask in render's tile order of the rays (``render.tile_order(h, w, tile)``) instead of
    row-major; prefix_tile > 0 (a divisor of tile): also return the flags of the prefix tiles
    holding a marked pixel, as ``tiles_covered`` gives them: (mask, flags), or (None, None).
    chunks: the number of per-thread images ORed (default: the threads, at most
    ``COVERAGE_CHUNKS``; any number gives the same mask)."""
    from ._kernels import coverage as _ck

    P = np.ascontiguousarray(points, dtype=np.float64)
    F = np.asarray(faces)
    if F.dtype not in (np.int32, np.int64):
        F = F.astype(np.int64)
    F = np.ascontiguousarray(F)
    h, w = camera.shape
    out = np.zeros(h * w, np.uint8)
    act = _NO_FLAGS
    if prefix_tile > 0:
        if tile <= 0 or tile % prefix_tile:
            raise ValueError(f"prefix tiles of {prefix_tile} pixels need ray tiles of a "
                             f"multiple of it, got {tile}")
        act = np.zeros(-(-h // prefix_tile) * -(-w // prefix_tile), np.uint8)
    if len(F) == 0:
        return (out, act) if prefix_tile > 0 else out
    eye = np.ascontiguousarray(camera.eye, dtype=np.float64)
    tan_y = float(np.tan(np.radians(camera.fov_deg) / 2.0))
    tan_x = tan_y * w / h
    basis = np.ascontiguousarray(np.stack(camera.basis))
    M = _NO_COVERAGE_MODES if modes is None else np.ascontiguousarray(modes, np.int8)
    if _ck._coverage(P, F, M, eye, basis, tan_x, tan_y, w, h,
                     COVERAGE_SLACK * _UNIT_ROUNDOFF[precision],
                     max(1, min(numba.get_num_threads(), COVERAGE_CHUNKS)) if chunks is None
                     else int(chunks), int(tile),
                     int(prefix_tile), out, act):
        return (None, None) if prefix_tile > 0 else None
    return (out, act) if prefix_tile > 0 else out


def _frame_coverage(topo, mesh, pts64, eye_tet, camera, precision, clear=None, tile=0,
                    prefix_tile=0):
    """``render``'s coverage mask of a frame (or None; in tile order and with the prefix tiles'
    flags for tile / prefix_tile > 0, see ``_camera_coverage``): the triangles a walk from the
    eye cannot reach first are left out when no walk can start outside the eye's tet (an eye
    clear of its tet's faces, ``_eye_clear_of_its_tet``; clear: its value, when known)."""
    if clear is None:
        clear = _eye_clear_of_its_tet(topo, pts64, eye_tet, camera.eye, precision)
    modes = topo.coverage_modes(mesh, eye_tet) if clear else None
    return _camera_coverage(mesh.points, mesh.surface_faces, camera, precision, modes, tile,
                            prefix_tile)


def tiles_covered(mask, height, width, tile):
    """(nt,) uint8: 1 for the image tiles (``tile`` x ``tile`` pixels, row by row) holding a
    pixel of ``mask`` ((height * width,) uint8, row-major; ``camera_coverage``).  ``render``
    gets these flags from the coverage kernel itself (``_camera_coverage``); this is their
    reference, for tests and for row-major masks."""
    from ._kernels import coverage as _ck

    out = np.zeros(-(-height // tile) * -(-width // tile), np.uint8)
    _ck._tiles_covered(np.ascontiguousarray(mask, np.uint8), int(height), int(width), int(tile),
                       out)
    return out


def _constant_rays(n, value, dtype):
    """(n,) array of ``value`` (value "iota": 0, 1, ..., n - 1): a view of a buffer kept across
    calls (filling a new one per trace cost about 0.25 ms per 2 MB array, once per input and
    frame).  Private and never written: only the kernels read it (they take writable arrays)."""
    key = (value, np.dtype(dtype).str)
    buf = _CONSTANT_RAYS.get(key)
    if buf is None or len(buf) < n:
        m = max(n, 2 * (0 if buf is None else len(buf)))
        buf = (np.arange(m, dtype=dtype) if value == "iota" else np.full(m, value, dtype=dtype))
        _CONSTANT_RAYS[key] = buf
    return buf[:n]


def _trace_prepared(topo, pts, precision, origins, dirs, start, t_max, step_cap, start_face=None,
                    ignore_tri=None, seq=None, cull=None, hull=None, prefix=None, coverage=None,
                    packets=None):
    """Run the walk kernel.  origins (n, 3) or (1, 3) (shared; float64 rays with one origin are
    traced in its frame, ``EYE_FRAME_RAYS_PER_POINT``); start (n,) or (1,) (one start tet for
    every ray); seq: tracing order or None;
    cull: the vertices' early-exit masks for pts (``cull_masks``), None to compute them, False to
    walk every ray to its end (for measurements and tests; this also turns the k-DOP cull off);
    hull: the k-DOP for these points and origins (``kdop_bounds``), None to compute it, False for
    no k-DOP cull; prefix: None, or the tiles' shared walk prefixes (``tile_prefixes``; the rays
    must be the pixels they were computed for: in pixel order, or given their tiles);
    coverage: None, or (n,) uint8 per ray, 0 for a ray that hits nothing (``camera_coverage``,
    in the rays' order); such a ray's "tet", "lface", "bary" and "vid" entries are left
    unwritten (they are read for hits only).  packets: None to take the packet walk
    (``_packet_kernels``) for a trace of at least ``PACKET_MIN_RAYS`` rays (its outputs
    are the scalar walk's, bit for bit), False for the scalar walk always (for comparisons)."""
    n = len(dirs)
    if len(start) not in (1, n):  # the kernel reads start[0] or start[i] unchecked
        raise ValueError(f"start must hold one tet or one per ray ({n}), got {len(start)}")
    if seq is None:
        seq = _constant_rays(n, "iota", np.int64)
    elif len(seq) != n:  # the kernel reads seq[0:n] unchecked
        raise ValueError(f"seq must be a permutation of the {n} rays, got {len(seq)} entries")
    if cull is False:
        hull = False
    if hull is None:
        hull = kdop_bounds(topo, pts, precision, origins)
    elif hull is False:
        hull = _NO_KDOP
    if cull is None:
        cull = _default_cull(topo, pts, n, hull, origins)
    elif cull is False:
        cull = _no_cull(topo)
    if start_face is None:
        start_face = _constant_rays(n, -1, np.int8)
    if ignore_tri is None:
        ignore_tri = _constant_rays(n, -1, np.int64)
    out_t = np.empty(n, np.float64)
    out_face = np.empty(n, np.int64)
    out_steps = np.empty(n, np.int32)
    out_status = np.empty(n, np.int8)
    out_tet = np.empty(n, np.int64)
    out_lface = np.empty(n, np.int64)
    out_bary = np.empty((n, 3), np.float64)
    out_vid = np.empty((n, 3), np.int64)
    t0 = time.perf_counter()
    pt, pg, px = _NO_PREFIX if prefix is None else prefix
    if (precision == "float64" and origins.shape[0] == 1
            and n * EYE_FRAME_RAYS_PER_POINT >= len(pts)):
        # one origin: trace in its frame (the same numbers, one subtraction less per vertex)
        origins = np.ascontiguousarray(origins[0], dtype=np.float64)
        pts = _k._translated(pts, origins)
    use_packets = packets is not False and n >= PACKET_MIN_RAYS
    ch = _k._chunk_size(n, numba.get_num_threads())
    args = (topo.rec, topo.nbr, pts, precision == "float32", origins, dirs, start, start_face,
            ignore_tri, t_max, int(step_cap), seq, cull, hull, pt, pg, px,
            _NO_COVERAGE if coverage is None else coverage,
            max(ch, PACKET_MIN_CHUNK) if use_packets else ch, out_t, out_face, out_steps,
            out_status, out_tet, out_lface, out_bary, out_vid)
    tied = -1  # packet steps redone by the scalar step for a tie; -1: the scalar walk traced
    if use_packets:
        searched, culled, tied = _pk._trace_packets(*args)
    else:
        searched, culled = _k._trace_rays(*args)
    sec = time.perf_counter() - t0
    return dict(t=out_t, face=out_face, steps=out_steps, status=out_status, tet=out_tet,
                lface=out_lface, bary=out_bary, vid=out_vid, searched=int(searched),
                culled=int(culled), packet_ties=int(tied), seconds=sec)


_RAY_KEYS = ("t", "face", "steps", "status", "tet", "lface", "bary", "vid")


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


def _pass_surfaces_at_origin(topo, pts, precision, r, origins, dirs, t_max, step_cap,
                             max_rounds=8, cull=None):
    """Continue rays whose hit lies exactly at their origin, past that triangle.

    A ray from an origin exactly on a constrained face starts in a tet on either side of it
    (whichever the location walk returned); from the far side it leaves through that face at
    t = 0.  Hits need t > 0 (as for every ray/triangle oracle), so such a ray is restarted in the
    tet across the face, entering it through the face.  "Exactly" is decided by the exact
    orientation of the origin and the hit triangle (in the walk's coordinates); rays lying in the
    triangle's plane are left alone (their hit, if any, is at t > 0).  Returns the number of
    continuations.
    """
    from ..exact.predicates import orient_tets

    n_passed = 0
    lo, hi, _ = _k._bounds_absmax(pts)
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
        nxt = topo.nbr[tet, r["lface"][sel]].astype(np.int64)
        # a constrained face on the domain boundary: the ray leaves the domain at its origin
        gone = sel[nxt < 0]
        r["t"][gone] = np.inf
        r["face"][gone] = -1
        r["status"][gone] = _k.ST_MISS
        go = nxt >= 0
        sel, tet, nxt = sel[go], tet[go], nxt[go]
        if len(sel) == 0:
            break
        back = np.argmax(topo.nbr[nxt] == tet[:, None], axis=1).astype(np.int8)
        sub = _trace_prepared(topo, pts, precision, _take(origins, sel),
                              np.ascontiguousarray(dirs[sel]), nxt, t_max[sel], step_cap,
                              start_face=back, cull=cull, hull=False)
        _put(r, sel, sub)
    return n_passed


def _trace_rays_full(topo, pts64, pts, precision, fallback, origins, dirs, start, t_max,
                     step_cap, start_face=None, ignore_tri=None, pass_origin=True, seq=None,
                     cull=None, hull=None, prefix=None, coverage=None):
    """Trace, continue past surfaces at the origin, retry float32 failures in float64.

    origins (n, 3) or (1, 3) (one origin shared by all rays); seq: the tracing order (see
    ``_walk_kernels._trace_rays``), None for 0..n-1; cull, hull, prefix, coverage: early-exit
    masks, k-DOP, tile-prefix starts and camera coverage for pts (see ``_trace_prepared``;
    prefixes in float64 only).
    Returns (result dict, rays retried in float64, continuations past a surface at the origin).
    """
    if prefix is not None and precision != "float64":
        raise ValueError("tile-prefix starts are certified for the float64 walk only")
    if cull is None:
        if hull is None:
            hull = kdop_bounds(topo, pts, precision, origins)
        cull = _default_cull(topo, pts, len(dirs), _NO_KDOP if hull is False else hull, origins)
    r = _trace_prepared(topo, pts, precision, origins, dirs, start, t_max, step_cap,
                        start_face=start_face, ignore_tri=ignore_tri, seq=seq, cull=cull,
                        hull=hull, prefix=prefix, coverage=coverage)
    passed = 0
    if pass_origin:
        passed = _pass_surfaces_at_origin(topo, pts, precision, r, origins, dirs, t_max,
                                          step_cap, cull=cull)
    retried = 0
    if precision == "float32" and fallback:
        idx = np.flatnonzero((r["status"] == _k.ST_LOST) | (r["status"] == _k.ST_CAP))
        if len(idx):
            sub, _, p2 = _trace_rays_full(
                topo, pts64, pts64, "float64", False, _take(origins, idx),
                np.ascontiguousarray(dirs[idx]), start if len(start) == 1 else start[idx],
                t_max[idx], step_cap,
                None if start_face is None else start_face[idx],
                None if ignore_tri is None else ignore_tri[idx], pass_origin,
                cull=False if cull is False else None,
                hull=False if (cull is False or hull is False) else None)
            _put(r, idx, sub)  # steps: the float32 attempt's are kept in the count
            retried = len(idx)
            passed += p2
    return r, retried, passed


# ----------------------------------------------------------------------------- float32 check
@dataclass(frozen=True)
class Float32Check:
    """Whether the float32 walk may trace a frame (:func:`check_float32`).

    Attributes
    ----------
    ok : bool
        Both tests below pass.
    reason : str
        Why not ('' when ok): names the failed test and what was measured.
    rounding_rel : float
        ``2**-24 * max|p| / diag``: the largest rounding of a coordinate to float32 relative to
        the domain diagonal (must be <= ``F32_MAX_ROUNDING_REL``).
    n_nonpositive : int
        Tets that are inverted or flat once their vertices are rounded to float32 (decided
        exactly on the rounded coordinates; must be 0).
    seconds : float
        Wall time of the check.
    """

    ok: bool
    reason: str
    rounding_rel: float
    n_nonpositive: int
    seconds: float


def _check_float32(topo, pts64, pts32) -> Float32Check:
    from ..exact.predicates import SIGN_UNKNOWN, _resolve_unknown

    t0 = time.perf_counter()
    lo, hi, amax = _k._bounds_absmax(pts64)
    diag = float(np.linalg.norm(hi - lo))
    amax = float(amax)
    rounding_rel = 2.0**-24 * amax / diag if diag > 0 else np.inf
    codes = np.empty(topo.n_tets, np.int8)
    n_bad = int(_k._orient_codes_f32(topo.rec, pts32, codes))
    if n_bad:
        unknown = np.flatnonzero(codes == SIGN_UNKNOWN)
        if len(unknown):
            _resolve_unknown(pts32.astype(np.float64), np.ascontiguousarray(topo.rec[:, :4]),
                             codes, unknown)
        n_bad = int((codes != 1).sum())
    reasons = []
    if not rounding_rel <= F32_MAX_ROUNDING_REL:
        reasons.append(
            f"coordinates up to {amax:.3g} round to float32 by up to {2.0**-24 * amax:.3g}, "
            f"{rounding_rel:.3g} of the domain diagonal {diag:.3g} (the float32 walk needs "
            f"<= {F32_MAX_ROUNDING_REL:.3g}: a domain within 16 diagonals of the origin)")
    if n_bad:
        from ..exact.predicates import orient_tets

        bad = np.flatnonzero(codes != 1)
        s64, _, _ = orient_tets(pts64, np.ascontiguousarray(topo.rec[bad, :4]))
        n64 = int((s64 != 1).sum())
        reasons.append(f"{n_bad} of {topo.n_tets} tets are inverted or flat once their "
                       "vertices are rounded to float32" + (
                           f"; {n64} of them are already in float64: the frame itself is "
                           "invalid (check it with deformtet.validate)" if n64 else ""))
    return Float32Check(ok=not reasons, reason="; ".join(reasons), rounding_rel=rounding_rel,
                        n_nonpositive=n_bad, seconds=time.perf_counter() - t0)


def check_float32(mesh) -> Float32Check:
    """Decide whether the float32 walk can trace the current frame of ``mesh``.

    Two tests, both O(size of the mesh) and cheap next to a frame's rays: the float32 rounding
    of the coordinates must be at most ``F32_MAX_ROUNDING_REL`` of the domain diagonal (a scene
    far from the coordinate origin relative to its size fails), and every tet must stay
    positively oriented with its vertices rounded to float32 (exact orientation of the rounded
    coordinates; a sliver can invert under rounding, and an inverted tet can make the walk
    loop or leak).  ``intersect`` and ``render`` run it once per call with
    ``precision="float32"`` and trace the whole frame in float64 when it fails.

    Parameters
    ----------
    mesh : TetMesh

    Returns
    -------
    Float32Check
    """
    topo = _topology(mesh)
    return _check_float32(topo, topo.points(mesh, "float64"), topo.points(mesh, "float32"))


def _check_fallback(fallback):
    if isinstance(fallback, (bool, np.bool_)):
        return bool(fallback)
    if isinstance(fallback, str) and fallback == "rays":
        return fallback
    raise ValueError(f"fallback must be True, False or 'rays', got {fallback!r}")


def _frame_points(topo, mesh, precision, fallback):
    """(float64 points, walk points, precision used, reason) in layout order."""
    pts64 = topo.points(mesh, "float64")
    if precision == "float64":
        return pts64, pts64, "float64", ""
    pts32 = topo.points(mesh, "float32")
    if fallback is True:
        chk = _check_float32(topo, pts64, pts32)
        if not chk.ok:
            return pts64, pts64, "float64", chk.reason
    return pts64, pts32, "float32", ""


def _broadcast_rays(origins, directions):
    o = _as_points(origins, "origins")
    d = _as_points(directions, "directions")
    if len(o) == 1 and len(d) > 1:
        o = np.broadcast_to(o, d.shape)
    if o.shape != d.shape:
        raise ValueError(f"origins {o.shape} and directions {d.shape} must have the same shape")
    _check_dirs(d)
    return np.ascontiguousarray(o), d


def _start_tets(topo, pts64, o, start_hint=None):
    """Layout tet of every ray origin, locating each distinct origin once.

    start_hint is a mesh tet index (e.g. last frame's).  Returns (per-ray tets, distinct tets).
    """
    # runs of equal origins first (a camera, or rays grouped by origin), then the distinct ones
    n = len(o)
    new_run = np.ones(n, dtype=bool)
    if n > 1:
        new_run[1:] = (o[1:] != o[:-1]).any(axis=1)
    heads = np.flatnonzero(new_run)
    run_of = np.cumsum(new_run) - 1
    if len(heads) == 1:
        uniq, inv = o[:1], np.zeros(n, np.int64)
    else:
        uniq, hinv = np.unique(o[heads], axis=0, return_inverse=True)
        inv = hinv.reshape(-1)[run_of]
    if start_hint is None:
        hint = topo.n_tets // 2
    else:
        if not 0 <= int(start_hint) < topo.n_tets:
            raise ValueError(f"start tet {start_hint} is out of range [0, {topo.n_tets})")
        hint = int(topo.tet_old2new[int(start_hint)])
    tets = _locate_layout(topo, pts64, uniq, hint)
    return tets[inv.reshape(-1)], tets


def intersect(mesh, origins, directions, *, precision="float64", t_max=None, step_cap=None,
              start_tet=None, fallback=True, kdop=True, early_exit=True) -> TraceResult:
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
        miss walks on to the domain boundary where the k-DOP cull replaces the early exit (see
        ``early_exit``): with a small cap it may count as a cap hit (and in float32 be traced
        again in float64, ``retried``).
    start_tet : int, optional
        Where the location walk starts (e.g. the previous frame's origin tet).
    fallback : {True, False, "rays"}
        With float32: trace the whole call in float64 when :func:`check_float32` fails, and
        trace rays that end lost or at the step cap again in float64 from their start
        (counted in ``retried``).  ``"rays"`` only retries rays; False gives the raw float32
        walk (both for measurements).
    kdop : bool, default True
        Decide rays whose half-line misses the k-DOP bound of the constrained faces as misses
        without walking (``culled``; see :func:`kdop_bounds`).  False walks every ray (for
        measurements and tests; the results are the same).
    early_exit : bool, default True
        Also stop a walk once it is beyond a plane of the constrained faces' k-DOP and moving
        away (:func:`cull_masks`).  Left out when ``kdop`` is on and every ray shares one origin
        outside the k-DOP: the k-DOP cull then decides the rays that never reach it, and the
        early exit would save less than its test costs (measured in docs/walk.md).  False,
        which also turns ``kdop`` off, walks every ray to its end (the seed paper's count of
        tets per ray); the results are the same.

    Returns
    -------
    TraceResult
        ``(t (n,) float64 inf = miss, face (n,) int64 -1 = miss, steps (n,) int32)`` with
        ``lost``, ``step_cap_hits``, ``start_searches``, ``retried``, ``precision_used``,
        ``origin_on_surface``, ``culled`` and ``seconds`` attributes.
    """
    precision = _check_precision(precision)
    fallback = _check_fallback(fallback)
    o, d = _broadcast_rays(origins, directions)
    if len(_as_points(origins, "origins")) == 1:
        o = o[:1]  # one origin, shared by every ray (as render() passes a camera's)
    topo = _topology(mesh)
    pts64, pts, used, reason = _frame_points(topo, mesh, precision, fallback)
    start, _ = _start_tets(topo, pts64, o, start_tet)
    tm = _t_max_array(t_max, len(d))
    cap = DEFAULT_STEP_CAP if step_cap is None else int(step_cap)
    r, retried, passed = _trace_rays_full(topo, pts64, pts, used, bool(fallback), o, d, start,
                                          tm, cap, cull=None if early_exit else False,
                                          hull=None if kdop else False)
    st = r["status"]
    return TraceResult(r["t"], r["face"], r["steps"], lost=int((st == _k.ST_LOST).sum()),
                       step_cap_hits=int((st == _k.ST_CAP).sum()), start_searches=r["searched"],
                       seconds=r["seconds"], status=st, retried=retried, precision_used=used,
                       precision_reason=reason, origin_on_surface=passed,
                       culled=r["culled"])


def _t_max_array(t_max, n):
    if t_max is None:
        return np.full(n, np.inf)
    tm = np.broadcast_to(np.asarray(t_max, dtype=np.float64), (n,))
    if np.isnan(tm).any():
        raise ValueError("t_max contains NaN; use inf for 'no limit'")
    return np.ascontiguousarray(tm)


class TetWalk:
    """The tet walk behind the common accelerator interface.

    Parameters
    ----------
    mesh : TetMesh
    precision : {"float64", "float32"}
    step_cap : int, optional

    fallback : {True, False, "rays"}
        As in :func:`intersect`.

    Attributes
    ----------
    lost, step_cap_hits, retried : int
        Counters of the last :meth:`intersect` call.
    precision_used : str
        Precision of the last :meth:`intersect` call.
    """

    def __init__(self, mesh, precision="float64", step_cap=None, fallback=True):
        self.mesh = mesh
        self.precision = _check_precision(precision)
        self.step_cap = step_cap
        self.fallback = _check_fallback(fallback)
        self.lost = 0
        self.step_cap_hits = 0
        self.retried = 0
        self.precision_used = self.precision

    def bounds(self) -> np.ndarray:
        """(2, 3) float64 bounds of the domain."""
        return self.mesh.bounds

    def intersect(self, origins, directions, t_max=None):
        """Nearest hit of each ray.

        Parameters
        ----------
        origins : (n, 3) float64
        directions : (n, 3) float64, unit
        t_max : float or (n,) float64, optional

        Returns
        -------
        t : (n,) float64, inf for a miss
        face : (n,) int64, index into ``mesh.surface().faces``, -1 for a miss
        """
        r = intersect(self.mesh, origins, directions, precision=self.precision, t_max=t_max,
                      step_cap=self.step_cap, fallback=self.fallback)
        self.lost = r.lost
        self.step_cap_hits = r.step_cap_hits
        self.retried = r.retried
        self.precision_used = r.precision_used
        return r.t, r.face

"""Ray tracing by walking the tets of a constrained tetrahedralization.

A ray starts in the tet that contains its origin and steps to the neighbour across its exit face
until it leaves through a constrained face (a hit) or through the domain boundary (a miss).  The
exit face is decided from exact, consistently oriented edge signs (see ``docs/walk.md`` and
``deformtet._walk_kernels``), so no ray is lost between tets, none loops and none steps back.

Public functions
----------------
locate(mesh, points, start=None)        tet containing each point (visibility walk)
intersect(mesh, origins, directions)    (t, face, steps) for arbitrary rays, plus counters
TetWalk(mesh)                           the walk behind the accelerator interface
                                        ``intersect(origins, directions, t_max) -> (t, face)``
"""
from __future__ import annotations

import time
import weakref

import numpy as np

from . import _walk_kernels as _k

#: Guard against cycles (only a tet inverted by rounding could create one).  A ray through a
#: mesh of m well-shaped tets visits on the order of m**(1/3) of them.
DEFAULT_STEP_CAP = 100_000

PRECISIONS = ("float64", "float32")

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
        Tets visited by each ray.
    lost : int
        Rays for which no start tet pierced by the ray was found (reported as misses).
    step_cap_hits : int
        Rays stopped by the step cap (reported as misses).
    start_searches : int
        Rays whose origin lies on the boundary of its located tet, so that a neighbourhood
        search picked the start tet (not a failure; a diagnostic).
    seconds : float
        Wall time of the trace kernel.
    """

    def __new__(cls, t, face, steps, *, lost=0, step_cap_hits=0, start_searches=0, seconds=0.0,
                status=None):
        self = super().__new__(cls, (t, face, steps))
        self.lost = int(lost)
        self.step_cap_hits = int(step_cap_hits)
        self.start_searches = int(start_searches)
        self.seconds = float(seconds)
        self.status = status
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


def _trace_prepared(topo, pts, precision, origins, dirs, start, t_max, step_cap, start_face=None,
                    ignore_tri=None):
    n = len(dirs)
    if start_face is None:
        start_face = np.full(n, -1, np.int8)
    if ignore_tri is None:
        ignore_tri = np.full(n, -1, np.int64)
    out_t = np.empty(n, np.float64)
    out_face = np.empty(n, np.int64)
    out_steps = np.empty(n, np.int32)
    out_status = np.empty(n, np.int8)
    out_tet = np.empty(n, np.int64)
    out_lface = np.empty(n, np.int64)
    out_bary = np.empty((n, 3), np.float64)
    out_vid = np.empty((n, 3), np.int64)
    t0 = time.perf_counter()
    searched = _k._trace_rays(topo.rec, topo.nbr, pts, precision == "float32", origins, dirs,
                              start, start_face, ignore_tri, t_max, int(step_cap), out_t,
                              out_face, out_steps, out_status, out_tet, out_lface, out_bary,
                              out_vid)
    sec = time.perf_counter() - t0
    return dict(t=out_t, face=out_face, steps=out_steps, status=out_status, tet=out_tet,
                lface=out_lface, bary=out_bary, vid=out_vid, searched=int(searched), seconds=sec)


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
              start_tet=None) -> TraceResult:
    """Trace rays through the tet mesh to the first constrained face.

    Each distinct origin is located once (visibility walk); every ray then walks from its
    origin's tet.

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
        Maximum tets per ray (default ``DEFAULT_STEP_CAP``); hits of the cap are counted.
    start_tet : int, optional
        Where the location walk starts (e.g. the previous frame's origin tet).

    Returns
    -------
    TraceResult
        ``(t (n,) float64 inf = miss, face (n,) int64 -1 = miss, steps (n,) int32)`` with
        ``lost``, ``step_cap_hits``, ``start_searches`` and ``seconds`` attributes.
    """
    precision = _check_precision(precision)
    o, d = _broadcast_rays(origins, directions)
    topo = _topology(mesh)
    pts64 = topo.points(mesh, "float64")
    start, _ = _start_tets(topo, pts64, o, start_tet)
    tm = _t_max_array(t_max, len(d))
    cap = DEFAULT_STEP_CAP if step_cap is None else int(step_cap)
    pts = pts64 if precision == "float64" else topo.points(mesh, "float32")
    r = _trace_prepared(topo, pts, precision, o, d, start, tm, cap)
    st = r["status"]
    return TraceResult(r["t"], r["face"], r["steps"], lost=int((st == _k.ST_LOST).sum()),
                       step_cap_hits=int((st == _k.ST_CAP).sum()), start_searches=r["searched"],
                       seconds=r["seconds"], status=st)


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

    Attributes
    ----------
    lost, step_cap_hits : int
        Counters of the last :meth:`intersect` call.
    """

    def __init__(self, mesh, precision="float64", step_cap=None):
        self.mesh = mesh
        self.precision = _check_precision(precision)
        self.step_cap = step_cap
        self.lost = 0
        self.step_cap_hits = 0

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
                      step_cap=self.step_cap)
        self.lost = r.lost
        self.step_cap_hits = r.step_cap_hits
        return r.t, r.face

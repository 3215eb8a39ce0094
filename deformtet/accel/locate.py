"""Point location in a TetMesh: the tet that contains each point.

A stochastic visibility walk (Devillers, Pion and Teillaud, "Walking in a triangulation", 2002)
from a start tet, deciding each step with the filtered orientation predicate.  The walk is only
guaranteed to reach its point in a convex mesh; a deformed domain is not convex, so a walk that
leaves through the domain boundary, or that reaches its step cap, is confirmed by a brute-force
test of every tet before the point is called outside.
"""
from __future__ import annotations

import numpy as np

from ._kernels import locate as _kl
from .topology import WalkLayout, layout


def as_points(a, name: str) -> np.ndarray:
    """``a`` as a C-contiguous (n, 3) float64 array of finite coordinates ((3,) -> (1, 3)).

    Raises
    ------
    ValueError
        Wrong shape, or NaN / inf.
    """
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1 and a.shape == (3,):
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3) or (3,), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contain NaN or inf; pass finite coordinates")
    return np.ascontiguousarray(a)


def locate_layout(lay: WalkLayout, pts64: np.ndarray, q: np.ndarray, start: int) -> np.ndarray:
    """Layout tet of every point q (k, 3), walking from layout tet ``start``.

    Raises
    ------
    ValueError
        A point lies in no tet (outside the domain).
    """
    n = len(q)
    out = np.empty(n, dtype=np.int64)
    status = np.empty(n, dtype=np.int64)
    max_steps = max(1000, 4 * lay.n_tets)
    _kl._locate_points(lay.rec, lay.nbr, pts64, q, int(start), max_steps, out, status)
    # the walk left through the boundary (possible inside a non-convex, deformed domain) or hit
    # its cap: test every tet; the first point no tet holds ends the search
    undecidable = np.flatnonzero(status == 3)
    if len(undecidable):
        raise ValueError(_undecidable_message(q[int(undecidable[0])]))
    # the walk left through the boundary (possible inside a non-convex, deformed domain) or hit
    # its cap: test every tet; the first point no tet holds ends the search
    failed = np.flatnonzero(status != 0)
    for k, i in enumerate(failed):
        inside = np.empty(lay.n_tets, dtype=np.int8)
        _kl._contains_all(lay.rec, pts64, q[i, 0], q[i, 1], q[i, 2], inside)
        hit = np.flatnonzero(inside == 1)
        if len(hit):
            out[i] = hit[0]
            continue
        if (inside < 0).any():
            raise ValueError(_undecidable_message(q[i]))
        lo, hi = pts64.min(axis=0), pts64.max(axis=0)
        raise ValueError(
            f"point {int(i)} of {n}, {q[i].tolist()}, lies outside the tetrahedralized domain "
            f"(bounds {lo.tolist()} .. {hi.tolist()}; {len(failed) - k} point(s) left to "
            "check); move the camera / ray origins inside the domain or build the mesh with a "
            "larger domain box")
    return out


def _undecidable_message(p) -> str:
    return (f"cannot decide which tet holds the point {p.tolist()}: its coordinates or the "
            "mesh's lie outside the range of exact expansion arithmetic (about 1e-60 to 1e60 in "
            "magnitude); rescale the scene")


def start_hint(lay: WalkLayout, start) -> int:
    """The layout tet a location walk starts from: mesh tet ``start``, or the middle tet."""
    if start is None:
        return lay.n_tets // 2
    if not 0 <= int(start) < lay.n_tets:
        raise ValueError(f"start tet {start} is out of range [0, {lay.n_tets})")
    return int(lay.tet_old2new[int(start)])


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
    q = as_points(points, "points")
    lay = layout(mesh)
    out = locate_layout(lay, lay.points(mesh, "float64"), q, start_hint(lay, start))
    out = lay.tet_new2old[out]
    return int(out[0]) if single else out


def origin_tets(lay: WalkLayout, pts64, o, start=None):
    """Layout tet of every ray origin o (n, 3), locating each distinct origin once.

    ``start`` is a mesh tet index (e.g. last frame's).  Returns (per-ray tets, distinct tets).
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
    tets = locate_layout(lay, pts64, uniq, start_hint(lay, start))
    return tets[inv.reshape(-1)], tets

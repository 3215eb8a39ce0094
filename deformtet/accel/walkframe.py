"""One frame of the tet walk: the current points in the layout's order, in the precision the
walk traces them in, and the check that decides whether float32 may be used.

The float32 walk is exact for the float32 vertex positions it walks, so it is valid only when
rounding the coordinates to float32 leaves every tet positively oriented and the domain close
enough to the coordinate origin (:func:`check_float32`); otherwise the frame is traced in
float64.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..exact.predicates import orient_tets
from ._kernels import locate as _kl
from .culls import check_precision
from .topology import WalkLayout, layout

#: The float32 walk traces a frame only when rounding the coordinates to float32 moves them by at
#: most this fraction of the domain diagonal: ``2**-24 * max|p| <= F32_MAX_ROUNDING_REL * diag``,
#: i.e. the domain lies within 16 diagonals of the coordinate origin.  Farther out (a unit scene
#: at 1e6, where float32 numbers are 0.06 apart) float32 cannot hold the geometry, and the frame
#: is traced in float64 (see ``docs/walk.md``, "float32 and its fallback").
F32_MAX_ROUNDING_REL = 2.0**-20

FALLBACKS = (True, False, "rays")


def check_fallback(fallback):
    """``fallback`` as True, False or "rays"."""
    if isinstance(fallback, (bool, np.bool_)):
        return bool(fallback)
    if isinstance(fallback, str) and fallback == "rays":
        return fallback
    raise ValueError(f"fallback must be True, False or 'rays', got {fallback!r}")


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


def _check_float32(lay: WalkLayout, pts64, pts32) -> Float32Check:
    t0 = time.perf_counter()
    lo, hi, amax = _kl._bounds_absmax(pts64)
    diag = float(np.linalg.norm(hi - lo))
    amax = float(amax)
    rounding_rel = 2.0**-24 * amax / diag if diag > 0 else np.inf
    codes = np.empty(lay.n_tets, np.int8)
    n_bad = int(_kl._orient_codes_f32(lay.rec, pts32, codes))
    if n_bad:
        unknown = np.flatnonzero(codes == 0)  # undecided by the filter: decide exactly
        if len(unknown):
            codes[unknown], _, _ = orient_tets(pts32.astype(np.float64),
                                               np.ascontiguousarray(lay.rec[unknown, :4]))
        n_bad = int((codes != 1).sum())
    reasons = []
    if not rounding_rel <= F32_MAX_ROUNDING_REL:
        reasons.append(
            f"coordinates up to {amax:.3g} round to float32 by up to {2.0**-24 * amax:.3g}, "
            f"{rounding_rel:.3g} of the domain diagonal {diag:.3g} (the float32 walk needs "
            f"<= {F32_MAX_ROUNDING_REL:.3g}: a domain within 16 diagonals of the origin)")
    if n_bad:
        bad = np.flatnonzero(codes != 1)
        s64, _, _ = orient_tets(pts64, np.ascontiguousarray(lay.rec[bad, :4]))
        n64 = int((s64 != 1).sum())
        reasons.append(f"{n_bad} of {lay.n_tets} tets are inverted or flat once their "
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
    loop or leak).  The walk runs it once per frame with ``precision="float32"`` and traces
    the whole frame in float64 when it fails.

    Parameters
    ----------
    mesh : TetMesh

    Returns
    -------
    Float32Check
    """
    lay = layout(mesh)
    return _check_float32(lay, lay.points(mesh, "float64"), lay.points(mesh, "float32"))


@dataclass(frozen=True, eq=False)
class WalkFrame:
    """The points of one frame as the walk kernels read them.

    Attributes
    ----------
    layout : WalkLayout
    pts64 : (n, 3) float64
        The current points in layout order.
    pts : (n, 3) float64 or float32
        The points the walk traces (``pts64`` itself in float64).
    precision : str
        The precision used: "float32" only when it was asked for and the frame passed
        :func:`check_float32` (or the check was skipped, ``fallback`` not True).
    reason : str
        Why float64 was used instead of float32 ('' otherwise).
    check_seconds : float
        Time of the float32 check and copy (0 for float64).
    """

    layout: WalkLayout
    pts64: np.ndarray
    pts: np.ndarray
    precision: str
    reason: str
    check_seconds: float

    @classmethod
    def of(cls, mesh, precision="float64", fallback=True) -> "WalkFrame":
        """The frame of ``mesh``'s current points; with float32 and ``fallback=True``, checked
        (:func:`check_float32`) and traced in float64 when the check fails."""
        precision = check_precision(precision)
        lay = layout(mesh)
        pts64 = lay.points(mesh, "float64")
        if precision == "float64":
            return cls(lay, pts64, pts64, "float64", "", 0.0)
        t0 = time.perf_counter()
        pts32 = lay.points(mesh, "float32")
        if fallback is True:
            chk = _check_float32(lay, pts64, pts32)
            if not chk.ok:
                return cls(lay, pts64, pts64, "float64", chk.reason, time.perf_counter() - t0)
        return cls(lay, pts64, pts32, "float32", "", time.perf_counter() - t0)

    def in_float64(self) -> "WalkFrame":
        """The same frame traced in float64 (for the retry of failed float32 rays)."""
        return WalkFrame(self.layout, self.pts64, self.pts64, "float64", "", 0.0)

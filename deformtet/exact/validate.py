"""Per-frame validation of a deformed tetrahedralization: the proof that a frame is sound.

The topology of the mesh never changes and the domain boundary is fixed, so a frame is a valid
tetrahedralization exactly when every tet is still positively oriented; then the deformed surface
cannot intersect itself and the walk is sound. :func:`validate` decides every orientation exactly
(see :mod:`deformtet.exact.predicates`) and measures the quality that is left.  What happens to
a frame that fails is the inversion policy's business (``deformtet.pipeline.policy``).

:func:`first_zero_volume_time` checks the interval between two frames when vertices move on
straight lines: the signed volume of a tet is then a cubic in the interpolation parameter.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba as nb
import numpy as np

from .predicates import (
    SIGN_UNKNOWN,
    SIGN_ZERO_CERTIFIED,
    _n_chunks,
    _orient_filter_one,
    _orient_filter_tets_parallel,
    _resolve_unknown,
)

__all__ = ["ValidationReport", "Validator", "validate", "first_zero_volume_time"]

_SQRT2 = math.sqrt(2.0)


# ============================================================================ validation kernel
@nb.njit(cache=True, nogil=True, parallel=True)
def _validate_kernel(points, tets, inv_rest_det, signs, n_chunks, counts, mins):
    """Filtered orientation plus quality of every tet, over chunks written disjointly.

    signs[i]: +1 / -1 certified, 2 certified zero, 0 uncertain.
    counts[c] = (#uncertain, #certified negative, #certified zero) of chunk c.
    mins[c] = (min volume ratio, min scaled Jacobian) of chunk c, from float64 determinants.
    inv_rest_det[i] = 1 / rest determinant (NaN where the rest tet is not positive: skipped).
    """
    m = tets.shape[0]
    size = (m + n_chunks - 1) // n_chunks
    for ch in nb.prange(n_chunks):
        lo = ch * size
        hi = min(m, lo + size)
        n_unk = 0
        n_neg = 0
        n_zero = 0
        min_ratio = np.inf
        # the scaled Jacobian's square keeps its sign: key = det |det| / lm, tracked as the
        # fraction best_num / best_den without dividing per tet
        best_num = 1.0
        best_den = 0.0  # +inf
        for i in range(lo, hi):
            ia = tets[i, 0]
            ib = tets[i, 1]
            ic = tets[i, 2]
            idd = tets[i, 3]
            ax = points[ia, 0]
            ay = points[ia, 1]
            az = points[ia, 2]
            bx = points[ib, 0]
            by = points[ib, 1]
            bz = points[ib, 2]
            cx = points[ic, 0]
            cy = points[ic, 1]
            cz = points[ic, 2]
            dx = points[idd, 0]
            dy = points[idd, 1]
            dz = points[idd, 2]
            det, s = _orient_filter_one(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz)
            signs[i] = s
            if s == 0:
                n_unk += 1
            elif s == -1:
                n_neg += 1
            elif s == 2:
                n_zero += 1
            ratio = det * inv_rest_det[i]
            if ratio < min_ratio:
                min_ratio = ratio
            # scaled Jacobian: det / sqrt(max over corners of the product of the squared
            # lengths of the 3 edges there), times sqrt(2) so that the regular tet scores 1
            l1 = (bx - ax) ** 2 + (by - ay) ** 2 + (bz - az) ** 2
            l2 = (cx - ax) ** 2 + (cy - ay) ** 2 + (cz - az) ** 2
            # (written as the filter's differences x - d so that the compiler can reuse them)
            l3 = (ax - dx) ** 2 + (ay - dy) ** 2 + (az - dz) ** 2
            l4 = (cx - bx) ** 2 + (cy - by) ** 2 + (cz - bz) ** 2
            l5 = (bx - dx) ** 2 + (by - dy) ** 2 + (bz - dz) ** 2
            l6 = (cx - dx) ** 2 + (cy - dy) ** 2 + (cz - dz) ** 2
            lm = max(max(l1 * l2 * l3, l1 * l4 * l5), max(l2 * l4 * l6, l3 * l5 * l6))
            num = det * abs(det)
            if lm > 0.0:
                if num * best_den < best_num * lm:
                    best_num = num
                    best_den = lm
            elif best_num > 0.0 or best_den == 0.0:  # all vertices coincide: scaled J. 0
                best_num = 0.0
                best_den = 1.0
        counts[ch, 0] = n_unk
        counts[ch, 1] = n_neg
        counts[ch, 2] = n_zero
        mins[ch, 0] = min_ratio
        if best_den == 0.0:
            mins[ch, 1] = np.inf
        else:
            key = best_num / best_den
            mins[ch, 1] = _SQRT2 * math.copysign(math.sqrt(abs(key)), key)


# ============================================================================ report
@dataclass(frozen=True)
class ValidationReport:
    """Result of validating one frame.

    Attributes
    ----------
    ok : bool
        Every tet is positively oriented (decided exactly).
    n_tets : int
    n_inverted : int
        Tets with negative orientation.
    n_degenerate : int
        Tets with exactly zero volume (flat): not inverted, but not valid either.
    inverted : (n_inverted,) int64
        Their indices, ascending.
    degenerate : (n_degenerate,) int64
        Their indices, ascending.
    min_volume_ratio : float
        Minimum over tets of volume / rest volume (rest = ``mesh.rest_points``), from float64
        volumes; forced to <= 0 when the frame is not ok, so it never contradicts ``ok``.
        A divergence-free deformation keeps it near 1 until tets start to collapse.
    min_scaled_jacobian : float
        Minimum over tets of the scaled Jacobian (6 V / max over corners of the product of the
        three edge lengths there, times sqrt 2): 1 for a regular tet, 0 flat, < 0 inverted.
    n_fallback : int
        Tets the floating-point filter could not certify (decided by the exact stages).
    n_bigint : int
        Of those, how many needed Python integers (coordinates outside [2^-200, 2^200]).
    seconds : float
        Wall time of the validation.
    bad_bounds : (2, 3) float64 or None
        Bounding box (min, max corner) of the vertices of the inverted and degenerate tets.
    bad_centroid : (3,) float64 or None
        Mean of their centroids.
    """

    ok: bool
    n_tets: int
    n_inverted: int
    n_degenerate: int
    inverted: np.ndarray
    degenerate: np.ndarray
    min_volume_ratio: float
    min_scaled_jacobian: float
    n_fallback: int
    n_bigint: int
    seconds: float
    bad_bounds: np.ndarray | None = None
    bad_centroid: np.ndarray | None = None

    @property
    def bad(self) -> np.ndarray:
        """(k,) int64: inverted and degenerate tets, ascending."""
        return np.union1d(self.inverted, self.degenerate)

    @property
    def certified_fraction(self) -> float:
        """Fraction of tets the floating-point filter decided on its own."""
        return 1.0 - self.n_fallback / self.n_tets if self.n_tets else 1.0

    def where(self) -> str:
        """Where the offending tets are, as text ('' when ok)."""
        if self.ok or self.bad_bounds is None:
            return ""
        lo, hi = self.bad_bounds
        return (f"inside the box {_fmt3(lo)} - {_fmt3(hi)} around {_fmt3(self.bad_centroid)}")

    def summary(self) -> str:
        """One line for logs."""
        state = "ok" if self.ok else "INVALID"
        s = (f"{state}: {self.n_inverted} inverted, {self.n_degenerate} degenerate of "
             f"{self.n_tets} tets; min volume ratio {self.min_volume_ratio:.3g}, min scaled "
             f"Jacobian {self.min_scaled_jacobian:.3g}; {self.n_fallback} exact fallbacks; "
             f"{self.seconds * 1e3:.2f} ms")
        if not self.ok:
            s += "; " + self.where()
        return s

    def to_dict(self) -> dict:
        """JSON-friendly summary (offending indices truncated to the first 100)."""
        return {
            "ok": self.ok, "n_tets": self.n_tets, "n_inverted": self.n_inverted,
            "n_degenerate": self.n_degenerate,
            "inverted": self.inverted[:100].tolist(), "degenerate": self.degenerate[:100].tolist(),
            "min_volume_ratio": self.min_volume_ratio,
            "min_scaled_jacobian": self.min_scaled_jacobian, "n_fallback": self.n_fallback,
            "n_bigint": self.n_bigint, "seconds": self.seconds,
            "bad_bounds": None if self.bad_bounds is None else self.bad_bounds.tolist(),
            "bad_centroid": None if self.bad_centroid is None else self.bad_centroid.tolist(),
        }


def _fmt3(v) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in v) + ")"


# ============================================================================ validator
def _check_points(points, n: int) -> np.ndarray:
    points = np.asarray(points)
    if points.shape != (n, 3):
        raise ValueError(f"points must have shape ({n}, 3) like the mesh, got {points.shape}")
    if points.dtype != np.float64:
        raise ValueError(f"points must be float64 (exact orientation is defined on the float64 "
                         f"coordinates), got {points.dtype}; convert with .astype(np.float64)")
    return np.ascontiguousarray(points)


class Validator:
    """Validates frames of one mesh topology; holds the rest volumes.

    Parameters
    ----------
    mesh : TetMesh
        Topology (``tets``) and rest positions (``rest_points``).

    Attributes
    ----------
    order : (m,) int64
        The order in which the tets are visited (``tets[order]``); reported indices are always
        the mesh's own.
    rest_det : (m,) float64
        6 x rest volume of ``tets[order]``.

    Examples
    --------
    >>> check = Validator(mesh)            # doctest: +SKIP
    >>> report = check(deformed_points)    # doctest: +SKIP
    """

    def __init__(self, mesh):
        tets = np.asarray(mesh.tets)
        if tets.ndim != 2 or tets.shape[1] != 4 or len(tets) == 0:
            raise ValueError(f"mesh.tets must have shape (m, 4) with m > 0, got {tets.shape}")
        if tets.dtype not in (np.int32, np.int64):
            tets = tets.astype(np.int64)
        self.n_points = len(mesh.rest_points)
        rest = _check_points(mesh.rest_points, self.n_points)
        if not np.isfinite(rest).all():
            raise ValueError("mesh.rest_points contain NaN or inf; rebuild the mesh")
        if tets.min() < 0 or tets.max() >= self.n_points:
            raise ValueError("mesh.tets index points out of range")
        # visit the tets sorted by their smallest vertex index: the tets around a vertex become
        # consecutive and share their vertices in cache (faster than TetGen's output order
        # when the vertex numbering is spatially coherent)
        self.order = np.argsort(tets.min(axis=1), kind="stable").astype(np.int64)
        self.tets = np.ascontiguousarray(tets[self.order])
        m = len(self.tets)
        n_chunks = _n_chunks(m)
        self.rest_det = np.empty(m, dtype=np.float64)
        signs = np.empty(m, dtype=np.int8)
        _orient_filter_tets_parallel(rest, self.tets, self.rest_det, signs, n_chunks,
                                     np.zeros((n_chunks, 3), dtype=np.int64))
        with np.errstate(divide="ignore"):
            self._inv_rest_det = np.where(self.rest_det > 0, 1.0 / self.rest_det, np.nan)

    def __call__(self, points) -> ValidationReport:
        """Validate the tets over ``points``.

        Parameters
        ----------
        points : (n, 3) float64

        Returns
        -------
        ValidationReport

        Raises
        ------
        ValueError
            Wrong shape or dtype, or a tet the filter cannot decide has a NaN or infinite
            coordinate.
        """
        t_start = time.perf_counter()
        points = _check_points(points, self.n_points)
        tets = self.tets
        m = len(tets)
        n_chunks = _n_chunks(m)
        counts = np.zeros((n_chunks, 3), dtype=np.int64)
        mins = np.empty((n_chunks, 2), dtype=np.float64)
        signs = np.empty(m, dtype=np.int8)
        _validate_kernel(points, tets, self._inv_rest_det, signs, n_chunks, counts, mins)
        n_unknown, n_neg, n_zero = (int(x) for x in counts.sum(axis=0))
        n_big = 0
        if n_unknown:
            unknown = np.flatnonzero(signs == SIGN_UNKNOWN)
            try:
                n_big = _resolve_unknown(points, tets, signs, unknown)
            except ValueError:
                bad_v = np.flatnonzero(~np.isfinite(points).all(axis=1))
                raise ValueError(
                    f"{len(bad_v)} vertices have NaN or infinite coordinates (first: "
                    f"{bad_v[:5].tolist()}); the deformation blew up: lower the time step or "
                    "the field strength") from None
        # indices in the Morton order, mapped back to the mesh's tet order
        if n_unknown or n_neg:
            inverted = np.sort(self.order[np.flatnonzero(signs == -1)])
        else:
            inverted = np.empty(0, dtype=np.int64)
        if n_unknown or n_zero:
            degenerate = np.sort(self.order[np.flatnonzero(
                (signs == 0) | (signs == SIGN_ZERO_CERTIFIED))])
        else:
            degenerate = np.empty(0, dtype=np.int64)
        ok = len(inverted) == 0 and len(degenerate) == 0
        min_ratio = float(mins[:, 0].min())
        min_sj = float(mins[:, 1].min())
        bad_bounds = bad_centroid = None
        if not ok:
            min_ratio = min(min_ratio, 0.0)
            min_sj = min(min_sj, 0.0)
            bad = np.flatnonzero(signs != 1)
            corners = points[tets[bad]]  # (k, 4, 3)
            bad_bounds = np.stack([corners.min(axis=(0, 1)), corners.max(axis=(0, 1))])
            bad_centroid = corners.mean(axis=1).mean(axis=0)
        return ValidationReport(
            ok=ok, n_tets=m, n_inverted=len(inverted), n_degenerate=len(degenerate),
            inverted=inverted.astype(np.int64), degenerate=degenerate.astype(np.int64),
            min_volume_ratio=min_ratio, min_scaled_jacobian=min_sj, n_fallback=n_unknown,
            n_bigint=n_big, seconds=time.perf_counter() - t_start, bad_bounds=bad_bounds,
            bad_centroid=bad_centroid)


def validate(mesh, points=None) -> ValidationReport:
    """Decide exactly whether every tet of ``mesh`` is positively oriented at ``points``.

    A numba floating-point filter (Shewchuk's error bound) decides almost every tet; the rest go
    to exact expansion or integer arithmetic (:mod:`deformtet.predicates`). Quality measures are
    computed in the same pass. The rest volumes are computed once per mesh topology and cached with it
    (``TetMesh.topology_cache``).

    Parameters
    ----------
    mesh : TetMesh
    points : (n, 3) float64, optional
        Deformed positions; default ``mesh.points``.

    Returns
    -------
    ValidationReport
    """
    val = mesh.topology_cache("validator", Validator)
    return val(mesh.points if points is None else points)


# ============================================================================ continuous check
@nb.njit(cache=True, nogil=True)
def _det3(ax, ay, az, bx, by, bz, cx, cy, cz):
    return ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)


@nb.njit(cache=True, nogil=True)
def _cubic(c0, c1, c2, c3, s):
    return c0 + s * (c1 + s * (c2 + s * c3))


@nb.njit(cache=True, nogil=True)
def _first_root(c0, c1, c2, c3):
    """Smallest s in [0, 1] with p(s) <= 0 for p = c0 + c1 s + c2 s^2 + c3 s^3 (inf if none)."""
    if not c0 > 0.0:
        return 0.0 if c0 <= 0.0 else np.inf  # NaN -> inf
    # critical points: roots of 3 c3 s^2 + 2 c2 s + c1 in (0, 1)
    qa = 3.0 * c3
    qb = 2.0 * c2
    qc = c1
    # up to two critical points r1 <= r2 (2.0 = none), then the end point 1
    r1 = 2.0
    r2 = 2.0
    if qa == 0.0:
        if qb != 0.0:
            x = -qc / qb
            if 0.0 < x < 1.0:
                r1 = x
    else:
        disc = qb * qb - 4.0 * qa * qc
        if disc >= 0.0:
            sq = math.sqrt(disc)
            q = -0.5 * (qb + sq) if qb >= 0.0 else -0.5 * (qb - sq)
            x1 = q / qa
            x2 = qc / q if q != 0.0 else 2.0
            if not 0.0 < x1 < 1.0:
                x1 = 2.0
            if not 0.0 < x2 < 1.0:
                x2 = 2.0
            r1 = min(x1, x2)
            r2 = max(x1, x2)
    lo = 0.0
    for k in range(3):
        hi = r1 if k == 0 else (r2 if k == 1 else 1.0)
        if hi > 1.0:
            continue
        if _cubic(c0, c1, c2, c3, hi) <= 0.0:
            # p(lo) > 0 >= p(hi): bisect
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                if mid <= lo or mid >= hi:
                    break
                if _cubic(c0, c1, c2, c3, mid) <= 0.0:
                    hi = mid
                else:
                    lo = mid
            return hi
        lo = hi
    return np.inf


@nb.njit(cache=True, nogil=True, parallel=True)
def _first_zero_kernel(p0, p1, tets, out):
    m = tets.shape[0]
    for i in nb.prange(m):
        a = tets[i, 0]
        b = tets[i, 1]
        c = tets[i, 2]
        d = tets[i, 3]
        # edges e_k at s = 0 and their displacements f_k (edge at s is e_k + s f_k)
        e1x = p0[b, 0] - p0[a, 0]
        e1y = p0[b, 1] - p0[a, 1]
        e1z = p0[b, 2] - p0[a, 2]
        e2x = p0[c, 0] - p0[a, 0]
        e2y = p0[c, 1] - p0[a, 1]
        e2z = p0[c, 2] - p0[a, 2]
        e3x = p0[d, 0] - p0[a, 0]
        e3y = p0[d, 1] - p0[a, 1]
        e3z = p0[d, 2] - p0[a, 2]
        f1x = (p1[b, 0] - p1[a, 0]) - e1x
        f1y = (p1[b, 1] - p1[a, 1]) - e1y
        f1z = (p1[b, 2] - p1[a, 2]) - e1z
        f2x = (p1[c, 0] - p1[a, 0]) - e2x
        f2y = (p1[c, 1] - p1[a, 1]) - e2y
        f2z = (p1[c, 2] - p1[a, 2]) - e2z
        f3x = (p1[d, 0] - p1[a, 0]) - e3x
        f3y = (p1[d, 1] - p1[a, 1]) - e3y
        f3z = (p1[d, 2] - p1[a, 2]) - e3z
        # det(e1 + s f1, e2 + s f2, e3 + s f3) = c0 + c1 s + c2 s^2 + c3 s^3 (multilinearity)
        c0 = _det3(e1x, e1y, e1z, e2x, e2y, e2z, e3x, e3y, e3z)
        c1 = (_det3(f1x, f1y, f1z, e2x, e2y, e2z, e3x, e3y, e3z)
              + _det3(e1x, e1y, e1z, f2x, f2y, f2z, e3x, e3y, e3z)
              + _det3(e1x, e1y, e1z, e2x, e2y, e2z, f3x, f3y, f3z))
        c2 = (_det3(e1x, e1y, e1z, f2x, f2y, f2z, f3x, f3y, f3z)
              + _det3(f1x, f1y, f1z, e2x, e2y, e2z, f3x, f3y, f3z)
              + _det3(f1x, f1y, f1z, f2x, f2y, f2z, e3x, e3y, e3z))
        c3 = _det3(f1x, f1y, f1z, f2x, f2y, f2z, f3x, f3y, f3z)
        out[i] = _first_root(c0, c1, c2, c3)


def first_zero_volume_time(points0, points1, tets, *, per_tet: bool = False):
    """First time in [0, 1] at which a tet's volume reaches zero, vertices moving on lines.

    With ``p(s) = (1 - s) points0 + s points1`` the signed volume of a tet is a cubic in ``s``;
    its coefficients come from the edge vectors and their displacements (multilinearity of the
    determinant). The cubic is split at its critical points into monotone pieces and the first
    piece whose end is <= 0 is bisected to float precision. Float64 arithmetic (not exact): a
    tet that only touches zero volume tangentially may or may not be reported.

    Parameters
    ----------
    points0, points1 : (n, 3) float64
        Positions at the two frames.
    tets : (m, 4) int
    per_tet : bool
        Return the time of every tet instead of the minimum.

    Returns
    -------
    (s, tet) : (float, int)
        When ``per_tet`` is False: the earliest parameter (``inf`` if no tet reaches zero
        volume in [0, 1]) and the tet that does (-1 if none). A tet already flat or inverted at
        ``points0`` gives 0.
    s : (m,) float64
        When ``per_tet`` is True: each tet's earliest parameter, ``inf`` where none.
    """
    p0 = np.ascontiguousarray(points0, dtype=np.float64)
    p1 = np.ascontiguousarray(points1, dtype=np.float64)
    tets = np.ascontiguousarray(tets)
    if p0.ndim != 2 or p0.shape[1] != 3 or p1.shape != p0.shape:
        raise ValueError(f"points0 and points1 must both have shape (n, 3), got {p0.shape} and "
                         f"{p1.shape}")
    if tets.ndim != 2 or tets.shape[1] != 4:
        raise ValueError(f"tets must have shape (m, 4), got {tets.shape}")
    if tets.dtype not in (np.int32, np.int64):
        tets = tets.astype(np.int64)
    if len(tets) and (tets.min() < 0 or tets.max() >= len(p0)):
        raise ValueError("tets index points out of range")
    out = np.empty(len(tets), dtype=np.float64)
    if len(tets):
        _first_zero_kernel(p0, p1, tets, out)
    if per_tet:
        return out
    if len(out) == 0:
        return math.inf, -1
    k = int(np.argmin(out))
    return (float(out[k]), k) if math.isfinite(out[k]) else (math.inf, -1)

"""Integrate points through a field: RK4 with step control, or splitting for ABC shears.

Step control. Unless ``n_steps`` is given, the step ``h`` satisfies ``|h| * Jb <= cfl`` (default
0.5), where ``Jb`` bounds ``|grad v|_F`` over the current points and over the time window ahead
(:meth:`Field.jacobian_bound`: each term's largest time factor on the window times its Jacobian
at the points; a term whose center moves contributes its sup over space). ``|grad v|`` is the
rate at which neighbouring points separate, so ``h * Jb`` is the dimensionless step that both
accuracy and stability depend on. The bound is re-estimated every ``CHUNK`` steps at the moved
points. ``max_step`` caps ``h`` further (a huge ``max_step`` is simply sub-stepped).

Stability. Classical RK4 is stable for ``h * lambda`` inside a region reaching about 2.79 on
the negative real axis and ``2 sqrt 2 = 2.83`` on the imaginary axis, but long before that it
stops being a deformation: for a rotation each step scales volumes by ``1 - theta^6 / 72 +
theta^8 / 576`` (``theta = h omega``), 0.81 at ``theta = 1.67``. A requested ``n_steps`` or
``cfl`` that gives ``h * Jb > RK4_STABILITY_LIMIT = 1.0`` is therefore refused with a ValueError
naming the smallest acceptable ``n_steps`` (``Jb`` bounds the spectral radius from above, so the
refused steps include every unstable one).

Splitting (``method="split"`` order 2 Strang, ``"split4"`` order 4 Yoshida triple jump, H.
Yoshida, "Construction of higher order symplectic integrators", Phys. Lett. A 150 (1990)):
for a sum of ABC fields every shear ``x -> x + h g(n . x)`` (``g`` orthogonal to ``n``) is the
exact flow of one part and has unit Jacobian determinant, so the composition is volume
preserving and, being symmetric, exactly reversible in exact arithmetic.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from .base import Field, as_points, use_parallel

#: largest accepted ``|h| * |grad v|_F`` for RK4. Its stability limits are 2.79 and 2.83; for a
#: rotation (``|J|_F = sqrt 2 omega``) 1.0 is ``theta = 0.71``, a volume loss of 0.17% per step,
#: while ``theta = 1.67`` (stable) already loses 19% per step.
RK4_STABILITY_LIMIT = 1.0
#: steps between two re-estimates of the Jacobian bound
CHUNK = 32

_METHODS = {"rk4": 4, "split": 2, "split4": 4}


@dataclass(frozen=True)
class AdvectResult:
    """What :func:`advect` did.

    Attributes
    ----------
    points : (n, 3) float64
        The advected points.
    n_steps : int
        Integrator steps taken (each RK4 step is 4 field evaluations per point).
    n_bound_evals : int
        How many times the Jacobian bound was estimated over the points.
    h_min, h_max : float
        Smallest and largest step size (absolute), 0 when no step was needed.
    jacobian_bound : float
        Largest Jacobian bound seen.
    max_courant : float
        Largest ``|h| * bound`` over the steps (<= cfl under automatic control).
    method : str
    """

    points: np.ndarray
    n_steps: int
    n_bound_evals: int
    h_min: float
    h_max: float
    jacobian_bound: float
    max_courant: float
    method: str


def _run(field, method, x, t, h, n, parallel):
    out = np.empty_like(x)
    prog = field.program
    if method == "rk4":
        par = use_parallel(4 * n * len(x) * len(prog.kinds), parallel)
        run = K.rk4_batch if par else K.rk4_serial
        run(prog.kinds, prog.offsets, prog.data, x, float(t), float(h), int(n), out)
    else:
        par = use_parallel(n * len(x) * len(prog.kinds), parallel)
        run = K.split_batch if par else K.split_serial
        run(prog.offsets, prog.data, x, float(h), int(n), _METHODS[method], out)
    return out


#: At most this many RK4 steps per call: a field needing more to follow one span of time is far
#: beyond what a frame can show (the shipped scenes take 1-3 steps per frame), and would run
#: practically forever (a strength of 1e308 asks for about 1e308 steps).
MAX_STEPS = 100_000


def _too_strong(field, x, t0, t1, jb, n_steps, cfl) -> str:
    """The error message of a field too strong for automatic step control."""
    strength = max((abs(t.strength) for t in field.terms), default=0.0)
    name = repr(field)
    if len(name) > 80:
        name = type(field).__name__
    what = (f"its Jacobian bound |grad v| is not finite ({jb})" if n_steps is None else
            f"following it would take about {n_steps:.3g} RK4 steps (|h| |grad v| <= {cfl}, "
            f"with |grad v| up to {jb:.3g}), more than MAX_STEPS = {MAX_STEPS:,}")
    return (f"field {name} (largest term strength {strength:.3g}) is too strong to advect "
            f"{len(x)} points from t={t0:g} to t={t1:g}: {what}. Lower the field's strength, "
            "or split the time span into more frames")


def advect(field: Field, points, t0, t1, *, method="rk4", max_step=None, cfl=0.5,
           n_steps=None, return_info=False, parallel=None):
    """Move points along the field from time ``t0`` to ``t1``.

    Parameters
    ----------
    field : Field
    points : (n, 3) float64
        Not modified.
    t0, t1 : float
        Start and end time (``t1 < t0`` integrates backwards).
    method : {"rk4", "split", "split4"}
        RK4 for any field; Strang (2nd order) or Yoshida (4th order) splitting for sums of ABC
        flows (``field.is_shear_sum``), volume-preserving and reversible.
    max_step : float, optional
        Upper bound on ``|h|`` (a huge value is sub-stepped, never taken as is).
    cfl : float, default 0.5
        Automatic control keeps ``|h| * |grad v| <= cfl``; at most ``RK4_STABILITY_LIMIT``.
    n_steps : int, optional
        Exactly this many uniform steps (for convergence studies). Refused for RK4 when
        ``|h| * |grad v|`` would exceed ``RK4_STABILITY_LIMIT``.
    return_info : bool, default False
        Return an :class:`AdvectResult` instead of the points.
    parallel : bool, optional
        Run the kernels on all cores (default: only for batches large enough to pay
        for a parallel launch, ``fields.base.PARALLEL_MIN_WORK`` point-evaluations).

    Returns
    -------
    points : (n, 3) float64, or AdvectResult when ``return_info``

    Raises
    ------
    ValueError
        Bad shapes or values, a method the field does not support, or a step beyond the RK4
        stability limit.
    """
    if not isinstance(field, Field):
        raise ValueError(f"field must be a fields.Field, got {type(field).__name__}")
    if method not in _METHODS:
        raise ValueError(f"method must be one of {sorted(_METHODS)}, got {method!r}")
    x = as_points(points)
    t0 = float(t0)
    t1 = float(t1)
    if not (math.isfinite(t0) and math.isfinite(t1)):
        raise ValueError(f"t0 and t1 must be finite, got {t0}, {t1}")
    cfl = float(cfl)
    if not (0.0 < cfl <= RK4_STABILITY_LIMIT):
        raise ValueError(f"cfl must be in (0, {RK4_STABILITY_LIMIT}] (RK4 steps with h |grad v| "
                         f"beyond that are inaccurate, and unstable beyond ~2.8), got {cfl}")
    if max_step is not None:
        max_step = float(max_step)
        if not max_step > 0.0:
            raise ValueError(f"max_step must be positive, got {max_step}")
    if method != "rk4" and not field.is_shear_sum:
        raise ValueError(f"method={method!r} integrates sums of ABC flows only (no ramps, "
                         "envelopes or moving centers); use method='rk4' for this field")

    def result(p, n, nb, hs, jb, courant):
        if not return_info:
            return p
        return AdvectResult(p, int(n), int(nb), float(min(hs)) if hs else 0.0,
                            float(max(hs)) if hs else 0.0, float(jb), float(courant), method)

    span = t1 - t0
    if len(x) == 0 or span == 0.0 or field.is_zero or not field.terms:
        return result(x.copy(), 0, 0, [], 0.0, 0.0)

    if n_steps is not None:
        n = int(n_steps)
        if n < 1 or n != n_steps:
            raise ValueError(f"n_steps must be a positive integer, got {n_steps}")
        h = span / n
        jb = field.jacobian_bound(x, t0, t1, parallel=parallel)
        if method == "rk4" and abs(h) * jb > RK4_STABILITY_LIMIT:
            need = math.ceil(abs(span) * jb / RK4_STABILITY_LIMIT)
            raise ValueError(
                f"n_steps={n} gives |h| * |grad v| = {abs(h) * jb:.3g}, beyond RK4's step "
                f"limit ({RK4_STABILITY_LIMIT}, stability is lost near 2.8); use n_steps >= {need}, or leave n_steps=None "
                "for automatic step control")
        if max_step is not None and abs(h) > max_step * (1 + 1e-12):
            raise ValueError(f"n_steps={n} gives |h| = {abs(h):.3g} > max_step={max_step}; "
                             "give one or the other")
        return result(_run(field, method, x, t0, h, n, parallel), n, 1, [abs(h)], jb, abs(h) * jb)

    sign = 1.0 if span > 0 else -1.0
    tiny = 1e-12
    t = t0
    steps = 0
    n_bound = 0
    hs = []
    jb_max = 0.0
    courant = 0.0
    h_prev = None
    while True:
        remaining = abs(t1 - t)
        if remaining <= tiny * abs(span):
            break
        window = remaining if h_prev is None else min(remaining, CHUNK * h_prev)
        for _ in range(3):  # the bound must cover at least the first step
            jb = field.jacobian_bound(x, t, t + sign * window, parallel=parallel)
            n_bound += 1
            if not math.isfinite(jb):
                raise ValueError(_too_strong(field, x, t0, t1, jb, None, cfl))
            h_cap = cfl / jb if jb > 0.0 else remaining
            if max_step is not None:
                h_cap = min(h_cap, max_step)
            n_left = max(1, math.ceil(remaining / h_cap * (1 - tiny)))
            h = remaining / n_left  # uniform steps over the rest, each <= h_cap
            if h <= window * (1 + tiny):
                break
            window = h
        jb_max = max(jb_max, jb)
        if steps + n_left > MAX_STEPS:
            raise ValueError(_too_strong(field, x, t0, t1, jb, steps + n_left, cfl))
        n = max(1, min(n_left, CHUNK, math.floor(window / h * (1 + tiny))))
        t_end = t1 if n == n_left else t + sign * n * h
        h_signed = (t_end - t) / n
        x = _run(field, method, x, t, h_signed, n, parallel)
        steps += n
        hs.append(abs(h_signed))
        courant = max(courant, abs(h_signed) * jb)
        h_prev = abs(h_signed) if jb > 0.0 else None
        t = t_end
    return result(x, steps, n_bound, hs, jb_max, courant)

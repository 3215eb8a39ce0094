"""The field interface: sums of parameter records evaluated by one numba kernel.

A :class:`Field` is an immutable tuple of :class:`Term` records. Each term is one analytic
divergence-free velocity (a rotation, a tool, a flow) with a strength, a clock, time envelopes
and spatial ramps. Sums, scalar multiples, time envelopes, retiming and ramps all return new
fields, and every one of them is still divergence-free:

- ``f + g``, ``f - g``, ``a * f``: linear combinations of divergence-free fields;
- ``f.modulated(env)``: ``env(t) * v(x, t)``; a scalar function of time only keeps div v = 0;
- ``f.retimed(rate, shift)``: ``rate * v(x, rate * (t - shift))``: the same paths, played
  ``rate`` times faster, starting at ``shift``;
- ``f.ramped(ramp, ...)``: every term's potential (``p`` in ``grad p x grad q``, or the vector
  potential ``A`` in ``curl A``) is multiplied by the ramp ``phi(x)``. Multiplying the VELOCITY by
  ``phi`` would add ``grad phi . v`` to the divergence; multiplying the potential does not.

``Field.program`` is the flat ``(kinds, offsets, data)`` record the kernels in
:mod:`fields._kernels` read (see there for the layout).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import _kernels as K

#: batches with fewer point-evaluations than this run serially (a parallel launch costs more)
PARALLEL_MIN_WORK = 100_000


def use_parallel(work: int, parallel=None) -> bool:
    """Whether to run a batch of ``work`` point-evaluations in parallel (None = automatic)."""
    if parallel is None:
        return work >= PARALLEL_MIN_WORK
    return bool(parallel)


# ---------------------------------------------------------------------------------- validation
def _vec3(value, name, *, unit=False):
    try:
        a = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be 3 numbers, got {value!r}") from exc
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    if unit:
        n = float(np.linalg.norm(a))
        if n == 0.0:
            raise ValueError(f"{name} must be a nonzero vector, got {value!r}")
        a = a / n
    return a


def _positive(value, name):
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return v


def _finite(value, name):
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return v


def frame_from_axis(axis) -> np.ndarray:
    """A right-handed orthonormal frame (3, 3) whose third row is ``axis`` (normalised).

    The identity for ``axis = (0, 0, 1)``.
    """
    a = _vec3(axis, "axis", unit=True)
    seed = np.zeros(3)
    seed[int(np.argmin(np.abs(a)))] = 1.0
    r0 = seed - seed.dot(a) * a
    r0 /= np.linalg.norm(r0)
    r1 = np.cross(a, r0)
    return np.array([r0, r1, a])


def frame_from_two(first, second, name_first="axis", name_second="direction") -> np.ndarray:
    """Right-handed frame with row 0 = ``first`` and row 1 = ``second`` made orthogonal to it."""
    u = _vec3(first, name_first, unit=True)
    d = _vec3(second, name_second)
    d = d - d.dot(u) * u
    n = float(np.linalg.norm(d))
    if n < 1e-12 * max(1.0, float(np.linalg.norm(second))):
        raise ValueError(f"{name_second} must not be parallel to {name_first}")
    d /= n
    return np.array([u, d, np.cross(u, d)])


def as_points(points, name="points") -> np.ndarray:
    """Check and convert to a C-contiguous (n, 3) float64 array of finite values."""
    try:
        p = np.ascontiguousarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an (n, 3) array of numbers") from exc
    if p.ndim == 1 and p.shape == (3,):
        p = p.reshape(1, 3)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError(f"{name} contain NaN or inf; remove or fix those points first")
    if not p.flags.writeable:
        # the kernels have explicit signatures for writable arrays; never write to the input
        p = p.copy()
    return p


# ---------------------------------------------------------------------------------- envelopes
@dataclass(frozen=True)
class Envelope:
    """A scalar function of time multiplying a field (base class; use the subclasses)."""

    kind: int = 0
    params: tuple = (0.0, 0.0, 0.0)
    #: the envelope is evaluated at ``u = time_scale * t + time_offset``
    time_scale: float = 1.0
    time_offset: float = 0.0

    def record(self) -> np.ndarray:
        p = list(self.params) + [0.0] * (3 - len(self.params))
        return np.array([self.kind, self.time_scale, self.time_offset, *p], dtype=np.float64)

    def __call__(self, t):
        """Value at time(s) ``t`` (numpy, for plots and tests)."""
        t = np.asarray(t, dtype=np.float64)
        rec = self.record()
        out = np.array([K._env_value(rec, 0, float(ti)) for ti in t.reshape(-1)])
        return out.reshape(t.shape)

    def _retimed(self, rate, shift):
        return dataclasses.replace(self, time_scale=self.time_scale * rate,
                                   time_offset=self.time_offset - self.time_scale * rate * shift)


def TimeReversal(period=3.0) -> Envelope:
    """``cos(pi t / T)``: the LeVeque (1996) time reversal.

    For ANY spatial field ``u``, the flow of ``cos(pi t / T) u(x)`` is the flow of ``u`` for the
    elapsed "time" ``(T / pi) sin(pi t / T)``, which is zero again at ``t = T``: every point
    returns exactly to its start.
    """
    return Envelope(K.E_COS, (_positive(period, "period"), 0.0, 0.0))


def Sine(period=1.0, phase=0.0) -> Envelope:
    """``sin(2 pi t / period + phase)`` (an oscillation; zero mean displacement per period)."""
    return Envelope(K.E_SIN, (_positive(period, "period"), _finite(phase, "phase"), 0.0))


def Window(start=0.0, stop=1.0, ramp=0.1) -> Envelope:
    """0 before ``start``, a quintic rise over ``ramp``, 1, a quintic fall ending at ``stop``.

    C2 in time, so a field switched on and off with it stays smooth along every path.
    """
    start = _finite(start, "start")
    stop = _finite(stop, "stop")
    ramp = float(ramp)
    if not stop > start:
        raise ValueError(f"Window needs stop > start, got start={start}, stop={stop}")
    if not (0.0 <= ramp <= 0.5 * (stop - start)):
        raise ValueError(f"Window ramp must be in [0, (stop - start) / 2], got {ramp}")
    return Envelope(K.E_WINDOW, (start, stop, ramp))


# ---------------------------------------------------------------------------------- ramps
@dataclass(frozen=True)
class Ramp:
    """A smooth scalar ``phi(x)`` in [0, 1] multiplying a field's potential (see subclasses)."""

    kind: int
    params: tuple

    def record(self) -> np.ndarray:
        p = list(self.params) + [0.0] * (K.RAMP_SIZE - 1 - len(self.params))
        return np.array([self.kind, *p], dtype=np.float64)


def BoxRamp(lo=(-1.0, -1.0, -1.0), hi=(1.0, 1.0, 1.0), width=0.25) -> Ramp:
    """``phi = prod_i S(d_i / width)``, ``d_i`` the distance to the nearer face along axis i.

    ``S`` is the quintic smoothstep, so ``phi`` is C2, 1 deeper than ``width`` inside the box and
    0 on and outside its faces: a ramped field and its Jacobian vanish on the box, which keeps
    a domain box (and its corners) fixed. ``width`` must be at most half the smallest side.
    """
    lo = _vec3(lo, "lo")
    hi = _vec3(hi, "hi")
    width = _positive(width, "width")
    if not (hi > lo).all():
        raise ValueError(f"BoxRamp needs hi > lo on every axis, got lo={lo}, hi={hi}")
    if width > 0.5 * float((hi - lo).min()):
        raise ValueError(f"BoxRamp width {width} exceeds half the smallest side "
                         f"{0.5 * float((hi - lo).min())}; use a smaller width")
    return Ramp(K.R_BOX, (*lo, *hi, width))


def SphereRamp(center=(0.0, 0.0, 0.0), radius=0.5, width=0.1, solid=False) -> Ramp:
    """``phi = S(| |x - c| - R | / width)``: zero on the sphere ``|x - c| = R``.

    With ``solid=True`` phi is 0 everywhere inside the sphere (a fixed obstacle), rising to 1 at
    distance ``width`` outside. ``width`` must be smaller than ``radius``.
    """
    c = _vec3(center, "center")
    radius = _positive(radius, "radius")
    width = _positive(width, "width")
    if not width < radius:
        raise ValueError(f"SphereRamp width {width} must be smaller than radius {radius}")
    return Ramp(K.R_SPHERE, (*c, radius, width, 1.0 if solid else 0.0))


def PlaneRamp(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), width=0.1) -> Ramp:
    """``phi = S(|n . (x - point)| / width)``: zero on the plane."""
    p = _vec3(point, "point")
    n = _vec3(normal, "normal", unit=True)
    return Ramp(K.R_PLANE, (*p, *n, _positive(width, "width")))


# ---------------------------------------------------------------------------------- terms
@dataclass(frozen=True)
class Term:
    """One analytic velocity term (see :mod:`fields._kernels` for the record layout)."""

    kind: int
    strength: float = 1.0
    center: tuple = (0.0, 0.0, 0.0)
    length: float = 1.0
    frame: tuple = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    params: tuple = ()
    center_velocity: tuple = (0.0, 0.0, 0.0)
    #: internal clock tau = rate * t + tau0; rate also multiplies the velocity
    rate: float = 1.0
    tau0: float = 0.0
    envelopes: tuple = ()
    ramps: tuple = ()
    #: sup over space of the unit-strength Jacobian (Frobenius), -1 when unknown
    jmax: float = -1.0

    def record(self) -> np.ndarray:
        head = np.zeros(K.HEADER)
        head[0] = self.strength
        head[1] = self.rate
        head[2] = self.tau0
        head[3] = len(self.envelopes)
        head[4] = len(self.ramps)
        head[5] = self.jmax
        head[6:9] = self.center
        head[9:12] = self.center_velocity
        head[12] = self.length
        head[13:22] = self.frame
        parts = [head] + [e.record() for e in self.envelopes] + [r.record() for r in self.ramps]
        parts.append(np.asarray(self.params, dtype=np.float64).reshape(-1))
        return np.concatenate(parts)

    @property
    def moving(self) -> bool:
        return any(c != 0.0 for c in self.center_velocity)


class FieldProgram(NamedTuple):
    """The flat record read by the numba evaluator ``fields._kernels.eval_point``."""

    kinds: np.ndarray    # (m,) int64
    offsets: np.ndarray  # (m + 1,) int64
    data: np.ndarray     # (k,) float64


def _program(terms) -> FieldProgram:
    recs = [t.record() for t in terms]
    kinds = np.array([t.kind for t in terms], dtype=np.int64)
    offsets = np.zeros(len(recs) + 1, dtype=np.int64)
    if recs:
        offsets[1:] = np.cumsum([len(r) for r in recs])
        data = np.concatenate(recs)
    else:
        data = np.zeros(1)
    return FieldProgram(kinds, offsets, np.ascontiguousarray(data))


def _sample_jmax(term: Term, n=20000, seed=12345) -> float:
    """Estimate sup_x |J|_F of a unit-strength compact term by dense sampling (x 1.25 margin)."""
    t = dataclasses.replace(term, strength=1.0, rate=1.0, tau0=0.0, envelopes=(), ramps=(),
                            center=(0.0, 0.0, 0.0), center_velocity=(0.0, 0.0, 0.0),
                            length=1.0, frame=tuple(np.eye(3).reshape(-1)))
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = np.linspace(0.0, 1.0, n) ** (1.0 / 3.0)
    pts = d * r[:, None]
    prog = _program([t])
    v = np.empty((n, 3))
    J = np.empty((n, 3, 3))
    K.eval_serial(prog.kinds, prog.offsets, prog.data, pts, 0.0, True, v, J)
    return 1.25 * float(np.sqrt((J ** 2).sum(axis=(1, 2))).max())


# ---------------------------------------------------------------------------------- fields
class Field:
    """A divergence-free velocity field ``v(x, t)``: a sum of analytic terms.

    Build one from the classes in :mod:`fields` (``Rotation``, ``Translate``, ``LeVeque``, ...)
    and combine them with ``+``, ``-``, ``*`` (by a number), :meth:`modulated`, :meth:`retimed`
    and :meth:`ramped`. ``Field()`` is the zero field.

    Units: ``strength`` is a RATE (1 / time) for every shipped field: the Jacobian of a
    unit-radius, unit-strength field is of order 1 and scales like ``strength``; velocities scale
    like ``strength * radius``. Scaling a scene (points, centers, radii) by any factor therefore
    scales the motion by the same factor and leaves step counts unchanged.
    """

    #: Methods a subclass may not override: every evaluation (``fields.advect``, the Jacobian
    #: bound of the step control, the scene checks) reads the field's terms through one
    #: compiled kernel, so an overridden ``velocity`` would be ignored without a word.
    _EVALUATORS = ("velocity", "jacobian", "velocity_jacobian", "jacobian_bound", "program")

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        own = [name for name in Field._EVALUATORS if name in cls.__dict__]
        if own:
            raise TypeError(
                f"{cls.__name__} overrides {', '.join(own)}: a fields.Field is evaluated from "
                "its terms by one compiled kernel (by fields.advect and the step control), so an "
                "overridden method would be ignored. Build your field from the shipped ones "
                "instead: sums, differences and multiples of fields, .modulated(envelope), "
                ".retimed(...), .ramped(ramp) (docs/fields.md, 'Your own field'); a subclass "
                "may add a constructor that does this")
        return None

    def __init__(self, terms=()):
        terms = tuple(terms)
        for t in terms:
            if not isinstance(t, Term):
                raise ValueError(f"a Field is built from Term records, got {type(t).__name__}")
        self._terms = terms
        self._program = None

    # ------------------------------------------------------------------ structure
    @property
    def terms(self) -> tuple:
        return self._terms

    @property
    def program(self) -> FieldProgram:
        """``(kinds, offsets, data)`` for the numba evaluator (built once, cached)."""
        if self._program is None:
            terms = list(self._terms)
            for i, t in enumerate(terms):
                if t.moving and t.jmax < 0:
                    terms[i] = dataclasses.replace(t, jmax=_sample_jmax(t))
            self._program = _program(terms)
        return self._program

    @property
    def is_zero(self) -> bool:
        """True when every term has strength 0 (the field is identically zero)."""
        return all(t.strength == 0.0 for t in self._terms)

    @property
    def is_shear_sum(self) -> bool:
        """True when the field is a sum of ABC shears that the splitting integrator can take."""
        return bool(self._terms) and all(
            t.kind == K.K_ABC and not t.envelopes and not t.ramps and not t.moving
            for t in self._terms)

    def _map(self, fn) -> "Field":
        return Field(fn(t) for t in self._terms)

    # ------------------------------------------------------------------ algebra
    def __add__(self, other):
        if isinstance(other, (int, float)) and other == 0:
            return self
        if not isinstance(other, Field):
            return NotImplemented
        return Field(self._terms + other._terms)

    def __radd__(self, other):  # sum([...]) starts from 0
        if isinstance(other, (int, float)) and other == 0:
            return self
        return NotImplemented

    def __neg__(self):
        return self * -1.0

    def __sub__(self, other):
        if not isinstance(other, Field):
            return NotImplemented
        return self + (-other)

    def __mul__(self, a):
        if isinstance(a, Field) or not np.isscalar(a) or isinstance(a, (str, bytes)):
            raise ValueError("a Field can only be multiplied by a number (sum fields with +)")
        a = _finite(a, "scale factor")
        return self._map(lambda t: dataclasses.replace(t, strength=t.strength * a))

    __rmul__ = __mul__

    def __truediv__(self, a):
        return self * (1.0 / _finite(a, "divisor"))

    def modulated(self, envelope: Envelope) -> "Field":
        """``envelope(t) * v(x, t)`` (see :func:`TimeReversal`, :func:`Sine`, :func:`Window`)."""
        if not isinstance(envelope, Envelope):
            raise ValueError("modulated() takes an Envelope (TimeReversal, Sine, Window)")
        return self._map(lambda t: dataclasses.replace(t, envelopes=t.envelopes + (envelope,)))

    def retimed(self, rate=1.0, shift=0.0) -> "Field":
        """``rate * v(x, rate * (t - shift))``: the same paths, ``rate`` times faster, from ``shift``.

        A negative rate plays the motion backwards.
        """
        rate = _finite(rate, "rate")
        shift = _finite(shift, "shift")
        if rate == 0.0:
            raise ValueError("rate must be nonzero (use 0 * field for a frozen field)")

        def one(t):
            return dataclasses.replace(
                t, rate=t.rate * rate, tau0=t.tau0 - t.rate * rate * shift,
                envelopes=tuple(e._retimed(rate, shift) for e in t.envelopes))
        return self._map(one)

    def ramped(self, *ramps: Ramp) -> "Field":
        """Multiply every term's POTENTIAL by the product of ``ramps`` (stays divergence-free).

        Use :func:`BoxRamp` on the domain box so a global flow leaves the box fixed.
        """
        for r in ramps:
            if not isinstance(r, Ramp):
                raise ValueError("ramped() takes Ramp records (BoxRamp, SphereRamp, PlaneRamp)")
        return self._map(lambda t: dataclasses.replace(t, ramps=t.ramps + tuple(ramps)))

    # ------------------------------------------------------------------ evaluation
    def velocity(self, x, t=0.0) -> np.ndarray:
        """Velocity at points ``x``.

        Parameters
        ----------
        x : (n, 3) float64
        t : float

        Returns
        -------
        v : (n, 3) float64
        """
        return self._eval(x, t, False)[0]

    def jacobian(self, x, t=0.0) -> np.ndarray:
        """Analytic Jacobian ``J[i, a, b] = d v_a / d x_b`` at points ``x``, (n, 3, 3) float64."""
        return self._eval(x, t, True)[1]

    def velocity_jacobian(self, x, t=0.0):
        """Both at once: ``(v (n, 3), J (n, 3, 3))``."""
        return self._eval(x, t, True)

    def divergence(self, x, t=0.0) -> np.ndarray:
        """Trace of the analytic Jacobian, (n,) float64 (zero up to rounding)."""
        return np.trace(self.jacobian(x, t), axis1=1, axis2=2)

    def _eval(self, x, t, want_j):
        pts = as_points(x, "x")
        t = _finite(t, "t")
        n = len(pts)
        v = np.zeros((n, 3))
        J = np.zeros((n, 3, 3)) if want_j else np.zeros((1, 3, 3))
        prog = self.program
        if n and len(prog.kinds):
            run = K.eval_batch if use_parallel(n * len(prog.kinds)) else K.eval_serial
            run(prog.kinds, prog.offsets, prog.data, pts, t, want_j, v, J)
        return v, (J if want_j else None)

    def jacobian_bound(self, x, t0=0.0, t1=None, *, parallel=None) -> float:
        """An estimate of ``max |J(x_i, t)|_F`` over the points and t in [t0, t1].

        Sum over terms of the term's largest time factor on the interval times its Jacobian
        norm at the points (at ``t0``); a term whose center moves contributes its sup over all
        space instead. Used by :func:`fields.advect` for step control.
        """
        pts = as_points(x, "x")
        t1 = t0 if t1 is None else t1
        ta, tb = min(t0, t1), max(t0, t1)
        prog = self.program
        if not len(pts) or not len(prog.kinds):
            return 0.0
        out = np.empty(len(pts))
        par = use_parallel(3 * len(pts) * len(prog.kinds), parallel)
        run = K.jacobian_bound_batch if par else K.jacobian_bound_serial
        run(prog.kinds, prog.offsets, prog.data, pts, float(ta), float(tb), out)
        return float(out.max())

    def __repr__(self):
        names = {v: k[2:].lower() for k, v in vars(K).items() if k.startswith("K_")}
        parts = [f"{t.strength:g}*{names.get(t.kind, t.kind)}" for t in self._terms]
        return f"{type(self).__name__}({' + '.join(parts) or '0'})"

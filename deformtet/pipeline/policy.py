"""The inversion policy: what the animation does when a frame's advection would invert tets.

:func:`advance_frame` (or :class:`InversionPolicy`) wraps one advection step of the animation
with the exact validation (``deformtet.exact.validate``) and decides what happens when tets
invert: stop with a clear error, retry with smaller steps, or rebuild the mesh.  A mesh it
returns has always been validated: nothing is rendered from an invalid mesh.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field as dc_field
from typing import Callable

import numpy as np

from ..exact.validate import ValidationReport, first_zero_volume_time, validate

#: The inversion policies :class:`InversionPolicy` accepts.
POLICIES = ("stop", "substep", "rebuild")


class InvalidFrameError(RuntimeError):
    """A frame that must not be rendered (inverted tets, or a deformation that blew up)."""

    def __init__(self, message, *, frame=None, time=None, t0=None, field=None):
        super().__init__(message)
        self.frame = frame
        self.time = time
        self.t0 = t0
        self.field = field


class InvertedMeshError(InvalidFrameError):
    """Tets inverted (or collapsed) during a frame's advection.

    Attributes
    ----------
    frame, time, t0, field
        Which frame, its time, the previous (valid) time, and the field's name.
    report : ValidationReport
        The failed validation (offending tets, their bounding box and centroid).
    cause : str
        ``"deformation"`` (policy stop), ``"resolution"`` (the same tets invert with smaller
        steps), ``"integration"`` (the offending tets change with the step size) or
        ``"rebuild"`` (a freshly rebuilt mesh inverts too).
    n_substeps : int
        Substeps of the last attempt.
    first_zero_time : float
        Earliest time in [t0, time] at which an offending tet reaches zero volume, assuming its
        vertices move on straight lines between the two frames (inf if not found).
    """

    def __init__(self, message, *, report, cause, n_substeps, first_zero_time=math.inf,
                 **kw):
        super().__init__(message, **kw)
        self.report = report
        self.cause = cause
        self.n_substeps = n_substeps
        self.first_zero_time = first_zero_time


# ============================================================================ policy
@dataclass
class FrameStep:
    """What :func:`advance_frame` returns: a mesh that is valid at ``t1``.

    Attributes
    ----------
    mesh : TetMesh
        The mesh to render at ``t1`` (validated). A new topology when ``rebuilt``.
    report : ValidationReport
        Its validation.
    frame : int or None
    t0, t1 : float
    n_substeps : int
        Substeps of the advection that succeeded.
    n_retries : int
        Advections retried with more substeps during this frame.
    rebuilt : bool
        The mesh was rebuilt during this frame.
    advect_seconds, validate_seconds, rebuild_seconds : float
        Wall time spent in this frame (all attempts).
    notes : list of str
        What the policy did, for logs.
    """

    mesh: object
    report: ValidationReport
    frame: int | None
    t0: float
    t1: float
    n_substeps: int
    n_retries: int = 0
    rebuilt: bool = False
    advect_seconds: float = 0.0
    validate_seconds: float = 0.0
    rebuild_seconds: float = 0.0
    notes: list = dc_field(default_factory=list)


def field_name(field) -> str | None:
    """How messages name a field: its ``name``, else its repr when short and informative (such
    as ``Field(5*twist)`` for a combined or modulated field), else its type's name."""
    if field is None or isinstance(field, str):
        return field
    name = getattr(field, "name", None)
    if name:
        return str(name)
    r = repr(field)
    return r if len(r) <= 80 and not r.startswith("<") else type(field).__name__


class InversionPolicy:
    """What the animation does when a frame's advection inverts tets.

    Parameters
    ----------
    mode : {"stop", "substep", "rebuild"}
        ``"stop"`` (default): raise :class:`InvertedMeshError` naming the frame, time, field,
        how many tets and where, and what to do. ``"substep"``: retry the advection from the
        last valid frame with ``substep_factor`` times more substeps, up to ``max_substep_levels``
        times; if the same tets still invert the cause is the mesh resolution, and the error says
        so. ``"rebuild"``: call ``rebuild_fn`` on the last valid mesh (re-tetrahedralize the
        deformed surface), advect the new mesh and continue with the new topology; rebuilds and
        their time are counted.
    rebuild_fn : callable (mesh, t) -> TetMesh, optional
        Required for ``"rebuild"``. Called with the last valid mesh (its ``points`` at time
        ``t``); must return a new valid TetMesh of the same surfaces at those positions.
    max_substep_levels : int
        How many times ``"substep"`` multiplies the substeps.
    substep_factor : int
        Factor per level.
    rebuild_below_scaled_jacobian : float, optional
        With ``"rebuild"``: also rebuild (at the new, still valid frame) when the minimum scaled
        Jacobian drops below this, before anything inverts.
    same_tets_fraction : float
        ``"substep"`` calls the cause mesh resolution when at least this fraction of the tets
        inverted at the finest step also inverted at the first attempt.

    Attributes
    ----------
    n_frames, n_retries, n_substepped_frames, n_rebuilds : int
    rebuild_seconds, validate_seconds, advect_seconds : float
        Totals over every frame advanced with this policy.
    """

    def __init__(self, mode: str = "stop", rebuild_fn: Callable | None = None, *,
                 max_substep_levels: int = 4, substep_factor: int = 2,
                 rebuild_below_scaled_jacobian: float | None = None,
                 same_tets_fraction: float = 0.5):
        if mode not in POLICIES:
            raise ValueError(f"inversion policy must be one of {POLICIES}, got {mode!r}")
        if mode == "rebuild" and not callable(rebuild_fn):
            raise ValueError("policy 'rebuild' needs rebuild_fn(mesh, t) -> TetMesh that "
                             "re-tetrahedralizes mesh.surface() at its current points; pass it, "
                             "or use policy 'stop' or 'substep'")
        if int(max_substep_levels) < 1 or int(substep_factor) < 2:
            raise ValueError("max_substep_levels must be >= 1 and substep_factor >= 2")
        self.mode = mode
        self.rebuild_fn = rebuild_fn
        self.max_substep_levels = int(max_substep_levels)
        self.substep_factor = int(substep_factor)
        self.rebuild_below_scaled_jacobian = rebuild_below_scaled_jacobian
        self.same_tets_fraction = float(same_tets_fraction)
        self.n_frames = 0
        self.n_retries = 0
        self.n_substepped_frames = 0
        self.n_rebuilds = 0
        self.rebuild_seconds = 0.0
        self.validate_seconds = 0.0
        self.advect_seconds = 0.0

    def stats(self) -> dict:
        """Counters as a dict (for report.json)."""
        return {"policy": self.mode, "n_frames": self.n_frames, "n_retries": self.n_retries,
                "n_substepped_frames": self.n_substepped_frames, "n_rebuilds": self.n_rebuilds,
                "rebuild_seconds": self.rebuild_seconds,
                "validate_seconds": self.validate_seconds, "advect_seconds": self.advect_seconds}

    # ------------------------------------------------------------------ one attempt
    def _attempt(self, mesh, advect_fn, t0, t1, n_substeps, step, ctx):
        pin = mesh.points.view()
        pin.flags.writeable = False
        ta = time.perf_counter()
        out = advect_fn(pin, t0, t1, n_substeps)
        step.advect_seconds += time.perf_counter() - ta
        out = np.asarray(out)
        if out.shape != mesh.points.shape:
            raise ValueError(f"advect_fn returned shape {out.shape}, expected "
                             f"{mesh.points.shape}: it must map (n, 3) points to (n, 3) points")
        out = out.astype(np.float64, copy=False)
        nonfinite = ~np.isfinite(out).all(axis=1)
        if nonfinite.any():
            return out, None, int(nonfinite.sum())
        report = validate(mesh, out)
        step.validate_seconds += report.seconds
        return out, report, 0

    # ------------------------------------------------------------------ the frame
    def advance(self, mesh, advect_fn: Callable, t0: float, t1: float, *, frame=None,
                field=None, n_substeps: int = 1) -> FrameStep:
        """Advect ``mesh`` from ``t0`` to ``t1`` and return a validated mesh, or raise.

        Parameters
        ----------
        mesh : TetMesh
            Valid at ``t0`` (its ``points`` are the positions at ``t0``).
        advect_fn : callable (points_in, t0, t1, n_substeps) -> points_out
            ``points_in`` (n, 3) float64 (read-only) at ``t0``; returns (n, 3) positions at
            ``t1`` integrated with ``n_substeps`` steps.
        t0, t1 : float
        frame : int, optional
            Frame number, for messages.
        field : str or object, optional
            The field (or its name), for messages.
        n_substeps : int
            Substeps of the first attempt.

        Returns
        -------
        FrameStep

        Raises
        ------
        InvertedMeshError
            Tets invert and the policy cannot recover; raised before the frame is returned, so
            nothing of that frame can be rendered.
        InvalidFrameError
            The advection produced NaN or infinite positions.
        """
        if not callable(advect_fn):
            raise ValueError("advect_fn must be a callable (points_in, t0, t1, n_substeps) -> "
                             "points_out")
        if int(n_substeps) < 1:
            raise ValueError(f"n_substeps must be >= 1, got {n_substeps}")
        n_substeps = int(n_substeps)
        ctx = {"frame": frame, "time": float(t1), "t0": float(t0), "field": field_name(field)}
        step = FrameStep(mesh=mesh, report=None, frame=frame, t0=float(t0), t1=float(t1),
                         n_substeps=n_substeps)
        self.n_frames += 1
        try:
            return self._advance(mesh, advect_fn, float(t0), float(t1), n_substeps, step, ctx)
        finally:
            self.advect_seconds += step.advect_seconds
            self.validate_seconds += step.validate_seconds
            self.rebuild_seconds += step.rebuild_seconds

    def _advance(self, mesh, advect_fn, t0, t1, n, step, ctx):
        out, report, n_nonfinite = self._attempt(mesh, advect_fn, t0, t1, n, step, ctx)
        if report is not None and report.ok:
            return self._accept(mesh, out, report, n, step, ctx)
        first_report, first_n_nonfinite = report, n_nonfinite

        if self.mode == "substep":
            self.n_substepped_frames += 1
            nk = n
            for _ in range(self.max_substep_levels):
                nk *= self.substep_factor
                self.n_retries += 1
                step.n_retries += 1
                out, report, n_nonfinite = self._attempt(mesh, advect_fn, t0, t1, nk, step, ctx)
                if report is not None and report.ok:
                    step.notes.append(f"substepped: {n} -> {nk} substeps")
                    return self._accept(mesh, out, report, nk, step, ctx)
            if report is None:
                raise self._nonfinite_error(n_nonfinite, nk, ctx)
            if first_report is None:
                same = False
            else:
                bad_now = report.bad
                overlap = np.intersect1d(bad_now, first_report.bad).size
                same = overlap >= self.same_tets_fraction * max(1, bad_now.size)
            cause = "resolution" if same else "integration"
            raise self._inverted_error(mesh, out, report, nk, cause, ctx, n_first=n)

        if self.mode == "rebuild":
            ta = time.perf_counter()
            new_mesh = self.rebuild_fn(mesh, t0)
            dt = time.perf_counter() - ta
            step.rebuild_seconds += dt
            self.n_rebuilds += 1
            step.rebuilt = True
            step.notes.append(f"rebuilt at t = {t0:g} in {dt:.3f} s "
                              f"({getattr(new_mesh, 'n_tets', '?')} tets)")
            self._check_rebuilt(new_mesh, ctx)
            out, report, n_nonfinite = self._attempt(new_mesh, advect_fn, t0, t1, n, step, ctx)
            if report is not None and report.ok:
                return self._accept(new_mesh, out, report, n, step, ctx)
            if report is None:
                raise self._nonfinite_error(n_nonfinite, n, ctx)
            raise self._inverted_error(new_mesh, out, report, n, "rebuild", ctx)

        # stop
        if first_report is None:
            raise self._nonfinite_error(first_n_nonfinite, n, ctx)
        raise self._inverted_error(mesh, out, first_report, n, "deformation", ctx)

    def _check_rebuilt(self, new_mesh, ctx):
        if not hasattr(new_mesh, "tets") or not hasattr(new_mesh, "with_points"):
            raise ValueError("rebuild_fn must return a TetMesh, got "
                             f"{type(new_mesh).__name__}")
        rep = validate(new_mesh)
        if rep.ok:
            return rep
        raise InvertedMeshError(
            f"{_where_when(ctx)}: the rebuilt mesh is itself invalid ({rep.summary()}); "
            "rebuild_fn must return a positively oriented tetrahedralization",
            report=rep, cause="rebuild", n_substeps=0, **ctx)

    def _accept(self, mesh, out, report, n, step, ctx):
        new = mesh.with_points(out)
        step.mesh = new
        step.report = report
        step.n_substeps = n
        thr = self.rebuild_below_scaled_jacobian
        if self.mode == "rebuild" and thr is not None and report.min_scaled_jacobian < thr:
            ta = time.perf_counter()
            rebuilt = self.rebuild_fn(new, ctx["time"])
            dt = time.perf_counter() - ta
            step.rebuild_seconds += dt
            self.n_rebuilds += 1
            rep = self._check_rebuilt(rebuilt, ctx)
            step.validate_seconds += rep.seconds
            step.mesh, step.report, step.rebuilt = rebuilt, rep, True
            step.notes.append(
                f"rebuilt at t = {ctx['time']:g} (min scaled Jacobian "
                f"{report.min_scaled_jacobian:.3g} < {thr:g}) in {dt:.3f} s")
        return step

    # ------------------------------------------------------------------ messages
    def _nonfinite_error(self, k, n, ctx):
        return InvalidFrameError(
            f"{_where_when(ctx)}: the advection returned NaN or infinite positions for {k} "
            f"vertices (with {n} substeps); the integration blew up: lower the field strength "
            "or the time step between frames, or use more substeps", **ctx)

    def _inverted_error(self, mesh, out, report, n, cause, ctx, n_first=None):
        t_first = math.inf
        try:
            s, _ = first_zero_volume_time(mesh.points, out, np.asarray(mesh.tets)[report.bad])
            if math.isfinite(s):
                t_first = ctx["t0"] + s * (ctx["time"] - ctx["t0"])
        except Exception:  # diagnostics only
            pass
        what = (f"{report.n_inverted} of {report.n_tets} tets inverted and "
                f"{report.n_degenerate} collapsed to zero volume (min volume ratio "
                f"{report.min_volume_ratio:.3g}, min scaled Jacobian "
                f"{report.min_scaled_jacobian:.3g}), {report.where()}")
        when = ""
        if math.isfinite(t_first):
            when = (f" Moving on straight lines, the first of them reaches zero volume at "
                    f"t = {t_first:.6g}.")
        if cause == "resolution":
            why = (f" The same tets still invert with {n} substeps (first attempt: {n_first}), "
                   "so the time step is not the cause: the mesh resolution is. The tets there "
                   "are too large for how strongly the field shears them.")
            fix = (" Fix: refine the mesh in that region (smaller max tet volume or a finer "
                   "surface), lower the field strength, or use policy 'rebuild'.")
        elif cause == "integration":
            why = (f" With {n} substeps (first attempt: {n_first}) the offending tets change "
                   "with the step size, so the integration has not converged.")
            fix = (" Fix: use more substeps or a higher-order integrator, or lower the field "
                   "strength or the time between frames.")
        elif cause == "rebuild":
            why = (" A freshly rebuilt mesh inverts as well over this interval, so one frame "
                   "step deforms even well-shaped tets past inversion.")
            fix = (" Fix: lower the field strength or the time between frames (more frames), "
                   "or refine the mesh.")
        else:
            why = ""
            fix = (" The frame is not rendered. Fix: lower the field strength, refine the mesh "
                   "where the tets invert, or rerun with policy 'substep' (smaller steps) or "
                   "'rebuild' (re-tetrahedralize the deformed surface).")
        msg = f"{_where_when(ctx)}: {what}.{when}{why}{fix}"
        return InvertedMeshError(msg, report=report, cause=cause, n_substeps=n,
                                 first_zero_time=t_first, **ctx)


def _where_when(ctx) -> str:
    s = "frame" if ctx.get("frame") is None else f"frame {ctx['frame']}"
    s += f" (t = {ctx['time']:g}, advected from t = {ctx['t0']:g}"
    if ctx.get("field"):
        s += f", field {ctx['field']!r}"
    return s + ")"


def advance_frame(mesh, advect_fn: Callable, t0: float, t1: float, policy="stop",
                  rebuild_fn: Callable | None = None, *, frame=None, field=None,
                  n_substeps: int = 1) -> FrameStep:
    """Advect ``mesh`` from ``t0`` to ``t1``, validate it, and apply the inversion policy.

    Parameters
    ----------
    mesh : TetMesh
        Valid at ``t0``.
    advect_fn : callable (points_in, t0, t1, n_substeps) -> points_out
        ``points_in`` (n, 3) float64 read-only positions at ``t0``; returns (n, 3) positions at
        ``t1``.
    t0, t1 : float
    policy : {"stop", "substep", "rebuild"} or InversionPolicy
        Pass an :class:`InversionPolicy` to keep counters (rebuilds, retries, time) across
        frames.
    rebuild_fn : callable (mesh, t) -> TetMesh, optional
        For ``policy="rebuild"`` given as a string.
    frame : int, optional
    field : str or object, optional
        Named in error messages.
    n_substeps : int

    Returns
    -------
    FrameStep
        ``step.mesh`` is valid at ``t1``; render that.

    Raises
    ------
    InvertedMeshError, InvalidFrameError
        See :meth:`InversionPolicy.advance`.
    """
    if isinstance(policy, InversionPolicy):
        if rebuild_fn is not None:
            raise ValueError("pass rebuild_fn to InversionPolicy, not to advance_frame, when "
                             "policy is an InversionPolicy")
        pol = policy
    else:
        pol = InversionPolicy(policy, rebuild_fn)
    return pol.advance(mesh, advect_fn, t0, t1, frame=frame, field=field, n_substeps=n_substeps)

"""Time integration: accuracy against cost, on the tet meshes of shipped scenes.

Every frame the renderer moves ALL tet vertices through the scene's field with
:func:`fields.advect`; this part measures what the integrator's settings buy.

Tables
------
``rk4``
    Classical RK4 (W. Kutta, "Beitrag zur naeherungsweisen Integration totaler
    Differentialgleichungen", Z. Math. Phys. 46, 1901) with a fixed number of steps per frame
    (``n_steps=1, 2, 4, ...``; a step beyond ``fields.RK4_STABILITY_LIMIT`` is refused by
    ``fields.advect`` and recorded as a row with the error's message) and with the automatic
    step control at several ``cfl``. ``part="frame"``: every vertex of the scene's tet mesh
    through its first frame (the frame where the time envelope, and so the velocity, is
    largest); ``part="animation"``: frame by frame through the whole animation. Cases: the
    scene as shipped (``strength_scale=1``) and the same field scaled up until one step per
    frame is refused (``strength_scale`` a power of two giving ``dt |grad v|`` of about 1.2).
    Errors are against a converged reference (the row ``setting="reference"`` compares the two
    references, ``n_ref`` and ``2 n_ref`` steps per frame), relative to the diagonal of the
    mesh's bounding box, and in pixels at the camera's target distance (``err_px``).
    Columns: ``steps_per_frame`` (mean), ``courant`` (largest ``h |grad v|`` of a step, from
    the Jacobian bound), ``seconds_per_frame`` (median wall time of one frame's ``advect``,
    kernels warm), ``bound_seconds`` (one Jacobian bound over the points: ``advect`` computes
    it every frame, for a fixed ``n_steps`` too), ``evals_per_vertex_per_frame`` (4 per RK4
    step; the bound's one Jacobian evaluation comes on top), ``err_max`` / ``err_rms`` (the
    animation: over ~20 check frames), ``err_end`` (the last frame, where both scenes are back
    at rest and RK4's leading error cancels, see ``docs/fields.md``), ``order`` (log2 of the
    error ratio to ``n_steps / 2``, where both are above the reference's noise), the volume
    columns below, ``n_inverted`` (worst check frame), ``first_inversion_frame`` / ``_t``.
``inversion``
    The first frame at which a tet inverts (exact orientation,
    :func:`deformtet.exact.validate.validate`) with the field strength scaled up, for the
    default control and for a 10x smaller ``cfl``; ``first_zero_t`` is the first zero-volume
    time inside that frame, vertices moving on straight lines
    (:func:`deformtet.exact.validate.first_zero_volume_time`).
``split``
    A sum of ABC flows (the only fields splitting applies to) on a scene mesh's vertices:
    RK4 against Strang splitting (order 2; G. Strang, "On the construction and comparison of
    difference schemes", SIAM J. Numer. Anal. 5, 1968) and Yoshida's triple jump (order 4; H.
    Yoshida, Phys. Lett. A 150, 1990) of the exact shear flows, which is volume preserving
    (Feng Kang, Shang Zai-jiu, "Volume-preserving algorithms for source-free dynamical
    systems", Numer. Math. 71, 1995; R. McLachlan, G. Quispel, "Splitting methods", Acta
    Numerica 11, 2002) and, being symmetric, reversible (Hairer, Lubich, Wanner, "Geometric
    Numerical Integration", 2006). Per row: error, cost (field evaluations and seconds),
    volume drift of the tets and of the MAP (``det_dev``: ``max |det D(phi) - 1|`` of the
    integrator's map over the whole animation at sampled vertices, by fourth-order central
    differences (B. Fornberg, Math. Comp. 51, 1988); ``fd_floor`` is the difference between
    two difference steps, the measurement's own noise), and reversibility (forward through the
    animation, then back).
``equal_cost``
    The splitting errors interpolated (log-log) to the cost of each RK4 row, in field
    evaluations and in seconds.

Volume drift. A divergence-free flow preserves volume exactly, but a tet with straight edges
carried by a curved flow does not keep its volume (only the continuous map does): the drift of
the tets therefore has a mesh part (the drift of the converged reference, ``vol_ratio_maxdev``
of the ``reference`` rows) and an integration part (``vol_err_vs_ref``: ``|V - V_ref| / V_rest``
per tet). Only ``det_dev`` is the integrator's volume error alone.

The plots and the report's notes are drawn from these tables by
:mod:`deformtet.pipeline.study.integration_report`.

Levels: ``tiny`` uses a Kuhn-subdivided grid (a few seconds, for the tests); ``quick`` the
armadillo twist scene (every vertex for the frame and inversion parts, a random subsample of
500 tets and their vertices for the animation part) and the knot LeVeque scene (every
vertex), and an ABC flow on the knot mesh; ``full`` every vertex everywhere, longer sweeps, and
the ABC flow on the Armadillo mesh too.
"""
from __future__ import annotations

import itertools
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import fields

from . import integration_report as _report
from .common import StudyResult, check_level, median_seconds

__all__ = ["run"]

_ANIMATIONS = Path(__file__).resolve().parents[3] / "animations"

#: field evaluations (of the whole field) per step and per point; a splitting step applies
#: each of the 3 shears of an ABC term as a separate exact flow (one sine and one cosine, a
#: third of an ABC evaluation): Strang 2 * 3 - 1 = 5 shears, Yoshida three Strang steps
_EVALS_PER_STEP = {"rk4": 4.0, "split": 5.0 / 3.0, "split4": 5.0}

_LEVELS = {
    "tiny": dict(
        n_list=(1, 2, 4, 8, 16, 32), cfl_list=(1.0, 0.5, 0.25, 0.1), frame_ref=128,
        anim_n=(1, 2, 4), anim_cfl=(0.5,), anim_ref=16,
        split_n=(1, 2, 4, 8, 16), split_ref=64, det_sample=16,
        inv_scales=(1.0, 4.0, 16.0), inv_fine=0.05),
    "quick": dict(
        n_list=(1, 2, 4, 8, 16), cfl_list=(1.0, 0.5, 0.25, 0.1), frame_ref=32,
        anim_n=(1, 2, 4), anim_cfl=(0.5,), anim_ref=8, anim_tets=500,
        split_n=(1, 2, 4, 8, 16), split_ref=32, det_sample=32,
        inv_scales={"armadillo_twist": (1.0, 8.0, 16.0),
                    "knot_leveque": (1.0, 2.0, 4.0, 8.0)}, inv_fine=0.05),
    "full": dict(
        n_list=(1, 2, 4, 8, 16, 32), cfl_list=(1.0, 0.5, 0.25, 0.1, 0.05, 0.02), frame_ref=128,
        anim_n=(1, 2, 4), anim_cfl=(1.0, 0.5, 0.1), anim_ref=8, anim_tets=None,
        split_n=(1, 2, 4, 8, 16), split_ref=32, det_sample=64,
        inv_scales={"armadillo_twist": (1.0, 2.0, 4.0, 6.0, 8.0, 16.0),
                    "knot_leveque": (1.0, 1.5, 2.0, 4.0, 8.0)}, inv_fine=0.05),
}

#: the Courant number ``dt |grad v|`` of one step per frame that the stressed case aims at
_STRESS_COURANT = 1.2


# ================================================================================== cases
@dataclass
class _Case:
    """Points, tets and a field: one thing to integrate."""

    name: str
    field: fields.Field
    points: np.ndarray          # (n, 3) rest positions
    tets: np.ndarray            # (m, 4) positively oriented over ``points``
    times: np.ndarray           # frame times
    diag: float                 # length unit of the errors
    pixel: float = math.nan     # one pixel at the camera's target distance, in diag units
    scale: float = 1.0          # field strength relative to the scene's
    sample: str = "all vertices"
    mesh: object = None         # the TetMesh when ``points`` are all of its vertices
    fd_length: float = 1.0      # length scale of the field (finite-difference steps)

    def scaled(self, s: float) -> "_Case":
        return _Case(self.name, s * self.field, self.points, self.tets, self.times, self.diag,
                     self.pixel, self.scale * s, self.sample, self.mesh, self.fd_length)

    def subsample(self, n_tets: int, seed: int = 0) -> "_Case":
        """The case on ``n_tets`` random tets and their vertices (no TetMesh)."""
        if n_tets is None or n_tets >= len(self.tets):
            return self
        rng = np.random.default_rng(seed)
        sel = np.sort(rng.choice(len(self.tets), n_tets, replace=False))
        verts = np.unique(self.tets[sel])
        tets = np.searchsorted(verts, self.tets[sel]).astype(np.int64)
        return _Case(self.name, self.field, self.points[verts], tets, self.times, self.diag,
                     self.pixel, self.scale, f"{len(verts)} vertices of {n_tets} random tets",
                     None, self.fd_length)


_CLOCK = {"t0": time.perf_counter()}


def _say(progress, msg):
    if progress:
        print(f"[integration {time.perf_counter() - _CLOCK['t0']:6.1f} s] {msg}",
              file=sys.stderr, flush=True)


def _kuhn_grid(n: int, lo=-1.0, hi=1.0):
    """Points and positively oriented tets of an n^3 grid of cubes, 6 Kuhn tets each."""
    from ...mesh.tetmesh import signed_volumes

    g = np.linspace(lo, hi, n + 1)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    idx = np.arange((n + 1) ** 3).reshape(n + 1, n + 1, n + 1)
    tets = []
    for i, j, k in itertools.product(range(n), repeat=3):
        for perm in itertools.permutations(range(3)):
            c = [i, j, k]
            path = [idx[i, j, k]]
            for a in perm:
                c[a] += 1
                path.append(idx[tuple(c)])
            tets.append(path)
    tets = np.asarray(tets, dtype=np.int64)
    neg = signed_volumes(pts, tets) < 0
    tets[neg, 2], tets[neg, 3] = tets[neg, 3].copy(), tets[neg, 2].copy()
    return pts, tets


def _grid_cases():
    """Synthetic cases for ``tiny``: a twist animation and an ABC flow on a 5^3 Kuhn grid."""
    from ...mesh.tetmesh import TetMesh

    pts, tets = _kuhn_grid(5)
    mesh = TetMesh.from_tets(pts, tets, np.zeros(len(tets), dtype=np.int64))
    pts, tets = mesh.points, mesh.tets.astype(np.int64)
    diag = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    times = np.linspace(0.0, 1.0, 9)
    twist = fields.Twist(axis=(0, 1, 0), center=(0, 0, 0), radius=2.0, inner_radius=1.0,
                         strength=2.0).modulated(fields.TimeReversal(period=1.0))
    tw = _Case("grid_twist", twist, pts, tets, times, diag, mesh=mesh, fd_length=1.0,
               sample=f"all {len(pts)} vertices of a 5^3 Kuhn grid")
    abc = fields.ABC(center=(0, 0, 0), radius=1.0, strength=1.0)
    ab = _Case("grid_abc", abc, pts, tets, times, diag, mesh=mesh, fd_length=1.0 / math.pi,
               sample=tw.sample)
    return tw, ab


def _scene_case(name: str, progress: bool) -> _Case:
    """The tet mesh of a shipped scene (built or loaded from the build cache) and its field."""
    from ..animate import build_scene_mesh
    from ..scene import load_scene_script

    path = _ANIMATIONS / f"{name}.py"
    if not path.exists():
        raise FileNotFoundError(f"the scene script {name}.py is not in {_ANIMATIONS}; the "
                                "integration study needs the repository's animations/ folder")
    scene = load_scene_script(path)
    mesh, _ = build_scene_mesh(scene, progress=progress)
    _say(progress, f"{name}: {mesh.n_points} vertices, {len(mesh.tets)} tets "
                   f"({'from the build cache' if mesh.stats.get('cache_hit') else 'built'})")
    pts = np.ascontiguousarray(mesh.points, dtype=np.float64)
    diag = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    eye, target = scene.eye_target(scene.t0)
    dist = float(np.linalg.norm(np.asarray(eye) - np.asarray(target)))
    pixel = 2.0 * dist * math.tan(math.radians(scene.fov_deg) / 2.0) / scene.width / diag
    return _Case(name, scene.field, pts, np.asarray(mesh.tets, dtype=np.int64),
                 np.asarray(scene.times(), dtype=np.float64), diag, pixel, 1.0,
                 f"all {len(pts)} vertices", mesh, fd_length=diag / 10.0)


def _abc_case(base: _Case, strength: float, n_frames: int = 10, t_end: float = 2.0) -> _Case:
    """An unramped ABC flow on ``base``'s vertices (the period cell spans half the box's
    diagonal), ``n_frames`` frames over ``[0, t_end]``. The strengths :func:`run` uses (knot
    0.2, Armadillo 0.1) keep every tet of the converged flow positive to ``t_end``; the
    ``split`` table's ``min_volume_ratio`` and ``n_inverted`` columns (at the last frame) show
    it in every run."""
    lo, hi = base.points.min(axis=0), base.points.max(axis=0)
    c = 0.5 * (lo + hi)
    radius = 0.25 * float(np.linalg.norm(hi - lo))
    f = fields.ABC(center=c, radius=radius, strength=strength)
    return _Case(f"{base.name}_abc", f, base.points, base.tets,
                 np.linspace(0.0, t_end, n_frames + 1), base.diag, base.pixel, 1.0,
                 base.sample, base.mesh, fd_length=radius / math.pi)


# ================================================================================== utilities
def _advect(field, pts, a, b, setting, method="rk4"):
    kind, val = setting
    if kind == "n":
        return fields.advect(field, pts, a, b, method=method, n_steps=int(val),
                             return_info=True)
    return fields.advect(field, pts, a, b, method=method, cfl=float(val), return_info=True)


def _label(setting):
    kind, val = setting
    return f"n_steps={val}" if kind == "n" else f"cfl={val:g}"


def _dets(points, tets):
    from ...exact.predicates import orient_tets

    signs, det, _ = orient_tets(points, tets)
    return signs, det


def _pos_err(p, ref, diag):
    d = np.linalg.norm(p - ref, axis=1)
    return float(d.max()) / diag, float(np.sqrt(np.mean(d * d))) / diag


def _vol_metrics(signs, det, det0, ref_det):
    ratio = det / det0
    return {
        "vol_total_drift": abs(float(det.sum()) / float(det0.sum()) - 1.0),
        "vol_ratio_maxdev": float(np.abs(ratio - 1.0).max()),
        "vol_err_vs_ref": (float((np.abs(det - ref_det) / det0).max())
                           if ref_det is not None else None),
        "min_volume_ratio": float(ratio.min()),
        "n_inverted": int((signs <= 0).sum()),
    }


_RK4_KEYS = ("case", "part", "points", "strength_scale", "setting", "status", "steps_per_frame",
             "courant", "seconds_per_frame", "bound_seconds", "evals_per_vertex_per_frame",
             "err_max", "err_rms", "err_px", "err_end", "order", "vol_total_drift",
             "vol_ratio_maxdev", "vol_err_vs_ref", "min_volume_ratio", "n_inverted",
             "first_inversion_frame", "first_inversion_t", "message")


_SPLIT_KEYS = ("case", "points", "method", "n_steps", "step", "courant",
               "evals_per_vertex_per_frame", "seconds_per_frame", "err_max", "err_rms", "err_px",
               "reversibility", "det_dev", "fd_floor", "vol_total_drift", "vol_ratio_maxdev",
               "vol_err_vs_ref", "min_volume_ratio", "n_inverted", "message")


def _row(case, part, setting, status, **kw):
    r = dict.fromkeys(_RK4_KEYS)
    r.update(case=case.name, part=part, points=case.sample, strength_scale=case.scale,
             setting=setting, status=status)
    r.update(kw)
    if r.get("err_max") is not None and math.isfinite(case.pixel):
        r["err_px"] = r["err_max"] / case.pixel
    return r


def _timed(fn, first_seconds, budget=0.3):
    """Median seconds of ``fn()`` over 2 to 7 calls (its first, untimed call already
    happened: numba compilation and cache loading are excluded)."""
    repeats = int(max(2, min(7, budget / max(first_seconds, 1e-6))))
    secs, _ = median_seconds(fn, repeats=repeats, warmup=0)
    return secs


def _add_orders(rows):
    """log2 of the error ratio between consecutive doublings of n_steps (above the noise)."""
    by_case = {}
    for r in rows:
        by_case.setdefault((r["case"], r["part"], r["strength_scale"]), []).append(r)
    for grp in by_case.values():
        ref = [r for r in grp if r["status"] == "reference"]
        noise = 10.0 * (ref[0]["err_max"] or 0.0) if ref else 0.0
        fixed = {int(r["setting"].split("=")[1]): r for r in grp
                 if r["status"] == "ok" and r["setting"].startswith("n_steps=")}
        for n, r in fixed.items():
            prev = fixed.get(n // 2) if n % 2 == 0 else None
            if prev is None:
                continue
            e0, e1 = prev["err_max"], r["err_max"]
            if e0 and e1 and e0 > noise and e1 > noise:
                r["order"] = math.log2(e0 / e1)


# ================================================================================== RK4, one frame
def _frame_rows(case: _Case, cfg, progress) -> list:
    f, p0 = case.field, case.points
    a, b = float(case.times[0]), float(case.times[1])
    _s0, det0 = _dets(p0, case.tets)
    n_ref = cfg["frame_ref"]
    r1 = fields.advect(f, p0, a, b, n_steps=n_ref, return_info=True)
    r2 = fields.advect(f, p0, a, b, n_steps=2 * n_ref, return_info=True)
    ref = r2.points
    s_ref, ref_det = _dets(ref, case.tets)
    bound_s, _ = median_seconds(lambda: f.jacobian_bound(p0, a, b), repeats=5, warmup=1)
    gap = _pos_err(r1.points, ref, case.diag)
    rows = [_row(case, "frame", f"reference n_steps={n_ref} vs {2 * n_ref}", "reference",
                 steps_per_frame=2 * n_ref, courant=r2.max_courant, err_max=gap[0],
                 err_rms=gap[1], **_vol_metrics(s_ref, ref_det, det0, None),
                 message=f"reference: {2 * n_ref} steps; err = |ref({n_ref}) - ref({2 * n_ref})|")]
    settings = [("n", n) for n in cfg["n_list"]] + [("c", c) for c in cfg["cfl_list"]]
    for st in settings:
        try:
            t0 = time.perf_counter()
            res = _advect(f, p0, a, b, st)
            first = time.perf_counter() - t0
        except ValueError as exc:
            rows.append(_row(case, "frame", _label(st), "refused", message=str(exc)))
            continue
        secs = _timed(lambda: _advect(f, p0, a, b, st), first)
        signs, det = _dets(res.points, case.tets)
        e = _pos_err(res.points, ref, case.diag)
        rows.append(_row(case, "frame", _label(st), "ok", steps_per_frame=res.n_steps,
                         courant=res.max_courant, seconds_per_frame=secs, bound_seconds=bound_s,
                         evals_per_vertex_per_frame=4.0 * res.n_steps, err_max=e[0],
                         err_rms=e[1], **_vol_metrics(signs, det, det0, ref_det)))
    _say(progress, f"{case.name} x{case.scale:g}: one frame, {len(p0)} points, "
                   f"{len(settings)} settings")
    return rows


# ================================================================================== RK4, animation
def _check_frames(times):
    nf = len(times) - 1
    mid = int(np.argmin(np.abs(times - 0.5 * (times[0] + times[-1]))))
    chk = set(np.unique(np.linspace(1, nf, min(nf, 21)).round().astype(int)).tolist())
    chk |= {max(mid, 1), nf}
    return sorted(chk)


def _animate(field, p0, times, setting, method="rk4", tets=None, det0=None, checks=(),
             stop_at_inversion=False, check_fn=None):
    """Advect frame by frame. Returns a dict of what happened (positions at ``checks``)."""
    p = p0
    out = {"at": {}, "secs": [], "steps": [], "courant": 0.0, "min_ratio": math.inf,
           "first": None, "refused": None, "frames": 0, "min_ratio_before": math.inf}
    checks = set(checks)
    for i in range(1, len(times)):
        a, b = float(times[i - 1]), float(times[i])
        t0 = time.perf_counter()
        try:
            res = _advect(field, p, a, b, setting, method)
        except ValueError as exc:
            out["refused"] = (i, str(exc))
            break
        out["secs"].append(time.perf_counter() - t0)
        out["steps"].append(res.n_steps)
        out["courant"] = max(out["courant"], res.max_courant)
        prev, p = p, res.points
        out["frames"] = i
        if check_fn is not None or tets is not None:
            if check_fn is not None:
                ok, bad, min_ratio, n_bad = check_fn(p)
            else:
                signs, det = _dets(p, tets)
                bad_mask = signs <= 0
                ok, bad, min_ratio = not bad_mask.any(), np.flatnonzero(bad_mask), \
                    float((det / det0).min())
                n_bad = len(bad)
            out["min_ratio"] = min(out["min_ratio"], min_ratio)
            if not ok and out["first"] is None:
                from ...exact.validate import first_zero_volume_time

                s, _ = first_zero_volume_time(prev, p, tets[bad])
                out["first"] = (i, a + s * (b - a) if math.isfinite(s) else math.nan, n_bad)
                if stop_at_inversion:
                    break
            if out["first"] is None:
                out["min_ratio_before"] = out["min_ratio"]
        if i in checks:
            out["at"][i] = p
    out["end"] = p
    return out


def _animation_rows(case: _Case, cfg, progress) -> list:
    f, p0, times, tets = case.field, case.points, case.times, case.tets
    _s0, det0 = _dets(p0, tets)
    checks = _check_frames(times)
    nf = len(times) - 1
    n_ref = cfg["anim_ref"]
    ref1 = _animate(f, p0, times, ("n", n_ref), checks=checks)
    ref2 = _animate(f, p0, times, ("n", 2 * n_ref), tets=tets, det0=det0, checks=checks)
    ref_dets = {i: _dets(q, tets) for i, q in ref2["at"].items()}

    def errors(run):
        emax, sq, cnt = 0.0, 0.0, 0
        for i in checks:
            d = np.linalg.norm(run["at"][i] - ref2["at"][i], axis=1)
            emax = max(emax, float(d.max()))
            sq += float((d * d).sum())
            cnt += len(d)
        return emax / case.diag, math.sqrt(sq / cnt) / case.diag

    def vols(run, with_ref=True):
        agg = {}
        for i in checks:
            signs, det = _dets(run["at"][i], tets)
            m = _vol_metrics(signs, det, det0, ref_dets[i][1] if with_ref else None)
            for k, v in m.items():
                if v is None:
                    continue
                agg[k] = v if k not in agg else (min(agg[k], v) if k == "min_volume_ratio"
                                                 else max(agg[k], v))
        agg["min_volume_ratio"] = min(agg["min_volume_ratio"], run["min_ratio"])
        return agg

    gap = errors(ref1)
    rv = vols(ref2, with_ref=False)
    first = ref2["first"]
    rows = [_row(case, "animation", f"reference n_steps={n_ref} vs {2 * n_ref}", "reference",
                 steps_per_frame=2 * n_ref, courant=ref2["courant"], err_max=gap[0],
                 err_rms=gap[1], err_end=_pos_err(ref1["end"], ref2["end"], case.diag)[0],
                 first_inversion_frame=first[0] if first else None,
                 first_inversion_t=first[1] if first else None, **rv,
                 message=f"max over {len(checks)} check frames of {nf}")]
    settings = [("n", n) for n in cfg["anim_n"]] + [("c", c) for c in cfg["anim_cfl"]]
    for st in settings:
        run = _animate(f, p0, times, st, tets=tets, det0=det0, checks=checks)
        if run["refused"] is not None:
            fr, msg = run["refused"]
            rows.append(_row(case, "animation", _label(st), "refused",
                             message=f"frame {fr}: {msg}"))
            continue
        e = errors(run)
        first = run["first"]
        secs = run["secs"][1:] or run["secs"]
        rows.append(_row(case, "animation", _label(st), "ok",
                         steps_per_frame=float(np.mean(run["steps"])), courant=run["courant"],
                         seconds_per_frame=float(np.median(secs)),
                         evals_per_vertex_per_frame=4.0 * float(np.mean(run["steps"])),
                         err_max=e[0], err_rms=e[1],
                         err_end=_pos_err(run["end"], ref2["end"], case.diag)[0],
                         first_inversion_frame=first[0] if first else None,
                         first_inversion_t=first[1] if first else None, **vols(run)))
    _say(progress, f"{case.name} x{case.scale:g}: animation of {nf} frames, {len(p0)} points")
    return rows


# ================================================================================== inversion
def _inversion_rows(case: _Case, scales, fine_cfl, progress) -> list:
    from ...exact.validate import validate

    rows = []
    if case.mesh is None:
        raise ValueError("the inversion part needs the whole mesh (case.mesh)")
    mesh = case.mesh

    def check(p):
        rep = validate(mesh, p)
        return rep.ok, rep.bad, rep.min_volume_ratio, int(rep.n_inverted + rep.n_degenerate)

    for s in scales:
        sc = case.scaled(s)
        for cfl in (0.5, fine_cfl):
            run = _animate(sc.field, sc.points, sc.times, ("c", cfl), tets=sc.tets,
                           check_fn=check, stop_at_inversion=True)
            first = run["first"]
            rows.append({
                "case": sc.name, "points": sc.sample, "strength_scale": sc.scale,
                "setting": f"cfl={cfl:g}", "steps_per_frame": float(np.mean(run["steps"]))
                if run["steps"] else None,
                "courant": run["courant"], "frames_run": run["frames"],
                "n_frames": len(sc.times) - 1,
                "first_inversion_frame": first[0] if first else None,
                "first_inversion_frame_t": float(sc.times[first[0]]) if first else None,
                "first_zero_t": first[1] if first else None,
                "n_inverted": first[2] if first else 0,
                "min_volume_ratio_before": run["min_ratio_before"],
                "refused": run["refused"][1] if run["refused"] else None,
            })
            if first is None:
                break  # no inversion: the finer run would only confirm it, at 10x the cost
        _say(progress, f"{case.name}: inversion at strength x{s:g}: "
                       f"{'none' if first is None else 'frame ' + str(first[0])}")
    return rows


# ================================================================================== splitting
def _fd_points(p, delta):
    """Stencil points for 4th-order central differences: (k, 13, 3) -> flat."""
    k = len(p)
    out = np.empty((k, 13, 3))
    out[:, 0] = p
    j = 1
    for ax in range(3):
        for m in (-2.0, -1.0, 1.0, 2.0):
            q = p.copy()
            q[:, ax] += m * delta
            out[:, j] = q
            j += 1
    return out.reshape(-1, 3)


def _fd_det(img, k, delta):
    img = img.reshape(k, 13, 3)
    J = np.empty((k, 3, 3))
    for ax in range(3):
        m2, m1, p1, p2 = (img[:, 1 + 4 * ax + i] for i in range(4))
        J[:, :, ax] = (m2 - 8.0 * m1 + 8.0 * p1 - p2) / (12.0 * delta)
    return np.linalg.det(J)


def _split_rows(case: _Case, cfg, progress):
    f, p0, times, tets = case.field, case.points, case.times, case.tets
    _s0, det0 = _dets(p0, tets)
    rng = np.random.default_rng(1)
    sample = p0[rng.choice(len(p0), min(cfg["det_sample"], len(p0)), replace=False)]
    delta = 1e-3 * case.fd_length
    stencil = [_fd_points(sample, delta), _fd_points(sample, 2.0 * delta)]
    back_times = times[::-1]
    n_ref = cfg["split_ref"]
    refs = {m: _animate(f, p0, times, ("n", n_ref), method=m) for m in ("rk4", "split4")}
    ref = refs["split4"]["end"]
    _sr, ref_det = _dets(ref, tets)
    gap = _pos_err(refs["rk4"]["end"], ref, case.diag)
    nf = len(times) - 1

    def row(method, n, **kw):
        r = dict.fromkeys(_SPLIT_KEYS)
        r.update(case=case.name, points=case.sample, method=method, n_steps=n)
        r.update(kw)
        if r.get("err_max") is not None and math.isfinite(case.pixel):
            r["err_px"] = r["err_max"] / case.pixel
        return r

    rows = [row("reference", n_ref, err_max=gap[0], err_rms=gap[1],
                **_vol_metrics(_sr, ref_det, det0, None),
                message=f"rk4 vs split4, both {n_ref} steps per frame, at the last frame "
                        f"(t = {times[-1]:g}); the rows' errors are against split4")]
    for method in ("rk4", "split", "split4"):
        for n in cfg["split_n"]:
            st = ("n", n)
            run = _animate(f, p0, times, st, method=method)
            if run["refused"] is not None:
                rows.append(row(method, n, message=run["refused"][1]))
                continue
            back = _animate(f, run["end"], back_times, st, method=method)
            dets = []
            for pts, d in zip(stencil, (delta, 2.0 * delta)):
                img = _animate(f, pts, times, st, method=method)["end"]
                dets.append(_fd_det(img, len(sample), d))
            signs, det = _dets(run["end"], tets)
            e = _pos_err(run["end"], ref, case.diag)
            secs = run["secs"][1:] or run["secs"]
            rows.append(row(
                method, n, step=float(times[-1] - times[0]) / nf / n, courant=run["courant"],
                evals_per_vertex_per_frame=_EVALS_PER_STEP[method] * n,
                seconds_per_frame=float(np.median(secs)), err_max=e[0], err_rms=e[1],
                reversibility=_pos_err(back["end"], p0, case.diag)[0],
                det_dev=float(np.abs(dets[0] - 1.0).max()),
                fd_floor=float(np.abs(dets[0] - dets[1]).max()),
                **_vol_metrics(signs, det, det0, ref_det)))
    _say(progress, f"{case.name}: splitting vs RK4, {len(p0)} points, {nf} frames")
    return rows


def _interp_loglog(x, y, x0):
    """y at x0 by linear interpolation in log-log over (x, y) sorted by x; None outside."""
    pts = sorted((a, b) for a, b in zip(x, y) if a and b and a > 0 and b > 0)
    if len(pts) < 2 or not pts[0][0] <= x0 <= pts[-1][0]:
        return None
    lx = np.log([p[0] for p in pts])
    ly = np.log([p[1] for p in pts])
    return float(np.exp(np.interp(math.log(x0), lx, ly)))


def _equal_cost_rows(split_rows):
    rows = []
    for case in dict.fromkeys(r["case"] for r in split_rows):
        grp = [r for r in split_rows if r["case"] == case and r.get("err_max") is not None
               and r["method"] != "reference"]
        by = {m: [r for r in grp if r["method"] == m] for m in ("rk4", "split", "split4")}
        for r in by["rk4"]:
            row = {"case": case, "rk4_n_steps": r["n_steps"],
                   "evals_per_vertex_per_frame": r["evals_per_vertex_per_frame"],
                   "seconds_per_frame": r["seconds_per_frame"], "rk4_err_max": r["err_max"]}
            for m in ("split", "split4"):
                g = by[m]
                row[f"{m}_err_at_equal_evals"] = _interp_loglog(
                    [q["evals_per_vertex_per_frame"] for q in g], [q["err_max"] for q in g],
                    r["evals_per_vertex_per_frame"])
                row[f"{m}_err_at_equal_seconds"] = _interp_loglog(
                    [q["seconds_per_frame"] for q in g], [q["err_max"] for q in g],
                    r["seconds_per_frame"])
            rows.append(row)
    return rows


# ================================================================================== run
def run(level: str, out, progress: bool = True) -> StudyResult:
    """Measure time integration accuracy against cost on scene tet meshes.

    Parameters
    ----------
    level : {"tiny", "quick", "full"}
        ``tiny``: a 5^3 Kuhn grid (seconds); ``quick``: the armadillo twist and knot LeVeque
        scenes and an ABC flow on the knot mesh (the armadillo's animation part on a 500-tet
        subsample); ``full``: every vertex everywhere, longer sweeps, ABC on both meshes.
    out : path
        Folder for the PNG plots (created).
    progress : bool
        Print one line per finished piece to stderr.

    Returns
    -------
    StudyResult
        ``tables``: ``rk4``, ``inversion``, ``split``, ``equal_cost`` (see the module
        docstring for the columns); ``plots``: ``integration_error_vs_cost.png`` and
        ``integration_volume_vs_step.png``; ``notes``: findings and recommended settings.
    """
    check_level(level)
    cfg = _LEVELS[level]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    _CLOCK["t0"] = t_start

    if level == "tiny":
        tw, abc = _grid_cases()
        scene_cases = [tw]
        split_cases = [abc]
        anim_cases = [tw]
        inv_cases = [(tw, cfg["inv_scales"])]
    else:
        arm = _scene_case("armadillo_twist", progress)
        knot = _scene_case("knot_leveque", progress)
        scene_cases = [arm, knot]
        anim_cases = [arm.subsample(cfg["anim_tets"]), knot]
        split_cases = [_abc_case(knot, 0.2)]
        if level == "full":
            split_cases.append(_abc_case(arm, 0.1))
        inv_cases = [(c, cfg["inv_scales"][c.name]) for c in scene_cases]
    _say(progress, "cases ready")

    # warm up every kernel variant (numba compilation and cache loading are not timed)
    for c in scene_cases + split_cases:
        for par in (False, True):
            fields.advect(c.field, c.points[:64], c.times[0], c.times[1], n_steps=1,
                          parallel=par)
        c.field.jacobian_bound(c.points, c.times[0], c.times[1])
    for m in ("split", "split4"):
        for par in (False, True):
            fields.advect(split_cases[0].field, split_cases[0].points[:64], 0.0, 0.01,
                          method=m, n_steps=1, parallel=par)
    _dets(scene_cases[0].points, scene_cases[0].tets)
    _say(progress, "kernels warm")

    rk4 = []
    for c in scene_cases:
        rk4 += _frame_rows(c, cfg, progress)
        c1 = c.field.jacobian_bound(c.points, c.times[0], c.times[1]) * (c.times[1] - c.times[0])
        stress = 2.0 ** round(math.log2(_STRESS_COURANT / c1)) if c1 > 0 else 1.0
        if stress > 1.0:
            rk4 += _frame_rows(c.scaled(stress), cfg, progress)
    for c in anim_cases:
        rk4 += _animation_rows(c, cfg, progress)
    _add_orders(rk4)

    inv = []
    for c, scales in inv_cases:
        inv += _inversion_rows(c, scales, cfg["inv_fine"], progress)

    split = []
    for c in split_cases:
        split += _split_rows(c, cfg, progress)
    eq = _equal_cost_rows(split)

    plots = _report.plots(out, rk4, split)
    _say(progress, "plots written")
    notes = _report.notes(rk4, inv, split, eq, anim_cases)
    if level == "quick":
        notes.append(f"quick level: the armadillo's animation part runs on "
                     f"{anim_cases[0].sample} (its frame and inversion parts on all "
                     f"{len(scene_cases[0].points)} vertices); `full` uses every vertex.")
    return StudyResult(name="integration",
                       tables={"rk4": rk4, "inversion": inv, "split": split, "equal_cost": eq},
                       plots=plots, notes=notes, seconds=time.perf_counter() - t_start)

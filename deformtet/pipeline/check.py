"""Validity checks of a scene: the same checks for ``deformtet check`` and the pytest plugin.

For a scene at its reduced check size (``scene.check_frames`` frames of ``scene.check_size``
pixels, overridable):

- ``build``: the scene builds (or loads from the cache), and its domain contains the camera path
  and the geometry swept over all frames;
- ``frames_valid``: every frame validates exactly (zero inverted and zero degenerate tets):
  every frame of the scene's own animation (``scene.frames``, whatever the check's frame count;
  advecting and validating cost little next to rendering), and the check frames, each advanced
  under the scene's inversion policy as the animation advances it (``scene.policy``:
  ``"substep"`` retries with smaller steps, ``"rebuild"`` re-tetrahedralizes; the retries and
  rebuilds are counted);
- ``walk_matches_kdtree``: every check frame's tet walk agrees with a kd-tree rebuilt from the
  same deformed triangles on >= 99.99% of pixels, with zero lost rays and zero step-cap hits;
- ``reversible`` (scenes with ``reversible_tolerance``): the surface returns to its start at
  ``t1`` within that fraction of the domain diagonal (skipped, saying so, when a rebuild
  replaced the mesh: its surface vertices no longer follow the field from ``t0``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .scene import Scene

CHECKS = ("build", "frames_valid", "walk_matches_kdtree", "reversible")
MIN_AGREEMENT = 0.9999


@dataclass
class CheckResult:
    """One check of one scene: ``ok``, the numbers, and on failure a message saying what to do."""

    scene: str
    check: str
    ok: bool
    skipped: bool = False
    message: str = ""
    numbers: dict = field(default_factory=dict)


class SceneRun:
    """Build once and step through the frames once; every check reads from it."""

    def __init__(self, scene: Scene, frames: int | None = None, size: int | None = None):
        self.scene = scene.reduced(frames=frames or scene.check_frames,
                                   size=size or scene.check_size)
        self.animation_times = scene.times()  # the frames `python scene.py` renders
        self._done = False
        self.error: Exception | None = None
        self.results: dict[str, CheckResult] = {}

    def run(self) -> dict[str, CheckResult]:
        if not self._done:
            self._done = True
            self._run()
        return self.results

    def _fail_rest(self, after: str, msg: str):
        for c in CHECKS[CHECKS.index(after) + 1:]:
            self.results.setdefault(c, CheckResult(self.scene.name, c, False,
                                                   message=f"not run: {msg}"))

    def _run(self):
        built = self._build()
        if built is None:
            return
        mesh, lo, hi = built
        frames = self._frames(mesh, lo, hi)
        if frames is None:
            return
        self._reversible(mesh, lo, hi, *frames)

    def _build(self):
        """The ``build`` check: (mesh, domain lo, hi), or None when it failed."""
        from .animate import build_scene_mesh

        sc = self.scene
        name = sc.name
        t_start = time.perf_counter()
        try:
            mesh, _ = build_scene_mesh(sc, progress=False)
        except Exception as exc:  # noqa: BLE001 - reported as the failed check
            self.results["build"] = CheckResult(
                name, "build", False, message=f"scene {name!r}: the build failed: {exc}")
            self._fail_rest("build", "the build failed")
            return None
        lo, hi = mesh.points.min(axis=0), mesh.points.max(axis=0)
        events, _, _ = _frame_events(np.asarray(self.animation_times, np.float64), sc.times())
        problems = []
        for t in events:
            eye, _ = sc.eye_target(t)
            if (eye <= lo).any() or (eye >= hi).any():
                problems.append(f"the camera at t={t:.4g} ({np.round(eye, 4).tolist()}) is "
                                f"outside the domain {[lo.tolist(), hi.tolist()]}")
                break
        self.results["build"] = CheckResult(
            name, "build", not problems,
            message=("; ".join(problems) + ". Move the camera path inside the domain or enlarge "
                     "scene.padding") if problems else "",
            numbers={"n_tets": mesh.n_tets, "build_s": time.perf_counter() - t_start,
                     "backend": mesh.stats.get("backend")})
        if problems:
            self._fail_rest("build", "the camera leaves the domain")
            return None
        return mesh, lo, hi

    def _frames(self, mesh, lo, hi):
        """The ``frames_valid`` and ``walk_matches_kdtree`` checks: every animation frame
        validated (the mesh follows the animation's own frames under its inversion policy; a
        check time between two of them is advanced from the frame before it), the check frames
        also rendered by the walk and by a kd-tree rebuilt from the same triangles.  Returns
        (last animation mesh, its time, surface vertex ids, policy) or None when a frame
        failed."""
        from ..accel.kdtree import KdTree
        from ..renderer.driver import render
        from .animate import advect_frame_fn, inversion_policy
        from .policy import InvalidFrameError, InvertedMeshError

        sc = self.scene
        events, in_anim, rendered = _frame_events(np.asarray(self.animation_times, np.float64),
                                                  sc.times())
        surf_idx = np.unique(mesh.surface_faces)
        st = _FrameStats()
        pol = inversion_policy(sc)  # the animation's frames
        pol_extra = inversion_policy(sc)  # check times between them (counted apart)
        advect_fn = advect_frame_fn(sc)
        anim_mesh, anim_t, anim_surf = mesh, events[0], surf_idx
        n_anim = len(self.animation_times)
        kd = None
        for k, t in enumerate(events):
            where = (f"frame {in_anim[k]} of {n_anim}" if in_anim[k] >= 0
                     else f"check time {t:.6g}")
            try:
                if t == anim_t:
                    cur, rep, cur_surf = anim_mesh, _validate(anim_mesh), anim_surf
                else:
                    use = pol if in_anim[k] >= 0 else pol_extra
                    step = use.advance(anim_mesh, advect_fn, anim_t, t, field=sc.field,
                                       frame=int(in_anim[k]) if in_anim[k] >= 0 else None)
                    cur, rep = step.mesh, step.report
                    cur_surf = np.unique(cur.surface_faces) if step.rebuilt else anim_surf
                    if in_anim[k] >= 0:
                        anim_mesh, anim_t, anim_surf = cur, t, cur_surf
            except InvalidFrameError as exc:  # the policy could not recover
                st.n_valid += 1
                if isinstance(exc, InvertedMeshError):
                    st.see(exc.report)
                # policy 'stop': the check's own message; otherwise the policy's, which says
                # why retrying or rebuilding did not help
                stopped = isinstance(exc, InvertedMeshError) and exc.cause == "deformation"
                st.bad_frame = (where, t, exc.report if stopped else exc)
                break
            st.n_valid += 1
            st.see(rep)
            if not rep.ok:
                st.bad_frame = (where, t, rep)
                break
            sp = cur.points[cur_surf]
            if (sp <= lo).any() or (sp >= hi).any():
                st.bad_frame = (where, t, "swept geometry leaves the domain")
                break
            if rendered[k] < 0:
                continue
            st.n_rendered += 1
            cam = sc.camera_at(t)
            res = render(cur, cam, light=sc.light_at(t), shadows=False)
            if kd is None:
                kd = KdTree(cur)
            else:
                kd.update(cur)
            kres = render(cur, cam, light=sc.light_at(t), shadows=False, accelerator=kd)
            st.see_render(int(rendered[k]), t, res, kres)
        if not self._report_frames(st, pol, pol_extra):
            return None
        return anim_mesh, anim_t, surf_idx, pol

    def _report_frames(self, st, pol, pol_extra) -> bool:
        """Write the ``frames_valid`` and ``walk_matches_kdtree`` results; False when a frame
        was invalid (the later checks are then not run)."""
        from .policy import field_name

        sc = self.scene
        name = sc.name
        nums = {"frames_validated": st.n_valid, "frames_rendered": st.n_rendered,
                "min_volume_ratio": float(st.min_ratio), "min_scaled_jacobian": float(st.min_sj),
                "policy": pol.mode, "substep_retries": pol.n_retries, "rebuilds": pol.n_rebuilds,
                "check_time_retries": pol_extra.n_retries,
                "check_time_rebuilds": pol_extra.n_rebuilds}
        if st.bad_frame is None:
            self.results["frames_valid"] = CheckResult(name, "frames_valid", True, numbers=nums)
        else:
            where, t, rep = st.bad_frame
            if isinstance(rep, str):
                msg = (f"scene {name!r}, {where} (t={t:.4g}): {rep}. Enlarge scene.padding "
                       "or lower the field strength")
            elif isinstance(rep, Exception):
                msg = f"scene {name!r}, policy {pol.mode!r}: {rep}"  # it names the frame
            else:
                msg = (f"scene {name!r}, {where} (t={t:.4g}), field "
                       f"{field_name(sc.field)}: {rep.n_inverted} inverted and "
                       f"{rep.n_degenerate} degenerate tets of {rep.n_tets} "
                       f"(min volume ratio {rep.min_volume_ratio:.3g}). Lower the field strength, "
                       "use more frames (smaller steps), refine the mesh, or set "
                       "policy='rebuild'")
            self.results["frames_valid"] = CheckResult(name, "frames_valid", False, message=msg,
                                                       numbers={**nums, "first_bad": where,
                                                                "t": float(t)})
            self._fail_rest("frames_valid", f"{where} is invalid")
            return False
        nums = {"worst_agreement": st.worst_agree, "lost_rays": st.lost,
                "step_cap_hits": st.cap}
        if st.agree_fail is None:
            self.results["walk_matches_kdtree"] = CheckResult(name, "walk_matches_kdtree", True,
                                                              numbers=nums)
        else:
            i, t, agree, ls, cp = st.agree_fail
            self.results["walk_matches_kdtree"] = CheckResult(
                name, "walk_matches_kdtree", False, numbers=nums,
                message=(f"scene {name!r}, frame {i} (t={t:.4g}): the walk agrees with the "
                         f"kd-tree on {agree:.4%} of pixels (need {MIN_AGREEMENT:.2%}), lost rays "
                         f"{ls}, step-cap hits {cp}. This is a bug in the walk or the mesh; "
                         "report it with the scene"))
        return True

    def _reversible(self, mesh, lo, hi, anim_mesh, anim_t, surf_idx, pol):
        """The ``reversible`` check: the surface is back at its start at t1."""
        import fields

        sc = self.scene
        name = sc.name
        tol = sc.reversible_tolerance
        if tol is None:
            self.results["reversible"] = CheckResult(name, "reversible", True, skipped=True,
                                                     message="the scene declares no reversible "
                                                             "field (reversible_tolerance=None)")
            return
        if pol.n_rebuilds:  # an animation frame's mesh was replaced
            self.results["reversible"] = CheckResult(
                name, "reversible", True, skipped=True,
                message=f"not checked: policy 'rebuild' replaced the mesh {pol.n_rebuilds} "
                        "time(s), so its surface vertices no longer follow the field from t0")
            return
        diag = float(np.linalg.norm(hi - lo))
        end = (anim_mesh.points if anim_t == sc.t1
               else fields.advect(sc.field, anim_mesh.points, anim_t, float(sc.t1)))
        err = float(np.abs(end[surf_idx] - mesh.points[surf_idx]).max() / diag)
        ok = err <= tol
        self.results["reversible"] = CheckResult(
            name, "reversible", ok, numbers={"return_error_rel": err, "tolerance": tol},
            message="" if ok else (f"scene {name!r}: at t1={float(sc.t1):.4g} the surface is "
                                   f"{err:.3g} (relative to the domain diagonal) from its start, "
                                   f"above the tolerance {tol:g}. Use more frames (smaller steps) "
                                   "or check that t1 is a multiple of the field's period"))


def _validate(mesh):
    from ..exact.validate import validate

    return validate(mesh)


@dataclass
class _FrameStats:
    """What the frame loop of a scene check found."""

    n_valid: int = 0
    n_rendered: int = 0
    min_ratio: float = np.inf
    min_sj: float = np.inf
    worst_agree: float = 1.0
    lost: int = 0
    cap: int = 0
    bad_frame: tuple | None = None
    agree_fail: tuple | None = None

    def see(self, rep):
        self.min_ratio = min(self.min_ratio, rep.min_volume_ratio)
        self.min_sj = min(self.min_sj, rep.min_scaled_jacobian)

    def see_render(self, i, t, res, kres):
        from .animate import agreement

        agree = agreement(res.face, kres.face)
        self.lost += int(res.lost)
        self.cap += int(res.step_cap_hits)
        self.worst_agree = min(self.worst_agree, agree)
        if ((agree < MIN_AGREEMENT or res.lost or res.step_cap_hits)
                and self.agree_fail is None):
            self.agree_fail = (i, t, agree, int(res.lost), int(res.step_cap_hits))


def _frame_events(anim, checks):
    """The times a check visits, in the animation's order (t0 to t1, either way round): every
    animation frame ``anim`` and every check frame ``checks`` (a check time within 1e-12 of the
    animation's span of a frame time is that frame).  Returns (times, index in anim or -1,
    index in checks or -1), each (k,)."""
    span = abs(float(anim[-1] - anim[0])) or 1.0
    snapped = np.array(checks, dtype=np.float64)
    for j, c in enumerate(snapped):
        near = int(np.argmin(np.abs(anim - c)))
        if abs(anim[near] - c) <= 1e-12 * span:
            snapped[j] = anim[near]
    sign = -1.0 if anim[-1] < anim[0] else 1.0
    times = np.unique(np.concatenate([anim, snapped]))
    times = times[np.argsort(sign * times, kind="stable")]
    in_anim = np.full(len(times), -1, np.int64)
    rendered = np.full(len(times), -1, np.int64)
    for k, t in enumerate(times):
        a = np.flatnonzero(anim == t)
        c = np.flatnonzero(snapped == t)
        if len(a):
            in_anim[k] = a[0]
        if len(c):
            rendered[k] = c[0]
    return times, in_anim, rendered


def check_scene(scene: Scene, frames: int | None = None, size: int | None = None):
    """Run every check of a scene. Returns a list of CheckResult in CHECKS order."""
    res = SceneRun(scene, frames, size).run()
    return [res[c] for c in CHECKS]


def format_table(results) -> str:
    lines = [f"{'scene':<22}{'check':<22}{'result':<8}numbers / message"]
    for r in results:
        status = "skip" if r.skipped else ("ok" if r.ok else "FAIL")
        nums = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                         for k, v in r.numbers.items())
        lines.append(f"{r.scene:<22}{r.check:<22}{status:<8}{nums}")
        if r.message and (r.skipped or not r.ok):  # why it failed, or why it was skipped
            lines.append(f"{'':<52}{r.message}")
    return "\n".join(lines)

"""The animation pipeline: one build, N deformed frames, validated, rendered, timed.

Per frame: advect every tet vertex (``fields.advect``), validate exactly (the inversion policy
decides what happens to a frame that would invert a tet; nothing is rendered from an invalid
mesh), render by the tet walk, and, unless turned off, render the same frame through the same
driver by a kd-tree rebuilt from the deformed surface and by Embree (when installed), comparing
hit faces pixel by pixel.

Outputs in ``out``: ``frames/tet_XXXX.png`` (``kd_XXXX.png``, ``cost_tet_XXXX.png`` and
``cost_kd_XXXX.png`` on request), ``animation.gif`` (and ``animation.mp4`` when imageio's ffmpeg
plugin is installed), ``report.json``, ``times.png``. Frames are written atomically (temp file,
then rename) together with the state needed to resume, so an interrupted run continues where it
stopped and finished frames are never redone.
"""
from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..mesh.surfaces import InputError
from .outputs import (OutputLock, build_report, load_report, load_state,  # noqa: F401
                      plot_times, print_table, save_state, write_json, write_movie, write_png)
from .scene import Scene, required_domain

REPORT_FRAME_KEYS = ("frame", "t", "deform_s", "deform_steps", "validate_s", "tet_render_s",
                     "kd_build_s", "kd_render_s", "embree_build_s", "embree_render_s",
                     "agreement", "agreement_embree", "n_inverted", "n_degenerate",
                     "min_volume_ratio", "min_scaled_jacobian", "lost_rays", "step_cap_hits",
                     "tets_per_ray", "kd_nodes_per_ray", "rebuilds", "tet_primary_s",
                     "tet_shadow_s", "kdop_culled", "coverage_culled", "surface_deform_s",
                     "warp_update_s", "warp_render_s", "agreement_warp", "warp_fresh_render_s")
_STATE = "state.npz"


@dataclass
class AnimationResult:
    """What :func:`animate` produced.

    Attributes
    ----------
    out : Path
    report : dict
        The content of ``report.json``.
    rendered : list of int
        Frames rendered by this call (frames found finished on disk are skipped).
    """

    out: Path
    report: dict
    rendered: list


def _check_camera_inside(mesh, scene: Scene, times) -> None:
    lo, hi = mesh.points.min(axis=0), mesh.points.max(axis=0)
    for t in times:
        eye, _ = scene.eye_target(t)
        if (eye <= lo).any() or (eye >= hi).any():
            raise InputError(
                f"scene {scene.name!r}: the camera at t={t:.4g} is at {eye.tolist()}, outside the "
                f"tetrahedralized domain {[lo.tolist(), hi.tolist()]}; enlarge scene.padding or "
                "move the camera path inside the domain")


def check_scene(scene: Scene, times) -> None:
    """Everything of a scene that can be checked before its mesh exists, at every frame: the
    field (a ``fields.Field``, or None for geometry that does not move), the camera and light
    at every frame time (finite, eye not at the target, image size), the inversion policy.

    Raises
    ------
    InputError
        Naming the scene, the frame time and what to change.
    """
    import fields

    if scene.field is not None and not isinstance(scene.field, fields.Field):
        raise InputError(f"scene {scene.name!r}: field must be a fields.Field (or None for a "
                         f"scene whose geometry does not move), got {type(scene.field).__name__}")
    for t in times:
        try:
            scene.camera_at(float(t))
            light = np.asarray(scene.light_at(float(t)), dtype=np.float64)
        except (ValueError, TypeError) as exc:
            raise InputError(f"scene {scene.name!r} at t={float(t):.4g}: {exc}") from None
        if light.shape != (3,) or not np.isfinite(light).all():
            raise InputError(f"scene {scene.name!r} at t={float(t):.4g}: the light must be a "
                             f"finite 3-vector, got {light.tolist()}")


def build_scene_mesh(scene: Scene, *, progress: bool | None = None):
    """Tetrahedralize the domain the scene requires (cached). Returns (mesh, domain)."""
    from ..mesh.build import tetrahedralize

    domain = required_domain(scene)
    mesh = tetrahedralize(scene.surfaces, domain=domain, progress=progress, **scene.build)
    return mesh, domain


def agreement(a: np.ndarray, b: np.ndarray) -> float:
    """The fraction of pixels whose hit faces (-1 for a miss) are equal in ``a`` and ``b``."""
    a = np.asarray(a)
    b = np.asarray(b)
    if a.shape != b.shape:
        raise ValueError(f"face images of shapes {a.shape} and {b.shape} cannot be compared")
    return float((a == b).mean()) if a.size else 1.0


def _resume(out: Path, scene, mesh, domain, times, precision, ropts):
    """(start frame, the mesh at it, finished records) from a previous run's report and state in
    ``out``, when they belong to this scene, mesh and options; else a fresh start.  A report or
    state that cannot be read is ignored with a warning naming it; the frames of a run of
    another scene or other options in ``out`` are removed, with a warning, so that the folder
    never mixes two runs."""
    old_report = load_report(out / "report.json")
    old = {}
    if old_report is not None:
        want = build_report(scene, mesh, domain, [], len(times), precision, **ropts)["options"]
        same = (old_report.get("scene") == scene.name
                and (old_report.get("mesh") or {}).get("cache_key") == mesh.stats.get("cache_key")
                and old_report.get("options") == want)
        if same:
            for r in old_report.get("frames", []):
                try:
                    if r["frame"] < len(times) and r["t"] == float(times[r["frame"]]):
                        old[int(r["frame"])] = r
                except (KeyError, TypeError, IndexError):
                    continue
        else:
            stale = sorted((out / "frames").glob("*_[0-9][0-9][0-9][0-9].png"))
            warnings.warn(f"{out} holds a run of scene {old_report.get('scene')!r} with other "
                          f"options or another mesh; starting over (its {len(stale)} frame "
                          "images are removed)", stacklevel=3)
            for f in stale:
                f.unlink(missing_ok=True)
    start_frame, cur = 0, mesh
    state = load_state(out / _STATE) if old else None
    if state is not None:
        points, nxt, rebuilt = state
        if rebuilt is not None:  # the policy had replaced the mesh: continue on that one
            start_frame, cur = nxt, rebuilt
        elif len(points) == mesh.n_points:
            start_frame, cur = nxt, mesh.with_points(points)
    start_frame = min(start_frame, max(old.keys(), default=-1) + 1)
    records = [old[i] for i in range(start_frame) if i in old]
    if len(records) != start_frame:  # report and state disagree: start over
        return 0, mesh, []
    return start_frame, cur, records


#: The baselines an animation can time beside the tets (``--baselines``), with their report
#: keys: (update time, render time, agreement).
BASELINES = {"kd": ("kd_build_s", "kd_render_s", "agreement"),
             "embree": ("embree_build_s", "embree_render_s", "agreement_embree"),
             "warp": ("warp_update_s", "warp_render_s", "agreement_warp")}
#: Every this many frames the Warp baseline also renders through a tree built from scratch on
#: the frame's points (``warp_fresh_render_s``): how much the refit tree has decayed.
WARP_FRESH_EVERY = 10


def choose_baselines(baselines, embree=None) -> list:
    """The baselines an animation runs: ``True`` every installed one (the kd-tree always,
    Embree and Warp when their extras are installed), ``False`` none, or a list / comma-separated
    string of ``BASELINES`` names (each must be installed).  ``embree`` forces Embree in
    (True) or out (False).

    Raises
    ------
    InputError
        An unknown name, or a baseline whose extra is not installed.
    """
    from ..accel.embree import has_embree
    from ..accel.warp import has_warp

    have = {"kd": True, "embree": has_embree(), "warp": has_warp()}
    extra = {"embree": "embree", "warp": "warp"}
    if baselines is True:
        names = [k for k in BASELINES if have[k]]
    elif baselines is False or baselines is None:
        names = []
    else:
        names = ([x.strip() for x in baselines.split(",") if x.strip()]
                 if isinstance(baselines, str) else list(baselines))
        bad = [x for x in names if x not in BASELINES]
        if bad:
            raise InputError(f"unknown baseline(s) {bad}; choose from {list(BASELINES)}")
    if embree is False:
        names = [x for x in names if x != "embree"]
    elif embree and "embree" not in names and names is not None:
        names.append("embree")
    missing = [x for x in names if not have[x]]
    if missing:
        x = missing[0]
        raise InputError(f"baseline {x!r} needs the {extra[x]} extra: "
                         f"pip install 'deformtet[{extra[x]}]'")
    return [k for k in BASELINES if k in names]


def _make_baseline(name, mesh):
    if name == "kd":
        from ..accel.kdtree import KdTree

        return KdTree(mesh)
    if name == "embree":
        from ..accel.embree import EmbreeBVH

        return EmbreeBVH(mesh)
    from ..accel.warp import WarpBVH

    return WarpBVH(mesh)


class _Methods:
    """The accelerators an animation renders every frame with, on equal terms (one render
    driver, the same rays, culls and shading): the tet walk and the chosen baselines, a kd-tree
    rebuilt per frame (the seed paper's), Embree rebuilt per frame and Warp's BVH refit per
    frame (what a user picks today for deforming meshes)."""

    def __init__(self, mesh, precision, baselines):
        from ..accel.tetwalk import TetWalk

        self.walk = TetWalk(mesh, precision=precision)
        self.baselines = {name: _make_baseline(name, mesh) for name in baselines}

    def render_frame(self, cur, cam, light, rec, frames_dir, i, cost_images, kd_frames):
        """Render frame i by every method, fill rec, write the frames; returns the walk's
        result."""
        from ..renderer.driver import render

        self.walk.update(cur)
        res = render(cur, cam, light=light, accelerator=self.walk, cost_image=cost_images)
        rec.update(tet_render_s=res.seconds, tet_primary_s=res.timings["primary"],
                   tet_shadow_s=res.timings["shadow"],
                   kdop_culled=int(res.counters["kdop_culled"]),
                   coverage_culled=int(res.counters["coverage_culled"]),
                   lost_rays=int(res.lost), step_cap_hits=int(res.step_cap_hits),
                   tets_per_ray=float(res.steps.mean()))
        write_png(frames_dir / f"tet_{i:04d}.png", res.image)
        if cost_images and res.cost is not None:
            write_png(frames_dir / f"cost_tet_{i:04d}.png", res.cost)
        for keys in BASELINES.values():
            rec.update(dict.fromkeys(keys))
        rec.update(kd_nodes_per_ray=None, warp_fresh_render_s=None)
        for name, acc in self.baselines.items():
            upd, ren, agr = BASELINES[name]
            acc.update(cur)  # kd-tree and Embree: a rebuild; Warp: a refit
            bres = render(cur, cam, light=light, accelerator=acc,
                          cost_image=cost_images and name == "kd")
            rec.update({upd: acc.timings["update"], ren: bres.seconds,
                        agr: agreement(res.face, bres.face)})
            if name == "kd":
                rec["kd_nodes_per_ray"] = float(np.mean(bres.steps))
                if kd_frames:
                    write_png(frames_dir / f"kd_{i:04d}.png", bres.image)
                if cost_images and bres.cost is not None:
                    write_png(frames_dir / f"cost_kd_{i:04d}.png", bres.cost)
            if name == "warp" and i % WARP_FRESH_EVERY == 0:
                fresh = _make_baseline("warp", cur)
                rec["warp_fresh_render_s"] = render(cur, cam, light=light,
                                                    accelerator=fresh).seconds
        return res

    def warm_up(self, mesh, scene, times):
        """Compile every kernel a frame uses before any is timed: a render at the frames' size
        (the walk's kernels are specialised on it: camera rays are traced in the eye's frame
        only when there are enough of them), the validation, one short advection of a copy of
        the points, and each baseline's update and render."""
        import fields

        from ..exact.validate import validate
        from ..renderer.driver import render

        t = float(times[0])
        self.walk.update(mesh)
        render(mesh, scene.camera_at(t), light=scene.light_at(t), accelerator=self.walk)
        validate(mesh)
        if scene.field is not None and len(times) > 1:
            dt = 1e-6 * (float(times[1]) - t)
            fields.advect(scene.field, np.array(mesh.points, copy=True), t, t + dt,
                          return_info=True)
        cam = scene.camera_at(t, 8, 8)
        for acc in self.baselines.values():
            acc.update(mesh)
            render(mesh, cam, light=scene.light_at(t), accelerator=acc)


def _surface_deform_seconds(scene, prev, t0, t1) -> float:
    """Seconds to advect the surface vertices of ``prev`` alone from t0 to t1: what a baseline
    that deforms only its triangles pays for the frame's deformation (the tets advect every
    vertex).  The baselines render the tets' positions, so the result is only timed."""
    import fields

    if scene.field is None:
        return 0.0
    p = np.array(prev.surface_points, copy=True)
    t_start = time.perf_counter()
    fields.advect(scene.field, p, t0, t1)
    return time.perf_counter() - t_start


def _advance(i, times, cur, pol, scene, rec, with_surface=False):
    """Frame i's mesh, validated under the inversion policy; rec gets the deformation and
    validation keys (with_surface: also ``surface_deform_s``, the baselines' deformation)."""
    rec["surface_deform_s"] = 0.0 if with_surface else None
    if i == 0:
        from ..exact.validate import validate

        rep = validate(cur)
        if not rep.ok:
            raise InputError(f"the rest mesh of scene {scene.name!r} is invalid: "
                             f"{rep.summary()}")
        rec.update(deform_s=0.0, deform_steps=0, rebuilds=0)
    else:
        deform = {}
        prev = cur
        step = pol.advance(cur, advect_frame_fn(scene, deform), float(times[i - 1]),
                           float(times[i]), frame=i, field=scene.field)
        rep, cur = step.report, step.mesh
        rec.update(deform_s=deform.get("s", 0.0), deform_steps=deform.get("steps", 0),
                   rebuilds=pol.n_rebuilds)
        if with_surface:
            rec["surface_deform_s"] = _surface_deform_seconds(scene, prev, float(times[i - 1]),
                                                              float(times[i]))
    rec.update(validate_s=rep.seconds, n_inverted=rep.n_inverted,
               n_degenerate=rep.n_degenerate, min_volume_ratio=rep.min_volume_ratio,
               min_scaled_jacobian=rep.min_scaled_jacobian)
    return cur


def animate(scene: Scene, out, *, frames: int | None = None, size: int | None = None,
            baselines=True, embree: bool | None = None, policy: str | None = None,
            cost_images: bool = False, kd_frames: bool = False, precision: str = "float64",
            progress: bool = True, gif: bool = True, stop_after: int | None = None,
            threads: int | None = None) -> AnimationResult:
    """Run the scene's animation, writing frames, report.json and plots into ``out``.

    Parameters
    ----------
    scene : Scene
    out : path
        Output folder (created). Finished frames found there are kept, not redone.
    frames, size : int, optional
        Override the scene's frame count and (square) image size.
    baselines : bool, str or list of str
        Also render every frame through the same driver by the baselines: True (default) every
        installed one of ``BASELINES`` (the kd-tree rebuilt per frame; Embree rebuilt per frame
        and Warp's BVH refit per frame when their extras are installed), False none, or names
        (``"kd,embree,warp"`` or a list).  Each baseline's frame time adds the advection of the
        surface vertices alone (``surface_deform_s``) to its update and render.
    embree : bool, optional
        Force Embree in or out of the baselines.
    policy : {"stop", "substep", "rebuild"}, optional
        Inversion policy (default: the scene's).
    cost_images : bool
        Also write the tets-visited (and kd nodes-visited) false-colour images.
    kd_frames : bool
        Also write the kd-tree's frame images.
    precision : {"float64", "float32"}
        Precision of the tet walk.
    progress : bool
        Show a progress bar (frames, with the last frame's times).
    gif : bool
        Write animation.gif (and .mp4) at the end.
    stop_after : int, optional
        Render at most this many new frames in this call (a later call continues).
    threads : int, optional
        numba threads for the run (default: the environment variable ``DEFORMTET_THREADS``,
        else numba's setting, the cores).  Warp's CPU queries
        run on one thread whatever this says, and Embree's build uses its own (TBB) threads:
        for one-thread comparisons pin the process too (``taskset -c 0``).

    Returns
    -------
    AnimationResult
    """
    import numba

    scene = scene.reduced(frames=frames, size=size)
    times = scene.times()
    out = Path(out)
    names = choose_baselines(baselines, embree)
    if threads is None and os.environ.get("DEFORMTET_THREADS"):
        try:
            threads = int(os.environ["DEFORMTET_THREADS"])
        except ValueError:
            raise InputError(f"DEFORMTET_THREADS must be a whole number, got "
                             f"{os.environ['DEFORMTET_THREADS']!r}") from None
    if threads is not None:
        if int(threads) < 1 or int(threads) > numba.config.NUMBA_NUM_THREADS:
            raise InputError(f"threads must be in 1..{numba.config.NUMBA_NUM_THREADS} (the "
                             f"cores numba was started with), got {threads}")
        old_threads = numba.get_num_threads()
        numba.set_num_threads(int(threads))
        try:
            return animate(scene, out, baselines=names, policy=policy, cost_images=cost_images,
                           kd_frames=kd_frames, precision=precision, progress=progress,
                           gif=gif, stop_after=stop_after)
        finally:
            numba.set_num_threads(old_threads)

    # ---- everything that can fail on bad input happens before any file is written
    check_scene(scene, times)
    pol = inversion_policy(scene, policy)
    mesh, domain = build_scene_mesh(scene, progress=progress)
    _check_camera_inside(mesh, scene, times)
    with OutputLock(out):  # one run at a time in a folder
        return _run(scene, out, mesh, domain, times, pol, names, precision, progress,
                    stop_after, cost_images, kd_frames, gif)


def _run(scene, out, mesh, domain, times, pol, names, precision, progress, stop_after,
         cost_images, kd_frames, gif) -> AnimationResult:
    """The frame loop of :func:`animate`, once its inputs are checked and ``out`` is locked."""
    import numba

    frames_dir = out / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)

    ropts = {"baselines": names, "threads": numba.get_num_threads()}
    start_frame, cur, records = _resume(out, scene, mesh, domain, times, precision, ropts)
    saved_tets = cur.tets if cur.tets is not mesh.tets else None  # a resumed rebuilt mesh
    if records:  # the policy's count goes on from the finished frames'
        pol.n_rebuilds = int(records[-1].get("rebuilds") or 0)
    methods = _Methods(cur, precision, names)
    methods.warm_up(cur, scene, times)  # numba compilation is excluded from the timings
    rendered = []
    bar = None
    iterator = range(start_frame, len(times))
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(iterator, desc=f"{scene.name}", unit="frame", initial=start_frame,
                   total=len(times))
        iterator = bar
    for i in iterator:
        if stop_after is not None and len(rendered) >= stop_after:
            break
        t = float(times[i])
        rec = {"frame": i, "t": t}
        cur = _advance(i, times, cur, pol, scene, rec, with_surface=bool(names))
        methods.render_frame(cur, scene.camera_at(t), scene.light_at(t), rec, frames_dir, i,
                             cost_images, kd_frames)
        records.append(rec)
        rendered.append(i)
        # state first, then the report that names the frame finished
        save_state(out / _STATE, cur, i + 1, rest=mesh, mesh_saved=cur.tets is saved_tets)
        saved_tets = cur.tets
        write_json(out / "report.json",
                   build_report(scene, mesh, domain, records, len(times), precision, **ropts))
        if bar is not None:
            bar.set_postfix(_postfix(rec))
    if bar is not None:
        bar.close()
    report = build_report(scene, mesh, domain, records, len(times), precision, **ropts)
    write_json(out / "report.json", report)
    if rendered or not (out / "times.png").exists():
        plot_times(report, out / "times.png")
    if gif and (rendered or not (out / "animation.gif").exists()):
        write_movie(frames_dir, out, n_frames=len(times))
    return AnimationResult(out, report, rendered)


def _postfix(rec) -> dict:
    """The progress bar's per-frame times (ms) of the tets and the baselines."""
    out = {"tet_ms": f"{1e3 * (rec['deform_s'] + rec['validate_s'] + rec['tet_render_s']):.0f}"}
    for name, (upd, ren, _) in BASELINES.items():
        if rec.get(upd) is not None:
            ms = 1e3 * ((rec.get("surface_deform_s") or 0.0) + rec[upd] + rec[ren])
            out[f"{name}_ms"] = f"{ms:.0f}"
    return out


def inversion_policy(scene, policy: str | None = None):
    """The :class:`deformtet.pipeline.policy.InversionPolicy` an animation of ``scene`` applies
    (mode ``policy``, default ``scene.policy``; ``"rebuild"`` re-tetrahedralizes the deformed
    surfaces with ``scene.build``); the scene checks apply the same."""
    from .policy import POLICIES, InversionPolicy

    mode = policy or scene.policy
    if mode not in POLICIES:
        raise InputError(f"scene {scene.name!r}: unknown inversion policy {mode!r}; choose one "
                         f"of {', '.join(POLICIES)}")
    return InversionPolicy(mode=mode, rebuild_fn=_rebuild_fn(scene) if mode == "rebuild" else None)


def advect_frame_fn(scene, timer=None):
    """``advect_fn(points, t0, t1, n_substeps)`` for :meth:`InversionPolicy.advance`: the
    scene's field over one frame, with ``n_substeps`` > 1 capping the step at |t1 - t0| /
    n_substeps (an animation may run backwards).  timer: a dict that accumulates ``"s"``
    (seconds) and ``"steps"``."""
    import fields

    def advect_fn(p, a, b, n_sub):
        t_start = time.perf_counter()
        field = scene.field if scene.field is not None else fields.Field()  # None: no motion
        res = fields.advect(field, p, a, b, return_info=True,
                            max_step=abs(b - a) / n_sub if n_sub > 1 else None)
        if timer is not None:
            timer["s"] = timer.get("s", 0.0) + time.perf_counter() - t_start
            timer["steps"] = timer.get("steps", 0) + res.n_steps
        return res.points
    return advect_fn


def _rebuild_fn(scene):
    def rebuild(mesh, t):
        from ..mesh.build import tetrahedralize

        surf = mesh.surface()
        lo, hi = mesh.points.min(axis=0), mesh.points.max(axis=0)
        pad = 1e-9 * np.linalg.norm(hi - lo)
        new = tetrahedralize((np.asarray(surf.vertices), np.asarray(surf.faces)),
                             domain=np.stack([lo - pad, hi + pad]), **scene.build)
        if len(new.surface_faces) != len(mesh.surface_faces):
            # an approximate backend (fTetWild, after TetGen refused the deformed surface)
            # remeshed the surface: the frames from here on show another surface
            warnings.warn(
                f"scene {scene.name!r}: the rebuild at t={t:.4g} used {new.stats.get('backend')}"
                f" ({new.stats.get('backend_reason', '')}), which changed the surface from "
                f"{len(mesh.surface_faces):,} to {len(new.surface_faces):,} triangles; the "
                "frames from here on show that surface. build={'backend': 'tetgen'} keeps it "
                "exact (and stops where TetGen refuses)", stacklevel=2)
        return new
    return rebuild


def run_script(scene_fn, argv=None) -> int:
    """Command line of an animation script: ``[--frames N] [--size W] [--out DIR] ...``.

    Parameters
    ----------
    scene_fn : callable () -> Scene
    """
    import argparse

    sc = scene_fn()
    ap = argparse.ArgumentParser(description=f"Run the {sc.name} animation.")
    ap.add_argument("--frames", type=int, default=None, help=f"default {sc.frames}")
    ap.add_argument("--size", type=int, default=None, help=f"default {sc.width}")
    ap.add_argument("--out", default=f"out/{sc.name}")
    ap.add_argument("--no-baselines", action="store_true")
    ap.add_argument("--baselines", metavar="NAMES", help="e.g. kd,embree,warp")
    ap.add_argument("--threads", type=int)
    ap.add_argument("--policy", choices=["stop", "substep", "rebuild"])
    ap.add_argument("--cost", action="store_true")
    ap.add_argument("--precision", default="float64", choices=["float64", "float32"])
    args = ap.parse_args(argv)
    res = animate(sc, args.out, frames=args.frames, size=args.size,
                  baselines=False if args.no_baselines else (args.baselines or True),
                  policy=args.policy, cost_images=args.cost, precision=args.precision,
                  threads=args.threads)
    print_table(res.report)
    print(f"outputs in {res.out}/ (frames/, animation.gif, report.json, times.png)")
    return 0

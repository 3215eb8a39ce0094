"""The animation pipeline: one build, N deformed frames, validated, rendered, timed.

Per frame: advect every tet vertex (``fields.advect``), validate exactly (the inversion policy
decides what happens to a frame that would invert a tet; nothing is rendered from an invalid
mesh), render by the tet walk, and, unless turned off, render the same frame by a kd-tree rebuilt
from the deformed surface and by Embree (when installed), comparing hit faces pixel by pixel.

Outputs in ``out``: ``frames/tet_XXXX.png`` (``kd_XXXX.png``, ``cost_tet_XXXX.png`` and
``cost_kd_XXXX.png`` on request), ``animation.gif`` (and ``animation.mp4`` when imageio's ffmpeg
plugin is installed), ``report.json``, ``times.png``. Frames are written atomically (temp file,
then rename) together with the state needed to resume, so an interrupted run continues where it
stopped and finished frames are never redone.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .scene import Scene, required_domain
from ..mesh.surfaces import InputError

REPORT_FRAME_KEYS = ("frame", "t", "deform_s", "deform_steps", "validate_s", "tet_render_s",
                     "kd_build_s", "kd_render_s", "embree_build_s", "embree_render_s",
                     "agreement", "agreement_embree", "n_inverted", "n_degenerate",
                     "min_volume_ratio", "min_scaled_jacobian", "lost_rays", "step_cap_hits",
                     "tets_per_ray", "kd_nodes_per_ray", "rebuilds", "tet_primary_s",
                     "tet_shadow_s", "kdop_culled", "coverage_culled")
_STATE = "state.npz"


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _write_png(path: Path, image: np.ndarray) -> None:
    import imageio.v3 as iio

    _atomic_write_bytes(path, iio.imwrite("<bytes>", image, extension=".png"))


def _write_json(path: Path, obj) -> None:
    _atomic_write_bytes(path, json.dumps(obj, indent=1, default=_json_default).encode())


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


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


def build_scene_mesh(scene: Scene, *, progress: bool | None = None):
    """Tetrahedralize the domain the scene requires (cached). Returns (mesh, domain)."""
    from ..mesh.build import tetrahedralize

    domain = required_domain(scene)
    mesh = tetrahedralize(scene.surfaces, domain=domain, progress=progress, **scene.build)
    return mesh, domain


def _agreement(a: np.ndarray, b: np.ndarray) -> float:
    return float((a == b).mean())


def animate(scene: Scene, out, *, frames: int | None = None, size: int | None = None,
            baselines: bool = True, embree: bool | None = None, policy: str | None = None,
            cost_images: bool = False, kd_frames: bool = False, precision: str = "float64",
            progress: bool = True, gif: bool = True,
            stop_after: int | None = None) -> AnimationResult:
    """Run the scene's animation, writing frames, report.json and plots into ``out``.

    Parameters
    ----------
    scene : Scene
    out : path
        Output folder (created). Finished frames found there are kept, not redone.
    frames, size : int, optional
        Override the scene's frame count and (square) image size.
    baselines : bool
        Also render every frame by a per-frame kd-tree rebuild (and Embree, when installed).
    embree : bool, optional
        Force Embree on/off (default: when installed and ``baselines``).
    policy : {"stop", "substep", "rebuild"}, optional
        Inversion policy (default: the scene's).
    cost_images : bool
        Also write the tets-visited (and kd nodes-visited) false-colour images.
    kd_frames : bool
        Also write the kd-tree's frame images.
    precision : {"float64", "float32"}
        Precision of the tet walk.
    stop_after : int, optional
        Render at most this many new frames in this call (a later call continues).

    Returns
    -------
    AnimationResult
    """
    from ..render.driver import render

    scene = scene.reduced(frames=frames, size=size)
    times = scene.times()
    out = Path(out)
    frames_dir = out / "frames"
    have_embree = False
    if baselines and embree is not False:
        from ..accel.embree import has_embree

        have_embree = has_embree()
        if embree and not have_embree:
            raise InputError("embree=True needs the embree extra: pip install 'deformtet[embree]'")

    # ---- everything that can fail on bad input happens before any file is written
    mesh, domain = build_scene_mesh(scene, progress=progress)
    _check_camera_inside(mesh, scene, times[:1])
    frames_dir.mkdir(parents=True, exist_ok=True)

    report_path = out / "report.json"
    old = {}
    if report_path.exists():
        try:
            old_report = json.loads(report_path.read_text())
            same = (old_report.get("mesh", {}).get("cache_key") == mesh.stats.get("cache_key")
                    and old_report.get("options") == _report(scene, mesh, domain, [], len(times),
                                                             precision)["options"])
            if same:
                old = {r["frame"]: r for r in old_report.get("frames", [])
                       if r["frame"] < len(times) and r["t"] == float(times[r["frame"]])}
        except (json.JSONDecodeError, KeyError, TypeError):
            old = {}
    state_path = out / _STATE
    start_frame, points = 0, mesh.points
    if old and state_path.exists():
        with np.load(state_path) as z:
            if int(z["n_points"]) == mesh.n_points:
                start_frame = int(z["next_frame"])
                points = z["points"]
    start_frame = min(start_frame, max(old.keys(), default=-1) + 1)
    records = [old[i] for i in range(start_frame) if i in old]
    if len(records) != start_frame:  # report and state disagree: start over
        start_frame, points, records = 0, mesh.points, []

    pol = inversion_policy(scene, policy)
    rendered = []
    cur = mesh.with_points(points)
    iterator = range(start_frame, len(times))
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(iterator, desc=f"{scene.name}", unit="frame", initial=start_frame,
                   total=len(times))
        iterator = bar
    # warm up the kernels (numba compilation is excluded from the timings)
    _warm_up(cur, scene, times, precision, baselines, have_embree)
    for i in iterator:
        if stop_after is not None and len(rendered) >= stop_after:
            break
        t = float(times[i])
        rec = {"frame": i, "t": t}
        if i == 0:
            rec.update(deform_s=0.0, deform_steps=0)
            from ..exact.validate import validate

            rep = validate(cur)
            if not rep.ok:
                raise InputError(f"the rest mesh of scene {scene.name!r} is invalid: "
                                 f"{rep.summary()}")
            rec["rebuilds"] = 0
        else:
            t_prev = float(times[i - 1])
            deform = {}
            advect_fn = advect_frame_fn(scene, deform)
            step = pol.advance(cur, advect_fn, t_prev, t, frame=i, field=scene.field)
            rep = step.report
            cur = step.mesh
            rec.update(deform_s=deform.get("s", 0.0), deform_steps=deform.get("steps", 0),
                       rebuilds=pol.n_rebuilds)
        rec.update(validate_s=rep.seconds, n_inverted=rep.n_inverted,
                   n_degenerate=rep.n_degenerate, min_volume_ratio=rep.min_volume_ratio,
                   min_scaled_jacobian=rep.min_scaled_jacobian)
        cam = scene.camera_at(t)
        light = scene.light_at(t)
        res = render(cur, cam, light=light, precision=precision, cost_image=cost_images)
        rec.update(tet_render_s=res.seconds, tet_primary_s=res.timings["primary"],
                   tet_shadow_s=res.timings["shadow"],
                   kdop_culled=int(res.counters.get("kdop_culled", 0)),
                   coverage_culled=int(res.counters.get("coverage_culled", 0)),
                   lost_rays=int(res.lost),
                   step_cap_hits=int(res.step_cap_hits),
                   tets_per_ray=float(res.steps.mean()))
        _write_png(frames_dir / f"tet_{i:04d}.png", res.image)
        if cost_images and getattr(res, "cost", None) is not None:
            _write_png(frames_dir / f"cost_tet_{i:04d}.png", res.cost)
        rec.update(kd_build_s=None, kd_render_s=None, embree_build_s=None, embree_render_s=None,
                   agreement=None, agreement_embree=None, kd_nodes_per_ray=None)
        if baselines:
            from ..accel.kdtree import KdTree

            t_build = time.perf_counter()
            kd = KdTree.build(cur.points, cur.surface_faces)
            rec["kd_build_s"] = time.perf_counter() - t_build
            kres = render(cur, cam, light=light, accelerator=kd, cost_image=cost_images)
            rec["kd_render_s"] = kres.seconds
            rec["agreement"] = _agreement(res.face, kres.face)
            if getattr(kres, "steps", None) is not None:
                rec["kd_nodes_per_ray"] = float(np.mean(kres.steps))
            if kd_frames:
                _write_png(frames_dir / f"kd_{i:04d}.png", kres.image)
            if cost_images and getattr(kres, "cost", None) is not None:
                _write_png(frames_dir / f"cost_kd_{i:04d}.png", kres.cost)
            if have_embree:
                from ..accel.embree import EmbreeScene

                t_build = time.perf_counter()
                es = EmbreeScene(cur.points, cur.surface_faces)
                rec["embree_build_s"] = time.perf_counter() - t_build
                eres = render(cur, cam, light=light, accelerator=es)
                rec["embree_render_s"] = eres.seconds
                rec["agreement_embree"] = _agreement(res.face, eres.face)
        records.append(rec)
        rendered.append(i)
        # state first, then the report that names the frame finished
        _save_state(state_path, cur.points, i + 1)
        report = _report(scene, mesh, domain, records, len(times), precision)
        _write_json(report_path, report)
        if bar is not None:
            bar.set_postfix(tet_ms=f"{1e3 * (rec['deform_s'] + rec['validate_s'] + rec['tet_render_s']):.0f}",
                            kd_ms=(f"{1e3 * (rec['kd_build_s'] + rec['kd_render_s']):.0f}"
                                   if rec["kd_build_s"] is not None else "-"))
    if bar is not None:
        bar.close()
    report = _report(scene, mesh, domain, records, len(times), precision)
    _write_json(report_path, report)
    if rendered or not (out / "times.png").exists():
        plot_times(report, out / "times.png")
    if gif and (rendered or not (out / "animation.gif").exists()):
        write_movie(frames_dir, out, n_frames=len(times))
    return AnimationResult(out, report, rendered)


def _warm_up(mesh, scene, times, precision, baselines, have_embree):
    """Compile every kernel a frame uses before any is timed: a render at the frames' size (the
    walk's kernels are specialised on it: camera rays are traced in the eye's frame only when
    there are enough of them, ``trace.EYE_FRAME_RAYS_PER_POINT``), the validation, one short
    advection of a copy of the points, and the kd-tree's and Embree's builds and renders."""
    import fields

    from ..render.driver import render
    from ..exact.validate import validate

    t = float(times[0])
    render(mesh, scene.camera_at(t), light=scene.light_at(t), precision=precision)
    validate(mesh)
    if scene.field is not None and len(times) > 1:
        dt = 1e-6 * (float(times[1]) - t)
        fields.advect(scene.field, np.array(mesh.points, copy=True), t, t + dt, return_info=True)
    cam = scene.camera_at(t, 8, 8)
    if baselines:
        from ..accel.kdtree import KdTree

        kd = KdTree.build(mesh.points, mesh.surface_faces)
        render(mesh, cam, light=scene.light_at(t), accelerator=kd)
        if have_embree:
            from ..accel.embree import EmbreeScene

            render(mesh, cam, light=scene.light_at(t),
                   accelerator=EmbreeScene(mesh.points, mesh.surface_faces))


def inversion_policy(scene, policy: str | None = None):
    """The :class:`deformtet.validate.InversionPolicy` an animation of ``scene`` applies (mode
    ``policy``, default ``scene.policy``; ``"rebuild"`` re-tetrahedralizes the deformed surfaces
    with ``scene.build``); the scene checks apply the same."""
    from ..exact.validate import InversionPolicy

    mode = policy or scene.policy
    return InversionPolicy(mode=mode, rebuild_fn=_rebuild_fn(scene) if mode == "rebuild" else None)


def advect_frame_fn(scene, timer=None):
    """``advect_fn(points, t0, t1, n_substeps)`` for :meth:`InversionPolicy.advance`: the
    scene's field over one frame, with ``n_substeps`` > 1 capping the step at |t1 - t0| /
    n_substeps (an animation may run backwards).  timer: a dict that accumulates ``"s"`` (seconds) and ``"steps"``."""
    import fields

    def advect_fn(p, a, b, n_sub):
        t_start = time.perf_counter()
        res = fields.advect(scene.field, p, a, b, return_info=True,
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
        return tetrahedralize((np.asarray(surf.vertices), np.asarray(surf.faces)),
                              domain=np.stack([lo - pad, hi + pad]), **scene.build)
    return rebuild


def _save_state(path: Path, points, next_frame: int) -> None:
    tmp = path.with_name(".state.tmp.npz")
    np.savez(tmp, points=points, next_frame=np.array(next_frame),
             n_points=np.array(len(points)))
    os.replace(tmp, path)


def _report(scene, mesh, domain, records, n_frames, precision) -> dict:
    def total(key):
        vals = [r.get(key) for r in records]
        if any(v is None for v in vals) or not vals:
            return None
        return float(sum(vals))

    tet_total = sum(r["deform_s"] + r["validate_s"] + r["tet_render_s"] for r in records)
    kd = total("kd_build_s")
    kd = None if kd is None else kd + total("kd_render_s")
    em = total("embree_build_s")
    em = None if em is None else em + total("embree_render_s")
    stats = {k: v for k, v in mesh.stats.items() if k not in ("relabelled_for_manifold",)}
    return {
        "scene": scene.name,
        "frames_total": n_frames,
        "frames_done": len(records),
        "options": {"width": scene.width, "height": scene.height, "frames": n_frames,
                    "t0": scene.t0, "t1": scene.t1, "precision": precision,
                    "policy": scene.policy, "build": scene.build, "padding": scene.padding,
                    "field": repr(scene.field)},
        "domain": np.asarray(domain).tolist(),
        "mesh": stats,
        "frames": records,
        "totals": {
            "build_s": float(mesh.stats.get("build_seconds", 0.0)),
            "build_cached": bool(mesh.stats.get("cache_hit", False)),
            "tet_total_s": tet_total,
            "kd_total_s": kd,
            "embree_total_s": em,
            "kd_over_tet": None if kd is None or tet_total == 0 else kd / tet_total,
            "embree_over_tet": None if em is None or tet_total == 0 else em / tet_total,
            "kd_over_tet_with_build": (None if kd is None else
                                       kd / (tet_total + mesh.stats.get("build_seconds", 0.0))),
            "lost_rays": int(sum(r["lost_rays"] for r in records)),
            "step_cap_hits": int(sum(r["step_cap_hits"] for r in records)),
            "n_inverted": int(sum(r["n_inverted"] for r in records)),
            "min_agreement": (None if not records or any(r["agreement"] is None
                                                         for r in records)
                              else float(min(r["agreement"] for r in records))),
            "rebuilds": int(records[-1].get("rebuilds", 0)) if records else 0,
        },
    }


def plot_times(report: dict, path: Path) -> None:
    """Stacked per-frame time by stage for each method (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fr = report["frames"]
    if not fr:
        return
    x = np.array([r["frame"] for r in fr])
    fig, ax = plt.subplots(figsize=(8, 4), dpi=100)
    w = 0.28
    stages = [("deform_s", "deform", "#4c72b0"), ("validate_s", "validate", "#55a868"),
              ("tet_render_s", "walk render", "#c44e52")]
    bottom = np.zeros(len(fr))
    for key, label, color in stages:
        v = np.array([r[key] for r in fr]) * 1e3
        ax.bar(x - w, v, w, bottom=bottom, label=f"tets: {label}", color=color)
        bottom += v
    for off, (b, r, name, colors) in ((0.0, ("kd_build_s", "kd_render_s", "kd-tree",
                                             ("#8172b2", "#ccb974"))),
                                      (w, ("embree_build_s", "embree_render_s", "Embree",
                                           ("#64b5cd", "#8c8c8c")))):
        if fr[0].get(b) is None:
            continue
        vb = np.array([q[b] for q in fr]) * 1e3
        vr = np.array([q[r] for q in fr]) * 1e3
        ax.bar(x + off, vb, w, label=f"{name}: rebuild", color=colors[0])
        ax.bar(x + off, vr, w, bottom=vb, label=f"{name}: render", color=colors[1])
    ax.set_xlabel("frame")
    ax.set_ylabel("time per frame (ms)")
    ax.set_title(f"{report['scene']}: time to image per frame")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def write_movie(frames_dir: Path, out: Path, n_frames: int, fps: int = 20) -> None:
    """animation.gif from the tet frames (and animation.mp4 when ffmpeg is available)."""
    import imageio.v3 as iio

    paths = [frames_dir / f"tet_{i:04d}.png" for i in range(n_frames)]
    paths = [p for p in paths if p.exists()]
    if not paths:
        return
    imgs = [iio.imread(p) for p in paths]
    _atomic_write_bytes(out / "animation.gif",
                        iio.imwrite("<bytes>", imgs, extension=".gif", duration=1000 / fps,
                                    loop=0))
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return
    try:
        import imageio

        tmp = out / ".animation.tmp.mp4"
        imageio.mimwrite(tmp, imgs, fps=fps, format="FFMPEG", macro_block_size=1)
        os.replace(tmp, out / "animation.mp4")
    except Exception:  # noqa: BLE001 - the MP4 is optional; the GIF is written
        pass


def print_table(report: dict) -> str:
    """The per-method totals as a text table (also returned)."""
    t = report["totals"]
    n = max(report["frames_done"], 1)
    lines = [f"scene {report['scene']}: {report['frames_done']} frames, "
             f"{report['options']['width']}x{report['options']['height']}, "
             f"{report['mesh']['n_tets']} tets ({report['mesh'].get('backend')})",
             f"{'method':<22}{'total s':>10}{'per frame ms':>14}{'vs tets':>10}",
             f"{'one-time build':<22}{t['build_s']:>10.2f}"
             f"{'':>14}{'(cached)' if t['build_cached'] else '':>10}",
             f"{'tets (deform+val+walk)':<22}{t['tet_total_s']:>10.3f}"
             f"{1e3 * t['tet_total_s'] / n:>14.1f}{1.0:>10.2f}"]
    if t["kd_total_s"] is not None:
        lines.append(f"{'kd-tree rebuild+render':<22}{t['kd_total_s']:>10.3f}"
                     f"{1e3 * t['kd_total_s'] / n:>14.1f}{t['kd_over_tet']:>10.2f}")
    if t["embree_total_s"] is not None:
        lines.append(f"{'Embree rebuild+render':<22}{t['embree_total_s']:>10.3f}"
                     f"{1e3 * t['embree_total_s'] / n:>14.1f}{t['embree_over_tet']:>10.2f}")
    lines.append(f"lost rays {t['lost_rays']}, step-cap hits {t['step_cap_hits']}, inverted tets "
                 f"{t['n_inverted']}, rebuilds {t['rebuilds']}, min agreement "
                 f"{t['min_agreement']}")
    text = "\n".join(lines)
    print(text)
    return text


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
    ap.add_argument("--policy", choices=["stop", "substep", "rebuild"])
    ap.add_argument("--cost", action="store_true")
    ap.add_argument("--precision", default="float64", choices=["float64", "float32"])
    args = ap.parse_args(argv)
    res = animate(sc, args.out, frames=args.frames, size=args.size,
                  baselines=not args.no_baselines, policy=args.policy, cost_images=args.cost,
                  precision=args.precision)
    print_table(res.report)
    print(f"outputs in {res.out}/ (frames/, animation.gif, report.json, times.png)")
    return 0

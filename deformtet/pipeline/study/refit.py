"""Where a refit BVH breaks down: the tet walk against refit and rebuilt BVHs under growing
deformation.

A user ray tracing a deforming mesh can keep ONE constrained tetrahedralization and walk it
(no acceleration structure to update, but every tet vertex moves, every frame is validated, and
a frame that would invert tets needs a new tetrahedralization), refit a BVH every frame (cheap
updates, but the tree's boxes grow as the triangles drift apart from the grouping the tree was
built for), or rebuild a tree every frame.  This part runs each shipped scene's animation with
its field scaled by 1x, 2x, 4x and 8x (``scene.field * s``) and renders every frame through the
one render driver (:func:`deformtet.render`: the same camera rays, coverage cull, shading and
shadow rays) by five methods:

``tets``
    The tet walk.  Per frame: advect every tet vertex, validate exactly, and, under the scene's
    ``"rebuild"`` inversion policy (:func:`deformtet.pipeline.animate.inversion_policy`),
    re-tetrahedralize the deformed surfaces when the frame would invert a tet (by TetGen
    alone, ``REBUILD_BUILD``).  When even a freshly rebuilt mesh inverts within one frame, the
    frame is advanced in halves (each half under the same policy, down to ``MAX_SPLIT``
    pieces); when that fails too, or TetGen refuses the deformed surface, the tets stop and so
    does the comparison (every method renders the tets' mesh).  The frame's cost is the
    advection, validation and rebuilds (with the new topology's walk layout and camera-view
    data) plus the render.
``warp_refit``
    NVIDIA Warp's BVH (:class:`deformtet.WarpBVH`, CPU) refit every frame.
``warp_rebuild``
    Warp's BVH built anew every frame (``refit=False``).
``embree``, ``kd``
    Embree and the SAH kd-tree, rebuilt every frame.

Each baseline's frame cost is the advection of the surface vertices alone (what a pipeline that
deforms only its triangles pays), its update and its render; the baselines render the tets'
positions, so their hit faces are compared pixel by pixel with the walk's.  Every frame the
refit tree's render time is divided by the fresh tree's on the same frame (``warp_rebuild`` is
that fresh tree): the refit decay.  The driver renders the tets' TetMesh, so after a tets
rebuild (its surface triangles renumbered) the refit baseline builds a new tree too: those
frames are counted (``rebuilds`` of ``warp_refit``) and the decay table gives the refit tree's
age.

Frame 0 (the rest pose every method builds from) warms up every kernel and is not timed: the
tables hold frames 1 .. n-1.  The methods render each frame in an order rotated frame by frame,
all on ``THREADS`` thread(s): Warp's CPU backend runs on one, so numba (the walk, the kd-tree)
and Embree's trace are set to the same.  Rebuilds bypass the build cache (``cache=False``), so
their time is a build's, not a load's.  Each strength builds its own rest mesh (the domain
holds the geometry swept by the scaled field; cached, not timed).

Cases and levels:

- ``tiny``: the elephant bend at 1x and 8x, its first 8 frames at its own frame spacing, 32 x
  32 pixels (the test suite's: no rebuild at 1x, one at 8x).
- ``quick``: the four shipped scenes and a mixing flow (``knot_abc``: an ABC flow in a box
  around the knot, see :func:`mixing_scene`) at 1x, 2x, 4x and 8x, 10 frames spread over each
  animation (as ``--frames`` does: larger steps per frame than the scene's own), 96 x 96.
- ``full``: the same cases at their own frame counts (``FULL_MAX_FRAMES`` caps them, above
  every shipped count), 256 x 256.

Tables: ``methods`` (one row per scene, strength and method: per-frame medians, totals, the
ratio to the Warp refit, rebuilds, the first rebuild frame) and ``frames`` (one row per scene,
strength and frame: every method's cost, hit-face agreement with the walk, and the refit
decay).
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .common import StudyResult, check_level, markdown_table, savefig

_ANIMATIONS = Path(__file__).resolve().parents[3] / "animations"

#: The shipped scenes, by script name.
SCENES = ("armadillo_twist", "elephant_bend", "knot_leveque", "teapot_in_stadium")
#: The methods, in the tables' and plots' order.
METHODS = ("tets", "warp_refit", "warp_rebuild", "embree", "kd")
LABELS = {
    "tets": "tets: deform all + validate + render (rebuild on inversion)",
    "warp_refit": "Warp BVH refit: deform surface + refit + render",
    "warp_rebuild": "Warp BVH rebuilt every frame",
    "embree": "Embree rebuilt every frame",
    "kd": "kd-tree (SAH) rebuilt every frame",
}
_COLOURS = {"tets": "tab:blue", "warp_refit": "tab:red", "warp_rebuild": "tab:orange",
            "embree": "tab:green", "kd": "tab:purple"}
#: The most pieces a frame is split into when a freshly rebuilt mesh inverts within it.
MAX_SPLIT = 4
#: The full level's frame cap per animation (the shipped scenes have at most 100 frames).
FULL_MAX_FRAMES = 100
#: numba threads of the part: Warp's CPU queries, refits and builds run on one thread, so every
#: method traces on one (the walk and the kd-tree through numba, Embree's trace through its
#: numba-sized pool; Embree's own build threads are TBB's and not set here).
THREADS = 1
#: Build options of the tets' rebuilds, over the scene's own: TetGen alone (its constrained
#: faces are the deformed triangles, unrepaired), so every method keeps rendering the
#: animation's surface; a deformed surface TetGen refuses (self-intersecting triangles) stops
#: the tets, where the ``auto`` backend would fall back to fTetWild, whose envelope
#: approximates the surface (at the scene's scale, by far fewer triangles).  ``cache=False``:
#: a rebuild's time is a build's, never a cached mesh's load.
REBUILD_BUILD = {"backend": "tetgen", "cache": False, "progress": False}
#: The mixing flow's strength at 1x (the ABC flow of :func:`mixing_scene`).
ABC_STRENGTH = 0.1

_LEVELS = {
    "tiny": dict(scenes=("elephant_bend",), mixing=False, strengths=(1.0, 8.0), first=8,
                 size=32),
    "quick": dict(scenes=SCENES, mixing=True, strengths=(1.0, 2.0, 4.0, 8.0), frames=10,
                  size=96),
    "full": dict(scenes=SCENES, mixing=True, strengths=(1.0, 2.0, 4.0, 8.0),
                 frames=FULL_MAX_FRAMES, size=256),
}


def levels() -> dict:
    """The cases, strengths, frames and image sizes of each level: ``frames`` caps a scene's
    frame count (the frames spread over the whole animation), ``first`` keeps the scene's
    first frames at its own frame spacing."""
    return {k: dict(v) for k, v in _LEVELS.items()}


def mixing_scene():
    """The knot under a time-reversed ABC flow confined to a box around it (``knot_abc``).

    The ABC flow (period cell of half-width 0.5, the knot's half-width) is ramped to zero on a
    box 0.2 larger than the knot on every side (``fields.BoxRamp``), so the domain's boundary
    and the camera stay fixed while the knot is stirred, and modulated by
    ``TimeReversal(period=2)``, so it returns to rest at the end (t in [0, 2]); the camera,
    light, frames and build are the knot scene's.  Its strength at 1x is ``ABC_STRENGTH``.
    """
    import fields

    from ..scene import load_scene_script

    knot = load_scene_script(_ANIMATIONS / "knot_leveque.py")
    flow = fields.ABC(center=(0.0, 0.0, 0.0), radius=0.5, strength=ABC_STRENGTH)
    box = fields.BoxRamp(lo=(-0.7, -0.7, -0.45), hi=(0.7, 0.7, 0.45), width=0.2)
    field = flow.ramped(box).modulated(fields.TimeReversal(period=2.0))
    return replace(knot, name="knot_abc", field=field)


def cases(level: str) -> list:
    """``[(name, Scene at strength 1)]`` the level runs."""
    from ..scene import load_scene_script

    cfg = _LEVELS[check_level(level)]
    out = [(n, load_scene_script(_ANIMATIONS / f"{n}.py")) for n in cfg["scenes"]]
    if cfg["mixing"]:
        out.append(("knot_abc", mixing_scene()))
    return out


def _threads() -> int:
    import numba

    return int(numba.get_num_threads())


def _surface_ids(mesh) -> np.ndarray:
    return mesh.topology_cache("surface_vertices",
                               lambda m: np.unique(np.asarray(m.surface_faces).reshape(-1)))


class _Tets:
    """The tets' side of a case: the current mesh, its walk, and the rebuild policy."""

    def __init__(self, scene, mesh):
        import deformtet as dt
        from ..animate import advect_frame_fn, inversion_policy

        self.scene = scene
        self.mesh = mesh
        self.walk = dt.TetWalk(mesh)
        # rebuilds: TetGen alone (see REBUILD_BUILD), built (never a cached mesh's load time)
        rebuild_scene = replace(scene, build={**scene.build, **REBUILD_BUILD})
        self.policy = inversion_policy(rebuild_scene, "rebuild")
        self.advect_fn = advect_frame_fn(scene)
        self.first_rebuild = None
        self.frame_rebuilds = 0

    def _advance(self, mesh, t0, t1, frame, pieces):
        """``mesh`` advanced from t0 to t1 under the policy, halving the interval while a
        freshly rebuilt mesh inverts within it; returns (mesh, pieces used)."""
        from ..policy import InvertedMeshError

        try:
            step = self.policy.advance(mesh, self.advect_fn, t0, t1, frame=frame,
                                       field=self.scene.field)
            return step.mesh, pieces
        except InvertedMeshError as exc:
            if exc.cause != "rebuild" or 2 * pieces > MAX_SPLIT:
                raise
        mid = 0.5 * (t0 + t1)
        mesh, p1 = self._advance(mesh, t0, mid, frame, 2 * pieces)
        mesh, p2 = self._advance(mesh, mid, t1, frame, 2 * pieces)
        return mesh, max(p1, p2)

    def advance(self, t0, t1, frame, camera) -> dict:
        """Deform the mesh to t1 (raises InvertedMeshError / InvalidFrameError when the tets
        cannot go on); returns the frame's tets costs (seconds) and rebuild counts.  After a
        rebuild, the new topology's walk layout and its camera-view data (components and
        sides of the constrained triangles, built by one ``camera_view`` of ``camera``) are
        part of the rebuild's cost, built before any method renders the frame."""
        from ...accel.culls import camera_view
        from ...accel.topology import layout

        pol = self.policy
        before = (pol.advect_seconds, pol.validate_seconds, pol.rebuild_seconds, pol.n_rebuilds)
        old_topology = self.mesh.tets
        try:
            self.mesh, pieces = self._advance(self.mesh, t0, t1, frame, 1)
        finally:  # a frame the tets cannot advance may have needed rebuilds too
            self.frame_rebuilds = pol.n_rebuilds - before[3]
            if self.frame_rebuilds and self.first_rebuild is None:
                self.first_rebuild = frame
        rec = {"deform_s": pol.advect_seconds - before[0],
               "validate_s": pol.validate_seconds - before[1],
               "rebuild_s": pol.rebuild_seconds - before[2],
               "rebuilds": pol.n_rebuilds - before[3], "pieces": pieces}
        if self.mesh.tets is not old_topology:
            ta = time.perf_counter()
            layout(self.mesh)
            camera_view(self.mesh, camera)
            rec["rebuild_s"] += time.perf_counter() - ta
        return rec


def _why(exc) -> str:
    """Why the tets stopped, in a few words."""
    from ..policy import InvalidFrameError, InvertedMeshError

    if isinstance(exc, InvertedMeshError):
        if exc.cause == "rebuild":
            return (f"a freshly rebuilt mesh inverts within 1/{MAX_SPLIT} of a frame, "
                    f"{exc.report.n_inverted} tets")
        return f"tets invert ({exc.cause})"
    if isinstance(exc, InvalidFrameError):
        return "non-finite positions"
    first = str(exc).splitlines()[0].split(". ")[0] if str(exc) else type(exc).__name__
    return f"TetGen refused the deformed surface: {first[:120]}"


def _render(acc, mesh, cam, light):
    """(update seconds, RenderResult, CPU time / wall time of both) of ``acc`` brought to
    ``mesh`` and rendering it: the CPU ratio is about the threads the method kept busy."""
    from ...renderer.driver import render

    w0, c0 = time.perf_counter(), time.process_time()
    acc.update(mesh)
    upd = float(acc.timings.get("update", 0.0))
    res = render(mesh, cam, light=light, accelerator=acc)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return upd, res, cpu / wall if wall > 0 else math.nan


def _accelerators(mesh) -> dict:
    import deformtet as dt

    return {"warp_refit": dt.WarpBVH(mesh), "warp_rebuild": dt.WarpBVH(mesh, refit=False),
            "embree": dt.EmbreeBVH(mesh), "kd": dt.KdTree(mesh)}


def case_scene(scene, strength, size, frames=None, first=None):
    """The scene a case runs: its field times ``strength``, ``size`` x ``size`` pixels, and
    ``frames`` frames spread over the animation (at most the scene's own) or its ``first``
    frames at the scene's own spacing (an animation cut short)."""
    sc = replace(scene, field=scene.field * float(strength))
    if first is not None:
        n = min(int(first), scene.frames)
        t1 = scene.t0 + (scene.t1 - scene.t0) * (n - 1) / max(scene.frames - 1, 1)
        sc = replace(sc, frames=n, t1=t1)
    elif frames is not None:
        sc = replace(sc, frames=min(int(frames), scene.frames))
    return sc.reduced(size=size)


def run_case(name, scene, strength, size, frames=None, first=None, progress=False) -> dict:
    """Run one case at one strength (the scene of :func:`case_scene`); returns
    ``{"frames": rows, "status": str, "failed_frame": int or None, "stopped_s": float,
    "stopped_rebuilds": int, "first_rebuild": int or None, "mesh": {...}}``.

    Every row of ``"frames"`` holds one rendered frame's costs of every method (seconds),
    agreements with the walk, the tets' rebuilds and the refit tree's age.  ``stopped_s`` and
    ``stopped_rebuilds`` are what the tets spent on the frame they could not advance (in no
    row); ``first_rebuild`` is the first frame that needed a rebuild (that frame, too).
    """
    import fields

    from ...exact.validate import validate
    from ...mesh.build import BackendError
    from ...mesh.surfaces import InputError
    from ...mesh.tetmesh import TetMeshError
    from ..animate import agreement, build_scene_mesh
    from ..policy import InvalidFrameError

    sc = case_scene(scene, strength, size, frames, first)
    times = sc.times()
    mesh, _ = build_scene_mesh(sc, progress=False)
    tets = _Tets(sc, mesh)
    accs = _accelerators(mesh)
    accs["tets"] = tets.walk
    # warm-up: every kernel compiled, every layout built, at this case's image size
    t_first = float(times[0])
    for acc in accs.values():
        _render(acc, mesh, sc.camera_at(t_first), sc.light_at(t_first))
    validate(mesh)
    fields.advect(sc.field, np.array(mesh.points, copy=True), t_first,
                  t_first + 1e-6 * (float(times[-1]) - t_first), return_info=True)
    tree_age = 0
    rows, status, failed, stopped_s, stopped_rebuilds = [], "ok", None, 0.0, 0
    for i in range(1, len(times)):
        t0, t1 = float(times[i - 1]), float(times[i])
        prev = tets.mesh
        surf = np.array(prev.points[_surface_ids(prev)], copy=True)
        ta = time.perf_counter()
        fields.advect(sc.field, surf, t0, t1)
        surface_s = time.perf_counter() - ta
        cam, light = sc.camera_at(t1), sc.light_at(t1)
        ta = time.perf_counter()
        try:
            rec = tets.advance(t0, t1, i, cam)
        except (InvalidFrameError, BackendError, TetMeshError, InputError) as exc:
            stopped_s, stopped_rebuilds = time.perf_counter() - ta, tets.frame_rebuilds
            status, failed = f"tets stopped at frame {i} ({_why(exc)})", i
            break
        cur = tets.mesh
        row = {"frame": i, "t": t1, "rebuilt": bool(rec["rebuilds"]), "pieces": rec["pieces"],
               "n_triangles": int(len(cur.surface_faces)),
               "tets_rebuilds": rec["rebuilds"], "tets_deform_s": rec["deform_s"],
               "tets_validate_s": rec["validate_s"], "tets_rebuild_s": rec["rebuild_s"],
               "surface_deform_s": surface_s}
        res = {}
        order = list(METHODS[i % len(METHODS):] + METHODS[:i % len(METHODS)])
        for m in order:
            upd, res[m], row[f"{m}_cpu_over_wall"] = _render(accs[m], cur, cam, light)
            row[f"{m}_update_s"] = upd
            row[f"{m}_render_s"] = res[m].seconds
            row[f"{m}_trace_s"] = res[m].timings["primary"] + res[m].timings["shadow"]
        for m in METHODS:
            if m == "tets":
                row["tets_s"] = (rec["deform_s"] + rec["validate_s"] + rec["rebuild_s"]
                                 + row["tets_update_s"] + row["tets_render_s"])
            else:
                row[f"{m}_s"] = surface_s + row[f"{m}_update_s"] + row[f"{m}_render_s"]
                row[f"{m}_agreement"] = agreement(res["tets"].face, res[m].face)
        refit = accs["warp_refit"]
        tree_age = 0 if refit.timings.get("build", 0.0) > 0.0 else tree_age + 1
        row["warp_refit_built"] = tree_age == 0
        row["warp_refit_age"] = tree_age
        row["refit_over_fresh_render"] = row["warp_refit_render_s"] / row["warp_rebuild_render_s"]
        row["refit_over_fresh_trace"] = row["warp_refit_trace_s"] / row["warp_rebuild_trace_s"]
        row["lost_rays"] = int(sum(r.lost for r in res.values()))
        rows.append(row)
    if progress:
        tot = {m: sum(r[f"{m}_s"] for r in rows) for m in METHODS}
        print(f"  {name} x{strength:g}: {len(rows)} frames, {mesh.n_tets} tets, "
              f"{tets.policy.n_rebuilds} rebuilds (first at {tets.first_rebuild}); per frame "
              + ", ".join(f"{m} {1e3 * tot[m] / max(len(rows), 1):.0f} ms" for m in METHODS)
              + ("" if status == "ok" else f"; {status}"), flush=True)
    return {"frames": rows, "status": status, "failed_frame": failed, "stopped_s": stopped_s,
            "stopped_rebuilds": stopped_rebuilds,
            "first_rebuild": tets.first_rebuild,
            "mesh": {"n_tets": mesh.n_tets, "n_triangles": int(len(mesh.surface_faces)),
                     "n_frames": len(times)}}


def _median(xs) -> float:
    return float(np.median(xs)) if len(xs) else math.nan


def method_rows(name, strength, case, size) -> list:
    """The ``methods`` rows of one case at one strength (see :func:`run_case`)."""
    fr = case["frames"]
    n = len(fr)
    total = {m: sum(r[f"{m}_s"] for r in fr) for m in METHODS}
    med = {m: _median([r[f"{m}_s"] for r in fr]) for m in METHODS}
    out = []
    for m in METHODS:
        if m == "tets":
            deform = [r["tets_deform_s"] + r["tets_validate_s"] for r in fr]
            rebuilds = sum(r["tets_rebuilds"] for r in fr)
            rebuild_s = sum(r["tets_rebuild_s"] for r in fr)
            agree = None
        else:
            deform = [r["surface_deform_s"] for r in fr]
            rebuilds = {"warp_refit": sum(r["warp_refit_built"] for r in fr)}.get(m, n)
            rebuild_s = sum(r[f"{m}_update_s"] for r in fr
                            if m != "warp_refit" or r["warp_refit_built"])
            agree = min((r[f"{m}_agreement"] for r in fr), default=None)
        out.append({
            "scene": name, "strength": float(strength), "method": m, "size": size,
            "n_tets": case["mesh"]["n_tets"], "n_triangles": case["mesh"]["n_triangles"],
            "frames": n, "median_ms": 1e3 * med[m],
            "median_deform_ms": 1e3 * _median(deform),
            "median_update_ms": 1e3 * _median([r[f"{m}_update_s"] for r in fr]),
            "median_render_ms": 1e3 * _median([r[f"{m}_render_s"] for r in fr]),
            "mean_ms": 1e3 * total[m] / n if n else math.nan, "total_s": total[m],
            "total_over_warp_refit": total[m] / total["warp_refit"] if n else math.nan,
            "median_over_warp_refit": med[m] / med["warp_refit"] if n else math.nan,
            "rebuilds": int(rebuilds), "rebuild_s": float(rebuild_s),
            "first_rebuild_frame": case["first_rebuild"] if m == "tets" else None,
            "min_agreement": agree,
            "median_cpu_over_wall": _median([r[f"{m}_cpu_over_wall"] for r in fr]),
            "status": case["status"],
            "failed_frame": case["failed_frame"],
            "stopped_s": case["stopped_s"] if m == "tets" else None,
            "stopped_rebuilds": case["stopped_rebuilds"] if m == "tets" else None,
        })
    return out


def frame_rows(name, strength, case) -> list:
    """The ``frames`` rows of one case at one strength (ms where the row says so)."""
    out = []
    for r in case["frames"]:
        row = {"scene": name, "strength": float(strength), "frame": r["frame"], "t": r["t"],
               "tets_rebuilt": r["rebuilt"], "tets_rebuilds": r["tets_rebuilds"],
               "tets_pieces": r["pieces"],
               "n_triangles": r["n_triangles"],
               "tets_deform_ms": 1e3 * r["tets_deform_s"],
               "tets_validate_ms": 1e3 * r["tets_validate_s"],
               "tets_rebuild_ms": 1e3 * r["tets_rebuild_s"],
               "surface_deform_ms": 1e3 * r["surface_deform_s"]}
        for m in METHODS:
            row[f"{m}_update_ms"] = 1e3 * r[f"{m}_update_s"]
            row[f"{m}_render_ms"] = 1e3 * r[f"{m}_render_s"]
            row[f"{m}_ms"] = 1e3 * r[f"{m}_s"]
            row[f"{m}_cpu_over_wall"] = r[f"{m}_cpu_over_wall"]
            if m != "tets":
                row[f"{m}_agreement"] = r[f"{m}_agreement"]
        row.update({"warp_refit_age": r["warp_refit_age"],
                    "refit_over_fresh_render": r["refit_over_fresh_render"],
                    "refit_over_fresh_trace": r["refit_over_fresh_trace"],
                    "lost_rays": r["lost_rays"]})
        out.append(row)
    return out


def run(level: str = "quick", out=".", progress: bool = True) -> StudyResult:
    """Run the refit part of the study (numba on ``THREADS`` threads meanwhile).

    Parameters
    ----------
    level : {"tiny", "quick", "full"}
        See :func:`levels`.
    out : path
        Folder for the two plots (``report.run_study`` writes the tables beside them).
    progress : bool
        Print one line per case and strength.

    Returns
    -------
    StudyResult
        Tables ``methods`` (one row per scene, strength and method) and ``frames`` (one row
        per scene, strength and frame); plots ``refit_cost.png`` and ``refit_decay.png``.
    """
    import numba

    level = check_level(level)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    load_before = os.getloadavg()[0]
    cfg = _LEVELS[level]
    m_rows, f_rows = [], []
    old_threads = numba.get_num_threads()
    numba.set_num_threads(min(THREADS, numba.config.NUMBA_NUM_THREADS))
    try:
        threads = _threads()
        for name, scene in cases(level):
            for s in cfg["strengths"]:
                case = run_case(name, scene, s, cfg["size"], cfg.get("frames"),
                                cfg.get("first"), progress)
                m_rows += method_rows(name, s, case, cfg["size"])
                f_rows += frame_rows(name, s, case)
    finally:
        numba.set_num_threads(old_threads)
    machine = {"numba_threads": threads, "load_before": load_before,
               "load_after": os.getloadavg()[0], "size": cfg["size"]}
    plots = [_plot_cost(m_rows, out / "refit_cost.png"),
             _plot_decay(f_rows, out / "refit_decay.png")]
    flag = {"tiny": " --tiny", "quick": " --quick", "full": ""}[level]
    notes = [f"This part alone: `deformtet bench tradeoff{flag} --parts refit --out {out}`."]
    notes += _notes(m_rows, f_rows, machine)
    return StudyResult("refit", {"methods": m_rows, "frames": f_rows}, plots, notes,
                       time.perf_counter() - t_start)


# ================================================================================== plots
def _plot_cost(rows, path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    fig, axes = plt.subplots(2, len(scenes), figsize=(4.2 * len(scenes), 7.6), squeeze=False)
    for col, sc in enumerate(scenes):
        for row, (key, what) in enumerate((("median_ms", "median ms per frame"),
                                           ("mean_ms", "mean ms per frame (total / frames)"))):
            ax = axes[row][col]
            for m in METHODS:
                rr = sorted((r for r in rows if r["scene"] == sc and r["method"] == m
                             and r["frames"]), key=lambda r: r["strength"])
                ax.plot([r["strength"] for r in rr], [r[key] for r in rr], "o-",
                        color=_COLOURS[m], label=LABELS[m])
                bad = [r for r in rr if r["failed_frame"] is not None]
                ax.plot([r["strength"] for r in bad], [r[key] for r in bad], "kx", ms=9)
            ax.set_xscale("log", base=2)
            ax.set_yscale("log")
            ax.set_xticks(sorted({r["strength"] for r in rows}))
            ax.set_xticklabels([f"{s:g}x" for s in sorted({r["strength"] for r in rows})])
            ax.set_xlabel("field strength (x the scene's)")
            ax.set_ylabel(what)
            ax.yaxis.set_major_formatter(ScalarFormatter())
            ax.yaxis.set_minor_formatter(NullFormatter())
            ax.set_title(sc if row == 0 else f"{sc}: rebuild frames included", fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    handles.append(plt.Line2D([], [], color="k", marker="x", ls=""))
    labels.append("the tets stopped early (fewer frames)")
    fig.suptitle("Per-frame cost against deformation strength (deform + update + render)")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8)
    return savefig(fig, path)


def _plot_decay(rows, path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    strengths = sorted({r["strength"] for r in rows})
    cmap = plt.get_cmap("viridis")
    fig, axes = plt.subplots(1, max(len(scenes), 1), figsize=(4.2 * max(len(scenes), 1), 3.9),
                             squeeze=False)
    for ax, sc in zip(axes[0], scenes):
        for k, s in enumerate(strengths):
            rr = [r for r in rows if r["scene"] == sc and r["strength"] == s]
            c = cmap(k / max(len(strengths) - 1, 1))
            ax.plot([r["frame"] for r in rr], [r["refit_over_fresh_render"] for r in rr], "-",
                    color=c, label=f"{s:g}x")
            built = [r for r in rr if r["warp_refit_age"] == 0]
            ax.plot([r["frame"] for r in built], [r["refit_over_fresh_render"] for r in built],
                    "o", mfc="none", color=c)
        ax.axhline(1.0, color="grey", lw=0.8, ls=":")
        ax.set_xlabel("frame")
        ax.set_ylabel("refit tree's render time / fresh tree's")
        ax.set_title(sc, fontsize=10)
        ax.legend(title="field strength", fontsize=8)
    fig.suptitle("Warp BVH refit decay (circles: the refit tree was built anew, after a tets "
                 "rebuild)", fontsize=10)
    fig.tight_layout()
    return savefig(fig, path)


# ================================================================================== notes
def _plural(n, word) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _notes(m_rows, f_rows, machine) -> list:
    n = machine["numba_threads"]
    notes = [f"Threads: every method traces on {_plural(n, 'thread')} (numba set to {n} for "
             f"the part: the walk, the kd-tree's build and trace, Embree's trace; Warp's CPU "
             f"queries, refits and builds always run on one); Embree's build is left to its own "
             f"(TBB) threads. Images {machine['size']} x {machine['size']}, shadows on. Load "
             f"average (1 min) {machine['load_before']:.2f} before the part, "
             f"{machine['load_after']:.2f} after. Costs are per frame: the tets' deformation "
             f"of every vertex, validation, rebuilds and render; a baseline's deformation of "
             f"the surface vertices, update and render."]
    cpu = {m: _median([r["median_cpu_over_wall"] for r in m_rows
                       if r["method"] == m and r["frames"]]) for m in METHODS}
    notes.append("CPU time / wall time of update + render (median over the cases), about the "
                 "threads each method kept busy: "
                 + ", ".join(f"{m} {v:.2f}" for m, v in cpu.items()) + ".")
    for h in headline_rows(m_rows):
        head = f"{h['scene']} {h['strength']:g}x"
        if not h["frames"]:
            notes.append(f"{head}: no frame rendered: {h['status']} after "
                         f"{h['stopped_s']:.1f} s of attempts "
                         f"({_plural(h['stopped_rebuilds'], 'completed rebuild')}).")
            continue
        txt = (f"{head} ({_plural(h['frames'], 'frame')}): cheapest {h['cheapest']} (mean "
               f"{h['cheapest_mean_ms']:.1f} ms per frame; at the median frame "
               f"{h['cheapest_median']}, {h['cheapest_median_ms']:.1f} ms); tets / Warp refit "
               f"{h['tets_over_warp_refit']:.2f} in total, "
               f"{h['tets_over_warp_refit_median']:.2f} at the median frame; ")
        if h["first_rebuild_frame"] is None:
            txt += "no tets rebuild"
        else:
            txt += (f"the tets first needed a rebuild at frame {h['first_rebuild_frame']}, "
                    f"{_plural(h['rebuilds'], 'rebuild')} in the rendered frames in "
                    f"{h['rebuild_s']:.1f} s ({100 * h['rebuild_share']:.0f}% of the tets' "
                    f"time)")
            if h["warp_refit_builds"]:
                txt += (f"; the Warp refit tree was built anew after them "
                        f"({_plural(h['warp_refit_builds'], 'frame')})")
        if h["failed_frame"] is not None:
            txt += (f"; {h['status']} after {h['stopped_s']:.1f} s of attempts "
                    f"({_plural(h['stopped_rebuilds'], 'completed rebuild')}), which ends "
                    f"the comparison")
        notes.append(txt + ".")
    scenes = list(dict.fromkeys(r["scene"] for r in m_rows))
    for sc in scenes:
        parts = []
        for s in sorted({r["strength"] for r in f_rows if r["scene"] == sc}):
            rr = [r for r in f_rows if r["scene"] == sc and r["strength"] == s]
            if not rr:
                continue
            last = rr[-max(1, len(rr) // 4):]  # the last quarter of the frames
            worst = max(rr, key=lambda r: r["refit_over_fresh_render"])
            parts.append(
                f"{s:g}x {_median([r['refit_over_fresh_render'] for r in last]):.2f} (trace "
                f"alone {_median([r['refit_over_fresh_trace'] for r in last]):.2f}) over the "
                f"last {_plural(len(last), 'frame')}, at most "
                f"{worst['refit_over_fresh_render']:.2f} (frame {worst['frame']}, tree age "
                f"{worst['warp_refit_age']})")
        if parts:
            notes.append(f"{sc}: Warp refit tree's render time / a fresh tree's on the same "
                         f"frame (median): " + "; ".join(parts) + ".")
    agree = [r["min_agreement"] for r in m_rows if r["min_agreement"] is not None]
    if agree:
        notes.append(f"Hit faces of every baseline agree with the walk's on at least "
                     f"{min(agree):.4%} of the pixels of every frame.")
    return notes


def headline_rows(m_rows) -> list:
    """One row per scene and strength from the ``methods`` rows: the cheapest method over the
    frames (total) and at the median frame, the tets' ratio to the Warp refit, their rebuilds
    and where they stopped."""
    out = []
    for key in dict.fromkeys((r["scene"], r["strength"]) for r in m_rows):
        rr = {r["method"]: r for r in m_rows if (r["scene"], r["strength"]) == key}
        t, w = rr["tets"], rr["warp_refit"]
        row = {"scene": key[0], "strength": key[1], "frames": t["frames"]}
        if t["frames"]:
            best = min(rr.values(), key=lambda r: r["total_s"])
            best_med = min(rr.values(), key=lambda r: r["median_ms"])
            row.update(cheapest=best["method"], cheapest_mean_ms=best["mean_ms"],
                       cheapest_median=best_med["method"],
                       cheapest_median_ms=best_med["median_ms"],
                       tets_mean_ms=t["mean_ms"], warp_refit_mean_ms=w["mean_ms"],
                       tets_over_warp_refit=t["total_over_warp_refit"],
                       tets_over_warp_refit_median=t["median_over_warp_refit"],
                       rebuild_share=t["rebuild_s"] / t["total_s"])
        row.update(first_rebuild_frame=t["first_rebuild_frame"], rebuilds=t["rebuilds"],
                   rebuild_s=t["rebuild_s"], warp_refit_builds=w["rebuilds"],
                   failed_frame=t["failed_frame"], stopped_s=t["stopped_s"],
                   stopped_rebuilds=t["stopped_rebuilds"], status=t["status"])
        out.append(row)
    return out


def summary_tables(result: StudyResult) -> str:
    """Markdown of the part for REPORT.md: the headline per scene and strength and the
    ``methods`` table (the ``frames`` table is in ``refit_frames.csv``)."""
    cols = ["scene", "strength", "method", "frames", "median_ms", "mean_ms", "total_s",
            "total_over_warp_refit", "median_update_ms", "median_render_ms", "rebuilds",
            "rebuild_s", "first_rebuild_frame", "min_agreement", "status"]
    fmt = {"median_ms": ".1f", "mean_ms": ".1f", "total_s": ".2f", "median_update_ms": ".1f",
           "median_render_ms": ".1f", "total_over_warp_refit": ".2f", "rebuild_s": ".2f",
           "min_agreement": ".4f", "strength": "g"}
    hcols = ["scene", "strength", "frames", "cheapest", "cheapest_mean_ms", "cheapest_median",
             "tets_mean_ms", "warp_refit_mean_ms", "tets_over_warp_refit",
             "tets_over_warp_refit_median", "first_rebuild_frame", "rebuilds", "rebuild_s",
             "failed_frame"]
    hfmt = {"strength": "g", "cheapest_mean_ms": ".1f", "tets_mean_ms": ".1f",
            "warp_refit_mean_ms": ".1f", "tets_over_warp_refit": ".2f",
            "tets_over_warp_refit_median": ".2f", "rebuild_s": ".1f"}
    return ("### Headline (per scene and strength)\n\n"
            + markdown_table(headline_rows(result.tables["methods"]), hcols, hfmt)
            + "\n### Methods (per scene, strength and method)\n\n"
            + markdown_table(result.tables["methods"], cols, fmt)
            + "\nPer-frame costs and the refit decay: `refit_frames.csv`.\n")

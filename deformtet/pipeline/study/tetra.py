"""Tetrahedralization settings against render speed and image accuracy; walk precision; weight.

For each model and each build setting (TetGen constrained Delaunay and quality Delaunay at
the default bounds and at several radius-edge bounds without a dihedral bound; fTetWild over a
sweep of envelope epsilons, target edge lengths and pre-decimation budgets) the part measures

- the build: seconds (from the mesh's stats: a cached mesh reports the time of the build that
  made it), tets, constrained faces, the weight (sum of all face areas; Lagae and Dutré,
  EGSR 2008, use it as the cost heuristic of a tetrahedralization), and the geometric error of
  the constrained surface against the input (``metrics.surface_error``: sampled symmetric
  Hausdorff and mean distance, relative to the input's bounding-box diagonal);
- the frame: median ``render`` time (primary and shadow rays, shading), the primary trace alone,
  tets visited per primary ray, lost rays and step-cap hits;
- the image error against a reference rendering of the ORIGINAL input mesh (Embree when
  installed, the kd-tree otherwise) on the same camera rays: the fraction of pixels whose
  hit/miss differs and the mean depth error over pixels both hit (relative to the diagonal).

Then, on the default mesh of each model, float32 against float64 walks, and the weight
heuristic (render time against weight over all settings of a model).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ...mesh.build import TETGEN_MINDIHEDRAL, TETGEN_MINRATIO
from .common import (StudyResult, check_level, image_error, markdown_table, reference_hits,
                     savefig)

#: The label of the default TetGen quality build (its bounds are build.TETGEN_MINRATIO /
#: TETGEN_MINDIHEDRAL).
DEFAULT_TETGEN = f"tetgen q{TETGEN_MINRATIO:g}/{TETGEN_MINDIHEDRAL:g} (default)"

#: (label, backend, options) per level; fTetWild options are relative to the surface diagonal
_TETGEN_FULL = [
    ("tetgen CDT", "tetgen", {"quality": False}),
    (DEFAULT_TETGEN, "tetgen", {"quality": True}),
    ("tetgen q2.0", "tetgen", {"quality": True, "minratio": 2.0, "mindihedral": 0.0}),
    ("tetgen q1.6", "tetgen", {"quality": True, "minratio": 1.6, "mindihedral": 0.0}),
    ("tetgen q1.4", "tetgen", {"quality": True, "minratio": 1.4, "mindihedral": 0.0}),
]
_FTW_EPS = [1e-3, 2e-3, 5e-3, 1e-2]
_FTW_EDGE = [0.05, 0.1, 0.2, 0.4]
_FTW_MAXTRI = [5_000, 25_000]


def _ftw(eps=2e-3, edge=0.1, **kw):
    label = f"ftetwild eps{eps:g} L{edge:g}" + "".join(f" {k}{v}" for k, v in kw.items())
    return (label, "ftetwild", {"epsilon": eps, "edge_length": edge, **kw})


def configs(level: str, model: str) -> list:
    """Build settings the study runs for a model at a level: ``[(label, backend, options)]``."""
    if level == "tiny":
        return [("tetgen CDT", "tetgen", {"quality": False}),
                (DEFAULT_TETGEN, "tetgen", {"quality": True}),
                _ftw(1e-2, 0.3)]
    if level == "quick":
        out = [("tetgen CDT", "tetgen", {"quality": False}),
               (DEFAULT_TETGEN, "tetgen", {"quality": True})]
        if model == "elephant.off":
            out += [_ftw(2e-3, 0.1), _ftw(5e-3, 0.1), _ftw(1e-2, 0.1), _ftw(5e-3, 0.2)]
        return out
    out = list(_TETGEN_FULL)
    out += [_ftw(e, 0.1) for e in _FTW_EPS]
    out += [_ftw(2e-3, L) for L in _FTW_EDGE if L != 0.1]
    if model == "armadillo.off":
        out += [_ftw(2e-3, 0.1, max_triangles=n) for n in _FTW_MAXTRI]
    return out


def models(level: str) -> list:
    if level == "tiny":
        return ["tiny-sphere"]
    return ["armadillo.off", "elephant.off"]


def _surface(model):
    import trimesh

    from ...mesh.surfaces import load_surface

    if model == "tiny-sphere":
        s = trimesh.creation.icosphere(subdivisions=2)
        s.apply_scale((1.0, 0.8, 0.6))
        return load_surface(s)
    return load_surface(model)


def scene_setup(model, size):
    """Surface, camera (the model fills the view) and the domain holding both."""
    from ...renderer.camera import Camera

    surf = _surface(model)
    cam = Camera.framing(surf.vertices, direction=(0.0, 0.0, -1.0), fov_deg=40.0, width=size,
                         height=size, fill=1.0)
    lo = np.minimum(surf.vertices.min(axis=0), cam.eye)
    hi = np.maximum(surf.vertices.max(axis=0), cam.eye)
    pad = 0.05 * np.linalg.norm(hi - lo)
    return surf, cam, np.stack([lo - pad, hi + pad])


def _render_stats(mesh, cam, repeats, precision="float64"):
    from ...renderer.driver import render

    render(mesh, cam, precision=precision)  # warm-up: compilation, layout
    secs, prim = [], []
    res = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = render(mesh, cam, precision=precision)
        secs.append(time.perf_counter() - t0)
        prim.append(res.timings["primary"])
    return float(np.median(secs)), float(np.median(prim)), res


def _trace_precision(mesh, o, d, repeats):
    """float64 and float32 walks of the same rays: medians and what float32 changes."""
    from ...accel.tetwalk import intersect

    rows, out = [], {}
    for p in ("float64", "float32"):
        intersect(mesh, o, d, precision=p)
        secs = []
        r = None
        for _ in range(repeats):
            r = intersect(mesh, o, d, precision=p)
            secs.append(r.seconds)
        out[p] = (float(np.median(secs)), r)
    t64, r64 = out["float64"]
    diag = float(np.linalg.norm(np.ptp(mesh.points, axis=0)))
    for p in ("float64", "float32"):
        sec, r = out[p]
        both = np.isfinite(r.t) & np.isfinite(r64.t)
        rel = np.abs(r.t[both] - r64.t[both]) / diag
        steps = int(np.asarray(r.steps, np.int64).sum())
        rows.append({
            "precision": p, "trace_ms": 1e3 * sec, "speedup_vs_float64": t64 / sec,
            "ns_per_step": 1e9 * sec * _threads() / max(steps, 1),
            "lost": r.lost, "step_cap_hits": r.step_cap_hits,
            "retried": int(getattr(r, "retried", 0) or 0),
            "hitmiss_diff_vs_float64": float(np.mean(np.isfinite(r.t) != np.isfinite(r64.t))),
            "face_diff_vs_float64": float(np.mean(r.face != r64.face)),
            "depth_err_max_rel_vs_float64": float(rel.max()) if len(rel) else 0.0,
            "depth_err_mean_rel_vs_float64": float(rel.mean()) if len(rel) else 0.0,
        })
    return rows


def _threads() -> int:
    import numba

    return int(numba.get_num_threads())


def _pareto(xs, ys):
    """Indices of the points no other point beats in both x and y (smaller is better)."""
    idx = []
    for i, (x, y) in enumerate(zip(xs, ys)):
        if not any((xs[j] <= x and ys[j] <= y and (xs[j] < x or ys[j] < y))
                   for j in range(len(xs))):
            idx.append(i)
    return idx


def _plots(rows, out: Path, n_pixels: dict) -> list:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    colours = {"tetgen": "tab:blue", "ftetwild": "tab:orange"}
    ms = sorted({r["model"] for r in rows})
    # Pareto: render time against image error
    fig, axes = plt.subplots(1, len(ms), figsize=(6.2 * len(ms), 4.6), squeeze=False)
    for ax, m in zip(axes[0], ms):
        rr = [r for r in rows if r["model"] == m and r.get("render_ms") is not None]
        floor = 0.5 / n_pixels[m]
        xs = [r["render_ms"] for r in rr]
        ys = [max(r["hitmiss_diff"], floor) for r in rr]
        for r, x, y in zip(rr, xs, ys):
            ax.scatter(x, y, color=colours[r["backend"]], s=36, zorder=3)
            ax.annotate(r["config"].replace("ftetwild ", ""), (x, y), fontsize=7,
                        xytext=(4, 3), textcoords="offset points")
        front = sorted(_pareto(xs, ys), key=lambda i: xs[i])
        ax.plot([xs[i] for i in front], [ys[i] for i in front], "k--", lw=1, zorder=2,
                label="Pareto front")
        ax.axhline(floor, color="grey", lw=0.6, ls=":")
        ax.set_yscale("log")
        ax.set_xlabel("render ms per frame (median)")
        ax.set_ylabel("pixels whose hit/miss differs from the input mesh")
        ax.set_title(f"{m}: speed against image error\n(points on the dotted line: no pixel "
                     "differs)", fontsize=10)
        for b, c in colours.items():
            ax.scatter([], [], color=c, label=b)
        ax.legend(fontsize=8)
    paths.append(savefig(fig, out / "tetra_pareto.png"))
    # build time against n_tets
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for m, mk in zip(ms, "os^"):
        for b, c in colours.items():
            rr = [r for r in rows if r["model"] == m and r["backend"] == b and r.get("n_tets")]
            if rr:
                ax.scatter([r["n_tets"] for r in rr], [r["build_s"] for r in rr], color=c,
                           marker=mk, label=f"{m} {b}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("tets")
    ax.set_ylabel("build seconds")
    ax.set_title("build time against mesh size")
    ax.legend(fontsize=8)
    paths.append(savefig(fig, out / "tetra_build.png"))
    # weight heuristic
    fig, axes = plt.subplots(1, len(ms), figsize=(6.2 * len(ms), 4.6), squeeze=False)
    for ax, m in zip(axes[0], ms):
        rr = [r for r in rows if r["model"] == m and r.get("primary_ms") is not None]
        w = np.array([r["weight"] for r in rr])
        t = np.array([r["primary_ms"] for r in rr])
        for r in rr:
            ax.scatter(r["weight"], r["primary_ms"], color=colours[r["backend"]], s=36)
            ax.annotate(r["config"].replace("ftetwild ", ""), (r["weight"], r["primary_ms"]),
                        fontsize=7, xytext=(4, 3), textcoords="offset points")
        if len(rr) >= 2:
            k = float((w @ t) / (w @ w))
            xx = np.linspace(0, w.max() * 1.05, 10)
            ax.plot(xx, k * xx, "k--", lw=1, label="proportional fit")
            ax.legend(fontsize=8)
        ax.set_xlim(left=0)
        ax.set_ylim(bottom=0)
        ax.set_xlabel("weight (sum of all face areas)")
        ax.set_ylabel("primary-ray trace ms (median)")
        ax.set_title(f"{m}: trace time against weight")
    paths.append(savefig(fig, out / "tetra_weight.png"))
    return paths


def weight_fit(rows) -> list:
    """Per model: how well trace time is proportional to weight (and to tets per ray)."""
    out = []
    for m in sorted({r["model"] for r in rows}):
        rr = [r for r in rows if r["model"] == m and r.get("primary_ms") is not None]
        if len(rr) < 3:
            continue
        w = np.array([r["weight"] for r in rr])
        s = np.array([r["tets_per_ray"] for r in rr])
        t = np.array([r["primary_ms"] for r in rr])
        out.append({"model": m, "n_settings": len(rr),
                    "corr_time_weight": float(np.corrcoef(w, t)[0, 1]),
                    "corr_time_tets_per_ray": float(np.corrcoef(s, t)[0, 1]),
                    "corr_weight_tets_per_ray": float(np.corrcoef(w, s)[0, 1])})
    return out


def run(level: str = "quick", out=".", progress: bool = True) -> StudyResult:
    """Run the tetrahedralization / precision / weight part of the study.

    Parameters
    ----------
    level : {"tiny", "quick", "full"}
    out : path
        Folder for the plots.
    progress : bool
        Print one line per build.

    Returns
    -------
    StudyResult
        Tables ``builds`` (one row per model and setting), ``precision`` and ``weight``.
    """
    from ...mesh.build import tetrahedralize

    level = check_level(level)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    size = {"tiny": 48, "quick": 256, "full": 512}[level]
    repeats = {"tiny": 1, "quick": 3, "full": 5}[level]
    timeout = {"tiny": 120, "quick": 300, "full": 1800}[level]
    rows, prec_rows, n_pixels = [], [], {}
    for model in models(level):
        surf, cam, dom = scene_setup(model, size)
        o, d = cam.rays()
        ref_t, _, ref_name = reference_hits(surf.vertices, surf.faces, o, d)
        diag = surf.diagonal
        n_pixels[model] = len(d)
        default_mesh = None
        for label, backend, opts in configs(level, model):
            opts = dict(opts)
            quality = opts.pop("quality", True)
            row = {"model": model, "config": label, "backend": backend}
            t0 = time.perf_counter()
            try:
                mesh = tetrahedralize(_as_trimesh(surf), domain=dom, backend=backend,
                                      quality=quality, progress=False, timeout=timeout, **opts)
            except Exception as exc:  # noqa: BLE001 - a failed setting is a row, not a crash
                row.update({"status": f"{type(exc).__name__}: {str(exc)[:160]}"})
                rows.append(row)
                if progress:
                    print(f"  {model} {label}: FAILED ({row['status']})", flush=True)
                continue
            s = mesh.stats
            err = s.get("surface_error") or {}
            row.update({
                "status": "ok", "cache_hit": bool(s.get("cache_hit", False)),
                "build_s": float(s.get("build_seconds", time.perf_counter() - t0)),
                "n_tets": mesh.n_tets, "n_constrained": int(len(mesh.surface_faces)),
                "weight": float(s["weight"]),
                "hausdorff_rel": float(err.get("hausdorff_rel", np.nan)),
                "mean_dist_rel": float(err.get("mean_rel", np.nan)),
                "decimated_to": s.get("decimated_to"),
                "min_dihedral_deg": s.get("min_dihedral_deg"),
            })
            sec, prim, res = _render_stats(mesh, cam, repeats)
            e = image_error(ref_t, res.depth)
            row.update({
                "render_ms": 1e3 * sec, "primary_ms": 1e3 * prim,
                "tets_per_ray": float(res.steps.mean()),
                "lost": int(res.lost), "step_cap_hits": int(res.step_cap_hits),
                "hitmiss_diff": e["hitmiss_diff"],
                "depth_err_mean_rel": e["depth_err_mean"] / diag,
                "depth_err_max_rel": e["depth_err_max"] / diag,
                "reference": ref_name,
            })
            rows.append(row)
            if progress:
                print(f"  {model} {label}: {mesh.n_tets} tets, build {row['build_s']:.1f} s"
                      f"{' (cached)' if row['cache_hit'] else ''}, render "
                      f"{row['render_ms']:.0f} ms, {row['tets_per_ray']:.1f} tets/ray, "
                      f"hit/miss diff {row['hitmiss_diff']:.2e}", flush=True)
            if backend == "tetgen" and quality and not opts:  # the default build
                default_mesh = mesh
        if default_mesh is not None:
            for r in _trace_precision(default_mesh, o, d, repeats):
                prec_rows.append({"model": model, "mesh": DEFAULT_TETGEN, **r})
    plots = _plots([r for r in rows if r.get("status") == "ok"], out, n_pixels)
    wrows = weight_fit([r for r in rows if r.get("status") == "ok"])
    notes = _notes(rows, prec_rows, wrows)
    return StudyResult("tetra", {"builds": rows, "precision": prec_rows, "weight": wrows},
                       plots, notes, time.perf_counter() - t_start)


def _as_trimesh(surf):
    import trimesh

    return trimesh.Trimesh(surf.vertices, surf.faces, process=False)


def _notes(rows, prec_rows, wrows) -> list:
    ok = [r for r in rows if r.get("status") == "ok"]
    notes = []
    for m in sorted({r["model"] for r in ok}):
        rr = [r for r in ok if r["model"] == m]
        exact = [r for r in rr if r["backend"] == "tetgen"]
        ftw = [r for r in rr if r["backend"] == "ftetwild"]
        if exact:
            f = min(exact, key=lambda r: r["render_ms"])
            notes.append(f"{m}: the fastest exact mesh is {f['config']} "
                         f"({f['render_ms']:.0f} ms per frame, {f['tets_per_ray']:.1f} tets "
                         f"per ray, hit/miss differs on {f['hitmiss_diff']:.2%} of pixels).")
        if ftw:
            f = min(ftw, key=lambda r: r["render_ms"])
            a = min(ftw, key=lambda r: r["hitmiss_diff"])
            notes.append(f"{m}: among fTetWild settings the fastest frame is {f['config']} "
                         f"({f['render_ms']:.0f} ms, hit/miss differs on "
                         f"{f['hitmiss_diff']:.2%}, Hausdorff {f['hausdorff_rel']:.1e}); the "
                         f"most accurate is {a['config']} ({a['render_ms']:.0f} ms, "
                         f"{a['hitmiss_diff']:.2%}, build {a['build_s']:.0f} s).")
        bad = [r for r in rr if r["lost"] or r["step_cap_hits"]]
        notes.append(f"{m}: lost rays or step-cap hits on {len(bad)} of {len(rr)} meshes.")
    for r in prec_rows:
        if r["precision"] == "float32":
            notes.append(f"{r['model']}: float32 walk {r['speedup_vs_float64']:.2f}x the speed "
                         f"of float64, {r['lost']} lost, {r['step_cap_hits']} capped, "
                         f"{r['face_diff_vs_float64']:.3%} of rays on another face, depth "
                         f"within {r['depth_err_max_rel_vs_float64']:.1e} of the diagonal.")
    for w in wrows:
        notes.append(f"{w['model']}: over {w['n_settings']} meshes the trace time correlates "
                     f"with the weight at r = {w['corr_time_weight']:.2f} and with tets per "
                     f"ray at r = {w['corr_time_tets_per_ray']:.2f}.")
    return notes


def summary_tables(result: StudyResult) -> str:
    """Markdown tables of the part (for docs/tradeoff.md)."""
    cols = ["model", "config", "build_s", "n_tets", "n_constrained", "weight", "hausdorff_rel",
            "mean_dist_rel", "tets_per_ray", "render_ms", "primary_ms", "hitmiss_diff",
            "depth_err_mean_rel", "lost", "step_cap_hits", "status"]
    fmt = {"build_s": ".1f", "render_ms": ".0f", "primary_ms": ".0f", "tets_per_ray": ".1f",
           "weight": ".4g", "hitmiss_diff": ".2e", "depth_err_mean_rel": ".1e",
           "hausdorff_rel": ".1e", "mean_dist_rel": ".1e"}
    s = "### Build settings\n\n" + markdown_table(result.tables["builds"], cols, fmt)
    s += "\n### Walk precision (default mesh)\n\n" + markdown_table(result.tables["precision"])
    s += "\n### Weight heuristic\n\n" + markdown_table(result.tables["weight"])
    return s

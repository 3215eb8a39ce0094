"""What an animation writes: frames and state atomically, report.json, the per-frame time plot,
the GIF/MP4 and the printed table of totals."""
from __future__ import annotations

import json
import os
import uuid
import warnings
from pathlib import Path

import numpy as np

def temp_name(path: Path) -> Path:
    """A temporary file beside ``path`` of this process's own (renamed into place when done):
    two processes writing one folder never share a temporary name."""
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp{path.suffix}")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = temp_name(path)
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


class OutputLock:
    """An output folder held by one animation at a time: ``.deformtet.lock`` holds the owner's
    pid; a second run into the folder is refused with a clear error, and a lock whose process
    has ended (a killed run) is taken over.

    Use as a context manager around everything that writes into the folder.
    """

    NAME = ".deformtet.lock"

    def __init__(self, folder: Path):
        self.path = Path(folder) / self.NAME
        self.held = False

    def __enter__(self):
        from ..mesh.surfaces import InputError

        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                owner = _lock_owner(self.path)
                if owner is not None and _alive(owner):
                    raise InputError(
                        f"{self.path.parent} is in use by another deformtet run (pid {owner}); "
                        "give this run another --out folder, or wait for that one to end") from None
                self.path.unlink(missing_ok=True)  # stale: its process is gone
                continue
            with os.fdopen(fd, "w") as f:
                f.write(str(os.getpid()))
            self.held = True
            return self
        raise InputError(f"could not take the lock {self.path}; remove it if no run is using "
                         "the folder")

    def __exit__(self, *exc):
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False
        return False


def _lock_owner(path: Path):
    try:
        return int(path.read_text().strip() or -1)
    except (OSError, ValueError):
        return None


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def write_png(path: Path, image: np.ndarray) -> None:
    import imageio.v3 as iio

    atomic_write_bytes(path, iio.imwrite("<bytes>", image, extension=".png"))


def write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, json.dumps(obj, indent=1, default=_json_default).encode())


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def save_state(path: Path, mesh, next_frame: int, rest=None, mesh_saved=False) -> None:
    """The state an interrupted run resumes from: the current points and the next frame; when
    the inversion policy rebuilt the mesh (``mesh`` is not a frame of ``rest``), the rebuilt
    mesh too, beside it (``<name>.mesh.npz``), unless ``mesh_saved`` says this topology was
    saved there already."""
    rebuilt = rest is not None and mesh.tets is not rest.tets
    if rebuilt and not mesh_saved:
        mesh.save(_state_mesh(path))
    tmp = temp_name(path)
    try:
        np.savez(tmp, points=mesh.points, next_frame=np.array(next_frame),
                 n_points=np.array(len(mesh.points)), rebuilt=np.array(rebuilt))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    if not rebuilt:
        _state_mesh(path).unlink(missing_ok=True)


def _state_mesh(path: Path) -> Path:
    return path.with_name(path.stem + ".mesh.npz")


def load_state(path: Path):
    """(points, next frame, rebuilt mesh or None) of a run's state file, or None when it is
    absent or unreadable (a truncated or foreign file is reported by a warning naming it, and
    ignored)."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            points = np.asarray(z["points"], dtype=np.float64)
            nxt = int(z["next_frame"])
            rebuilt = bool(z["rebuilt"]) if "rebuilt" in z.files else False
        mesh = None
        if rebuilt:
            from ..mesh.tetmesh import TetMesh

            mesh = TetMesh.load(_state_mesh(path)).with_points(points)
        return points, nxt, mesh
    except Exception as exc:  # noqa: BLE001 - zip, key or value errors: not a state file
        warnings.warn(f"ignoring the unreadable resume state {path} ({type(exc).__name__}: "
                      f"{exc}); the animation starts from frame 0", stacklevel=3)
        return None


def load_report(path: Path):
    """A previous run's report.json as a dict, or None when it is absent or not a report (a
    corrupt one is reported by a warning naming it, and ignored)."""
    if not path.exists():
        return None
    try:
        rep = json.loads(path.read_text())
        if not isinstance(rep, dict) or not isinstance(rep.get("frames", []), list):
            raise ValueError("not a deformtet report")
        return rep
    except (OSError, ValueError) as exc:
        warnings.warn(f"ignoring the unreadable report {path} ({exc}); the animation starts "
                      "from frame 0", stacklevel=3)
        return None


#: The baselines a report may hold: (name in the tables, update, render, agreement keys).
REPORT_BASELINES = {"kd": ("kd-tree", "kd_build_s", "kd_render_s", "agreement"),
                    "embree": ("Embree", "embree_build_s", "embree_render_s",
                               "agreement_embree"),
                    "warp": ("Warp refit", "warp_update_s", "warp_render_s", "agreement_warp")}


def _total(records, keys):
    """The sum over the records of the keys' values, None when one is missing."""
    vals = [sum(r.get(k) or 0.0 for k in keys) for r in records
            if all(r.get(k) is not None for k in keys)]
    return float(sum(vals)) if vals and len(vals) == len(records) else None


def build_report(scene, mesh, domain, records, n_frames, precision, *, baselines=(),
                 threads=None) -> dict:
    """The content of report.json: options, mesh statistics, per-frame records and totals.

    Every method's total is its whole per-frame cost: the tets deform every vertex, validate and
    render; a baseline deforms the surface vertices alone (``surface_deform_s``), then updates
    (kd-tree and Embree: a rebuild; Warp: a refit) and renders through the same driver.
    """
    tet_total = sum(r["deform_s"] + r["validate_s"] + r["tet_render_s"] for r in records)
    build_s = float(mesh.stats.get("build_seconds", 0.0))
    totals = {"build_s": build_s, "build_cached": bool(mesh.stats.get("cache_hit", False)),
              "tet_total_s": tet_total}
    best = None
    for name, (_, upd, ren, agr) in REPORT_BASELINES.items():
        tot = _total(records, ("surface_deform_s", upd, ren)) if name in baselines else None
        totals[f"{name}_total_s"] = tot
        totals[f"{name}_over_tet"] = (None if tot is None or tet_total == 0
                                      else tot / tet_total)
        agrees = [r.get(agr) for r in records]
        totals[f"min_{agr}"] = (None if not records or any(a is None for a in agrees)
                                else float(min(agrees)))
        if tot is not None and (best is None or tot < best[1]):
            best = (name, tot)
    totals["best_baseline"] = None if best is None else best[0]
    totals["tet_over_best_baseline"] = (None if best is None or best[1] == 0
                                        else tet_total / best[1])
    totals["kd_over_tet_with_build"] = (None if totals["kd_total_s"] is None else
                                        totals["kd_total_s"] / (tet_total + build_s))
    totals.update({
        "lost_rays": int(sum(r["lost_rays"] for r in records)),
        "step_cap_hits": int(sum(r["step_cap_hits"] for r in records)),
        "n_inverted": int(sum(r["n_inverted"] for r in records)),
        "rebuilds": int(records[-1].get("rebuilds", 0)) if records else 0,
    })
    stats = {k: v for k, v in mesh.stats.items() if k not in ("relabelled_for_manifold",)}
    return {
        "scene": scene.name,
        "frames_total": n_frames,
        "frames_done": len(records),
        "options": {"width": scene.width, "height": scene.height, "frames": n_frames,
                    "t0": scene.t0, "t1": scene.t1, "precision": precision,
                    "policy": scene.policy, "build": scene.build, "padding": scene.padding,
                    "field": repr(scene.field), "baselines": list(baselines),
                    "threads": threads},
        "domain": np.asarray(domain).tolist(),
        "mesh": stats,
        "frames": records,
        "totals": totals,
    }


def plot_times(report: dict, path: Path) -> None:
    """Per-frame time of each method (left: the whole frame, frame by frame) and the median
    frame split by stage (right: stacked bars), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401 - the axis formatters

    fr = report["frames"]
    if not fr:
        return
    x = np.array([r["frame"] for r in fr])
    names = [n for n in REPORT_BASELINES if n in report["options"].get("baselines", [])]
    colours = {"tets": "#c44e52", "kd": "#8172b2", "embree": "#64b5cd", "warp": "#dd8452"}
    methods = [("tets", "tets", [("deform_s", "deform"), ("validate_s", "validate"),
                                 ("tet_render_s", "render")])]
    for name in names:
        label, upd, ren, _ = REPORT_BASELINES[name]
        methods.append((name, label, [("surface_deform_s", "deform surface"),
                                      (upd, "refit" if name == "warp" else "rebuild"),
                                      (ren, "render")]))
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4), dpi=100,
                                 gridspec_kw={"width_ratios": [2.2, 1]})
    for key, label, stages in methods:
        total = np.array([sum(r.get(k) or 0.0 for k, _ in stages) for r in fr]) * 1e3
        ax.plot(x, total, color=colours[key], lw=1.2, marker="." if len(x) < 30 else None,
                label=label)
    ax.set_yscale("log")
    ax.set_xlabel("frame")
    ax.set_ylabel("time per frame (ms, log scale)")
    ax.set_title("every frame")
    ax.legend(fontsize=8)
    ax.yaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    shades = (0.45, 0.7, 1.0)
    med = [[1e3 * float(np.median([r.get(k) or 0.0 for r in fr])) for k, _ in st]
           for _, _, st in methods]
    top = max(sum(m) for m in med) or 1.0
    for i, (key, label, stages) in enumerate(methods):
        bottom = 0.0
        for j, (k, stage) in enumerate(stages):
            v = med[i][j]
            bx.bar(i, v, 0.7, bottom=bottom, color=colours[key], alpha=shades[j],
                   edgecolor="white")
            if v > 0.08 * top:
                bx.text(i, bottom + v / 2, f"{stage}\n{v:.1f}", ha="center", va="center",
                        fontsize=6)
            bottom += v
        bx.text(i, bottom, f"{bottom:.1f} ms", ha="center", va="bottom", fontsize=7)
    bx.set_xticks(range(len(methods)), [m[1] for m in methods], fontsize=7, rotation=15)
    bx.set_ylabel("median frame (ms)")
    bx.set_title("median frame by stage")
    opts = report["options"]
    fig.suptitle(f"{report['scene']}: time to image per frame ({opts['width']}x{opts['height']}, "
                 f"{opts.get('threads')} numba threads)", fontsize=10)
    fig.tight_layout()
    tmp = temp_name(path)
    try:
        fig.savefig(tmp, format="png")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)


def write_movie(frames_dir: Path, out: Path, n_frames: int, fps: int = 20) -> None:
    """animation.gif from the tet frames (and animation.mp4 when ffmpeg is available)."""
    import imageio.v3 as iio

    paths = [frames_dir / f"tet_{i:04d}.png" for i in range(n_frames)]
    paths = [p for p in paths if p.exists()]
    if not paths:
        return
    imgs = [iio.imread(p) for p in paths]
    atomic_write_bytes(out / "animation.gif",
                        iio.imwrite("<bytes>", imgs, extension=".gif", duration=1000 / fps,
                                    loop=0))
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return
    try:
        import imageio

        tmp = temp_name(out / "animation.mp4")
        try:
            imageio.mimwrite(tmp, imgs, fps=fps, format="FFMPEG", macro_block_size=1)
            os.replace(tmp, out / "animation.mp4")
        finally:
            tmp.unlink(missing_ok=True)
    except Exception:  # noqa: BLE001 - the MP4 is optional; the GIF is written
        pass


def print_table(report: dict) -> str:
    """The per-method totals as a text table (also returned)."""
    t = report["totals"]
    n = max(report["frames_done"], 1)
    opts = report["options"]
    lines = [f"scene {report['scene']}: {report['frames_done']} frames, "
             f"{opts['width']}x{opts['height']}, {report['mesh']['n_tets']} tets "
             f"({report['mesh'].get('backend')}), {opts.get('threads')} numba threads",
             f"{'method':<42}{'total s':>10}{'per frame ms':>14}{'vs tets':>10}",
             f"{'one-time build':<42}{t['build_s']:>10.2f}"
             f"{'':>14}{'(cached)' if t['build_cached'] else '':>10}",
             f"{'tets: deform+validate+walk':<42}{t['tet_total_s']:>10.3f}"
             f"{1e3 * t['tet_total_s'] / n:>14.1f}{1.0:>10.2f}"]
    what = {"kd": "deform surface+rebuild+render", "embree": "deform surface+rebuild+render",
            "warp": "deform surface+refit+render"}
    for name, (label, _, _, agr) in REPORT_BASELINES.items():
        tot = t.get(f"{name}_total_s")
        if tot is not None:
            lines.append(f"{label + ': ' + what[name]:<42}{tot:>10.3f}{1e3 * tot / n:>14.1f}"
                         f"{t[f'{name}_over_tet']:>10.2f}")
    if t.get("best_baseline"):
        lines.append(f"tets / best baseline ({REPORT_BASELINES[t['best_baseline']][0]}): "
                     f"{t['tet_over_best_baseline']:.3f}")
    agrees = ", ".join(f"{REPORT_BASELINES[k][0]} {t[f'min_{REPORT_BASELINES[k][3]}']}"
                       for k in REPORT_BASELINES if t.get(f"min_{REPORT_BASELINES[k][3]}")
                       is not None)
    lines.append(f"lost rays {t['lost_rays']}, step-cap hits {t['step_cap_hits']}, inverted tets "
                 f"{t['n_inverted']}, rebuilds {t['rebuilds']}, min agreement with the walk: "
                 f"{agrees or '-'}")
    text = "\n".join(lines)
    print(text)
    return text

"""What an animation writes: frames and state atomically, report.json, the per-frame time plot,
the GIF/MP4 and the printed table of totals."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

def atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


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


def save_state(path: Path, points, next_frame: int) -> None:
    tmp = path.with_name(".state.tmp.npz")
    np.savez(tmp, points=points, next_frame=np.array(next_frame),
             n_points=np.array(len(points)))
    os.replace(tmp, path)


def build_report(scene, mesh, domain, records, n_frames, precision) -> dict:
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
    atomic_write_bytes(out / "animation.gif",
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

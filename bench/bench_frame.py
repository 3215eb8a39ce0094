"""One animation frame, rendered by the walk under build and walk variants measured side by side.

    PYTHONPATH=. python bench/bench_frame.py [--scene animations/armadillo_twist.py]
        [--box-cells 0.125 0.25 0.5] [--size 512] [--repeats 7]

For every ``box_cell`` (how finely the domain box faces are pre-divided on TetGen's path,
``deformtet.build``) the scene's mesh is built (cached) at its rest pose, then frame 0 is
rendered with shadows under five walk variants:
- "all": the default (the camera coverage cull and render's tile prefixes for the camera rays,
  the early exit for the shadow rays);
- "no coverage": camera rays whose pixel no constrained triangle's projection covers are
  walked too (``render(coverage=False)``), with the k-DOP ray cull, and with the early exit
  only for an eye inside the k-DOP (``trace._kdop_replaces_masks``);
- "no prefix": also without the tile prefixes (``render(tile_prefix=False)``);
- "no k-DOP": also without the k-DOP ray cull (``trace.kdop_bounds``: rays missing the
  constrained faces' 26-plane bound are misses before any walk); the camera rays then take the
  early exit beyond the constrained faces' box, whatever the eye;
- "none": also without the early exit (``trace.cull_masks``), camera and shadow rays: every
  miss walked to the domain boundary.
All the variants are rendered in turn inside each repeat, so they share the machine's
conditions. The table shows medians of the render, primary-trace (with the coverage cull's and
the tile prefixes' computation) and shadow-trace times, tets per primary ray and shadow ray, the
fraction of primary rays culled (by the coverage, then the k-DOP), and each row's render time
relative to the first row. It also checks that every variant gives the same image as the first
one of its mesh.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from deformtet.accel import tetwalk as trace  # noqa: E402
from deformtet.pipeline.animate import build_scene_mesh  # noqa: E402
from deformtet.render.driver import PointLight, render  # noqa: E402
from deformtet.pipeline.scene import load_scene_script  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default=str(ROOT / "animations" / "armadillo_twist.py"))
    ap.add_argument("--box-cells", type=float, nargs="+", default=[0.125, 0.25, 0.5])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)

    scene = load_scene_script(args.scene)
    t0 = float(scene.t0)
    cam = scene.camera_at(t0, args.size, args.size)
    light = PointLight(np.asarray(scene.light_at(t0), dtype=np.float64))

    meshes = {}
    for cell in args.box_cells:
        sc = dataclasses.replace(scene, build={**scene.build, "box_cell": cell})
        mesh, _ = build_scene_mesh(sc, progress=False)
        meshes[cell] = mesh
        print(f"box_cell {cell:g}: {mesh.n_tets} tets "
              f"({'cached' if mesh.stats.get('cache_hit') else 'built'})", flush=True)

    real_masks, real_kdop = trace.cull_masks, trace.kdop_bounds

    def no_masks(topo, pts):
        return trace._no_cull(topo)

    def no_kdop(topo, pts, precision, origins):
        return np.empty(0, np.float64)

    modes = ("all", "no coverage", "no prefix", "no k-DOP", "none")
    variants = [(cell, mode) for cell in args.box_cells for mode in modes]

    def run(cell, mode):
        trace.kdop_bounds = real_kdop if mode in ("all", "no coverage", "no prefix") else no_kdop
        trace.cull_masks = no_masks if mode == "none" else real_masks
        try:
            return render(meshes[cell], cam, light=light,
                          tile_prefix=mode in ("all", "no coverage"), coverage=mode == "all")
        finally:
            trace.cull_masks, trace.kdop_bounds = real_masks, real_kdop

    for v in variants:  # warm-up: compilation and the topology layouts are not timed
        run(*v)
    rows = {v: [] for v in variants}
    images = {}
    for _ in range(args.repeats):
        for v in variants:
            r = run(*v)
            rows[v].append((r.seconds, r.timings["primary"] + r.timings["tile_prefix"]
                            + r.timings["coverage"],
                            r.timings["shadow"],
                            float(r.steps.mean()),
                            r.counters["shadow_steps"] / max(1, r.counters["shadow_rays"]),
                            (r.counters["kdop_culled"] + r.counters["coverage_culled"])
                            / r.steps.size))
            images.setdefault(v, r.image)
            if r.lost or r.step_cap_hits:
                raise SystemExit(f"{v}: {r.lost} lost rays, {r.step_cap_hits} step-cap hits")

    print(f"\n{Path(args.scene).name}, {args.size}x{args.size}, shadows, medians of "
          f"{args.repeats} (variants alternated); load average {os.getloadavg()[0]:.2f}")
    hdr = (f"{'box_cell':>8} {'variant':>11} {'render ms':>10} {'primary ms':>11} "
           f"{'shadow ms':>10} {'tets/ray':>9} {'tets/shadow':>12} {'culled':>7} "
           f"{'vs first':>9} {'same image':>11}")
    print(hdr)
    print("-" * len(hdr))
    first = None
    for v in variants:
        med = np.median(np.array(rows[v]), axis=0)
        first = med[0] if first is None else first
        same = np.array_equal(images[v], images[(v[0], modes[0])])
        print(f"{v[0]:>8g} {v[1]:>11} {med[0] * 1e3:>10.1f} "
              f"{med[1] * 1e3:>11.1f} {med[2] * 1e3:>10.1f} {med[3]:>9.1f} {med[4]:>12.1f} "
              f"{med[5] * 100:>6.1f}% {med[0] / first:>9.2f} {str(same):>11}")


if __name__ == "__main__":
    main()

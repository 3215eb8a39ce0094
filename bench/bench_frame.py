"""One animation frame, rendered by the walk under build and walk variants measured side by side.

    PYTHONPATH=. python bench/bench_frame.py [--scene animations/armadillo_twist.py]
        [--box-cells 0.125 0.25 0.5] [--size 512] [--repeats 7]

For every ``box_cell`` (how finely the domain box faces are pre-divided on TetGen's path,
``deformtet.mesh.build``) the scene's mesh is built (cached) at its rest pose, then frame 0 is
rendered with shadows by ``deformtet.render(mesh, camera, light=..., options=WalkOptions(...))``
(the default accelerator, a TetWalk made for the frame, as an animation frame makes it) under
five walk variants, each switching one more cull off:
- "all": the default (the camera coverage cull and the tile prefixes for the camera rays, the
  early exit for the shadow rays);
- "no coverage": ``WalkOptions(coverage=False)``: camera rays whose pixel no constrained
  triangle's projection covers are walked too, with the k-DOP ray cull, and with the early
  exit only for an eye inside the k-DOP (``deformtet.accel.culls.kdop_replaces_masks``);
- "no prefix": also ``tile_prefix=False``;
- "no k-DOP": also ``kdop=False`` (rays missing the constrained faces' 26-plane bound are no
  longer misses before any walk, ``accel.culls.kdop_bounds``); the camera rays then take the
  early exit beyond the constrained faces' box, whatever the eye;
- "none": also ``early_exit=False`` (``accel.culls.cull_masks``), camera and shadow rays:
  every miss walked to the domain boundary.
Why: each row's time against the row above is what that cull saves on a whole frame, and the
box cells show how the mesh of empty space changes it.  All the variants are rendered in turn
inside each repeat, so they share the machine's conditions; a warm-up render of every variant
keeps numba's compilation out of the times.  The table shows medians of the render, the
primary-ray path (``timings["coverage"] + timings["primary"]``, the tile prefixes inside the
latter) and the shadow-ray times, tets per primary ray and per shadow ray, the fraction of
primary rays culled (by the coverage, then the k-DOP), and each row's render time relative to
the first row.  It also checks that every variant gives the same image as the first one of its
mesh.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import deformtet as dt  # noqa: E402
from deformtet.pipeline.animate import build_scene_mesh  # noqa: E402
from deformtet.pipeline.scene import load_scene_script  # noqa: E402

#: variant -> the walk options it renders with
MODES = {
    "all": dt.WalkOptions(),
    "no coverage": dt.WalkOptions(coverage=False),
    "no prefix": dt.WalkOptions(coverage=False, tile_prefix=False),
    "no k-DOP": dt.WalkOptions(coverage=False, tile_prefix=False, kdop=False),
    "none": dt.WalkOptions(coverage=False, tile_prefix=False, kdop=False, early_exit=False),
}


def command_line(argv) -> str:
    """The command that produced this output (printed above the table)."""
    args = sys.argv[1:] if argv is None else list(argv)
    return "PYTHONPATH=. python " + shlex.join(["bench/bench_frame.py", *args])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default=str(ROOT / "animations" / "armadillo_twist.py"))
    ap.add_argument("--box-cells", type=float, nargs="+", default=[0.125, 0.25, 0.5])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    cmd = command_line(argv)
    print(f"$ {cmd}")

    scene = load_scene_script(args.scene)
    t0 = float(scene.t0)
    cam = scene.camera_at(t0, args.size, args.size)
    light = dt.PointLight(np.asarray(scene.light_at(t0), dtype=np.float64))

    meshes = {}
    for cell in args.box_cells:
        sc = dataclasses.replace(scene, build={**scene.build, "box_cell": cell})
        mesh, _ = build_scene_mesh(sc, progress=False)
        meshes[cell] = mesh
        print(f"box_cell {cell:g}: {mesh.n_tets} tets "
              f"({'cached' if mesh.stats.get('cache_hit') else 'built'})", flush=True)

    variants = [(cell, mode) for cell in args.box_cells for mode in MODES]

    def run(cell, mode):
        return dt.render(meshes[cell], cam, light=light, options=MODES[mode])

    for v in variants:  # warm-up: compilation and the topology layouts are not timed
        run(*v)
    rows = {v: [] for v in variants}
    images = {}
    for _ in range(args.repeats):
        for v in variants:
            r = run(*v)
            rows[v].append((r.seconds, r.timings["coverage"] + r.timings["primary"],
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
    print(f"table of: {cmd}")
    hdr = (f"{'box_cell':>8} {'variant':>11} {'render ms':>10} {'primary ms':>11} "
           f"{'shadow ms':>10} {'tets/ray':>9} {'tets/shadow':>12} {'culled':>7} "
           f"{'vs first':>9} {'same image':>11}")
    print(hdr)
    print("-" * len(hdr))
    first = None
    for v in variants:
        med = np.median(np.array(rows[v]), axis=0)
        first = med[0] if first is None else first
        same = np.array_equal(images[v], images[(v[0], "all")])
        print(f"{v[0]:>8g} {v[1]:>11} {med[0] * 1e3:>10.1f} "
              f"{med[1] * 1e3:>11.1f} {med[2] * 1e3:>10.1f} {med[3]:>9.1f} {med[4]:>12.1f} "
              f"{med[5] * 100:>6.1f}% {med[0] / first:>9.2f} {str(same):>11}")


if __name__ == "__main__":
    main()

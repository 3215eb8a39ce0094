"""Build table: every shipped mesh through each backend setting.

Prints (and writes as JSON) build seconds, n_tets, n_constrained_faces, weight, slivers and the
surface error of the constrained surface against the input, for:
tetgen constrained Delaunay, tetgen quality, ftetwild at the defaults, and auto (the default
build, with the path it took).

    python bench/bench_build.py [--meshes elephant.off armadillo.off] [--configs ...] [--json F]
"""
import argparse
import json
import sys
import time

import deformtet as dt

CONFIGS = {
    "tetgen-cdt": dict(backend="tetgen", quality=False),
    "tetgen-quality": dict(backend="tetgen", quality=True),
    # TetGen's own default quality bound, to compare with the build's TETGEN_MINRATIO /
    # TETGEN_MINDIHEDRAL
    "tetgen-q2": dict(backend="tetgen", quality=True, minratio=2.0, mindihedral=0.0),
    "ftetwild": dict(backend="ftetwild"),
    "auto": dict(backend="auto"),
}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--meshes", nargs="+", default=["elephant.off", "armadillo.off"])
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per mesher run")
    args = ap.parse_args(argv)
    rows = []
    print(f"{'mesh':<24} {'config':<15} {'path':<9} {'build s':>8} {'n_tets':>9} "
          f"{'n_constr':>9} {'weight':>10} {'slivers':>8} {'haus_rel':>9} {'mean_rel':>9}")
    for name in args.meshes:
        for cfg in args.configs:
            kw = CONFIGS[cfg]
            if kw["backend"] == "tetgen" and not dt.has_tetgen():
                continue
            t = time.perf_counter()
            try:
                m = dt.tetrahedralize(name, cache=False, progress=True, timeout=args.timeout,
                                      **kw)
            except (dt.BackendError, dt.InputError) as exc:
                print(f"{name:<24} {cfg:<15} refused: {str(exc)[:90]}")
                rows.append({"mesh": name, "config": cfg, "error": str(exc)})
                continue
            wall = time.perf_counter() - t
            s = m.stats
            err = s.get("surface_error", {})
            row = {"mesh": name, "config": cfg, "path": s["backend"], "build_seconds":
                   s["build_seconds"], "wall_seconds": wall, "n_tets": s["n_tets"],
                   "n_constrained_faces": s["n_constrained_faces"], "weight": s["weight"],
                   "n_slivers": s["n_slivers"], "min_dihedral_deg": s["min_dihedral_deg"],
                   "hausdorff_rel": err.get("hausdorff_rel"), "mean_rel": err.get("mean_rel"),
                   "reason": s.get("backend_reason")}
            rows.append(row)
            print(f"{name:<24} {cfg:<15} {row['path']:<9} {row['build_seconds']:8.1f} "
                  f"{row['n_tets']:9d} {row['n_constrained_faces']:9d} {row['weight']:10.4g} "
                  f"{row['n_slivers']:8d} {row['hausdorff_rel']:9.2e} {row['mean_rel']:9.2e}",
                  flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Walk benchmark: tets per ray, ns per tet step per core, rays/s, walk vs Embree trace time.

Armadillo (or --mesh) at 512x512 with a camera the model fills; primary rays only; medians over
--reps runs after a warm-up (numba compilation excluded), 1 thread and all threads, walk
(float64 and float32) and Embree on the same rays in the same run.

    PYTHONPATH=. python bench/bench_walk.py [--mesh armadillo.off] [--size 512] [--reps 5]
"""
import argparse
import time

import numba
import numpy as np

import deformtet as dt
from deformtet.trace import intersect


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", default="armadillo.off")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args(argv)
    s = dt.load_surface(args.mesh)
    lo, hi = s.bounds
    c = (lo + hi) / 2
    ext = hi - lo
    eye = c + np.array([0.0, 0.1, 1.25]) * ext.max()
    dom = [np.minimum(lo, eye) - 0.1 * ext.max(), np.maximum(hi, eye) + 0.1 * ext.max()]
    mesh = dt.tetrahedralize(s, domain=dom, progress=True)
    cam = dt.Camera(eye, c, fov_deg=40, width=args.size, height=args.size)
    o, d = cam.rays()
    try:
        from deformtet.embree import EmbreeScene, has_embree
        es = EmbreeScene(mesh.points, mesh.surface_faces) if has_embree() else None
    except ImportError:
        es = None
    print(f"{args.mesh}: {mesh.n_tets} tets ({mesh.stats['backend']}), {len(o)} rays")
    print(f"{'threads':>7} {'method':<14} {'median ms':>10} {'Mrays/s':>8} {'tets/ray':>9} "
          f"{'ns/step/core':>13} {'vs Embree':>10}")
    max_threads = numba.config.NUMBA_NUM_THREADS
    for nt in sorted({1, max_threads}):
        numba.set_num_threads(nt)
        rows = {}
        for prec in ("float64", "float32"):
            intersect(mesh, o, d, precision=prec)  # warm-up
            ts = []
            for _ in range(args.reps):
                r = intersect(mesh, o, d, precision=prec)
                ts.append(r.seconds)
            assert r.lost == 0 and r.step_cap_hits == 0, (r.lost, r.step_cap_hits)
            rows[f"walk {prec}"] = (float(np.median(ts)), float(r.steps.mean()))
        if es is not None:
            es.intersect(o, d, n_threads=nt)
            ts = []
            for _ in range(args.reps):
                t0 = time.perf_counter()
                es.intersect(o, d, n_threads=nt)
                ts.append(time.perf_counter() - t0)
            rows["embree"] = (float(np.median(ts)), float("nan"))
        ref = rows.get("embree", (np.nan,))[0]
        for name, (sec, steps) in rows.items():
            nsps = sec * nt / (steps * len(o)) * 1e9 if np.isfinite(steps) else float("nan")
            print(f"{nt:>7} {name:<14} {sec * 1e3:>10.1f} {len(o) / sec / 1e6:>8.2f} "
                  f"{steps:>9.1f} {nsps:>13.1f} {sec / ref:>10.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Validation time per frame on the Armadillo scene (TetGen quality mesh of the shipped
Armadillo inside a cube domain), with the exact stages' throughput on nearly flat tets.

    PYTHONPATH=. python bench/bench_validate.py [--reps 15] [--max-volume V] [--rebuild]

The mesh is cached (npz) in $DEFORMTET_CACHE or ~/.cache/deformtet. Every timing is a median
over --reps runs after a warm-up call (numba compilation excluded); all numbers of one table
are measured in the same run.
"""
from __future__ import annotations

import argparse
import os
import time
from fractions import Fraction
from pathlib import Path

import numba
import numpy as np

from deformtet import TetMesh
from deformtet.exact import predicates as P
from deformtet.exact.validate import Validator, first_zero_volume_time, validate

DATA = Path(__file__).resolve().parents[1] / "deformtet" / "data"


def build_armadillo(max_volume: float | None, pad: float = 0.6) -> TetMesh:
    import tetgen
    import trimesh

    surf = trimesh.load(DATA / "armadillo.off", process=False)
    lo, hi = surf.bounds
    c = (lo + hi) / 2
    h = (hi - lo).max() * pad
    box = trimesh.creation.box(extents=[2 * h] * 3)
    box.apply_translation(c)
    v = np.vstack([surf.vertices, box.vertices])
    f = np.vstack([surf.faces, box.faces + len(surf.vertices)])
    sw = "pq1.5AQ" + (f"a{max_volume:.6g}" if max_volume else "")
    t = time.perf_counter()
    nodes, elems, attr, _ = tetgen.TetGen(v, f).tetrahedralize(switches=sw)
    secs = time.perf_counter() - t
    attr = np.asarray(attr).reshape(-1).astype(np.int64)
    on_box = (np.isclose(nodes[elems], c - h) | np.isclose(nodes[elems], c + h)).any(axis=(1, 2))
    outside = np.bincount(attr[on_box]).argmax()
    labels = (attr != outside).astype(np.int64)
    return TetMesh.from_tets(nodes, elems, labels,
                             stats={"backend": "tetgen", "switches": sw, "build_seconds": secs})


def load_mesh(args) -> TetMesh:
    cache = Path(os.environ.get("DEFORMTET_CACHE", Path.home() / ".cache" / "deformtet"))
    name = f"bench_armadillo_tetgen_{args.max_volume or 'q'}.npz"
    path = cache / name
    if path.exists() and not args.rebuild:
        return TetMesh.load(path)
    print(f"building the Armadillo mesh with TetGen (cached in {path}) ...", flush=True)
    mesh = build_armadillo(args.max_volume)
    mesh.save(path)
    return mesh


def twist(points, center, angle_per_length):
    q = points - center
    th = angle_per_length * q[:, 2]
    c, s = np.cos(th), np.sin(th)
    out = q.copy()
    out[:, 0] = c * q[:, 0] - s * q[:, 1]
    out[:, 1] = s * q[:, 0] + c * q[:, 1]
    return out + center


def median_time(fn, reps, clock=time.perf_counter):
    fn()  # warm-up
    ts = []
    for _ in range(reps):
        t = clock()
        fn()
        ts.append(clock() - t)
    return float(np.median(ts))


def frac_orient(p):
    q = [[Fraction(float(x)) for x in r] for r in p]
    u = [q[1][k] - q[0][k] for k in range(3)]
    v = [q[2][k] - q[0][k] for k in range(3)]
    w = [q[3][k] - q[0][k] for k in range(3)]
    d = (u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
         + u[2] * (v[0] * w[1] - v[1] * w[0]))
    return (d > 0) - (d < 0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--max-volume", type=float, default=None,
                    help="TetGen max tet volume (default: quality constraint only)")
    ap.add_argument("--rebuild", action="store_true", help="ignore the cached mesh")
    args = ap.parse_args()

    mesh = load_mesh(args)
    m = mesh.n_tets
    lo, hi = mesh.bounds
    diag = float(np.linalg.norm(hi - lo))
    center = (lo + hi) / 2
    print(f"mesh: {m:,} tets, {mesh.n_points:,} points, "
          f"{len(mesh.surface_faces):,} constrained faces ({mesh.stats.get('switches')}, built "
          f"in {mesh.stats.get('build_seconds', float('nan')):.1f} s)")
    print(f"numba threads: {numba.get_num_threads()}")

    # frames: a twist of increasing strength (radians per domain diagonal)
    angles = [0.0, 0.5, 1.0, 2.0]
    frames = [twist(mesh.points, center, a / diag) for a in angles]
    check = Validator(mesh)
    tets = np.ascontiguousarray(mesh.tets)

    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          "(wall times scale with it)")
    print("\nper frame (median of %d; 'validate' = filter + exact stages + quality + report):"
          % args.reps)
    print(f"{'twist':>6} {'ok':>3} {'inv':>5} {'fallback':>8} {'validate ms':>12} {'Mtets/s':>8} "
          f"{'1-thr CPU ms':>13} {'orient_tets ms':>15} {'numpy vol ms':>13} "
          f"{'validate/numpy':>15}")
    rows = []
    nthreads = numba.get_num_threads()
    for a, pts in zip(angles, frames):
        rep = validate(mesh, pts)
        t_val = median_time(lambda: validate(mesh, pts), args.reps)
        numba.set_num_threads(1)
        t_val1 = median_time(lambda: check(pts), args.reps, clock=time.process_time)
        numba.set_num_threads(nthreads)
        t_or = median_time(lambda: P.orient_tets(pts, tets), args.reps)
        t_np = median_time(lambda: np.einsum(
            "ij,ij->i", np.cross(pts[tets[:, 1]] - pts[tets[:, 0]], pts[tets[:, 2]] -
                                 pts[tets[:, 0]]), pts[tets[:, 3]] - pts[tets[:, 0]]),
            max(3, args.reps // 3))
        rows.append(t_val)
        print(f"{a:6.2f} {'yes' if rep.ok else 'NO':>3} {rep.n_inverted:5d} {rep.n_fallback:8d} "
              f"{t_val * 1e3:12.2f} {m / t_val / 1e6:8.1f} {t_val1 * 1e3:13.2f} "
              f"{t_or * 1e3:15.2f} {t_np * 1e3:13.2f} {t_val / t_np:15.3f}")
    print(f"median over frames: {np.median(rows) * 1e3:.2f} ms per frame, "
          f"{m / np.median(rows) / 1e6:.1f} Mtets/s")

    t_fz = median_time(lambda: first_zero_volume_time(frames[0], frames[1], tets),
                       max(3, args.reps // 3))
    print(f"first_zero_volume_time between two frames: {t_fz * 1e3:.2f} ms")

    # exact stages on nearly flat tets (what the filter hands over)
    rng = np.random.default_rng(0)
    k = 20000
    o = rng.normal(size=(k, 1, 3)) * 10
    u = rng.normal(size=(k, 1, 3))
    v = rng.normal(size=(k, 1, 3))
    st = rng.uniform(-1, 1, (k, 4, 2))
    quads = o + st[:, :, :1] * u + st[:, :, 1:] * v
    flip = rng.integers(0, 2, (k, 4, 3)).astype(bool) & (rng.random((k, 4, 3)) < 0.2)
    quads = np.where(flip, np.nextafter(quads, np.inf), quads)
    pts = quads.reshape(-1, 3)
    tt = np.arange(4 * k).reshape(k, 4)
    signs, _, nf = P.orient_tets(pts, tt)
    t_all = median_time(lambda: P.orient_tets(pts, tt), max(3, args.reps // 3))
    n_py = 300
    t_int = median_time(lambda: [P.orient3d_exact(*q) for q in quads[:n_py]], 3) / n_py
    t_frac = median_time(lambda: [frac_orient(q) for q in quads[:n_py]], 3) / n_py
    ok_int = all(P.orient3d_exact(*q) == s for q, s in zip(quads[:n_py], signs[:n_py]))
    ok_frac = all(frac_orient(q) == s for q, s in zip(quads[:n_py], signs[:n_py]))
    print(f"\nexact stages on {k:,} nearly flat tets ({nf:,} not certified by the filter):")
    print(f"  filter + numba expansion stage: {t_all / k * 1e6:8.3f} us per tet")
    print(f"  Python integers               : {t_int * 1e6:8.3f} us per tet "
          f"({t_int / (t_all / k):.0f}x slower), agree: {ok_int}")
    print(f"  Python Fractions              : {t_frac * 1e6:8.3f} us per tet "
          f"({t_frac / (t_all / k):.0f}x slower), agree: {ok_frac}")
    print("\ncolumns: 1-thr CPU = validate with one numba thread, process CPU time; orient_tets ="
          " the filter + exact stages alone over the mesher's tet order (no quality, no "
          "reordering of the tets); numpy vol = plain float64 volumes with numpy (no exactness)")
    print("render-time ratio: to be measured with the walk (validate ms / render ms per frame)")


if __name__ == "__main__":
    main()

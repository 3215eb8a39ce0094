"""Validation time per frame on the Armadillo scene (TetGen quality mesh of the shipped
Armadillo inside a cube domain), with the exact stages' throughput on nearly flat tets.

    PYTHONPATH=. python bench/bench_validate.py [--reps 15] [--max-volume V] [--rebuild]
        [--size 256]

Every frame of an animation is proved sound (every tet positively oriented, decided exactly)
before it is rendered, so the validator's cost is paid per frame; this measures it against
what it must beat: plain float64 volumes with numpy (no exactness), the filter + exact stages
alone (``orient_tets``), and a render of the same frame by the walk (``deformtet.render``, a
``--size`` square image with shadows, from an eye on the twist axis inside the domain; invalid
frames are not rendered).  The frames are twists of increasing strength of the rest mesh.
The exact stages are also timed on nearly flat tets (what the filter hands over) against
Python integers and Fractions.

The mesh is cached (npz) in $DEFORMTET_CACHE or ~/.cache/deformtet. Every timing is a median
over --reps repeats after a warm-up call of every measurement (numba compilation excluded);
inside each repeat every measurement of every frame runs once, in turn, so all numbers of one
table, and their ratios, are measured side by side in the same run.
"""
from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from fractions import Fraction
from pathlib import Path

import numba
import numpy as np

import deformtet as dt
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


def alternated(measures, reps):
    """Median seconds of every ``(key, fn, clock)`` in ``measures``: each called once to warm
    up, then once per repeat, in turn."""
    for _, fn, _ in measures:
        fn()
    ts = {key: [] for key, _, _ in measures}
    for _ in range(reps):
        for key, fn, clock in measures:
            t = clock()
            fn()
            ts[key].append(clock() - t)
    return {key: float(np.median(v)) for key, v in ts.items()}


def one_thread(fn):
    """fn with one numba thread (timed by process CPU time: the 1-thread column)."""
    def run():
        n = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            fn()
        finally:
            numba.set_num_threads(n)
    return run


def numpy_volumes(pts, tets):
    return np.einsum("ij,ij->i", np.cross(pts[tets[:, 1]] - pts[tets[:, 0]],
                                          pts[tets[:, 2]] - pts[tets[:, 0]]),
                     pts[tets[:, 3]] - pts[tets[:, 0]])


def axis_camera(mesh, center, size):
    """A camera on the twist axis (which the twist leaves in place), inside the cube domain
    above the model, looking down the axis at it."""
    hi = mesh.bounds[1]
    eye = center.copy()
    eye[2] = center[2] + 0.95 * (hi[2] - center[2])
    return dt.Camera(eye=eye, target=center, up=(0.0, 1.0, 0.0), fov_deg=60.0, width=size,
                     height=size)


def per_frame_table(mesh, frames, angles, cam, reps):
    """The per-frame table: every measurement of every frame alternated in each repeat."""
    check = Validator(mesh)
    tets = np.ascontiguousarray(mesh.tets)
    reports = [validate(mesh, pts) for pts in frames]
    measures = []
    for i, pts in enumerate(frames):
        fm = mesh.with_points(pts)
        measures += [((i, "validate"), lambda pts=pts: validate(mesh, pts), time.perf_counter),
                     ((i, "1thr"), one_thread(lambda pts=pts: check(pts)), time.process_time),
                     ((i, "orient"), lambda pts=pts: P.orient_tets(pts, tets),
                      time.perf_counter),
                     ((i, "numpy"), lambda pts=pts: numpy_volumes(pts, tets),
                      time.perf_counter)]
        if reports[i].ok:
            measures.append(((i, "render"), lambda fm=fm: dt.render(fm, cam),
                             time.perf_counter))
    med = alternated(measures, reps)
    m = mesh.n_tets
    print(f"{'twist':>6} {'ok':>3} {'inv':>5} {'fallback':>8} {'validate ms':>12} {'Mtets/s':>8} "
          f"{'1-thr CPU ms':>13} {'orient_tets ms':>15} {'numpy vol ms':>13} "
          f"{'validate/numpy':>15} {'render ms':>10} {'validate/render':>16}")
    rows = []
    for i, (a, rep) in enumerate(zip(angles, reports)):
        t_val, t_np = med[(i, "validate")], med[(i, "numpy")]
        t_r = med.get((i, "render"))
        rows.append(t_val)
        rend = (f"{t_r * 1e3:10.1f} {t_val / t_r:16.3f}" if t_r is not None
                else f"{'-':>10} {'-':>16}")
        print(f"{a:6.2f} {'yes' if rep.ok else 'NO':>3} {rep.n_inverted:5d} {rep.n_fallback:8d} "
              f"{t_val * 1e3:12.2f} {m / t_val / 1e6:8.1f} {med[(i, '1thr')] * 1e3:13.2f} "
              f"{med[(i, 'orient')] * 1e3:15.2f} {t_np * 1e3:13.2f} {t_val / t_np:15.3f} "
              f"{rend}")
    print(f"median over frames: {np.median(rows) * 1e3:.2f} ms per frame, "
          f"{m / np.median(rows) / 1e6:.1f} Mtets/s")


def frac_orient(p):
    q = [[Fraction(float(x)) for x in r] for r in p]
    u = [q[1][k] - q[0][k] for k in range(3)]
    v = [q[2][k] - q[0][k] for k in range(3)]
    w = [q[3][k] - q[0][k] for k in range(3)]
    d = (u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
         + u[2] * (v[0] * w[1] - v[1] * w[0]))
    return (d > 0) - (d < 0)


def nearly_flat_tets(k=20000):
    """(quads (k, 4, 3), points, tets): random nearly flat tets, some coordinates nudged by one
    ulp, so that the filter hands most of them to the exact stages."""
    rng = np.random.default_rng(0)
    o = rng.normal(size=(k, 1, 3)) * 10
    u = rng.normal(size=(k, 1, 3))
    v = rng.normal(size=(k, 1, 3))
    st = rng.uniform(-1, 1, (k, 4, 2))
    quads = o + st[:, :, :1] * u + st[:, :, 1:] * v
    flip = rng.integers(0, 2, (k, 4, 3)).astype(bool) & (rng.random((k, 4, 3)) < 0.2)
    quads = np.where(flip, np.nextafter(quads, np.inf), quads)
    return quads, quads.reshape(-1, 3), np.arange(4 * k).reshape(k, 4)


def exact_stages(reps):
    """The filter + numba expansion stage against Python integers and Fractions, alternated."""
    quads, pts, tt = nearly_flat_tets()
    k = len(tt)
    signs, _, nf = P.orient_tets(pts, tt)
    n_py = 300
    q = quads[:n_py]
    med = alternated([("numba", lambda: P.orient_tets(pts, tt), time.perf_counter),
                      ("int", lambda: [P.orient3d_exact(*x) for x in q], time.perf_counter),
                      ("frac", lambda: [frac_orient(x) for x in q], time.perf_counter)], reps)
    t_all, t_int, t_frac = med["numba"] / k, med["int"] / n_py, med["frac"] / n_py
    ok_int = all(P.orient3d_exact(*x) == s for x, s in zip(q, signs[:n_py]))
    ok_frac = all(frac_orient(x) == s for x, s in zip(q, signs[:n_py]))
    print(f"\nexact stages on {k:,} nearly flat tets ({nf:,} not certified by the filter; "
          f"medians of {reps}, alternated):")
    print(f"  filter + numba expansion stage: {t_all * 1e6:8.3f} us per tet")
    print(f"  Python integers               : {t_int * 1e6:8.3f} us per tet "
          f"({t_int / t_all:.0f}x slower), agree: {ok_int}")
    print(f"  Python Fractions              : {t_frac * 1e6:8.3f} us per tet "
          f"({t_frac / t_all:.0f}x slower), agree: {ok_frac}")


def command_line() -> str:
    """The command that produced this output (printed above the tables)."""
    return "PYTHONPATH=. python " + shlex.join(["bench/bench_validate.py", *sys.argv[1:]])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--max-volume", type=float, default=None,
                    help="TetGen max tet volume (default: quality constraint only)")
    ap.add_argument("--rebuild", action="store_true", help="ignore the cached mesh")
    ap.add_argument("--size", type=int, default=256,
                    help="image width = height of the render column")
    args = ap.parse_args()
    cmd = command_line()
    print(f"$ {cmd}")

    mesh = load_mesh(args)
    lo, hi = mesh.bounds
    diag = float(np.linalg.norm(hi - lo))
    center = (lo + hi) / 2
    print(f"mesh: {mesh.n_tets:,} tets, {mesh.n_points:,} points, "
          f"{len(mesh.surface_faces):,} constrained faces ({mesh.stats.get('switches')}, built "
          f"in {mesh.stats.get('build_seconds', float('nan')):.1f} s)")
    print(f"numba threads: {numba.get_num_threads()}")

    # frames: a twist of increasing strength (radians per domain diagonal)
    angles = [0.0, 0.5, 1.0, 2.0]
    frames = [twist(mesh.points, center, a / diag) for a in angles]
    cam = axis_camera(mesh, center, args.size)

    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          "(wall times scale with it)")
    print(f"\ntable of: {cmd}")
    print(f"per frame (median of {args.reps}, measurements alternated; 'validate' = filter + "
          f"exact stages + quality + report; render = {args.size}x{args.size} with shadows):")
    per_frame_table(mesh, frames, angles, cam, args.reps)

    tets = np.ascontiguousarray(mesh.tets)
    t_fz = alternated([("fz", lambda: first_zero_volume_time(frames[0], frames[1], tets),
                        time.perf_counter)], max(3, args.reps // 3))["fz"]
    print(f"first_zero_volume_time between two frames: {t_fz * 1e3:.2f} ms")
    exact_stages(max(3, args.reps // 3))
    print("\ncolumns: 1-thr CPU = validate with one numba thread, process CPU time; orient_tets ="
          " the filter + exact stages alone over the mesher's tet order (no quality, no "
          "reordering of the tets); numpy vol = plain float64 volumes with numpy (no "
          "exactness); render = deformtet.render of the frame by the walk (valid frames only)")
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()

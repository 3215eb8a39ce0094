"""Benchmark the tet walk against Embree on the same primary rays (same run, medians).

    PYTHONPATH=. python bench/bench_walk.py [--size 512] [--repeats 7] [--backend tetgen]
        [--minratio R] [--mindihedral D]

Builds (or loads from the build cache) a constrained quality tetrahedralization of
armadillo.off whose domain also contains the eye, frames the model with a pinhole camera, warms
every kernel up, then times the walk's primary-ray trace (float64 and float32, rays in
render()'s 16x16 tile order, the ray arrays permuted into that order and one shared origin row,
as render() passes them; float64 also with render()'s tile prefixes, their per-frame
computation included in the time), render()'s whole primary-ray path ("render() f64": the
camera coverage cull and the tile prefixes; "render() f32": the coverage cull; their per-frame
computation included; as in render(), the rays the coverage cull keeps take no early exit)
and Embree's trace of the same rays in the same order, with 1 thread and with all threads.
Every ray gets one start tet, as render() passes, so the walk rows take the packet walk;
the "scalar" rows trace the same rays by the scalar walk. The
"walk" rows take the k-DOP ray cull and, as the library does for an eye outside the k-DOP, no
early-exit masks; "walk f64 + masks" adds them (what an eye inside the k-DOP takes). "f64 no
culls" walks every ray to its end (no k-DOP ray cull, no early exit beyond the constrained
faces' box), as the seed paper's walk does: the cost of the step itself, with no per-ray cull
test in the time (and its scalar twin). Reported per configuration: tets visited per ray (all
rays, and rays that hit), ns per tet step per core (median trace time x threads / tet steps; also from the fastest
repeat, the figure least disturbed by other processes on a shared machine), rays per second and
the walk / Embree trace-time ratio (medians). Every configuration runs once per repeat, in
turn, so a disturbance of a shared machine hits all of them alike. Tets per ray are also
reported without the k-DOP ray cull and the early exit beyond the constrained faces' box (every
miss walked to the domain boundary, as in the seed paper), and how many rays the k-DOP cull
decides without a walk. The load average is printed before and after: on a loaded machine every
figure is pessimistic. Also checks the full image against Embree (hit/miss agreement, float64
depth on the faces both report), that the tile prefixes and the coverage cull change no result,
and reports what float32 costs in depth.
"""
from __future__ import annotations

import argparse
import time

import numba
import numpy as np

import deformtet
from deformtet.accel import tetwalk as trace
from deformtet.render.camera import Camera


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mesh", default="armadillo.off")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--backend", default="tetgen")
    ap.add_argument("--fov", type=float, default=40.0)
    ap.add_argument("--threads", type=int, nargs="*", default=None,
                    help="thread counts to time (default: 1 and all)")
    ap.add_argument("--minratio", type=float, default=None,
                    help="TetGen radius-edge bound of the quality mesh (default: the build's, "
                         "deformtet.build.TETGEN_MINRATIO)")
    ap.add_argument("--mindihedral", type=float, default=None,
                    help="TetGen minimum dihedral angle (degrees) of the quality mesh (default: "
                         "the build's, deformtet.build.TETGEN_MINDIHEDRAL)")
    ap.add_argument("--fill", type=float, default=1.0,
                    help="Camera.framing fill (1: the model's bounding box spans the view)")
    args = ap.parse_args(argv)

    try:
        from deformtet.accel.embree import EmbreeScene, has_embree
        embree_ok = has_embree()
    except ImportError:
        embree_ok = False

    surf = deformtet.load_surface(args.mesh)
    cam = Camera.framing(surf.vertices, direction=(0.0, 0.0, -1.0), fov_deg=args.fov,
                         width=args.size, height=args.size, fill=args.fill)
    lo = np.minimum(surf.vertices.min(axis=0), cam.eye)
    hi = np.maximum(surf.vertices.max(axis=0), cam.eye)
    pad = 0.05 * np.linalg.norm(hi - lo)
    t0 = time.perf_counter()
    opts = {k: v for k, v in (("minratio", args.minratio), ("mindihedral", args.mindihedral))
            if v is not None}
    mesh = deformtet.tetrahedralize(args.mesh, backend=args.backend, progress=False,
                                    domain=np.stack([lo - pad, hi + pad]), **opts)
    print(f"mesh: {mesh}  ({time.perf_counter() - t0:.1f} s incl. cache)  "
          f"{len(mesh.surface_faces)} constrained triangles")
    from deformtet.render.driver import tile_order

    o, d = cam.rays()
    order = tile_order(args.size, args.size)  # render()'s ray order; Embree gets the same
    o, d = np.ascontiguousarray(o[order]), np.ascontiguousarray(d[order])
    n = len(d)
    topo = trace._topology(mesh)
    pts = {p: topo.points(mesh, p) for p in trace.PRECISIONS}
    start_l, _ = trace._start_tets(topo, pts["float64"], cam.eye[None, :])
    start = np.full(n, start_l[0], dtype=np.int64)
    orig = np.ascontiguousarray(cam.eye[None, :])  # one shared origin row, as render() passes
    tmax = np.full(n, np.inf)

    # per frame, outside the timed trace: the early-exit masks and the k-DOP of the surfaces
    # (the first pass compiles; the median of the next ones is reported, per precision)
    t_masks, t_hull = [], []
    for _ in range(8):
        t_prep = time.perf_counter()
        culls = {p: trace.cull_masks(topo, pts[p]) for p in trace.PRECISIONS}
        t_masks.append((time.perf_counter() - t_prep) / 2)
        t_prep = time.perf_counter()
        hulls = {p: trace.kdop_bounds(topo, pts[p], p, cam.eye[None, :])
                 for p in trace.PRECISIONS}
        t_hull.append((time.perf_counter() - t_prep) / 2)
    t_masks, t_hull = float(np.median(t_masks[1:])), float(np.median(t_hull[1:]))

    # render()'s camera coverage cull, computed per frame (its time is added to the trace's):
    # the rays whose pixel no constrained triangle's projection covers are not walked
    from deformtet.render.driver import PREFIX_TILE, TILE, _prefix_tile_of_ray, _tile_corners

    tiles = _prefix_tile_of_ray(args.size, args.size)  # the prefix tile of each ray, cached

    def coverage(prec, prefix_tiles=False):
        """(mask in tile order or None, per-prefix-tile flags or None, seconds), as render()
        computes them."""
        t_c = time.perf_counter()
        m = trace._frame_coverage(topo, mesh, pts["float64"], start_l[0], cam, prec, tile=TILE,
                                  prefix_tile=PREFIX_TILE if prefix_tiles else 0)
        m, act = m if prefix_tiles else (m, None)
        return m, act, time.perf_counter() - t_c

    def default_cull(prec):
        """The early-exit masks the library takes for these rays with the k-DOP cull: none for
        an eye outside the k-DOP (trace._kdop_replaces_masks)."""
        return trace._default_cull(topo, pts[prec], n, hulls[prec], orig)

    def walk(prec, cull=None, cover=False, packets=None):
        cv, _, t_c = coverage(prec) if cover else (None, None, 0.0)
        if cull is None:  # with the coverage cull, no early exit (as render() traces)
            cull = default_cull(prec) if cv is None else trace._no_cull(topo)
        # one start tet for every ray, as render() passes for its camera rays
        r = trace._trace_prepared(topo, pts[prec], prec, orig, d, start[:1], tmax,
                                  trace.DEFAULT_STEP_CAP, cull=cull,
                                  hull=hulls[prec] if cv is None else False, coverage=cv,
                                  packets=packets)
        r["seconds"] += t_c
        return r

    # render()'s tile prefixes (float64), computed per frame (their time is added to the
    # trace's); the rays in tile order as above, each given its prefix tile
    _, d_px = cam.rays()
    corners = _tile_corners(args.size, args.size, PREFIX_TILE)

    def walk_prefix(cover=False, packets=None):
        cv, act, t_c = coverage("float64", prefix_tiles=True) if cover else (None, None, 0.0)
        cull = default_cull("float64") if cv is None else trace._no_cull(topo)
        t_p = time.perf_counter()
        pf = trace.tile_prefixes(topo, pts["float64"], cam.eye, start_l[0], d_px, corners,
                                 args.size, PREFIX_TILE, cull, tiles=tiles, active=act)
        t_p = time.perf_counter() - t_p
        r = trace._trace_prepared(topo, pts["float64"], "float64", orig, d, start[:1], tmax,
                                  trace.DEFAULT_STEP_CAP, cull=cull,
                                  hull=hulls["float64"] if cv is None else False, prefix=pf,
                                  coverage=cv, packets=packets)
        r["seconds"] += t_p + t_c
        return r

    es = EmbreeScene(mesh.points, mesh.surface_faces) if embree_ok else None
    es_fast = EmbreeScene(mesh.points, mesh.surface_faces, robust=False) if embree_ok else None
    # warm up every kernel (compilation is not timed)
    for p in trace.PRECISIONS:
        walk(p)
        walk(p, cover=True)
        walk(p, packets=False)
    walk_prefix()
    walk_prefix(cover=True)
    walk_prefix(cover=True, packets=False)
    if es is not None:
        es.intersect(o[:4096], d[:4096])
        es_fast.intersect(o[:4096], d[:4096])

    import os

    all_threads = numba.config.NUMBA_NUM_THREADS
    print(f"\n{args.size}x{args.size} primary rays, eye {np.round(cam.eye, 3).tolist()}, "
          f"{args.repeats} repeats (medians); machine: {all_threads} threads, load average "
          f"{os.getloadavg()[0]:.2f}")
    hdr = (f"{'threads':>7} {'backend':<20} {'trace s':>8} {'Mrays/s':>8} {'tets/ray':>9} "
           f"{'tets/hit':>9} {'ns/step/core':>13} {'(fastest)':>10} {'vs Embree':>10}")
    print(hdr)
    print("-" * len(hdr))
    results = {}
    for threads in (args.threads or sorted({1, all_threads})):
        numba.set_num_threads(threads)
        configs = [("float64", "walk f64", lambda: walk("float64")),
                   ("float64s", "walk f64 scalar", lambda: walk("float64", packets=False)),
                   # with the early-exit masks too (what an eye inside the k-DOP takes)
                   ("masked64", "walk f64 + masks",
                    lambda: walk("float64", cull=culls["float64"])),
                   ("float32", "walk f32", lambda: walk("float32")),
                   ("float32s", "walk f32 scalar", lambda: walk("float32", packets=False)),
                   # every ray walked to its end (no k-DOP cull, no early exit), as the seed
                   # paper's walk: the step's own cost, with no per-ray cull test in the time
                   ("nocull64", "f64 no culls", lambda: walk("float64", cull=False)),
                   ("nocull64s", "f64 no culls scalar",
                    lambda: walk("float64", cull=False, packets=False)),
                   ("prefix", "walk f64 + prefixes", walk_prefix),
                   ("render64", "render() f64", lambda: walk_prefix(cover=True)),
                   ("render64s", "render() f64 scalar",
                    lambda: walk_prefix(cover=True, packets=False)),
                   ("render32", "render() f32", lambda: walk("float32", cover=True)),
                   ("render32s", "render() f32 scalar",
                    lambda: walk("float32", cover=True, packets=False))]
        if es is not None:
            for key, scene in (("embree robust", es), ("embree fast", es_fast)):
                def run_e(scene=scene):
                    scene.intersect(o, d, refine=False, n_threads=threads)
                    return {"seconds": scene.timings["trace"]}
                configs.append((key, key, run_e))
        # every configuration once per repeat, in turn: a disturbance of the shared machine
        # hits them alike, so the ratios of medians hold
        secs = {key: [] for key, _, _ in configs}
        last_out = {}
        for _ in range(args.repeats):
            for key, _, fn in configs:
                last_out[key] = fn()
                secs[key].append(last_out[key]["seconds"])
        emb = float(np.median(secs["embree robust"])) if es is not None else float("nan")
        for key, name, _ in configs:
            sec = float(np.median(secs[key]))
            fastest = float(np.min(secs[key]))
            if key.startswith("embree"):
                print(f"{threads:>7} {name:<20} {sec:>8.4f} {n / sec / 1e6:>8.2f} {'':>9} "
                      f"{'':>9} {'':>13} {'':>10} {sec / emb:>10.2f}")
                continue
            r = last_out[key]
            steps = r["steps"].astype(np.int64)
            hit = r["face"] >= 0
            results[(threads, key)] = (sec, r)
            print(f"{threads:>7} {name:<20} {sec:>8.4f} {n / sec / 1e6:>8.2f} "
                  f"{steps.mean():>9.1f} {steps[hit].mean():>9.1f} "
                  f"{sec * threads / steps.sum() * 1e9:>13.2f} "
                  f"{fastest * threads / steps.sum() * 1e9:>10.2f} "
                  f"{sec / emb:>10.2f}")
    numba.set_num_threads(all_threads)

    print(f"load average after: {os.getloadavg()[0]:.2f}")
    last = (args.threads or sorted({1, all_threads}))[-1]
    r64 = results[(last, "float64")][1]
    r32 = results[(last, "float32")][1]
    rpf = results[(last, "prefix")][1]
    same_pf = (np.array_equal(rpf["face"], r64["face"]) and np.array_equal(rpf["t"], r64["t"])
               and np.array_equal(rpf["steps"], r64["steps"]))
    print(f"tile prefixes: same faces, depths and tets per ray as without: {same_pf}")
    for kp, ks in (("float64", "float64s"), ("nocull64", "nocull64s"),
                   ("render64", "render64s"), ("float32", "float32s"), ("render32", "render32s")):
        rp, rs = results[(last, kp)][1], results[(last, ks)][1]
        walked = rs["steps"] > 0
        same_pk = (all(np.array_equal(rp[k], rs[k]) for k in ("t", "face", "steps", "status"))
                   and all(np.array_equal(rp[k][walked], rs[k][walked])
                           for k in ("tet", "lface", "bary", "vid")))
        label = {"float64": "walk f64", "nocull64": "f64 no culls", "render64": "render() f64",
                 "float32": "walk f32", "render32": "render() f32"}[kp]
        print(f"{label}: the packet walk's outputs "
              f"equal the scalar walk's, bit for bit: {same_pk}; packet steps redone by the "
              f"scalar step for a tie: {rp['packet_ties']}")
    for key, prec in (("render64", "float64"), ("render32", "float32")):
        rc = results[(last, key)][1]
        rw = results[(last, prec)][1]
        walked = rc["steps"] > 0
        hit_c = rc["face"] >= 0
        # (a walked ray that misses takes no early exit here, so only the hits' steps agree)
        same_c = (np.array_equal(rc["face"], rw["face"]) and np.array_equal(rc["t"], rw["t"])
                  and np.array_equal(rc["steps"][hit_c], rw["steps"][hit_c])
                  and np.array_equal(rc["status"][walked], rw["status"][walked]))
        print(f"render() {prec} (coverage cull{' + prefixes' if key == 'render64' else ''}): "
              f"same faces, depths and status, and tets per hit ray, as the plain walk: "
              f"{same_c}; {int((walked & ~hit_c).sum())} walked rays miss; "
              f"{int((~walked).sum())} rays not walked, {int((rw['steps'][~walked]).sum())} "
              f"steps saved ({rw['steps'][~walked].sum() / rw['steps'].sum() * 100:.1f}%)")
    st = r64["status"]
    full = results[(last, "nocull64")][1]  # every miss walked to the domain boundary
    same = np.array_equal(full["face"], r64["face"]) and np.array_equal(full["t"], r64["t"])
    print(f"\nwithout the k-DOP cull and the early exit beyond the surfaces' box (every ray "
          f"walked to its end, as in the seed paper): {full['steps'].mean():.1f} tets per ray "
          f"(with them: {r64['steps'].mean():.1f}); same faces and depths: {same}")
    walked = r64["steps"] > 0
    print(f"k-DOP cull: {r64['culled']} of {n} rays ({r64['culled'] / n * 100:.1f}%) decided "
          f"without a walk; walked rays visit {r64['steps'][walked].mean():.1f} tets; per frame "
          f"the k-DOP takes {t_hull * 1e3:.2f} ms and the early-exit masks {t_masks * 1e3:.2f} ms "
          f"(not in the trace times)")
    print(f"lost rays: {int((st == 3).sum())}, step-cap hits: {int((st == 2).sum())}, "
          f"start searches: {r64['searched']}; hit fraction {np.mean(r64['face'] >= 0):.3f}")
    if es is not None:
        te, fe = es.intersect(o, d)  # Embree's face, t recomputed in float64 on that face
        agree = np.mean((fe >= 0) == (r64["face"] >= 0))
        same = (fe == r64["face"]) & (fe >= 0)
        rel = np.abs(r64["t"][same] - te[same]) / te[same]
        tfar = es._scene.run(o.astype(np.float32), d.astype(np.float32), output=1)["tfar"]
        rel_e32 = np.abs(r64["t"][same] - tfar[same]) / r64["t"][same]
        print(f"vs Embree (full image): hit/miss agreement {agree * 100:.4f}% "
              f"({int(np.sum((fe >= 0) != (r64['face'] >= 0)))} pixels differ), same face on "
              f"{same.sum() / max(1, (fe >= 0).sum()) * 100:.4f}% of hits, float64 depth "
              f"max rel diff {rel.max():.2e} (Embree's own float32 t: {rel_e32.max():.2e})")
    same32 = (r32["face"] == r64["face"]) & (r64["face"] >= 0)
    rel32 = np.abs(r32["t"][same32] - r64["t"][same32]) / r64["t"][same32]
    print(f"float32 walk vs float64 walk: same face on "
          f"{same32.sum() / max(1, (r64['face'] >= 0).sum()) * 100:.4f}% of hits, hit/miss "
          f"agreement {np.mean((r32['face'] >= 0) == (r64['face'] >= 0)) * 100:.4f}%, depth "
          f"max rel diff {rel32.max():.2e} (median {np.median(rel32):.2e})")


if __name__ == "__main__":
    main()

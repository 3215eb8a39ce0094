"""Benchmark the tet walk against Embree on the same primary rays (same run, medians).

    PYTHONPATH=. python bench/bench_walk.py [--size 512] [--repeats 7] [--backend tetgen]
        [--threads 1 2] [--minratio R] [--mindihedral D] [--fov 40] [--fill 1]

Builds (or loads from the build cache) a constrained quality tetrahedralization of
armadillo.off whose domain also contains the eye, frames the model with a pinhole camera, warms
every kernel up (numba compilation is never timed), then times, with 1 thread and with all
threads (or ``--threads``), two groups of configurations:

Kernel rows ("walk ...", "embree ..."): one trace of every camera ray, the rays in the render
driver's 16x16 tile order with one shared origin row and one start tet, as the driver hands
them to the walk.  They measure the walk kernel itself, through
``accel.tetwalk._trace_prepared`` (the public API chooses the early-exit masks and the packet
walk itself; these rows force each choice):
- "walk f64" / "walk f32": the k-DOP ray cull and, as the library chooses for an eye outside
  the k-DOP (``accel.culls.kdop_replaces_masks``), no early-exit masks;
- "walk f64 + masks": the early-exit masks too (what an eye inside the k-DOP takes);
- "f64 no culls": no k-DOP cull and no early exit, every ray walked to its end as in the seed
  paper: the cost of the step itself with no per-ray cull test in the time;
- "... scalar": the same rays by the scalar walk instead of the packet walk;
- "embree robust" / "embree fast": ``EmbreeBVH.intersect`` of the same rays (robust flag on /
  off), Embree's query time (``timings["trace"]``, with the float32 copy of the rays, without
  the float64 refinement of t).  The kernel rows' "vs Embree" is against "embree robust".

Render rows ("render() ..."): ``deformtet.render(mesh, camera, shadows=False,
accelerator=X, options=WalkOptions(...))``, the one driver every accelerator runs (tile order,
the camera coverage cull, the accelerator's ``trace_camera``).  Their time is the driver's
primary-ray path, ``timings["coverage"] + timings["primary"]`` (the walk's tile prefixes are
inside ``primary``); the eye's location and the shading are left out for every accelerator
alike.  "render() f64" and "render() f32" walk the rays the coverage cull keeps (with the tile
prefixes in float64; as the driver does, those rays take no early exit); "no coverage" rows
switch the coverage cull off (``WalkOptions(coverage=False)``: the walk then takes its k-DOP
cull and its tile prefixes); "scalar" rows set ``WalkOptions(packets=False)``.  "render()
embree" is ``EmbreeBVH(mesh)`` (robust, t refined in float64, as the walk's depths are float64)
through the same driver; each render row's "vs Embree" is against the Embree render with the
same coverage switch.

Reported per configuration: median time, rays per second, tets visited per ray (all rays, and
rays that hit), ns per tet step per core (median time x threads / tet steps; also from the
fastest repeat, the figure least disturbed by other processes on a shared machine) and the
ratio to Embree (ratio of medians).  Every configuration runs once per repeat, in turn, so a
disturbance of a shared machine hits all of them alike.  The load average is printed before
and after: on a loaded machine every figure is pessimistic.  Then the checks: the packet walk
equals the scalar walk bit for bit, the tile prefixes and the coverage cull change no result,
how much the k-DOP cull and the coverage cull save, hit/miss and depth agreement with Embree
(kernel and render), and what float32 costs in depth.
"""
from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from dataclasses import dataclass

import numba
import numpy as np

import deformtet as dt
from deformtet.accel import culls as cl
from deformtet.accel import tetwalk as tw
from deformtet.accel.locate import origin_tets
from deformtet.accel.tiles import tile_order
from deformtet.accel.topology import layout
from deformtet.accel.walkframe import WalkFrame

PRECISIONS = ("float64", "float32")
#: kernel-row pairs (packet walk, scalar walk) and render-row pairs checked bit for bit
KERNEL_PAIRS = (("float64", "float64s"), ("nocull64", "nocull64s"), ("float32", "float32s"))
RENDER_PAIRS = (("render64", "render64s"), ("render32", "render32s"))


def command_line(argv) -> str:
    """The command that produced this output (printed above every table)."""
    args = sys.argv[1:] if argv is None else list(argv)
    return "PYTHONPATH=. python " + shlex.join(["bench/bench_walk.py", *args])


def parse_args(argv):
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
                         "deformtet.mesh.build.TETGEN_MINRATIO)")
    ap.add_argument("--mindihedral", type=float, default=None,
                    help="TetGen minimum dihedral angle (degrees) of the quality mesh (default: "
                         "the build's, deformtet.mesh.build.TETGEN_MINDIHEDRAL)")
    ap.add_argument("--fill", type=float, default=1.0,
                    help="Camera.framing fill (1: the model's bounding box spans the view)")
    return ap.parse_args(argv)


def build_scene(args):
    """(mesh, camera): the model framed by the camera, the domain padded by 5 % around the
    model and the eye."""
    surf = dt.load_surface(args.mesh)
    cam = dt.Camera.framing(surf.vertices, direction=(0.0, 0.0, -1.0), fov_deg=args.fov,
                            width=args.size, height=args.size, fill=args.fill)
    lo = np.minimum(surf.vertices.min(axis=0), cam.eye)
    hi = np.maximum(surf.vertices.max(axis=0), cam.eye)
    pad = 0.05 * np.linalg.norm(hi - lo)
    t0 = time.perf_counter()
    opts = {k: v for k, v in (("minratio", args.minratio), ("mindihedral", args.mindihedral))
            if v is not None}
    mesh = dt.tetrahedralize(args.mesh, backend=args.backend, progress=False,
                             domain=np.stack([lo - pad, hi + pad]), **opts)
    print(f"mesh: {mesh}  ({time.perf_counter() - t0:.1f} s incl. cache)  "
          f"{len(mesh.surface_faces)} constrained triangles")
    return mesh, cam


@dataclass
class Rays:
    """The camera rays in the driver's tile order, as the walk kernel takes them."""

    order: np.ndarray   # (n,) row-major pixel of ray k
    o: np.ndarray       # (n, 3) origins (for Embree's intersect)
    d: np.ndarray       # (n, 3) unit directions
    orig: np.ndarray    # (1, 3) the one origin row shared by every ray
    start: np.ndarray   # (1,) the eye's layout tet, every ray's start
    tmax: np.ndarray    # (n,) inf

    @property
    def n(self) -> int:
        return len(self.d)


def camera_rays(mesh, cam) -> Rays:
    order = tile_order(cam.height, cam.width)  # the driver's ray order; Embree gets the same
    d = cam.directions(order)
    o = np.ascontiguousarray(np.broadcast_to(cam.eye, d.shape))
    lay = layout(mesh)
    start, _ = origin_tets(lay, lay.points(mesh, "float64"), cam.eye[None, :])
    return Rays(order=order, o=o, d=d, orig=np.ascontiguousarray(cam.eye[None, :]),
                start=np.ascontiguousarray(start[:1]), tmax=np.full(len(d), np.inf))


def per_frame_culls(frames, rays):
    """The early-exit masks and the k-DOP of every precision, made once per frame outside the
    timed traces; returns (masks, kdop, default masks, median ms of the masks, of the k-DOP)
    (the first of 8 passes compiles, the median of the others is reported)."""
    t_masks, t_kdop = [], []
    for _ in range(8):
        t0 = time.perf_counter()
        masks = {p: cl.cull_masks(f.layout, f.pts) for p, f in frames.items()}
        t_masks.append((time.perf_counter() - t0) / len(frames))
        t0 = time.perf_counter()
        kdop = {p: cl.kdop_bounds(f.layout, f.pts, p, rays.orig) for p, f in frames.items()}
        t_kdop.append((time.perf_counter() - t0) / len(frames))
    # the masks the library takes for these rays: none for an eye outside the k-DOP
    default = {p: cl.default_masks(f.layout, f.pts, rays.n, kdop[p], rays.orig)
               for p, f in frames.items()}
    return masks, kdop, default, float(np.median(t_masks[1:])), float(np.median(t_kdop[1:]))


def kernel_configs(frames, rays, masks, kdop, default, embree):
    """(key, label, fn) of the kernel rows; fn() returns a dict with "seconds" (the walk's
    ``_trace_prepared`` result, or Embree's Hits under "hits")."""

    def walk(prec, masks_, kdop_, packets=True):
        def fn():
            return tw._trace_prepared(frames[prec], rays.orig, rays.d, rays.start, rays.tmax,
                                      tw.DEFAULT_STEP_CAP, tw.Culls(masks=masks_, kdop=kdop_),
                                      packets=packets)
        return fn

    configs = [
        ("float64", "walk f64", walk("float64", default["float64"], kdop["float64"])),
        ("float64s", "walk f64 scalar",
         walk("float64", default["float64"], kdop["float64"], packets=False)),
        ("masked64", "walk f64 + masks", walk("float64", masks["float64"], kdop["float64"])),
        ("float32", "walk f32", walk("float32", default["float32"], kdop["float32"])),
        ("float32s", "walk f32 scalar",
         walk("float32", default["float32"], kdop["float32"], packets=False)),
        ("nocull64", "f64 no culls", walk("float64", tw.OFF, tw.OFF)),
        ("nocull64s", "f64 no culls scalar", walk("float64", tw.OFF, tw.OFF, packets=False)),
    ]
    for key, acc in embree.items():
        def run_e(acc=acc):
            hits = acc.intersect(rays.o, rays.d)
            return {"seconds": acc.timings["trace"], "hits": hits}
        configs.append((key, key, run_e))
    return configs


def render_configs(mesh, cam, embree_ok):
    """(key, label, fn) of the render rows: the one driver, primary rays only; fn() returns
    {"seconds": coverage + primary, "render": RenderResult}.  The accelerators are built once
    here (a frame's update is not timed, for any of them)."""
    cov_off = dt.WalkOptions(coverage=False)
    rows = [
        ("render64", "render() f64", dt.TetWalk(mesh), None),
        ("render64s", "render() f64 scalar",
         dt.TetWalk(mesh, options=dt.WalkOptions(packets=False)), None),
        ("render64nc", "render() f64 no cov.", dt.TetWalk(mesh, options=cov_off), cov_off),
        ("render32", "render() f32", dt.TetWalk(mesh, precision="float32"), None),
        ("render32s", "render() f32 scalar",
         dt.TetWalk(mesh, precision="float32", options=dt.WalkOptions(packets=False)), None),
    ]
    if embree_ok:
        rows += [("render embree", "render() embree", dt.EmbreeBVH(mesh), None),
                 ("render embree nc", "render() embree no cov.", dt.EmbreeBVH(mesh), cov_off)]
    configs = []
    for key, label, acc, opts in rows:
        opts = acc.options if isinstance(acc, dt.TetWalk) else opts

        def fn(acc=acc, opts=opts):
            res = dt.render(mesh, cam, shadows=False, accelerator=acc, options=opts)
            return {"seconds": res.timings["coverage"] + res.timings["primary"],
                    "render": res}
        configs.append((key, label, fn))
    return configs


def run_alternated(configs, repeats):
    """Every configuration once per repeat, in turn (a disturbance of the shared machine hits
    them alike, so the ratios of medians hold): (seconds per key, last output per key)."""
    secs = {key: [] for key, _, _ in configs}
    last = {}
    for _ in range(repeats):
        for key, _, fn in configs:
            last[key] = fn()
            secs[key].append(last[key]["seconds"])
    return secs, last


def embree_reference(key, secs):
    """The Embree configuration a row's "vs Embree" is against (None: no Embree)."""
    if key.startswith("render"):
        ref = "render embree nc" if key.endswith("nc") else "render embree"
    else:
        ref = "embree robust"
    return ref if ref in secs else None


def row_steps(out, order):
    """(steps, hit) in tile order of a row's output, or None when it reports no steps."""
    if "render" in out:
        res = out["render"]
        if res.counters["accelerator"] != "tets":
            return None
        return (res.steps.reshape(-1)[order].astype(np.int64),
                res.face.reshape(-1)[order] >= 0)
    if "steps" in out:
        return out["steps"].astype(np.int64), out["face"] >= 0
    return None


def print_table(threads, configs, secs, last, rays, first):
    if first:
        hdr = (f"{'threads':>7} {'configuration':<24} {'time s':>8} {'Mrays/s':>8} "
               f"{'tets/ray':>9} {'tets/hit':>9} {'ns/step/core':>13} {'(fastest)':>10} "
               f"{'vs Embree':>10}")
        print(hdr)
        print("-" * len(hdr))
    n = rays.n
    for key, label, _ in configs:
        sec = float(np.median(secs[key]))
        fastest = float(np.min(secs[key]))
        ref = embree_reference(key, secs)
        ratio = sec / float(np.median(secs[ref])) if ref else float("nan")
        st = row_steps(last[key], rays.order)
        if st is None:
            print(f"{threads:>7} {label:<24} {sec:>8.4f} {n / sec / 1e6:>8.2f} {'':>9} "
                  f"{'':>9} {'':>13} {'':>10} {ratio:>10.2f}")
            continue
        steps, hit = st
        total = max(1, int(steps.sum()))
        print(f"{threads:>7} {label:<24} {sec:>8.4f} {n / sec / 1e6:>8.2f} "
              f"{steps.mean():>9.1f} {steps[hit].mean():>9.1f} "
              f"{sec * threads / total * 1e9:>13.2f} {fastest * threads / total * 1e9:>10.2f} "
              f"{ratio:>10.2f}")


def same_outputs(a, b):
    """Whether two kernel traces agree bit for bit (the per-ray end state where walked)."""
    walked = b["steps"] > 0
    return (all(np.array_equal(a[k], b[k]) for k in ("t", "face", "steps", "status"))
            and all(np.array_equal(a[k][walked], b[k][walked])
                    for k in ("tet", "lface", "bary", "vid")))


def same_render(a, b):
    return all(np.array_equal(getattr(a, k), getattr(b, k))
               for k in ("image", "depth", "face", "steps"))


def check_packets(last):
    for kp, ks in KERNEL_PAIRS:
        print(f"{kp}: the packet walk's outputs equal the scalar walk's, bit for bit: "
              f"{same_outputs(last[kp], last[ks])}; packet steps redone by the scalar step "
              f"for a tie: {last[kp]['packet_ties']}")
    for kp, ks in RENDER_PAIRS:
        print(f"{kp}: render() with the packet walk equals render() with the scalar walk "
              f"(image, depths, faces, steps): "
              f"{same_render(last[kp]['render'], last[ks]['render'])}")


def check_culls(last, rays, t_masks, t_kdop):
    """The tile prefixes and the coverage cull change no result; what the culls save."""
    r64 = last["float64"]
    order = rays.order
    pf = last["render64nc"]["render"]
    same_pf = (np.array_equal(pf.face.reshape(-1)[order], r64["face"])
               and np.array_equal(pf.depth.reshape(-1)[order], r64["t"])
               and np.array_equal(pf.steps.reshape(-1)[order], r64["steps"]))
    print(f"render() f64 without the coverage cull (k-DOP cull + tile prefixes): same faces, "
          f"depths and tets per ray as the plain walk: {same_pf}")
    for key, prec in (("render64", "float64"), ("render32", "float32")):
        rc = last[key]["render"]
        rw = last[prec]
        face = rc.face.reshape(-1)[order]
        steps = rc.steps.reshape(-1)[order]
        walked, hit = steps > 0, face >= 0
        # (a walked ray that misses takes no early exit here, so only the hits' steps agree)
        same_c = (np.array_equal(face, rw["face"])
                  and np.array_equal(rc.depth.reshape(-1)[order], rw["t"])
                  and np.array_equal(steps[hit], rw["steps"][hit])
                  and rc.lost == 0 and rc.step_cap_hits == 0)
        saved = int(rw["steps"][~walked].sum())
        print(f"render() {prec} (coverage cull{' + prefixes' if prec == 'float64' else ''}): "
              f"same faces and depths, and tets per hit ray, as the plain walk: {same_c}; "
              f"{int((walked & ~hit).sum())} walked rays miss; {int((~walked).sum())} rays not "
              f"walked ({rc.counters['coverage_culled']} culled by the coverage), {saved} "
              f"steps saved ({saved / max(1, rw['steps'].sum()) * 100:.1f}%)")
    full = last["nocull64"]
    same = np.array_equal(full["face"], r64["face"]) and np.array_equal(full["t"], r64["t"])
    print(f"\nwithout the k-DOP cull and the early exit (every ray walked to its end, as in "
          f"the seed paper): {full['steps'].mean():.1f} tets per ray (with the k-DOP cull: "
          f"{r64['steps'].mean():.1f}); same faces and depths: {same}")
    n = rays.n
    walked = r64["steps"] > 0
    print(f"k-DOP cull: {r64['culled']} of {n} rays ({r64['culled'] / n * 100:.1f}%) decided "
          f"without a walk; walked rays visit {r64['steps'][walked].mean():.1f} tets; per frame "
          f"the k-DOP takes {t_kdop * 1e3:.2f} ms and the early-exit masks {t_masks * 1e3:.2f} ms "
          f"(not in the kernel rows' times)")
    st = r64["status"]
    print(f"lost rays: {int((st == tw.ST_LOST).sum())}, step-cap hits: "
          f"{int((st == tw.ST_CAP).sum())}, start searches: {r64['searched']}; hit fraction "
          f"{np.mean(r64['face'] >= 0):.3f}")


def check_embree(last, mesh, rays):
    """Hit/miss and depth agreement with Embree on the full image, kernel and render."""
    r64 = last["float64"]
    fe = r64["face"]
    h = dt.EmbreeBVH(mesh).intersect(rays.o, rays.d)  # t recomputed in float64 on its face
    agree = np.mean((h.face >= 0) == (fe >= 0))
    same = (h.face == fe) & (h.face >= 0)
    rel = np.abs(r64["t"][same] - h.t[same]) / h.t[same]
    t32 = last["embree robust"]["hits"].t  # Embree's own float32 t (refine=False)
    rel_e32 = np.abs(r64["t"][same] - t32[same]) / r64["t"][same]
    print(f"vs Embree (full image): hit/miss agreement {agree * 100:.4f}% "
          f"({int(np.sum((h.face >= 0) != (fe >= 0)))} pixels differ), same face on "
          f"{same.sum() / max(1, (h.face >= 0).sum()) * 100:.4f}% of hits, float64 depth "
          f"max rel diff {rel.max(initial=0.0):.2e} (Embree's own float32 t: "
          f"{rel_e32.max(initial=0.0):.2e})")
    rw, re_ = last["render64"]["render"], last["render embree"]["render"]
    print(f"render() f64 vs render() embree: {int(np.sum(rw.face != re_.face))} pixels with "
          f"another face, {int(np.sum(np.any(rw.image != re_.image, axis=-1)))} pixels of "
          f"another colour; coverage culled {rw.counters['coverage_culled']} and "
          f"{re_.counters['coverage_culled']} rays")


def check_float32(last):
    """What float32 costs in depth and faces (the kernel rows trace float32 unchecked; the
    render rows take the float32 check and its fallback, reported here)."""
    r64, r32 = last["float64"], last["float32"]
    hit64 = r64["face"] >= 0
    same32 = (r32["face"] == r64["face"]) & hit64
    rel32 = np.abs(r32["t"][same32] - r64["t"][same32]) / r64["t"][same32]
    print(f"float32 walk vs float64 walk: same face on "
          f"{same32.sum() / max(1, hit64.sum()) * 100:.4f}% of hits, hit/miss agreement "
          f"{np.mean((r32['face'] >= 0) == hit64) * 100:.4f}%, depth max rel diff "
          f"{rel32.max(initial=0.0):.2e} (median {np.median(rel32) if len(rel32) else 0:.2e})")
    c = last["render32"]["render"].counters
    print(f"render() f32 traced in {c['precision_used']}"
          + (f" ({c['precision_reason']})" if c["precision_reason"] else "")
          + f"; float32 rays retried in float64: {c['float32_retried']}")


def main(argv=None):
    args = parse_args(argv)
    cmd = command_line(argv)
    print(f"$ {cmd}")
    embree_ok = dt.has_embree()
    mesh, cam = build_scene(args)
    rays = camera_rays(mesh, cam)
    frames = {p: WalkFrame.of(mesh, p, fallback=False) for p in PRECISIONS}
    masks, kdop, default, t_masks, t_kdop = per_frame_culls(frames, rays)
    embree = ({"embree robust": dt.EmbreeBVH(mesh, robust=True, refine=False),
               "embree fast": dt.EmbreeBVH(mesh, robust=False, refine=False)}
              if embree_ok else {})
    configs = (kernel_configs(frames, rays, masks, kdop, default, embree)
               + render_configs(mesh, cam, embree_ok))
    for _, _, fn in configs:  # warm-up: compilation is not timed
        fn()

    all_threads = numba.config.NUMBA_NUM_THREADS
    thread_counts = args.threads or sorted({1, all_threads})
    print(f"\n{args.size}x{args.size} primary rays, eye {np.round(cam.eye, 3).tolist()}, "
          f"{args.repeats} repeats (medians, configurations alternated); machine: "
          f"{all_threads} threads, load average {os.getloadavg()[0]:.2f}")
    print(f"table of: {cmd}")
    last = {}
    for i, threads in enumerate(thread_counts):
        numba.set_num_threads(threads)
        secs, last = run_alternated(configs, args.repeats)
        print_table(threads, configs, secs, last, rays, first=i == 0)
    numba.set_num_threads(all_threads)
    print(f"load average after: {os.getloadavg()[0]:.2f}")

    print(f"\nchecks (the last thread count, {thread_counts[-1]}):")
    check_packets(last)
    check_culls(last, rays, t_masks, t_kdop)
    if embree_ok:
        check_embree(last, mesh, rays)
    check_float32(last)


if __name__ == "__main__":
    main()

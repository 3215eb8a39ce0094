"""Benchmark of the per-frame baselines: SAH kd-tree build + trace, and Embree copy + build + trace.

    PYTHONPATH=. python bench/bench_baselines.py            # full (several minutes)
    PYTHONPATH=. python bench/bench_baselines.py --quick    # 52k only, 256 x 256, 3 reps
        [--size N] [--reps R] [--all-variants] [--json F]

The baselines rebuild their structure every frame (a deforming mesh has new vertex positions),
so their time to an image is build + trace; this measures both, for the kd-tree
(``deformtet.KdTree.from_triangles(v, f, method=..., clip=...)``, build time
``tree.timings["update"]``) and Embree (``deformtet.EmbreeBVH.from_triangles(v, f,
robust=...)``, ``timings["copy"]`` + ``timings["build"]``), on the same triangles and the same
rays.

Models: armadillo.off (52k triangles) and 4x and 16x midpoint-subdivided copies (about 208k and
832k triangles, trimesh.remesh.subdivide). Rays: 512 x 512 primary rays (pixel centres) of a
pinhole camera in front of the model, framed so that the model's bounding box fills the view.

Every number is a median over ``--reps`` repeats after a warm-up (numba compilation and the
first Embree device are excluded); inside each repeat every configuration (each kd variant,
"embree", "embree fast") is built and traced once, in turn, so a disturbance of a shared
machine hits them alike.  A trace is timed on its freshly built structure after one untimed
trace.  Embree's trace time is its query (with the float32 copy of the rays); the float64
refinement of its t is reported apart.  The script runs itself twice, in child processes: once
pinned to one CPU with ``numba.set_num_threads(1)`` (so Embree's TBB build also uses one
thread), once with all CPUs; the tables show both side by side. "embree" is built with the
robust flag (the one used for comparisons), "embree fast" without it.

With one thread the kd-tree is built serially; with all threads the top of the tree is built
serially and the subtrees concurrently (the same tree). Embree builds with TBB.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {"sah+clip": ("sah", True), "sah": ("sah", False),
            "binned+clip": ("binned", True), "binned": ("binned", False)}


def camera_rays(vertices, size, fov_deg=40.0):
    """Pinhole rays looking at the model's front (-z side), the bounding box filling the view."""
    lo, hi = vertices.min(0), vertices.max(0)
    centre, ext = (lo + hi) / 2, hi - lo
    half = 1.02 * max(ext[0], ext[1]) / 2
    dist = ext[2] / 2 + half / np.tan(np.radians(fov_deg) / 2)
    eye = centre - np.array([0.0, 0.0, dist])
    fwd = np.array([0.0, 0.0, 1.0])
    right = np.array([-1.0, 0.0, 0.0])  # looking along +z with +y up
    up = np.array([0.0, 1.0, 0.0])
    s = np.tan(np.radians(fov_deg) / 2)
    u = ((np.arange(size) + 0.5) / size * 2 - 1) * s
    x, y = np.meshgrid(u, -u)
    d = fwd + x.reshape(-1, 1) * right + y.reshape(-1, 1) * up
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(eye, d.shape).copy(), d


def models(quick):
    import trimesh

    m = trimesh.load(ROOT / "deformtet" / "data" / "armadillo.off")
    v, f = np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
    out = [("armadillo", v, f)]
    if not quick:
        v4, f4 = trimesh.remesh.subdivide(v, f)
        v16, f16 = trimesh.remesh.subdivide(v4, f4)
        out += [("armadillo x4", v4, np.asarray(f4, np.int64)),
                ("armadillo x16", v16, np.asarray(f16, np.int64))]
    return out


def kd_config(v, f, o, d, method, clip):
    """One repeat of a kd-tree variant: build (``timings["update"]``), then trace the camera
    rays (wall time of ``intersect``; a first, untimed trace touches the new tree's pages)."""
    from deformtet.accel.kdtree import KdTree

    tree = KdTree.from_triangles(v, f, method=method, clip=clip)
    tree.intersect(o, d)
    t0 = time.perf_counter()
    hits = tree.intersect(o, d)
    return {"build_s": tree.timings["update"], "trace_s": time.perf_counter() - t0,
            "stats": tree.stats, "hits": hits}


def embree_config(v, f, o, d, robust, threads):
    """One repeat of Embree: copy + build (``timings["copy"]``, ``["build"]``), then trace the
    camera rays (``timings["trace"]``: the query with the float32 copy of the rays; the float64
    refinement of t, ``timings["refine"]``, is reported apart)."""
    from deformtet.accel.embree import EmbreeBVH

    es = EmbreeBVH.from_triangles(v, f, robust=robust, n_threads=threads)
    copy_s, build_s = es.timings["copy"], es.timings["build"]
    es.intersect(o, d)
    hits = es.intersect(o, d)
    return {"copy_s": copy_s, "build_s": build_s, "trace_s": es.timings["trace"],
            "refine_s": es.timings["refine"], "hits": hits}


def kd_record(runs, reps):
    """The JSON record of a kd variant: medians over the repeats, tree and traversal figures of
    the last one (the same tree every repeat)."""
    last = runs[-1]
    st, h = last["stats"], last["hits"]
    hit = h.face >= 0
    return dict(
        build_s=float(np.median([r["build_s"] for r in runs])), build_reps=reps,
        trace_s=float(np.median([r["trace_s"] for r in runs])), nodes=st.n_nodes,
        leaves=st.n_leaves, refs_per_tri=st.references_per_triangle, depth=st.max_depth,
        depth_limit=st.depth_limit, depth_limited_leaves=st.n_depth_limited,
        sah_cost=st.sah_cost, nodes_per_ray=float(h.cost.mean()),
        tests_per_ray=h.counters.mean_tri_tests, hit_fraction=float(hit.mean()),
        nodes_per_hit_ray=float(h.cost[hit].mean()),
        tests_per_hit_ray=float(h.counters.tri_tests[hit].mean()))


def child(args):
    import numba

    threads = args.threads
    numba.set_num_threads(threads)
    from deformtet.accel.embree import has_embree

    # warm-up: compile every kernel and make the first Embree device on a small mesh
    import trimesh
    s = trimesh.creation.icosphere(2)
    sv, sf = np.asarray(s.vertices, float), np.asarray(s.faces, np.int64)
    o, d = camera_rays(sv, 8)
    for method, clip in VARIANTS.values():
        kd_config(sv, sf, o, d, method, clip)
    if has_embree():
        for robust in (True, False):
            embree_config(sv, sf, o, d, robust, threads)

    rows = []
    for name, v, f in models(args.quick):
        o, d = camera_rays(v, args.size)
        variants = list(VARIANTS)
        if len(f) > 100_000 and not args.all_variants:
            variants = ["sah+clip", "binned+clip"]
        mesh_rays = (v, f, o, d)
        configs = [(vname, lambda m=VARIANTS[vname], a=mesh_rays: kd_config(*a, *m))
                   for vname in variants]
        if has_embree():
            configs += [(key, lambda r=robust, a=mesh_rays: embree_config(*a, r, threads))
                        for key, robust in (("embree", True), ("embree_fast", False))]
        # every configuration once per repeat, in turn: a disturbance of the shared machine
        # hits them alike, so the ratios of medians hold
        runs = {key: [] for key, _ in configs}
        for _ in range(args.reps):
            for key, fn in configs:
                out = fn()
                if key.startswith("embree"):
                    out["hits"] = out["hits"].face  # kept for the agreement with the kd-tree
                runs[key].append(out)
                if len(runs[key]) > 1:  # keep the last repeat's tree only
                    runs[key][-2].pop("hits", None)
                    runs[key][-2].pop("stats", None)
        rec = {"model": name, "triangles": int(len(f)), "threads": threads,
               "kd": {vname: kd_record(runs[vname], args.reps) for vname in variants},
               "embree": None, "embree_fast": None}
        ref = runs[variants[0]][-1]["hits"].face
        for key in ("embree", "embree_fast"):
            if key not in runs:
                continue
            rs = runs[key]
            rec[key] = {k: float(np.median([r[k] for r in rs]))
                        for k in ("copy_s", "build_s", "trace_s", "refine_s")}
            rec[key]["agree_with_kd"] = float((rs[-1]["hits"] == ref).mean())
        rows.append(rec)
        print(f"[{threads} thread(s)] {name}: done", file=sys.stderr, flush=True)
    print(json.dumps(rows))


def run_child(args, threads):
    cmd = [sys.executable, __file__, "--child", "--threads", str(threads), "--size",
           str(args.size), "--reps", str(args.reps)]
    if args.quick:
        cmd.append("--quick")
    if args.all_variants:
        cmd.append("--all-variants")
    cpus = sorted(os.sched_getaffinity(0))

    def pin():
        if threads == 1:
            os.sched_setaffinity(0, {cpus[0]})

    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run(cmd, stdout=subprocess.PIPE, preexec_fn=pin, env=env, check=True,
                         text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def fmt_ms(s):
    return f"{1e3 * s:8.1f}"


def command_line() -> str:
    """The command that produced this output (printed above the tables)."""
    return "PYTHONPATH=. python " + shlex.join(["bench/bench_baselines.py", *sys.argv[1:]])


def report(one, many, args):
    n_all = many[0]["threads"] if many else None
    print(f"\ntables of: {command_line()}")
    print(f"\nRays: {args.size} x {args.size} primary rays, medians of {args.reps} runs; "
          f"1 thread vs {n_all} threads (configurations alternated in each repeat); "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}.\n")
    print("kd-tree build (1 thread) and quality (nodes and triangle tests per ray: all rays, "
          "then rays that hit)")
    print(f"{'model':15s} {'tris':>7s} {'variant':12s} {'build ms':>9s} {'Mtri/s':>7s} "
          f"{'nodes':>8s} {'refs/tri':>8s} {'depth':>5s} {'capped':>7s} {'SAH':>7s} "
          f"{'nodes/ray':>9s} {'tests/ray':>9s} {'(hit rays)':>15s}")
    for r in one:
        for vname, k in r["kd"].items():
            print(f"{r['model']:15s} {r['triangles']:7d} {vname:12s} {fmt_ms(k['build_s'])} "
                  f"{r['triangles'] / k['build_s'] / 1e6:7.3f} {k['nodes']:8d} "
                  f"{k['refs_per_tri']:8.2f} {k['depth']:5d} {k['depth_limited_leaves']:7d} "
                  f"{k['sah_cost']:7.1f} {k['nodes_per_ray']:9.1f} {k['tests_per_ray']:9.2f} "
                  f"{k['nodes_per_hit_ray']:7.1f} {k['tests_per_hit_ray']:6.2f}")
    print("\ntrace (ms) and time to image per frame (build + trace, ms)")
    print(f"{'model':15s} {'backend':12s} {'build 1T':>9s} {'trace 1T':>9s} {'frame 1T':>9s} "
          f"{'build nT':>9s} {'trace nT':>9s} {'frame nT':>9s}")
    for r1, rn in zip(one, many):
        for vname, k1 in r1["kd"].items():
            kn = rn["kd"].get(vname)
            line = (f"{r1['model']:15s} {'kd ' + vname:12s} {fmt_ms(k1['build_s'])} "
                    f"{fmt_ms(k1['trace_s'])} {fmt_ms(k1['build_s'] + k1['trace_s'])}")
            if kn:
                line += (f" {fmt_ms(kn['build_s'])} {fmt_ms(kn['trace_s'])} "
                         f"{fmt_ms(kn['build_s'] + kn['trace_s'])}")
            print(line)
        for key, label in (("embree", "embree"), ("embree_fast", "embree fast")):
            e1, en = r1.get(key), rn.get(key)
            if not e1:
                continue
            b1 = e1["copy_s"] + e1["build_s"]
            bn = en["copy_s"] + en["build_s"]
            print(f"{r1['model']:15s} {label:12s} {fmt_ms(b1)} {fmt_ms(e1['trace_s'])} "
                  f"{fmt_ms(b1 + e1['trace_s'])} {fmt_ms(bn)} {fmt_ms(en['trace_s'])} "
                  f"{fmt_ms(bn + en['trace_s'])}")
            print(f"{'':15s} {'':12s}   copy {1e3 * e1['copy_s']:.2f} ms + build "
                  f"{1e3 * e1['build_s']:.1f} ms (1T); float64 refine of t "
                  f"{1e3 * e1['refine_s']:.1f} ms (not in trace); faces equal to kd "
                  f"{100 * e1['agree_with_kd']:.3f}%")
    print("\nratios kd / embree (same run)")
    for r1, rn in zip(one, many):
        if not r1["embree"]:
            continue
        k1 = r1["kd"]["sah+clip"]
        kn = rn["kd"]["sah+clip"]
        e1, en = r1["embree"], rn["embree"]
        eb1 = e1["copy_s"] + e1["build_s"]
        ebn = en["copy_s"] + en["build_s"]
        print(f"{r1['model']:15s} sah+clip: build 1T {k1['build_s'] / eb1:6.1f}x"
              f"  trace 1T {k1['trace_s'] / e1['trace_s']:5.2f}x  trace nT "
              f"{kn['trace_s'] / en['trace_s']:5.2f}x  frame 1T "
              f"{(k1['build_s'] + k1['trace_s']) / (eb1 + e1['trace_s']):5.1f}x  frame nT "
              f"{(kn['build_s'] + kn['trace_s']) / (ebn + en['trace_s']):5.1f}x")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="52k model only, 256 x 256, 3 reps")
    ap.add_argument("--size", type=int, default=None, help="image width = height (512)")
    ap.add_argument("--reps", type=int, default=None, help="repetitions per median (5)")
    ap.add_argument("--all-variants", action="store_true",
                    help="all four kd variants on the subdivided models too")
    ap.add_argument("--json", type=Path, default=None, help="also write the raw results here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--threads", type=int, default=1, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.size is None:
        args.size = 256 if args.quick else 512
    if args.reps is None:
        args.reps = 3 if args.quick else 5
    if args.child:
        child(args)
        return
    import numba
    print(f"$ {command_line()}", flush=True)
    n_all = numba.config.NUMBA_NUM_THREADS
    one = run_child(args, 1)
    many = run_child(args, n_all)
    report(one, many, args)
    if args.json:
        args.json.write_text(json.dumps({"one_thread": one, "all_threads": many}, indent=1))


if __name__ == "__main__":
    main()

"""Every field on the Armadillo's tet vertices: cost per frame, steps, volume drift, inversion.

Builds (or loads from the build cache) a constrained tetrahedralization of the shipped Armadillo
inside its padded domain box, then for each field animates ALL tet vertices frame by frame with
``fields.advect`` (default step control, h |grad v| <= 0.5) and after every frame checks every
tet's orientation exactly (``deformtet.exact.predicates.orient_tets``). Reported per field:

- ms / frame: median wall time of one frame's ``advect`` over all vertices (numba compilation
  excluded: every kernel is warmed up first; the fields are advanced in turn inside each frame,
  so a disturbance of a shared machine hits them alike and the time ratios printed below the
  table hold);
- steps / frame: median integrator steps per frame;
- max |dV/V|: the largest relative change of any tet's signed volume after the first frame, and
  over all frames before the first inversion (the continuous flow preserves volume; straight-
  edged tets in a curved flow do not, and the integrator adds its own error);
- first inversion: the first frame time at which some tet is inverted or flat (exact sign),
  with the number of such tets, or "none" up to the last frame; then the largest number of
  inverted tets in any frame, and the number at the last frame (the run goes on after an
  inversion: tets of a reversible flow turn back).

Fields are placed from the model's bounding box: ``c`` its center, ``R`` half its diagonal,
``H`` the half extents of the domain box. Strengths are rates (1 / time); the animation runs
over t in [0, T_END] in N_FRAMES frames.

    PYTHONPATH=. python bench/bench_fields.py [--frames 40] [--t-end 2.0] [--only twist,abc]
"""
from __future__ import annotations

import argparse
import math
import shlex
import sys
import time

import numpy as np

import deformtet as dt
import fields
from deformtet.exact.predicates import orient_tets


def build_mesh():
    """(points, tets, domain, stats) of the Armadillo in its padded domain box (the library's
    TetGen build, cached)."""
    mesh = dt.tetrahedralize("armadillo.off", backend="tetgen", progress=False)
    pts = mesh.points
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return pts, mesh.tets.astype(np.int64), np.stack([lo, hi]), mesh.stats


def scenarios(model_lo, model_hi, domain):
    c = 0.5 * (model_lo + model_hi)
    R = 0.5 * float(np.linalg.norm(model_hi - model_lo))
    H = 0.5 * (domain[1] - domain[0])
    dc = 0.5 * (domain[0] + domain[1])
    box = fields.BoxRamp(domain[0], domain[1], 0.25 * float(H.min()))
    cube = 1.02 * float(np.max(0.5 * (model_hi - model_lo)))
    return [
        ("rotation", "strength pi (half a turn per unit time), axis y through c",
         fields.Rotation(axis=(0, 1, 0), center=c, strength=math.pi), "rk4"),
        ("translate", "radius R, inner R/2, strength 0.5, direction x",
         fields.Translate(direction=(1, 0, 0), center=c, radius=R, strength=0.5), "rk4"),
        ("spin", "radius R, inner R/2, strength 1.0, axis y",
         fields.Spin(axis=(0, 1, 0), center=c, radius=R, strength=1.0), "rk4"),
        ("twist", "radius R, inner R/2, strength 1.0, axis y",
         fields.Twist(axis=(0, 1, 0), center=c, radius=R, strength=1.0), "rk4"),
        ("bend", "radius R, inner R/2, strength 0.5, bar y, towards z",
         fields.Bend(axis=(0, 1, 0), direction=(0, 0, 1), center=c, radius=R, strength=0.5),
         "rk4"),
        ("leveque", "cube around the model (half side 1.02 x max half extent), T = t_end",
         None, "rk4"),  # built in main (needs t_end)
        ("abc", "period cell radius R, strength 0.5, box-ramped on the domain",
         fields.ABC(center=c, radius=R, strength=0.5).ramped(box), "rk4"),
        ("abc (no ramp)", "as abc, unramped (moves the domain box)",
         fields.ABC(center=c, radius=R, strength=0.5), "rk4"),
        ("abc (no ramp)", "same field, Yoshida 4th-order splitting",
         fields.ABC(center=c, radius=R, strength=0.5), "split4"),
        ("taylor_green", "radius R / 2, strength 1.0, box-ramped on the domain",
         fields.TaylorGreen(center=c, radius=0.5 * R, strength=1.0).ramped(box), "rk4"),
        ("curl_noise", "radius max(H), frequency 1.5, 16 modes, strength 1.0, ramp on domain",
         fields.CurlNoise(center=dc, radius=float(H.max()), frequency=1.5, strength=1.0,
                          bounds=(domain[0], domain[1]), ramp_width=0.25 * float(H.min())),
         "rk4"),
    ], c, cube


class FieldRun:
    """One field's animation of every tet vertex, advanced one frame at a time."""

    def __init__(self, field, method, pts, tets, det0, times):
        self.field, self.method, self.tets, self.times = field, method, tets, times
        self.p = pts
        self.det0 = det0
        self.secs, self.steps, self.inverted = [], [], []
        self.drift_first = None
        self.max_drift = 0.0
        self.first = None

    def warm_up(self):
        """Compile / load every kernel variant this run uses (not timed)."""
        t = self.times
        fields.advect(self.field, self.p[:64], t[0], t[1], method=self.method)
        fields.advect(self.field, self.p, t[0], t[0] + 1e-9 * (t[1] - t[0]),
                      method=self.method, n_steps=1)

    def frame(self, a, b):
        """Advance from time a to b (timed), then check every tet's orientation exactly."""
        t_start = time.perf_counter()
        res = fields.advect(self.field, self.p, a, b, method=self.method, return_info=True)
        self.secs.append(time.perf_counter() - t_start)
        self.steps.append(res.n_steps)
        self.p = res.points
        signs, det, _ = orient_tets(self.p, self.tets)
        bad = int((signs <= 0).sum())
        self.inverted.append(bad)
        drift = float(np.abs(det / self.det0 - 1.0).max())
        if self.drift_first is None:
            self.drift_first = drift
        if bad and self.first is None:
            self.first = (b, bad)
        if self.first is None:
            self.max_drift = max(self.max_drift, drift)

    def result(self):
        inverted_first_frame = self.first is not None and self.first[0] == self.times[1]
        return {"ms": 1e3 * float(np.median(self.secs)), "steps": float(np.median(self.steps)),
                "drift1": self.drift_first,
                "drift": None if inverted_first_frame else self.max_drift,
                "first": self.first, "inverted_end": self.inverted[-1],
                "inverted_max": max(self.inverted)}


def run_fields(runs, times):
    """Every field advanced frame by frame, the fields in turn inside each frame (a disturbance
    of the shared machine hits them alike, so the ratios of medians hold)."""
    for run in runs:
        run.warm_up()
    for a, b in zip(times[:-1], times[1:]):
        for run in runs:
            run.frame(a, b)
    return [run.result() for run in runs]


def command_line(argv) -> str:
    """The command that produced this output (printed above the table)."""
    args = sys.argv[1:] if argv is None else list(argv)
    return "PYTHONPATH=. python " + shlex.join(["bench/bench_fields.py", *args])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40, help="frames after the rest pose")
    ap.add_argument("--t-end", type=float, default=2.0)
    ap.add_argument("--only", default="", help="comma-separated field names")
    args = ap.parse_args(argv)
    cmd = command_line(argv)
    print(f"$ {cmd}")

    t0 = time.perf_counter()
    pts, tets, domain, stats = build_mesh()
    import trimesh
    from importlib.resources import files

    m = trimesh.load(str(files("deformtet") / "data" / "armadillo.off"), process=False)
    model_lo, model_hi = m.vertices.min(axis=0), m.vertices.max(axis=0)
    print(f"Armadillo tet mesh: {len(pts)} vertices, {len(tets)} tets "
          f"(backend {stats.get('backend')}, {time.perf_counter() - t0:.1f} s to build/load)")
    times = np.linspace(0.0, args.t_end, args.frames + 1)
    print(f"{args.frames} frames over t in [0, {args.t_end}] (dt = {times[1]:.4g}); "
          f"default step control (cfl 0.5); numba threads: "
          f"{__import__('numba').get_num_threads()}")
    rows, c, cube = scenarios(model_lo, model_hi, domain)
    only = {s.strip() for s in args.only.split(",") if s.strip()}
    chosen = []
    signs, det0, _ = orient_tets(pts, tets)
    if (signs <= 0).any():
        raise SystemExit("the rest mesh has non-positive tets")
    for name, setup, field, method in rows:
        if only and name not in only and name.split(" ")[0] not in only:
            continue
        if field is None:  # LeVeque: period = the animation length
            field = fields.LeVeque(center=c, radius=cube, period=args.t_end)
            setup = f"cube half side {cube:.1f} around c, strength 1, period T = {args.t_end}"
        chosen.append((name, setup, method, FieldRun(field, method, pts, tets, det0, times)))
    out = run_fields([run for *_, run in chosen], times)
    print(f"\ntable of: {cmd}")
    print("| field | setup (c center, R half diagonal of the model) | method | ms / frame | "
          "steps / frame | max abs dV/V, frame 1 | max abs dV/V before inversion | "
          "first inversion: t (tets) | most inverted | inverted at t_end |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    results = {}
    for (name, setup, method, _), r in zip(chosen, out):
        results[(name, method)] = r
        first = "none" if r["first"] is None else f"{r['first'][0]:.3g} ({r['first'][1]})"
        print(f"| {name} | {setup} | {method} | {r['ms']:.1f} | {r['steps']:.0f} | "
              f"{r['drift1']:.1e} | {'-' if r['drift'] is None else format(r['drift'], '.1e')} | "
              f"{first} | {r['inverted_max']} | "
              f"{r['inverted_end']} |", flush=True)
    a, b = results.get(("abc (no ramp)", "split4")), results.get(("abc (no ramp)", "rk4"))
    if a and b:
        print(f"\nABC, same field and steps: split4 / rk4 time per frame = "
              f"{a['ms'] / b['ms']:.2f}")
    rot = results.get(("rotation", "rk4"))
    if rot:
        print("time per frame relative to the rotation: " + ", ".join(
            f"{k[0]}{'/' + k[1] if k[1] != 'rk4' else ''} {v['ms'] / rot['ms']:.1f}"
            for k, v in results.items() if k != ("rotation", "rk4")))
    return 0


if __name__ == "__main__":
    sys.exit(main())

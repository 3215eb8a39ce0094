"""Command line: ``deformtet build | animate | view | bench | check``."""
from __future__ import annotations

import argparse
import json
import sys


def _interactive() -> bool:
    """Progress bars only on a terminal (a log or a pipe gets the results, not redraws)."""
    return sys.stderr.isatty()


def _cmd_build(args) -> int:
    import deformtet as dt

    options = {}
    for item in args.option or []:
        key, _, value = item.partition("=")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    mesh = dt.tetrahedralize(args.surfaces, backend=args.backend, quality=not args.cdt,
                             cache=not args.no_cache, progress=_interactive(), **options)
    if args.out:
        mesh.save(args.out)
    s = mesh.stats
    rows = ["backend", "backend_reason", "build_seconds", "cache_hit", "n_points", "n_tets",
            "n_constrained_faces", "weight", "min_dihedral_deg", "n_slivers", "surface_error"]
    for key in rows:
        if key in s:
            print(f"{key:>20}: {s[key]}")
    if args.out:
        print(f"{'saved':>20}: {args.out}")
    return 0


def _cmd_animate(args) -> int:
    from .animate import animate, print_table
    from .scene import load_scene_script

    scene = load_scene_script(args.script)
    baselines = False if args.no_baselines else (args.baselines or True)
    res = animate(scene, args.out or f"out/{scene.name}", frames=args.frames, size=args.size,
                  baselines=baselines, policy=args.policy, cost_images=args.cost,
                  kd_frames=args.kd_frames, precision=args.precision, threads=args.threads,
                  progress=_interactive())
    print_table(res.report)
    print(f"outputs in {res.out}/ (frames/, animation.gif, report.json, times.png)")
    return 0


def _load_mesh_or_scene(target, frame):
    """A saved TetMesh (npz), a mesh file to build, or a scene script (deformed to a frame)."""
    from pathlib import Path

    import deformtet as dt

    p = Path(target)
    if p.suffix == ".npz":
        return dt.TetMesh.load(p), None
    if p.suffix == ".py":
        import fields

        from .animate import build_scene_mesh
        from .scene import load_scene_script

        scene = load_scene_script(p)
        mesh, _ = build_scene_mesh(scene)
        times = scene.times()
        k = min(max(int(frame or 0), 0), len(times) - 1)
        pts = mesh.points
        for a, b in zip(times[:k], times[1:k + 1]):
            pts = fields.advect(scene.field, pts, a, b)
        return mesh, pts
    return dt.tetrahedralize(target), None


def _cmd_view(args) -> int:
    from .view import show

    mesh, pts = _load_mesh_or_scene(args.target, args.frame)
    img = show(mesh, pts, clip=args.clip, clip_at=args.clip_at, color_by=args.color,
               screenshot=args.screenshot)
    if args.screenshot:
        print(f"wrote {args.screenshot} ({img.shape[1]}x{img.shape[0]})")
    return 0


def _cmd_check(args) -> int:
    from .check import check_scene, format_table
    from .scene import load_scene_script

    all_ok = True
    unloadable = 0
    results = []
    for script in args.scripts:
        try:
            scene = load_scene_script(script)
        except Exception as exc:  # noqa: BLE001 - one broken script does not hide the others
            print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
            unloadable += 1
            continue
        res = check_scene(scene, frames=args.frames, size=args.size)
        results.extend(res)
        all_ok &= all(r.ok for r in res)
    if results:
        print(format_table(results))
    if unloadable:
        return 2  # a script the user must fix (named on stderr)
    return 0 if all_ok else 1


def _bench_scripts() -> dict:
    """bench/bench_<name>.py scripts of a source checkout (absent in a wheel install)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "bench"
    return {p.stem[len("bench_"):]: p for p in sorted(root.glob("bench_*.py"))
            if p.stem != "bench_tradeoff"}


def _cmd_bench(args) -> int:
    if args.name == "tradeoff":
        from .study.report import PARTS, run_study

        level = "tiny" if args.tiny else "quick" if args.quick else "full"
        out = args.out or f"out/tradeoff-{level}"
        cmd = "deformtet bench tradeoff" + {"tiny": " --tiny", "quick": " --quick",
                                             "full": ""}[level]
        if args.out:
            cmd += f" --out {args.out}"
        if args.parts:
            cmd += " --parts " + " ".join(args.parts)
        res = run_study(level, out, parts=args.parts or PARTS, command=cmd)
        print(f"report: {res['report']} ({res['total_seconds'] / 60:.1f} min)")
        return 0
    scripts = _bench_scripts()
    if args.name not in scripts:
        raise SystemExit(f"error: unknown benchmark {args.name!r}; available: tradeoff"
                         + "".join(f", {k}" for k in scripts)
                         + ("" if scripts else " (the bench/ scripts come with a source "
                                               "checkout of deformtet)"))
    import runpy

    sys.argv = [str(scripts[args.name]), *args.rest]
    runpy.run_path(str(scripts[args.name]), run_name="__main__")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line (the problem and where to look) and status 2."""

    def error(self, message):
        print(f"error: {self.prog}: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


DESCRIPTION = ("Ray tracing deforming geometry through one constrained tetrahedralization: "
               "build a scene's mesh, animate it (deform, validate, render every frame, against "
               "the baselines), view it, check it, benchmark.")


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="deformtet", description=DESCRIPTION)
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an error instead of its one-line message")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    b = sub.add_parser("build", help="tetrahedralize surfaces (cached) and print the stats")
    b.add_argument("surfaces", nargs="+", help="mesh files, or names of shipped meshes "
                                               "(elephant.off, armadillo.off, ...)")
    b.add_argument("--backend", default="auto", choices=["auto", "tetgen", "ftetwild"],
                   help="mesher: auto (TetGen for clean closed input, else fTetWild; default), "
                        "tetgen (exact, closed input only) or ftetwild (robust, approximate)")
    b.add_argument("--cdt", action="store_true", help="tetgen: constrained Delaunay, no quality")
    b.add_argument("--option", "-O", action="append", metavar="KEY=VALUE",
                   help="backend option, e.g. -O epsilon=0.002 -O edge_length=0.1")
    b.add_argument("--no-cache", action="store_true",
                   help="build even when the cache holds this mesh, and do not cache it")
    b.add_argument("--out", help="save the TetMesh (npz)")
    b.set_defaults(func=_cmd_build)

    a = sub.add_parser("animate", help="run a scene script: build once, deform, validate, "
                                       "render every frame; compare with the baselines")
    a.add_argument("script", help="an animation script, e.g. animations/armadillo_twist.py")
    a.add_argument("--frames", type=_positive_int, help="override the scene's frame count")
    a.add_argument("--size", type=_positive_int, help="override the image size (square)")
    a.add_argument("--out", help="output folder (default out/<scene name>)")
    a.add_argument("--no-baselines", action="store_true",
                   help="skip the baselines (kd-tree, Embree, Warp)")
    a.add_argument("--baselines", metavar="NAMES",
                   help="comma-separated baselines to time beside the tets: kd,embree,warp "
                        "(default: every installed one)")
    a.add_argument("--threads", type=_positive_int,
                   help="numba threads (default: DEFORMTET_THREADS, else all cores)")
    a.add_argument("--policy", choices=["stop", "substep", "rebuild"],
                   help="what a frame that would invert tets does (default: the scene's)")
    a.add_argument("--cost", action="store_true", help="write cost (tets/nodes visited) images")
    a.add_argument("--kd-frames", action="store_true", help="write the kd-tree's images too")
    a.add_argument("--precision", default="float64", choices=["float64", "float32"],
                   help="arithmetic of the tet walk (default float64)")
    a.set_defaults(func=_cmd_animate)

    v = sub.add_parser("view", help="show a tet mesh cutaway (pyvista)")
    v.add_argument("target", help="a scene script (.py), a saved TetMesh (.npz) or a mesh file")
    v.add_argument("--frame", type=int, default=0, help="scene frame to show (deformed)")
    v.add_argument("--clip", default="x", choices=["x", "y", "z", "none"],
                   help="the axis of the clip plane that cuts the tets away (default x)")
    v.add_argument("--clip-at", type=float, default=0.5,
                   help="where the clip plane cuts, as a fraction of the mesh's extent along the "
                        "axis (default 0.5)")
    v.add_argument("--color", default="labels", choices=["labels", "quality", "volume_ratio"],
                   help="what colours the tets: region label, minimum dihedral angle, or volume "
                        "over the rest volume")
    v.add_argument("--screenshot", help="render off-screen to this PNG (no display needed)")
    v.set_defaults(func=_cmd_view)
    bn = sub.add_parser("bench", help="benchmarks: 'tradeoff' (the speed-accuracy study) or "
                                      "a bench/ script by name (build, walk, baselines, ...)")
    bn.add_argument("name", help="tradeoff, or the name of a bench/bench_<name>.py script")
    bn.add_argument("--quick", action="store_true", help="tradeoff: under 10 min on 2 cores")
    bn.add_argument("--tiny", action="store_true", help="tradeoff: seconds (a smoke test)")
    bn.add_argument("--out", help="tradeoff: output folder (default out/tradeoff-<level>)")
    bn.add_argument("--parts", nargs="+", help="tradeoff: only these parts "
                                               "(extremes integration tetra local refit)")
    bn.set_defaults(func=_cmd_bench)
    c = sub.add_parser("check", help="check scene scripts (valid frames, walk = kd-tree, "
                                     "reversibility); exit 0 only when all pass")
    c.add_argument("scripts", nargs="+", help="scene scripts (.py files defining scene())")
    c.add_argument("--frames", type=_positive_int,
                   help="frames to render per scene (default: each scene's check_frames)")
    c.add_argument("--size", type=_positive_int,
                   help="image size of the checks (default: each scene's check_size)")
    c.set_defaults(func=_cmd_check)
    return parser


def _user_errors() -> tuple:
    """The exceptions a user's input or environment can cause: shown as one line, status 2."""
    from ..mesh.backends.errors import BackendError
    from ..mesh.surfaces import InputError
    from ..mesh.tetmesh import TetMeshError
    from .policy import InvalidFrameError

    return (InputError, TetMeshError, BackendError, InvalidFrameError, ValueError, OSError,
            ImportError)


def main(argv=None) -> int:
    """The ``deformtet`` command; returns the exit status (2 for an error the user can fix)."""
    parser = _parser()
    raw = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in raw
    if debug:
        raw.remove("--debug")
    if len(raw) >= 2 and raw[0] == "bench" and raw[1] not in ("tradeoff",) and \
            not raw[1].startswith("-"):
        # a bench/ script: everything after its name is its own arguments
        args = parser.parse_args(raw[:2])
        args.rest = raw[2:]
    else:
        args = parser.parse_args(raw)
        args.rest = []
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("interrupted: finished frames are kept; run the same command again to resume",
              file=sys.stderr)
        return 130
    except _user_errors() as exc:
        if debug:
            raise
        text = " ".join(str(exc).split()) or type(exc).__name__
        if isinstance(exc, OSError) and exc.filename:
            text = f"{exc.strerror or exc}: {exc.filename}"
        print(f"error: {text} (--debug shows the traceback)", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

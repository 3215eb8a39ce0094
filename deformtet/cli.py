"""Command line: ``deformtet build | animate | view | bench | check``."""
from __future__ import annotations

import argparse
import json
import sys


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
                             cache=not args.no_cache, progress=True, **options)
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="deformtet", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="tetrahedralize surfaces (cached) and print the stats")
    b.add_argument("surfaces", nargs="+", help="mesh files, or names of shipped meshes "
                                               "(elephant.off, armadillo.off, ...)")
    b.add_argument("--backend", default="auto", choices=["auto", "tetgen", "ftetwild"])
    b.add_argument("--cdt", action="store_true", help="tetgen: constrained Delaunay, no quality")
    b.add_argument("--option", "-O", action="append", metavar="KEY=VALUE",
                   help="backend option, e.g. -O epsilon=0.002 -O edge_length=0.1")
    b.add_argument("--no-cache", action="store_true")
    b.add_argument("--out", help="save the TetMesh (npz)")
    b.set_defaults(func=_cmd_build)
    args = parser.parse_args(argv)
    from .surfaces import InputError

    try:
        return args.func(args)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""Build the scene's one constrained tetrahedralization: :func:`tetrahedralize`.

The data flow, one module a step:

1. :mod:`.repair` loads, checks and (optionally) repairs the surfaces;
2. :mod:`.domain` chooses or checks the box to fill; the surfaces plus its boundary are the
   piecewise linear complex (PLC) a mesher gets;
3. :mod:`.cache` returns the mesh built before from the same input and options, if any;
4. a backend (:mod:`.backends`) tetrahedralizes the PLC (by default in a child process, so
   that a crash of the native mesher cannot kill the caller) and labels the tets
   (:mod:`.labels`):

   - ``"tetgen"`` (extra ``tetgen``; TetGen is AGPL-licensed): constrained Delaunay
     (``quality=False``) or quality Delaunay (``quality=True``); the constrained faces are
     exactly the input triangles;
   - ``"ftetwild"`` (pytetwild): robust to self-intersections, open surfaces and polygon soup,
     but moves the surface within an envelope of relative size ``epsilon``; the constrained
     faces are where the winding-number label changes;
   - ``"auto"`` (default): TetGen when it is installed and the input is clean (closed,
     consistently oriented), falling back to fTetWild on any refusal or crash;

5. the mesh gets its build statistics and checksum and is written to the cache.

The names other modules use from the build are importable from here too.
"""
from __future__ import annotations

import time
import warnings
from pathlib import Path

from .backends.auto import build_auto
from .backends.errors import BackendCrash, BackendError
from .backends.ftetwild import (DECIMATE_MIN_TRIANGLES, FTETWILD_DEFAULTS, build_ftetwild,
                                decimate_surfaces, ftetwild_kwargs)
from .backends.isolate import run_isolated, set_timeout
from .backends.tetgen import (TETGEN_MINDIHEDRAL, TETGEN_MINRATIO, TETGEN_SMOOTH_PASSES,
                              build_tetgen, has_tetgen)
from .cache import cache_key, default_cache_dir, load_cached, mesh_checksum
from .domain import (BOX_CELL_REL, DEFAULT_DOMAIN_PADDING, box_surface, check_domain,
                     default_domain)
from .metrics import dihedral_stats
from .repair import prepare_surfaces
from .surfaces import InputError
from .tetmesh import TetMesh

__all__ = ["BACKENDS", "BOX_CELL_REL", "BUILD_OPTIONS", "DECIMATE_MIN_TRIANGLES",
           "DEFAULT_DOMAIN_PADDING", "FTETWILD_DEFAULTS", "TETGEN_MINDIHEDRAL", "TETGEN_MINRATIO",
           "TETGEN_SMOOTH_PASSES", "BackendCrash", "BackendError", "box_surface",
           "decimate_surfaces", "default_cache_dir", "default_domain", "ftetwild_kwargs",
           "has_tetgen", "mesh_checksum", "run_isolated", "tetrahedralize"]

BACKENDS = ("auto", "tetgen", "ftetwild")
_BUILDERS = {"auto": build_auto, "tetgen": build_tetgen, "ftetwild": build_ftetwild}

_TETGEN_OPTIONS = {"minratio", "mindihedral", "switches", "box_cell", "smooth_passes"}
_FTETWILD_OPTIONS = set(FTETWILD_DEFAULTS) | {"num_threads"}
_COMMON_OPTIONS = {"timeout", "repair"}
#: The keyword options each backend reads (anything else is refused: a misspelt option must
#: not be ignored silently).
BUILD_OPTIONS = {
    "tetgen": _TETGEN_OPTIONS | _COMMON_OPTIONS,
    "ftetwild": _FTETWILD_OPTIONS | _COMMON_OPTIONS,
    "auto": _TETGEN_OPTIONS | _FTETWILD_OPTIONS | _COMMON_OPTIONS,
}


def tetrahedralize(surfaces, *, domain=None, include=None, backend: str = "auto",
                   quality: bool = True, cache: bool = True, cache_dir=None,
                   progress: bool | None = None, isolate: bool = True, **options) -> TetMesh:
    """Build one constrained tetrahedralization of the scene.

    Parameters
    ----------
    surfaces : trimesh.Trimesh, str, Path, (vertices, faces), or a list of them
        The scene surfaces; a bare file name such as ``"elephant.off"`` names a shipped mesh.
    domain : (2, 3) float64, optional
        Min and max corner of the box to fill; it must strictly contain the surfaces. Default:
        their bounds padded by ``DEFAULT_DOMAIN_PADDING`` (0.25) of their diagonal each side.
    include : (k, 3) float64, optional
        Without ``domain``: points the default domain grows to hold (padded likewise), such as
        the eyes of the cameras that will look at the scene: every ray origin of the walk must
        lie inside the domain.
    backend : {"auto", "tetgen", "ftetwild"}
    quality : bool
        tetgen: quality Delaunay (True) or plain constrained Delaunay (False).
    cache : bool
        Reuse a mesh built before from the same input and options (an on-disk npz, keyed by a
        hash of the input arrays and options, verified by a checksum).
    cache_dir : path, optional
        Default: ``$DEFORMTET_CACHE`` or ``~/.cache/deformtet``.
    progress : bool, optional
        Show a progress line (default: when the build is expected to take over 3 s).
    isolate : bool
        Run the native mesher in a child process so a crash cannot kill the caller.
    **options
        tetgen: ``minratio``, ``mindihedral``, ``switches``, ``smooth_passes`` (default
        ``TETGEN_SMOOTH_PASSES``), ``box_cell`` (the domain box faces are pre-divided into cells
        of this fraction of the box's longest side, default ``BOX_CELL_REL`` = 0.125; larger
        cells mean fewer tets per ray in empty space but larger tets there, which invert sooner
        under strong fields).
        ftetwild: ``epsilon`` (envelope, relative to the surfaces' bbox diagonal),
        ``edge_length`` (target, relative likewise), ``optimize``, ``num_opt_iter``,
        ``stop_energy``, ``coarsen``, ``simplify``, ``num_threads``, ``max_triangles``
        (quadric pre-decimation of larger inputs, default 12,000; None = off; see
        :func:`decimate_surfaces`).
        auto: all of these and ``repair`` (default True).
        Any backend: ``timeout`` (seconds per mesher run; a run past it is killed and reported
        as a BackendError). Any other name raises an InputError (``BUILD_OPTIONS`` lists them
        per backend).

    Returns
    -------
    TetMesh
        ``stats`` adds build_seconds, backend, backend_reason (auto), options, domain,
        surface_error (relative Hausdorff and mean distance of the constrained surface to the
        input), n_slivers, min_dihedral_deg, cache_key and checksum.

    Raises
    ------
    InputError
        Bad surfaces or domain (raised before anything is built or written).
    BackendError, BackendCrash
        The chosen backend failed (``auto`` falls back instead).
    """
    if backend not in BACKENDS:
        raise InputError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    if backend == "tetgen" and not has_tetgen():
        raise InputError("backend='tetgen' needs the optional TetGen package: "
                         "pip install 'deformtet[tetgen]' (or use backend='ftetwild')")
    known = BUILD_OPTIONS[backend]
    unknown = sorted(set(options) - known)
    if unknown:
        raise InputError(f"unknown build option(s) {unknown} for backend={backend!r}; the "
                         f"options are {sorted(known)} (see the tetrahedralize docstring)")
    repair = bool(options.pop("repair", backend == "auto"))
    timeout = options.pop("timeout", None)
    surfs, repairs = prepare_surfaces(surfaces, repair=repair)
    if domain is not None and include is not None:
        raise InputError("give domain= or include=, not both: include= grows the default "
                         "domain, an explicit domain must already hold the points")
    dom = check_domain(default_domain(surfs, include=include) if domain is None else domain,
                       surfs)
    key_options = {"quality": bool(quality), **options, "repair": repair}
    key = cache_key(surfs, dom, backend, key_options)
    cdir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = cdir / f"{key}.npz"
    if cache:
        mesh = load_cached(path, key)
        if mesh is not None:
            mesh.stats["cache_hit"] = True
            return mesh

    start = time.perf_counter()
    opts = {"quality": bool(quality), **options}
    set_timeout(timeout)
    mesh, extra = _BUILDERS[backend](surfs, dom, opts, isolate, progress)
    extra.setdefault("backend", backend)  # auto names the path it took
    if len(mesh.surface_faces) == 0:
        n_in = sum(len(s.faces) for s in surfs)
        raise InputError(
            f"the build kept none of the input's {n_in} triangle(s) as a surface: "
            f"{extra['backend']} ({extra.get('backend_reason', 'as asked')}) keeps a surface "
            "only where it bounds a volume (generalized winding number above 1/2), and these "
            "triangles enclose none. Give closed surfaces (e.g. a thin closed solid instead of "
            "a single sheet)")
    mesh.stats.update(extra)
    mesh.stats.update(dihedral_stats(mesh))
    mesh.stats.update({
        "build_seconds": time.perf_counter() - start,
        "backend_requested": backend,
        "options": key_options,
        "repairs": repairs,
        "domain": dom.tolist(),
        "n_input_triangles": int(sum(len(s.faces) for s in surfs)),
        "surface_names": [s.name for s in surfs],
        "cache_key": key,
        "cache_hit": False,
    })
    mesh.stats["checksum"] = mesh_checksum(mesh)
    if cache:
        try:
            mesh.save(path)
        except OSError as exc:  # the mesh is built: a cache that cannot be written only warns
            warnings.warn(f"the build cache {cdir} cannot be written ({exc.strerror or exc}); "
                          "the mesh is not cached. Set DEFORMTET_CACHE (or cache_dir=) to a "
                          "writable folder, or pass cache=False", stacklevel=2)
    return mesh

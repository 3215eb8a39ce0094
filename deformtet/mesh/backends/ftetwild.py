"""The robust backend: fTetWild (pytetwild) on the PLC, labels by winding number.

fTetWild accepts self-intersections, open surfaces and polygon soup, but moves the surface
within an envelope of relative size ``epsilon``. Every tet is labelled by the generalized winding
number of each input surface at its centroid (the test fTetWild itself uses to keep tets;
:mod:`deformtet.mesh.labels`), pinches in the labelled regions' boundary are filled
(:mod:`deformtet.mesh.manifold`), and the constrained faces are the faces where the label
changes, so they always form the closed boundary of the labelled regions. The distance of that
boundary to the input is measured and reported. Large inputs are decimated first
(:func:`decimate_surfaces`), since fTetWild's time grows with the input's size.
"""
from __future__ import annotations

import warnings

import numpy as np

from ..domain import plc
from ..labels import region_labels
from ..surfaces import Surface, surfaces_bounds
from ..tetmesh import TetMesh
from . import isolate as _isolate
from .errors import BackendError

#: fTetWild defaults, relative to the SURFACE's bounding-box diagonal (not the domain's).
#: Chosen by ``bench/bench_tetwild_options.py`` (build time against surface error and slivers;
#: docs/build_options.md, history in docs/perf-log.md).
FTETWILD_DEFAULTS = {
    "epsilon": 2e-3,
    "edge_length": 0.1,
    "optimize": True,
    "num_opt_iter": 20,
    "stop_energy": 10.0,
    "coarsen": False,
    "simplify": True,
    "max_triangles": 12_000,
}

#: Surfaces smaller than this are never decimated (boxes, stadiums, low-polygon props).
DECIMATE_MIN_TRIANGLES = 1_000


def ftetwild_kwargs(surfaces, domain, options) -> dict:
    """pytetwild keyword arguments for our relative options (converted to the PLC's diagonal)."""
    opts = {**FTETWILD_DEFAULTS, **{k: v for k, v in options.items() if k in FTETWILD_DEFAULTS}}
    lo, hi = surfaces_bounds(surfaces)
    d_surf = float(np.linalg.norm(hi - lo))
    d_plc = float(np.linalg.norm(domain[1] - domain[0]))
    kw = {
        "epsilon": float(opts["epsilon"]) * d_surf / d_plc,
        "edge_length_abs": float(opts["edge_length"]) * d_surf,
        "optimize": bool(opts["optimize"]),
        "num_opt_iter": int(opts["num_opt_iter"]),
        "stop_energy": float(opts["stop_energy"]),
        "coarsen": bool(opts["coarsen"]),
        "simplify": bool(opts["simplify"]),
        "quiet": True,
        "num_threads": int(options.get("num_threads", 0)),
    }
    return kw


def decimate_surfaces(surfaces: list[Surface], max_triangles) -> tuple:
    """Quadric pre-decimation of the input for fTetWild (``max_triangles``; None = off).

    fTetWild's cost grows with the number of input surface vertices (envelope-checked
    collapses and smoothing): on two cores the 52k-triangle Armadillo does not build in 15
    minutes, its 10k-triangle decimation in under 2 (docs/build_options.md, "Pre-decimation").
    When the surfaces hold more than ``max_triangles`` triangles in total, every surface larger
    than ``DECIMATE_MIN_TRIANGLES`` is reduced by the same factor with quadric error metrics
    (Garland and Heckbert, SIGGRAPH 1997; the fast-simplification package, through
    ``trimesh.Trimesh.simplify_quadric_decimation``). fTetWild's envelope then bounds the
    distance to the *decimated* surface; the error against the original input is measured
    and reported in ``stats["surface_error"]``.

    Returns
    -------
    (list of Surface, dict)
        The surfaces to mesh and what was done (``{}`` when nothing was decimated).
    """
    if max_triangles is None:
        return surfaces, {}
    max_triangles = int(max_triangles)
    if max_triangles < 100:
        raise ValueError(f"max_triangles={max_triangles} is too small to keep a shape; use "
                         "at least 100, or None to mesh the input as it is")
    total = sum(len(s.faces) for s in surfaces)
    if total <= max_triangles:
        return surfaces, {}
    import trimesh

    ratio = max_triangles / total
    out, before, after = [], [], []
    for s in surfaces:
        if len(s.faces) <= DECIMATE_MIN_TRIANGLES:
            out.append(s)
            continue
        target = max(DECIMATE_MIN_TRIANGLES, int(round(len(s.faces) * ratio)))
        try:
            d = trimesh.Trimesh(s.vertices, s.faces, process=False).simplify_quadric_decimation(
                face_count=target)
        except ImportError as exc:  # pragma: no cover - fast-simplification is a core dependency
            raise BackendError("decimating the input needs the fast-simplification package "
                               "(pip install fast-simplification), or pass max_triangles=None "
                               f"to mesh the full input ({exc})") from exc
        v = np.asarray(d.vertices, dtype=np.float64)
        f = np.asarray(d.faces, dtype=np.int64)
        # drop faces the collapse made degenerate (repeated vertex)
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
        if len(f) < 4:
            raise BackendError(f"decimating surface {s.name!r} to {target} triangles left "
                               f"{len(f)}; raise max_triangles")
        out.append(Surface(v, f, s.name, s.closed))
        before.append(len(s.faces))
        after.append(len(f))
    return out, {"decimated_from": int(sum(before)), "decimated_to": int(sum(after))}


def build_ftetwild(surfaces, domain, options, isolate, progress):
    """Tetrahedralize the surfaces and the domain box with fTetWild; return (mesh, stats extra).

    ``options``: the keys of ``FTETWILD_DEFAULTS`` and ``num_threads`` (others are ignored).
    ``isolate``: run fTetWild in a child process; ``progress``: show a progress line (None: for
    a long build).

    Raises
    ------
    BackendError, BackendCrash
        fTetWild failed, crashed or returned no tets, or the decimation failed.
    """
    original = surfaces
    max_tri = {**FTETWILD_DEFAULTS, **options}.get("max_triangles")
    surfaces, decimation = decimate_surfaces(surfaces, max_tri)
    if decimation:  # fTetWild meshes a simplified surface: not the input exactly, say so
        warnings.warn(f"the surfaces were decimated from {decimation['decimated_from']:,} to "
                      f"{decimation['decimated_to']:,} triangles before fTetWild (which is only "
                      "practical on small inputs); the error against the input is in "
                      "stats['surface_error']. Pass max_triangles=None to mesh the full input, "
                      "or give clean closed surfaces for TetGen's exact path", stacklevel=4)
    verts, faces, _ids, _ = plc(surfaces, domain)
    kw = ftetwild_kwargs(surfaces, domain, options)
    out = _isolate.run_backend("ftetwild", verts, faces, kw, isolate, progress, "ftetwild build")
    points, tets = out["points"], out["tets"]
    if len(tets) == 0:
        raise BackendError("ftetwild returned no tets; try a smaller epsilon or edge length")
    centroids = points[tets].mean(axis=1)
    labels = region_labels(surfaces, centroids)
    from ..manifold import make_manifold

    labels, relabelled = make_manifold(points, tets, labels)
    mesh = TetMesh.from_tets(points, tets, labels, reorder=True)
    inv = np.empty(len(tets), dtype=np.int64)
    inv[mesh.tet_order] = np.arange(len(tets))
    relabelled = np.sort(inv[relabelled])
    from ..metrics import surface_error

    err = surface_error(mesh, original)
    if decimation:
        # the envelope bounds the distance to what fTetWild meshed; this is the part of the
        # error against the original that the decimation adds
        decimation["surface_error_to_decimated"] = surface_error(mesh, surfaces)
    return mesh, {"pytetwild_kwargs": kw, "surface_error": err, **decimation,
                  "n_relabelled_for_manifold": len(relabelled),
                  "relabelled_for_manifold": relabelled[:10000].tolist()}

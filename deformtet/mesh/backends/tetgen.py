"""The exact backend: TetGen's constrained (quality) Delaunay tetrahedralization of the PLC.

TetGen (extra ``tetgen``; AGPL-licensed) runs with ``-Y``, so every input triangle survives
unsplit and the constrained faces are exactly the input triangles, matched by vertex indices
(TetGen keeps the input vertices first and in order). Labels come from a flood fill of the
regions the constrained faces separate (:mod:`deformtet.mesh.labels`). The input must be
closed and consistently oriented. The Steiner points TetGen adds are then smoothed to remove
slivers (:mod:`deformtet.mesh.smoothing`), which never moves a surface or box vertex.
"""
from __future__ import annotations

import numpy as np

from ..domain import BOX_CELL_REL, box_divisions, plc
from ..labels import flood_fill_labels
from ..surfaces import InputError
from ..tetmesh import TetMesh
from . import isolate as _isolate
from .errors import BackendError

#: TetGen quality defaults: radius-edge ratio bound and minimum dihedral angle (degrees), TetGen's
#: ``-q ratio/angle`` (Si, "TetGen, a Delaunay-based quality tetrahedral mesh generator", ACM
#: TOMS 41, 2015; its own default is 2.0 / 0). Chosen against TetGen's default by
#: ``bench/bench_walk.py`` (fewer tets per ray) at about the same field-strength headroom of the
#: four shipped animations: docs/walk.md, "The default quality bound", history in
#: docs/perf-log.md. ``armadillo_twist`` sets 4.0 / 0.
TETGEN_MINRATIO = 6.0
TETGEN_MINDIHEDRAL = 8.0
#: Passes of sliver-removing smoothing of TetGen's Steiner points (0 = off); see
#: :mod:`deformtet.mesh.smoothing`.
TETGEN_SMOOTH_PASSES = 6


def has_tetgen() -> bool:
    """True when the optional TetGen backend (extra ``tetgen``) is installed."""
    import importlib.util

    return importlib.util.find_spec("tetgen") is not None


def build_tetgen(surfaces, domain, options, isolate, progress):
    """Tetrahedralize the surfaces and the domain box with TetGen; return (mesh, stats extra).

    ``options``: ``quality`` (default True), ``minratio``, ``mindihedral``, ``switches`` (TetGen's
    command line, overriding the three), ``box_cell``, ``smooth_passes``. ``isolate``: run TetGen
    in a child process; ``progress``: show a progress line (None: for a long build).

    Raises
    ------
    InputError
        An open surface, or a bad ``box_cell``.
    BackendError, BackendCrash
        TetGen refused, crashed, or did not keep the input vertices and triangles.
    """
    quality = bool(options.get("quality", True))
    minratio = float(options.get("minratio", TETGEN_MINRATIO))
    mindihedral = float(options.get("mindihedral", TETGEN_MINDIHEDRAL))
    switches = options.get("switches")
    if switches is None:
        switches = f"pq{minratio:g}/{mindihedral:g}YQ" if quality else "pYQ"
    for s in surfaces:
        if not s.closed:
            n_dup = len(s.faces) - len(np.unique(np.sort(s.faces, axis=1), axis=0))
            if n_dup:
                raise InputError(f"surface {s.name!r} has {n_dup} duplicate triangle(s) (the "
                                 "same three vertices twice); remove them, or use "
                                 "backend='auto', which repairs them")
            raise InputError(f"surface {s.name!r} is open or inconsistently oriented; the tetgen "
                             "backend needs closed surfaces to label inside and outside. Use "
                             "backend='ftetwild' (or 'auto'), which accepts open surfaces")
    cell = float(options.get("box_cell", BOX_CELL_REL))
    if not (np.isfinite(cell) and 0.0 < cell <= 1.0):
        raise InputError(f"box_cell must be in (0, 1] (a fraction of the domain box's longest "
                         f"side), got {options.get('box_cell')!r}")
    verts, faces, ids, _ = plc(surfaces, domain, box_divisions(domain, cell))
    out = _isolate.run_backend("tetgen", verts, faces, switches, isolate, progress,
                               "tetgen build")
    points, tets = out["points"], out["tets"]
    if len(points) < len(verts) or not np.array_equal(points[:len(verts)], verts):
        raise BackendError("tetgen moved or merged input vertices; the constrained faces cannot "
                           "be matched exactly. Remove duplicate vertices or use "
                           "backend='ftetwild'")
    scene = ids > 0
    prelim = TetMesh.from_tets(points, tets, np.zeros(len(tets)),
                               constrained_faces=faces[scene], constrained_ids=ids[scene])
    n_found = len(prelim.surface_faces)
    if n_found != int(scene.sum()):
        raise BackendError(f"tetgen kept {n_found} of {int(scene.sum())} input triangles as tet "
                           "faces; the surface was not preserved. Use backend='ftetwild'")
    labels = flood_fill_labels(prelim, surfaces)
    extra = {}
    n_smooth = int(options.get("smooth_passes", TETGEN_SMOOTH_PASSES))
    if n_smooth > 0:
        from ..smoothing import smooth_free_vertices

        fixed = np.zeros(len(points), dtype=bool)
        fixed[:len(verts)] = True  # surface and box vertices: the PLC
        points, n_moves = smooth_free_vertices(points, prelim.tets, fixed, n_passes=n_smooth)
        extra["smooth_moves"] = n_moves
    mesh = TetMesh.from_tets(points, tets, labels, constrained_faces=faces[scene],
                             constrained_ids=ids[scene], reorder=True)
    extra.update({"switches": switches, "surface_error": {"hausdorff_rel": 0.0, "mean_rel": 0.0,
                                                          "exact": True}})
    return mesh, extra

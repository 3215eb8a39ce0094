"""The default ``"auto"`` build: a fast exact path for clean input, a robust one for the rest.

Decision, recorded in ``stats["backend"]``, ``stats["backend_reason"]`` and
``stats["attempts"]``:

1. TetGen (exact: the constrained faces are the input triangles) when it is installed and every
   surface is closed and consistently oriented. TetGen runs in a child process; a refusal (for
   example a self-intersection), a failure to preserve the surface, or a crash (a signal) moves
   on to step 2.
2. fTetWild (pytetwild) otherwise: it accepts self-intersections, open surfaces, non-manifold
   edges and overlapping objects, and keeps the surface within its envelope; the measured error
   is recorded in ``stats["surface_error"]``.

Repairs made before either path (``repair=True``, the default for ``"auto"``): exactly duplicated
vertices are merged, zero-area and repeated triangles are removed, and a closed surface whose
faces are inconsistently oriented or inside out is re-oriented. Each is counted in
``stats["repairs"]``.
"""
from __future__ import annotations

import numpy as np

from .surfaces import (DEGENERATE_AREA_REL, InputError, Surface, _edge_closed, load_surface,
                       load_surfaces)


def _repair_surface(s: Surface) -> tuple[Surface, dict]:
    import trimesh

    rep = {}
    v, f = s.vertices, s.faces
    diag = s.diagonal
    p = v[f]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    keep = area > DEGENERATE_AREA_REL * diag * diag
    if (~keep).any():
        rep["degenerate_faces_removed"] = int((~keep).sum())
        f = f[keep]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    if len(first) < len(f):
        rep["duplicate_faces_removed"] = int(len(f) - len(first))
        f = f[np.sort(first)]
    if len(f) == 0:
        raise InputError(f"surface {s.name!r} has no non-degenerate triangles left")
    closed = _edge_closed(f)
    tm = trimesh.Trimesh(v, f, process=False, validate=False)
    if not closed and tm.is_watertight:
        trimesh.repair.fix_winding(tm)
        if _edge_closed(np.asarray(tm.faces)):
            f = np.asarray(tm.faces, dtype=np.int64)
            closed = True
            rep["reoriented_inconsistent_faces"] = True
    if closed:
        tm = trimesh.Trimesh(v, f, process=False, validate=False)
        if tm.volume < 0:
            f = f[:, ::-1].copy()
            rep["flipped_inside_out"] = True
    return Surface(v, f, s.name, closed), rep


def prepare_surfaces(surfaces, *, repair: bool):
    """Load, check and (optionally) repair the surfaces.

    Returns
    -------
    surfaces : list of Surface
    repairs : dict
        Per surface name, what was repaired.
    """
    import trimesh

    if isinstance(surfaces, (str, trimesh.Trimesh, Surface)) or hasattr(surfaces, "__fspath__"):
        items = [surfaces]
    elif isinstance(surfaces, tuple) and len(surfaces) == 2 and hasattr(surfaces[0], "shape"):
        items = [surfaces]
    else:
        items = list(surfaces)
    if not items:
        raise InputError("no surfaces given; pass a mesh, a path, or a list of them")
    if not repair:
        return load_surfaces(items), {}
    out, repairs = [], {}
    for i, item in enumerate(items):
        s = item if isinstance(item, Surface) else load_surface(item, allow_degenerate=True)
        if len(items) > 1 and s.name == "mesh":
            s = Surface(s.vertices, s.faces, f"mesh{i + 1}", s.closed)
        s, rep = _repair_surface(s)
        if rep:
            repairs[s.name] = rep
        out.append(s)
    return out, repairs


def build_auto(surfaces, domain, options, isolate, progress):
    """Try the exact path, fall back to the robust one; return (mesh, stats extra)."""
    from .build import (BackendCrash, BackendError, _build_ftetwild, _build_tetgen,
                        has_tetgen)
    from .tetmesh import TetMeshError

    attempts = []
    open_names = [s.name for s in surfaces if not s.closed]
    if not has_tetgen():
        reason = "tetgen is not installed (pip install 'deformtet[tetgen]' for the exact path)"
    elif open_names:
        reason = f"surface(s) {open_names} are open or non-manifold; tetgen needs closed input"
    else:
        try:
            mesh, extra = _build_tetgen(surfaces, domain, options, isolate, progress)
            extra.update({"backend": "tetgen", "backend_reason": "clean closed input: exact path",
                          "attempts": [{"backend": "tetgen", "ok": True}]})
            return mesh, extra
        except BackendCrash as exc:
            reason = f"tetgen crashed ({exc.signal_name})"
            attempts.append({"backend": "tetgen", "ok": False, "error": str(exc)})
        except (BackendError, TetMeshError, InputError) as exc:
            reason = f"tetgen failed: {str(exc)[:300]}"
            attempts.append({"backend": "tetgen", "ok": False, "error": str(exc)[:1000]})
    fopts = {k: v for k, v in options.items() if k not in ("quality", "minratio",
                                                            "mindihedral", "switches")}
    mesh, extra = _build_ftetwild(surfaces, domain, fopts, isolate, progress)
    attempts.append({"backend": "ftetwild", "ok": True})
    extra.update({"backend": "ftetwild", "backend_reason": reason + "; used ftetwild",
                  "attempts": attempts})
    return mesh, extra

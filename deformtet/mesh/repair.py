"""Repairs of the input surfaces before the build (``repair=True``, the default for ``"auto"``).

Dirty input that a mesher would refuse or mislabel is often only slightly dirty: exactly
duplicated vertices are merged, zero-area and repeated triangles are removed, and a closed surface
whose faces are inconsistently oriented or inside out is re-oriented. Each repair is counted per
surface in ``stats["repairs"]``; with ``repair=False`` the surfaces are only loaded and checked.
"""
from __future__ import annotations

import warnings

import numpy as np

from .surfaces import (DEGENERATE_AREA_REL, _edge_closed, InputError, is_pair, load_surface,
                       load_surfaces, Surface)


def _repair_surface(s: Surface) -> tuple[Surface, dict]:
    """``s`` without degenerate or repeated triangles and, when closed, oriented outwards; and
    what was repaired (``{}``: nothing)."""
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

    if (isinstance(surfaces, (str, trimesh.Trimesh, Surface)) or hasattr(surfaces, "__fspath__")
            or is_pair(surfaces)):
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
    if repairs:  # the mesh will not be of the input exactly: say what changed
        what = "; ".join(f"{name}: " + ", ".join(f"{k.replace('_', ' ')} ({v})" if v is not True
                                                    else k.replace("_", " ")
                                                    for k, v in rep.items())
                         for name, rep in repairs.items())
        warnings.warn(f"the input surfaces were repaired before the build ({what}); pass "
                      "repair=False to build them as given (backend='tetgen' then refuses "
                      "what it cannot take)", stacklevel=3)
    return out, repairs

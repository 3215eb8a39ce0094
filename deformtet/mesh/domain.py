"""The domain box and the piecewise linear complex (PLC) a mesher fills.

The tetrahedralization fills an axis-aligned box around the scene, so that rays (and a camera)
in the empty space around the surfaces walk through tets too. The PLC handed to a mesher is the
scene's surfaces plus the box's boundary; this module checks the box, triangulates its faces and
concatenates the two.
"""
from __future__ import annotations

import numpy as np

from .surfaces import InputError, Surface, load_surfaces, surfaces_bounds

#: Default domain: the surfaces' bounding box padded on every side by this fraction of its diagonal.
DEFAULT_DOMAIN_PADDING = 0.25

#: TetGen keeps the box faces unsplit (``-Y``): they are pre-divided so that no boundary tet is
#: longer than about this fraction of the box's longest side. Chosen by ``bench/bench_frame.py``
#: on ``armadillo_twist`` (tets per ray) and ``deformtet check`` on the shipped animations (the
#: minimum volume ratio under their fields): docs/build_options.md, history in docs/perf-log.md.
BOX_CELL_REL = 0.125


def default_domain(surfaces, padding: float = DEFAULT_DOMAIN_PADDING,
                   include=None) -> np.ndarray:
    """The bounding box of the surfaces (and of the points ``include``) padded by ``padding``
    times its diagonal on every side.

    Parameters
    ----------
    surfaces
        As :func:`deformtet.tetrahedralize` takes them.
    padding : float
    include : (k, 3) float64, optional
        Points the domain must also hold, e.g. camera eyes (every ray origin of the tet walk
        lies inside the domain).

    Returns
    -------
    (2, 3) float64
        Min and max corner.

    Raises
    ------
    InputError
        ``include`` is not (k, 3) finite coordinates.
    """
    lo, hi = surfaces_bounds(load_surfaces(surfaces))
    if include is not None:
        p = np.asarray(include, dtype=np.float64).reshape(-1, 3) if np.size(include) else None
        if p is None or not np.isfinite(p).all():
            raise InputError(f"include must be finite (k, 3) points (e.g. camera eyes), got "
                             f"{np.shape(include)}")
        lo, hi = np.minimum(lo, p.min(axis=0)), np.maximum(hi, p.max(axis=0))
    pad = padding * float(np.linalg.norm(hi - lo))
    return np.stack([lo - pad, hi + pad])


def check_domain(domain, surfaces: list[Surface]) -> np.ndarray:
    """The domain as a (2, 3) float64 array; InputError unless it strictly contains the surfaces."""
    dom = np.asarray(domain, dtype=np.float64)
    if dom.shape != (2, 3) or not np.isfinite(dom).all():
        raise InputError(f"domain must be ((xmin, ymin, zmin), (xmax, ymax, zmax)) of finite "
                         f"numbers, got {domain!r}")
    if not (dom[1] > dom[0]).all():
        raise InputError(f"domain max corner {dom[1].tolist()} must exceed its min corner "
                         f"{dom[0].tolist()} on every axis")
    lo, hi = surfaces_bounds(surfaces)
    if (lo <= dom[0]).any() or (hi >= dom[1]).any():
        raise InputError(
            f"the domain {dom.tolist()} does not strictly contain the surfaces (bounds "
            f"{[lo.tolist(), hi.tolist()]}); enlarge it, or omit it to use the surfaces' bounds "
            f"padded by {DEFAULT_DOMAIN_PADDING}"
        )
    return dom


def box_surface(lo, hi, divisions=1):
    """Vertices and outward-oriented triangles of an axis-aligned box.

    Parameters
    ----------
    lo, hi : (3,) float
    divisions : int or (3,) int
        Grid cells per axis on the box faces (1: 8 corners and 12 triangles).
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    div = np.broadcast_to(np.asarray(divisions, dtype=np.int64), (3,))
    grids = [np.linspace(lo[a], hi[a], int(div[a]) + 1) for a in range(3)]
    verts, index = [], {}

    def vid(i, j, k):
        key = (i, j, k)
        if key not in index:
            index[key] = len(verts)
            verts.append((grids[0][i], grids[1][j], grids[2][k]))
        return index[key]

    faces = []
    n = [int(d) for d in div]
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        for side in (0, n[a]):
            for u in range(n[b]):
                for w in range(n[c]):
                    corner = []
                    for du, dw in ((0, 0), (1, 0), (1, 1), (0, 1)):
                        ijk = [0, 0, 0]
                        ijk[a], ijk[b], ijk[c] = side, u + du, w + dw
                        corner.append(vid(*ijk))
                    q0, q1, q2, q3 = corner
                    # (b, c, a) is right-handed: counter-clockwise in (b, c) faces +a
                    if side == n[a]:
                        faces += [(q0, q1, q2), (q0, q2, q3)]
                    else:
                        faces += [(q0, q2, q1), (q0, q3, q2)]
    return np.array(verts, dtype=np.float64), np.array(faces, dtype=np.int64)


def box_divisions(domain, cell_rel):
    """Grid cells per axis on the box faces for cells of ``cell_rel`` times the longest side."""
    ext = domain[1] - domain[0]
    return np.clip(np.round(ext / (cell_rel * ext.max())), 1, 64).astype(int)


def plc(surfaces: list[Surface], domain: np.ndarray, divisions=1):
    """Concatenate the surfaces and the domain box into one vertex/face list.

    ``divisions`` is the box's grid (:func:`box_surface`).

    Returns
    -------
    vertices : (n, 3) float64
        The surfaces' vertices in order, then the box's.
    faces : (f, 3) int64
    ids : (f,) int64
        Per face: 1 + the index of its surface, or 0 on the box.
    n_surface_vertices : int
        The number of surface vertices (the box's start there).
    """
    verts, faces, ids = [], [], []
    off = 0
    for k, s in enumerate(surfaces):
        verts.append(s.vertices)
        faces.append(s.faces + off)
        ids.append(np.full(len(s.faces), k + 1))
        off += len(s.vertices)
    bv, bf = box_surface(*domain, divisions=divisions)
    verts.append(bv)
    faces.append(bf + off)
    ids.append(np.zeros(len(bf), dtype=np.int64))
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(ids), off

"""Loading and checking the scene's input surfaces.

Every check raises :class:`InputError` (a ``ValueError``) that names the problem and the fix,
before anything is built or written.
"""
from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

#: A triangle is degenerate when its area is below this fraction of the squared bbox diagonal.
DEGENERATE_AREA_REL = 1e-14


class InputError(ValueError):
    """Bad input to the pipeline; the message names the problem and the fix."""


@dataclass(frozen=True)
class Surface:
    """One input triangle surface as plain arrays.

    Attributes
    ----------
    vertices : (n, 3) float64
    faces : (f, 3) int64
    name : str
    closed : bool
        Watertight and consistently wound (every edge shared by exactly two faces, in opposite
        directions).
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str
    closed: bool

    @property
    def bounds(self) -> np.ndarray:
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    @property
    def diagonal(self) -> float:
        lo, hi = self.bounds
        return float(np.linalg.norm(hi - lo))


def data_path(name: str) -> Path:
    """Path of a mesh shipped with the package (e.g. ``data_path("elephant.off")``)."""
    p = Path(str(resources.files("deformtet") / "data" / name))
    if not p.exists():
        shipped = sorted(x.name for x in p.parent.glob("*.off"))
        raise InputError(f"no shipped mesh named {name!r}; shipped meshes: {shipped}")
    return p


def _edge_closed(faces: np.ndarray) -> bool:
    """True when every directed edge appears once and its reverse once (closed, oriented)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    n = int(faces.max()) + 1
    fwd = e[:, 0] * n + e[:, 1]
    rev = e[:, 1] * n + e[:, 0]
    uf, cf = np.unique(fwd, return_counts=True)
    if (cf > 1).any():
        return False
    return bool(np.isin(rev, uf).all())


def load_surface(obj, name: str | None = None, *, merge_vertices: bool = True,
                 allow_degenerate: bool = False) -> Surface:
    """Load and check one surface.

    Parameters
    ----------
    obj : trimesh.Trimesh, str or Path, or tuple (vertices (n,3), faces (f,3))
        A path in any format trimesh loads, or the name of a shipped mesh (``"elephant.off"``).
    name : str, optional
    merge_vertices : bool
        Merge exactly coincident vertices (common in STL-like input) before the checks.
    allow_degenerate : bool
        Keep zero-area triangles instead of raising (a repair step removes them later).

    Returns
    -------
    Surface

    Raises
    ------
    InputError
        Empty mesh, non-triangle faces, NaN/inf coordinates, out-of-range indices, or degenerate
        (zero-area) triangles.
    """
    import trimesh

    if isinstance(obj, (str, Path)):
        p = Path(obj)
        if not p.exists() and not p.is_absolute() and len(p.parts) == 1:
            p = data_path(str(p))
        if not p.exists():
            raise InputError(f"surface file {str(obj)!r} does not exist")
        name = name or p.name
        try:
            loaded = trimesh.load(p, process=False, force="mesh")
        except Exception as exc:
            raise InputError(f"could not read {p.name}: {exc}. Give a triangle mesh in a format "
                             "trimesh reads (OFF, OBJ, PLY, STL, GLB)") from exc
        vertices, faces = np.asarray(loaded.vertices), np.asarray(loaded.faces)
    elif isinstance(obj, trimesh.Trimesh):
        vertices, faces = np.asarray(obj.vertices), np.asarray(obj.faces)
        name = name or "mesh"
    elif isinstance(obj, (tuple, list)) and len(obj) == 2:
        vertices, faces = np.asarray(obj[0]), np.asarray(obj[1])
        name = name or "mesh"
    else:
        raise InputError(f"cannot use a {type(obj).__name__} as a surface: give a trimesh.Trimesh,"
                         " a file path, or a (vertices, faces) pair")
    label = f"surface {name!r}"
    if vertices.size == 0 or faces.size == 0:
        raise InputError(f"{label} is empty (no vertices or no faces); give a non-empty mesh")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(f"{label} has faces of shape {faces.shape}, not triangles; triangulate "
                         "it first (e.g. trimesh.Trimesh(..., process=True) or "
                         "mesh.triangulate() in pyvista)")
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InputError(f"{label} vertices must have shape (n, 3), got {vertices.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise InputError(f"{label} faces must be integer indices")
    vertices = np.array(vertices, dtype=np.float64)
    faces = np.array(faces, dtype=np.int64)
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise InputError(f"{label} has {int(bad.sum())} vertices with NaN or inf coordinates "
                         f"(first: vertex {int(np.flatnonzero(bad)[0])}); fix or remove them")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(f"{label} has face indices outside 0..{len(vertices) - 1}")
    if merge_vertices:
        uniq, inv = np.unique(vertices, axis=0, return_inverse=True)
        if len(uniq) < len(vertices):
            vertices, faces = uniq, inv.reshape(-1)[faces]
    # drop unreferenced vertices so the bounds describe the surface
    used = np.unique(faces)
    if len(used) < len(vertices):
        remap = np.full(len(vertices), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        vertices, faces = vertices[used], remap[faces]
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    if diag == 0.0:
        raise InputError(f"{label} has zero extent (all vertices coincide)")
    p = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    degenerate = area <= DEGENERATE_AREA_REL * diag * diag
    if degenerate.any() and not allow_degenerate:
        raise InputError(
            f"{label} has {int(degenerate.sum())} degenerate (zero-area) triangles (first: face "
            f"{int(np.flatnonzero(degenerate)[0])}); remove them (e.g. "
            "deformtet.mesh.surfaces.remove_degenerate(...) or trimesh's "
            "mesh.update_faces(mesh.nondegenerate_faces())) and try again"
        )
    return Surface(vertices, faces, name, _edge_closed(faces))


def remove_degenerate(vertices: np.ndarray, faces: np.ndarray):
    """Drop zero-area and repeated triangles, returning ``(vertices, faces)``.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (f, 3) int
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    diag = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    p = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    keep = area > DEGENERATE_AREA_REL * diag * diag
    faces = faces[keep]
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    return vertices, faces[np.sort(first)]


def is_pair(obj) -> bool:
    """Whether obj is one (vertices, faces) surface: a 2-tuple (or 2-list) of an (n, 3) and an
    (m, 3) array-like (numpy arrays or nested lists), rather than a list of two surfaces."""
    if not isinstance(obj, (tuple, list)) or len(obj) != 2:
        return False
    try:
        a, b = (np.asarray(x) for x in obj)
    except (ValueError, TypeError):  # ragged: not two arrays
        return False
    return (a.ndim == 2 and a.shape[1:] == (3,) and a.dtype.kind in "fiu"
            and b.ndim == 2 and b.dtype.kind in "iu")


def load_surfaces(surfaces) -> list[Surface]:
    """Load one surface or a list of them (see :func:`load_surface`)."""
    import trimesh

    if isinstance(surfaces, (str, Path, trimesh.Trimesh, Surface)) or is_pair(surfaces):
        surfaces = [surfaces]
    out = []
    for s in surfaces:
        out.append(s if isinstance(s, Surface) else load_surface(s))
    if not out:
        raise InputError("no surfaces given; pass a mesh, a path, or a list of them")
    return out


def surfaces_bounds(surfaces: list[Surface]) -> np.ndarray:
    """(2, 3) float64 bounds of all surfaces together."""
    b = np.stack([s.bounds for s in surfaces])
    return np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])

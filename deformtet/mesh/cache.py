"""The on-disk cache of built meshes: one npz per input, keyed by a hash of everything that
determines the build's output.

A build of a large scene takes minutes, and every animation, benchmark and study builds the same
few scenes again. The key hashes the package version, the backend, the options, the defaults
they fall back to, ``_CACHE_FORMAT``, the domain and the input arrays; a loaded entry is trusted
only when its stored key and a checksum over its arrays match (anything else is rebuilt, with a
warning).
"""
from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path

import numpy as np

from .._version import __version__
from .backends.ftetwild import FTETWILD_DEFAULTS
from .backends.tetgen import TETGEN_MINDIHEDRAL, TETGEN_MINRATIO, TETGEN_SMOOTH_PASSES
from .domain import BOX_CELL_REL
from .tetmesh import TetMesh, TetMeshError

#: Bumped whenever a change of the build code changes its output (invalidates the cache).
_CACHE_FORMAT = 5


def default_cache_dir() -> Path:
    """``$DEFORMTET_CACHE`` or ``~/.cache/deformtet``."""
    env = os.environ.get("DEFORMTET_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "deformtet"


def cache_key(surfaces, domain, backend, options) -> str:
    """32 hex digits naming the build of ``surfaces`` in ``domain`` with these options."""
    h = hashlib.sha256()
    defaults = {"tetgen": [TETGEN_MINRATIO, TETGEN_MINDIHEDRAL, TETGEN_SMOOTH_PASSES,
                           BOX_CELL_REL],
                "ftetwild": FTETWILD_DEFAULTS, "format": _CACHE_FORMAT}
    h.update(json.dumps({"v": __version__, "backend": backend, "options": options,
                         "defaults": defaults,
                         "domain": np.asarray(domain).tolist()}, sort_keys=True,
                        default=str).encode())
    for s in surfaces:
        h.update(np.ascontiguousarray(s.vertices, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(s.faces, dtype=np.int64).tobytes())
    return h.hexdigest()[:32]


def mesh_checksum(mesh: TetMesh) -> str:
    """sha256 over every array of the mesh (detects a corrupt or tampered cache entry)."""
    h = hashlib.sha256()
    for name in ("points", "rest_points", "tets", "neighbors", "constrained", "labels",
                 "tri_of_face", "surface_faces", "surface_ids"):
        h.update(np.ascontiguousarray(getattr(mesh, name)).tobytes())
    return h.hexdigest()


def load_cached(path: Path, key: str):
    """The mesh cached at ``path`` when it is there, intact and built for ``key``; else None.

    A corrupt, stale or tampered entry is reported by a warning (pointing at the caller of
    ``tetrahedralize``) and ignored.
    """
    if not path.exists():
        return None
    try:
        mesh = TetMesh.load(path)
    except TetMeshError as exc:
        warnings.warn(f"ignoring corrupt cache entry {path.name}: {exc}; rebuilding", stacklevel=3)
        return None
    if mesh.stats.get("cache_key") != key or mesh.stats.get("checksum") != mesh_checksum(mesh):
        warnings.warn(f"ignoring stale or tampered cache entry {path.name}; rebuilding",
                      stacklevel=3)
        return None
    return mesh

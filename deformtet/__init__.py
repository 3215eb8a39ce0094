"""deformtet: ray tracing deforming geometry through one constrained tetrahedralization.

An implementation of Lagae and Dutre, "Accelerating Ray Tracing using Constrained
Tetrahedralizations" (EGSR 2008), as a deforming-geometry animation pipeline.
"""
from .tetmesh import FACE_VERTS, TetMesh, TetMeshError

__version__ = "0.1.0"

__all__ = ["FACE_VERTS", "TetMesh", "TetMeshError", "__version__"]

"""deformtet: ray tracing deforming geometry through one constrained tetrahedralization.

An implementation of Lagae and Dutre, "Accelerating Ray Tracing using Constrained
Tetrahedralizations" (EGSR 2008), as a deforming-geometry animation pipeline.
"""
__version__ = "0.1.0"

from .build import (BackendCrash, BackendError, default_domain, has_tetgen,  # noqa: E402
                    tetrahedralize)
from .scene import Orbit, Scene, load_scene_script, required_domain  # noqa: E402
from .surfaces import InputError, data_path, load_surface  # noqa: E402
from .tetmesh import FACE_VERTS, TetMesh, TetMeshError  # noqa: E402
from .validate import (FrameStep, InvalidFrameError, InversionPolicy,  # noqa: E402
                       InvertedMeshError, ValidationReport, Validator, advance_frame,
                       first_zero_volume_time, validate)

__all__ = ["FACE_VERTS", "BackendCrash", "BackendError", "InputError", "TetMesh",
           "TetMeshError", "__version__", "data_path", "default_domain", "has_tetgen",
           "load_surface", "tetrahedralize", "FrameStep", "InvalidFrameError",
           "InversionPolicy", "InvertedMeshError", "ValidationReport", "Validator",
           "advance_frame", "first_zero_volume_time", "validate", "Orbit", "Scene",
           "load_scene_script", "required_domain", "animate", "run_script"]


def animate(*args, **kwargs):
    """Run a scene's animation; see :func:`deformtet.animate.animate`."""
    from .animate import animate as _animate

    return _animate(*args, **kwargs)


def run_script(scene_fn, argv=None):
    """The command line of an animation script; see :func:`deformtet.animate.run_script`."""
    from .animate import run_script as _run

    return _run(scene_fn, argv)

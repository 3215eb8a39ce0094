"""deformtet: ray tracing deforming geometry through one constrained tetrahedralization.

An implementation of Lagae and Dutre, "Accelerating Ray Tracing using Constrained
Tetrahedralizations" (EGSR 2008), as a deforming-geometry animation pipeline.
"""
__version__ = "0.1.0"

from ._kernel_cache import check_kernel_cache as _check_kernel_cache  # noqa: E402

_check_kernel_cache()  # numba's cache misses edits of a kernel's callees in other modules

from .mesh.build import (BackendCrash, BackendError, default_domain, has_tetgen,  # noqa: E402
                    tetrahedralize)
from .pipeline.animate import animate, run_script  # noqa: E402
from .render.camera import Camera  # noqa: E402
from .render.colormap import DEFAULT_COST_VMAX, cost_to_rgb  # noqa: E402
from .render.driver import PointLight, RenderResult, render  # noqa: E402
from .accel.tetwalk import TetWalk, TraceResult, intersect, locate  # noqa: E402
from .pipeline.scene import Orbit, Scene, load_scene_script, required_domain  # noqa: E402
from .mesh.surfaces import InputError, data_path, load_surface  # noqa: E402
from .mesh.tetmesh import FACE_VERTS, TetMesh, TetMeshError  # noqa: E402
from .exact.validate import (FrameStep, InvalidFrameError, InversionPolicy,  # noqa: E402
                       InvertedMeshError, ValidationReport, Validator, advance_frame,
                       first_zero_volume_time, validate)

__all__ = ["FACE_VERTS", "BackendCrash", "BackendError", "InputError", "TetMesh",
           "TetMeshError", "__version__", "data_path", "default_domain", "has_tetgen",
           "load_surface", "tetrahedralize", "FrameStep", "InvalidFrameError",
           "InversionPolicy", "InvertedMeshError", "ValidationReport", "Validator",
           "advance_frame", "first_zero_volume_time", "validate", "Orbit", "Scene",
           "load_scene_script", "required_domain", "animate", "run_script", "Camera",
           "RenderResult", "render", "TetWalk", "intersect", "locate", "DEFAULT_COST_VMAX",
           "cost_to_rgb", "PointLight", "TraceResult"]


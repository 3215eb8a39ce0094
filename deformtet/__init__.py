"""deformtet: ray tracing deforming geometry through one constrained tetrahedralization.

An implementation of Lagae and Dutre, "Accelerating Ray Tracing using Constrained
Tetrahedralizations" (EGSR 2008), as a deforming-geometry animation pipeline.  The rooms, in
the order data flows through them (``docs/architecture.md``):

- ``mesh``: surfaces in, one constrained quality tetrahedralization (``TetMesh``) out;
- ``fields`` (a package of its own): divergence-free deformation fields and their advection;
- ``exact``: exact predicates and the per-frame validity proof (``validate``);
- ``accel``: ray tracers behind one interface (``TetWalk``, ``KdTree``, ``EmbreeBVH``,
  ``WarpBVH``, ``BruteForce``);
- ``render``: the camera and the one render driver for every accelerator;
- ``pipeline``: scene scripts, the frame loop, the inversion policy, checks, CLI, viewer.
"""
from ._version import __version__  # noqa: E402
from ._kernel_cache import check_kernel_cache as _check_kernel_cache  # noqa: E402

_check_kernel_cache()  # numba's cache misses edits of a kernel's callees in other modules

from .mesh.surfaces import InputError, data_path, load_surface  # noqa: E402
from .mesh.tetmesh import FACE_VERTS, TetMesh, TetMeshError  # noqa: E402
from .mesh.build import (BackendCrash, BackendError, default_domain, has_tetgen,  # noqa: E402
                         tetrahedralize)
from .exact.validate import (ValidationReport, Validator, first_zero_volume_time,  # noqa: E402
                             validate)
from .accel.base import Accelerator, Hits, TraversalCounters  # noqa: E402
from .accel.bruteforce import BruteForce  # noqa: E402
from .accel.embree import EmbreeBVH, has_embree  # noqa: E402
from .accel.kdtree import KdTree  # noqa: E402
from .accel.warp import WarpBVH, has_warp  # noqa: E402
from .accel.tetwalk import (TetWalk, TraceResult, WalkOptions, check_float32,  # noqa: E402
                            intersect, locate)
from .renderer.camera import Camera  # noqa: E402
from .renderer.colormap import DEFAULT_COST_VMAX, cost_to_rgb  # noqa: E402
from .renderer.driver import PointLight, RenderResult, render  # noqa: E402
from .pipeline.policy import (FrameStep, InvalidFrameError, InversionPolicy,  # noqa: E402
                              InvertedMeshError, advance_frame)
from .pipeline.scene import Orbit, Scene, load_scene_script, required_domain  # noqa: E402
from .pipeline.animate import animate, run_script  # noqa: E402

__all__ = [
    "__version__",
    # mesh
    "InputError", "data_path", "load_surface", "FACE_VERTS", "TetMesh", "TetMeshError",
    "BackendCrash", "BackendError", "default_domain", "has_tetgen", "tetrahedralize",
    # exact
    "ValidationReport", "Validator", "first_zero_volume_time", "validate",
    # accel
    "Accelerator", "Hits", "TraversalCounters", "BruteForce", "EmbreeBVH", "has_embree",
    "KdTree", "WarpBVH", "has_warp", "TetWalk", "TraceResult", "WalkOptions", "check_float32",
    "intersect", "locate",
    # render
    "Camera", "DEFAULT_COST_VMAX", "cost_to_rgb", "PointLight", "RenderResult", "render",
    # pipeline
    "FrameStep", "InvalidFrameError", "InversionPolicy", "InvertedMeshError", "advance_frame",
    "Orbit", "Scene", "load_scene_script", "required_domain", "animate", "run_script",
]

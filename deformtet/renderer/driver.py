"""The one render driver: a frame of a TetMesh seen by a camera, through any accelerator.

Every accelerator runs the same pipeline (the equal terms of the comparisons): camera rays in
tile order (``accel.tiles``), the eye located and the camera coverage cull run once per frame
(``accel.culls.camera_view``), the covered rays traced by the accelerator's ``trace_camera``,
the same surface terms and lit mask, shadow rays by its ``trace_shadows``, and the same shading
kernel writing the pixels.  An accelerator overrides only what is its own method: the tet walk
walks tile prefixes and starts its shadow rays in the tet the primary ray ended in (ray
connectivity, Lagae and Dutre 2008, section 5); the others trace with ``intersect`` and
``occluded``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..accel.base import Accelerator, CameraRays, TraversalCounters
from ..accel.culls import camera_view
from ..accel.tetwalk import DEFAULT_OPTIONS, TetWalk, WalkOptions
from ..accel.tiles import PREFIX_TILE, TILE, tile_order, tile_order_writable
from . import _kernels as _sk
from .colormap import DEFAULT_COST_VMAX, cost_to_rgb
from .shading import (AMBIENT, BACKGROUND, BACKGROUND_ARRAY, GAMMA, GAMMA_THRESHOLDS, PALETTE,
                      PALETTE_ARRAY, PointLight, _as_light, default_light, facing_normals,
                      light_directions, shade)

#: The render room's public names (the shading's and the tile order's re-exported here).
__all__ = ["RenderResult", "render", "PointLight", "default_light", "facing_normals",
           "light_directions", "shade", "AMBIENT", "BACKGROUND", "GAMMA", "PALETTE", "TILE",
           "PREFIX_TILE", "tile_order", "DEFAULT_COST_VMAX"]


@dataclass(frozen=True)
class RenderResult:
    """One rendered frame.

    Attributes
    ----------
    image : (h, w, 3) uint8
    depth : (h, w) float64
        Distance to the hit, inf for a miss.
    face : (h, w) int64
        Index into ``mesh.surface_faces``, -1 for a miss.
    steps : (h, w) int32
        Traversal steps of each primary ray: tets visited by the walk, nodes by a tree; -1 for
        an accelerator that reports none (Embree).
    lost : int
        Lost rays (primary and shadow); a lost primary ray is drawn as a miss, a lost shadow ray
        as lit.
    step_cap_hits : int
        Rays stopped by the step cap (primary and shadow), drawn likewise.
    seconds : float
        Wall time of the whole render (update, location, coverage, primary rays, shadow rays,
        shading).
    cost : (h, w, 3) uint8 or None
        ``cost_to_rgb(steps)`` when ``cost_image=True`` (None if the accelerator reports no
        steps).
    shadowed : (h, w) bool or None
        The hit point faces the light but a shadow ray found an occluder (None without
        shadows).
    timings : dict
        Seconds of ``update`` (when the accelerator had to take this frame's points),
        ``locate``, ``coverage`` (the camera coverage cull), ``primary`` (the accelerator's
        ``trace_camera``, including ``tile_prefix`` for the walk), ``shadow``, ``shade`` and
        ``float32_check`` (the float32 walk's per-frame check).
    counters : dict
        ``primary_lost``, ``primary_step_cap_hits``, ``shadow_lost``, ``shadow_step_cap_hits``
        (after the float64 retry), ``start_searches``, ``shadow_rays``, ``shadow_steps`` (total
        steps of the shadow rays, -1 when not counted), ``float32_retried`` (float32 rays that
        ended lost or at the step cap and were traced again in float64), ``precision_used``,
        ``precision_reason`` (why float64 was used when float32 was asked for), ``accelerator``
        (its name), ``origin_on_surface`` (primary rays continued past a surface triangle
        through the eye), ``coverage_culled`` (primary rays whose pixel no constrained
        triangle's projection covers: misses not traced), ``kdop_culled`` (the walk without the
        coverage cull: primary rays missing the k-DOP of the surfaces, misses not walked),
        ``tile_prefix_steps`` (primary-ray steps walked once per tile instead of once per ray).
    eye_tet : int
        Mesh tet containing the eye: pass it as ``start_tet`` next frame.
    """

    image: np.ndarray
    depth: np.ndarray
    face: np.ndarray
    steps: np.ndarray
    lost: int
    step_cap_hits: int
    seconds: float
    cost: np.ndarray | None = None
    shadowed: np.ndarray | None = None
    timings: dict = field(default_factory=dict)
    counters: dict = field(default_factory=dict)
    eye_tet: int | None = None


def _accelerator_for(mesh, accelerator, precision, step_cap, options) -> Accelerator:
    """The accelerator a render uses: the given one (brought to this frame), or a TetWalk."""
    if accelerator is None:
        return TetWalk(mesh, precision=precision, step_cap=step_cap, options=options)
    if not isinstance(accelerator, Accelerator):
        raise ValueError(f"accelerator must be a deformtet accelerator (TetWalk, KdTree, "
                         f"EmbreeBVH, ...), got {type(accelerator).__name__}")
    if precision != "float64" or step_cap is not None:
        raise ValueError("precision and step_cap configure the default walk; with an "
                         "accelerator, pass them to it, e.g. TetWalk(mesh, precision=...)")
    return accelerator


def _surface_terms(hits, mesh, dirs, light):
    """(normals, light directions, lit) of every ray, one kernel for every accelerator."""
    n = len(hits.face)
    normals, ldir, lit = np.empty((n, 3)), np.empty((n, 3)), np.empty(n, np.bool_)
    _sk.surface_terms(np.ascontiguousarray(hits.face, np.int64), hits.bary, hits.vid,
                      hits.points, np.ascontiguousarray(mesh.points, np.float64),
                      np.ascontiguousarray(mesh.surface_faces, np.int64), dirs,
                      np.asarray(light.position, np.float64), normals, ldir, lit)
    return normals, ldir, lit


def _shade_to_pixels(order, face, normals, ldir, lit, visible, mesh, light, t, steps):
    """:func:`shade` of rays in tile order (``order[k]`` is the pixel of ray k), written in
    pixel order with the depth, face, steps and the shadowed mask (lit and not visible; None
    when visible is None): (rgb, t, face, steps, shadowed)."""
    n = len(order)
    t = np.ascontiguousarray(t, np.float64)
    face = np.ascontiguousarray(face, np.int64)
    steps = np.ascontiguousarray(steps, np.int32)
    o_rgb, o_t, o_face, o_steps = (np.empty((n, 3), np.uint8), np.empty(n), np.empty(n, np.int64),
                                   np.empty(n, np.int32))
    o_sh = np.empty(n if visible is not None else 1, np.bool_)
    vis = np.zeros(1, np.bool_) if visible is None else np.ascontiguousarray(visible, np.bool_)
    _sk.shade_to_pixels(order, face, normals, ldir, lit, vis, visible is not None,
                        np.ascontiguousarray(mesh.surface_ids, np.int64), True, PALETTE_ARRAY,
                        float(light.intensity), float(AMBIENT), BACKGROUND_ARRAY,
                        GAMMA_THRESHOLDS, t, steps, o_rgb, o_t, o_face, o_steps, o_sh)
    return o_rgb, o_t, o_face, o_steps, (None if visible is None else o_sh)


def _counters(acc, hits, shadow, n_shadow, view, n):
    """The RenderResult counters of a frame's primary and shadow traces."""
    p = hits.counters
    s = shadow if shadow is not None else TraversalCounters(steps=0)
    return {"primary_lost": p.lost, "primary_step_cap_hits": p.step_cap_hits,
            "shadow_lost": s.lost, "shadow_step_cap_hits": s.step_cap_hits,
            "start_searches": p.start_searches + s.start_searches, "shadow_rays": n_shadow,
            "shadow_steps": s.steps, "float32_retried": p.retried + s.retried,
            "precision_used": p.precision_used, "precision_reason": p.precision_reason,
            "accelerator": acc.name, "origin_on_surface": p.origin_on_surface,
            "kdop_culled": p.culled,
            "coverage_culled": 0 if view.covered is None
            else int(n - np.count_nonzero(view.covered)),
            "tile_prefix_steps": int(hits.extra.get("tile_prefix_steps", 0))}


def render(mesh, camera, *, light=None, shadows=True, accelerator=None, precision="float64",
           cost_image=False, start_tet=None, step_cap=None, cost_vmax=DEFAULT_COST_VMAX,
           options: WalkOptions | None = None) -> RenderResult:
    """Render one frame of ``mesh`` seen by ``camera``.

    Parameters
    ----------
    mesh : TetMesh
    camera : Camera
    light : PointLight or (3,) float64, optional
        Point light; default :func:`default_light`.
    shadows : bool
        Trace shadow rays.
    accelerator : Accelerator, optional
        ``TetWalk``, ``KdTree``, ``EmbreeBVH``, ``BruteForce``...; it is brought to this frame
        (``update(mesh)``) when it was built for another one.  Default: a ``TetWalk``.
    precision : {"float64", "float32"}
        The default walk's precision (pass ``TetWalk(mesh, precision=...)`` with an accelerator).
    cost_image : bool
        Also return the false-colour image of ``steps`` (fixed scale, ``cost_vmax``).
    start_tet : int, optional
        Where locating the eye starts (e.g. last frame's ``eye_tet``).
    step_cap : int, optional
        The default walk's tets per ray before a ray is stopped and counted (default
        ``accel.tetwalk.DEFAULT_STEP_CAP``).  A camera ray the coverage cull keeps that misses
        walks on to the domain boundary (no early exit): with a small cap it may count as a
        step-cap hit.
    cost_vmax : float
        Top of the cost colour scale.
    options : WalkOptions, optional
        Measurement switches: ``coverage`` (the camera coverage cull, for every accelerator)
        and the default walk's own (tile prefixes, k-DOP, early exit, float32 fallback,
        packets).  No switch changes the image, depths or faces.

    Returns
    -------
    RenderResult

    Raises
    ------
    ValueError
        The eye lies outside the domain, or bad arguments.
    """
    t_start = time.perf_counter()
    opts = DEFAULT_OPTIONS if options is None else options
    acc = _accelerator_for(mesh, accelerator, precision, step_cap, options)
    light = _as_light(light, camera)
    timings = {"update": 0.0, "locate": 0.0, "coverage": 0.0, "tile_prefix": 0.0,
               "primary": 0.0, "shadow": 0.0, "shade": 0.0, "float32_check": 0.0}
    if acc.mesh is not mesh:
        acc.update(mesh)
        timings["update"] = acc.timings.get("update", 0.0)
    h, w = camera.shape
    n = h * w
    # tile order: neighbouring rays trace the same cells one after another, and the kernels
    # read and write their arrays in order; every per-ray array stays in it until the shading
    # writes the pixels
    order = tile_order_writable(h, w)
    dirs = camera.directions(order)
    view = camera_view(mesh, camera, acc.coverage_precision(), start_tet, opts.coverage)
    timings.update(view.seconds)
    rays = CameraRays(camera=camera, eye=np.asarray(camera.eye, np.float64), directions=dirs,
                      order=order, covered=view.covered, active_tiles=view.active_tiles,
                      eye_tet=view.eye_tet, eye_clear=view.eye_clear)
    t0 = time.perf_counter()
    hits = acc.trace_camera(rays)
    timings["primary"] = time.perf_counter() - t0
    timings.update(hits.extra.get("timings", {}))
    t0 = time.perf_counter()
    normals, ldir, lit = _surface_terms(hits, mesh, dirs, light)
    timings["shade"] += time.perf_counter() - t0

    visible = shadow = None
    n_shadow = 0
    if shadows:
        visible = np.ones(n, dtype=bool)
        idx = np.flatnonzero(lit)  # in tile order, so neighbours trace the same cells
        n_shadow = len(idx)
        if n_shadow:
            t0 = time.perf_counter()
            vis, shadow = acc.trace_shadows(hits, idx, normals, light.position)
            timings["shadow"] = time.perf_counter() - t0
            visible[idx] = vis

    t0 = time.perf_counter()
    steps = hits.cost if hits.cost is not None else np.full(n, -1, np.int32)
    rgb, t, face, steps, shadowed = _shade_to_pixels(order, hits.face, normals, ldir, lit,
                                                     visible, mesh, light, hits.t, steps)
    cost = None
    if cost_image and hits.cost is not None:
        cost = cost_to_rgb(steps.reshape(h, w), cost_vmax)
    timings["shade"] += time.perf_counter() - t0

    counters = _counters(acc, hits, shadow, n_shadow, view, n)
    lost = counters["primary_lost"] + counters["shadow_lost"]
    capped = counters["primary_step_cap_hits"] + counters["shadow_step_cap_hits"]
    return RenderResult(
        image=rgb.reshape(h, w, 3), depth=t.reshape(h, w), face=face.reshape(h, w),
        steps=steps.reshape(h, w), lost=lost, step_cap_hits=capped,
        seconds=time.perf_counter() - t_start, cost=cost,
        shadowed=None if shadowed is None else shadowed.reshape(h, w), timings=timings,
        counters=counters, eye_tet=view.eye_tet)

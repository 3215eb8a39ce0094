"""Render a frame: camera rays, the tet walk (or another accelerator), Lambert shading, shadows.

Every renderer takes its rays from :class:`deformtet.Camera` and is shaded by the same code, so
the tet walk, the kd-tree and Embree produce pixel-comparable images (same ``face`` indices into
``mesh.surface_faces``).

Shadow rays of the walk start in the tet on the near side of the hit face (the tet the primary
ray was in when it crossed the constrained face), entering it through that face: no point
location, and the ray cannot re-hit its own face. Other accelerators start shadow rays at the hit
point offset along the normal by ``SHADOW_OFFSET_REL`` of the domain diagonal.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import _walk_kernels as _k
from .colormap import DEFAULT_COST_MAX, cost_to_rgb
from .trace import _check_precision, _points, _topology, _trace_prepared, locate

#: Offset of shadow-ray origins for accelerators without ray connectivity (kd-tree, Embree),
#: relative to the domain diagonal.
SHADOW_OFFSET_REL = 1e-7
AMBIENT = 0.15
BACKGROUND = np.array([38, 41, 54], dtype=np.uint8)
SURFACE_RGB = np.array([0.85, 0.78, 0.62])


@dataclass
class RenderResult:
    """One rendered frame.

    Attributes
    ----------
    image : (h, w, 3) uint8
    depth : (h, w) float64
        Hit distance along the (unit) ray, inf for a miss.
    face : (h, w) int64
        Index into ``mesh.surface_faces``, -1 for a miss.
    steps : (h, w) int32
        Tets visited per primary ray (kd-tree: nodes visited; Embree: 0).
    lost : int
        Primary and shadow rays the walk lost (counted, reported as misses).
    step_cap_hits : int
    seconds : float
        Wall time of tracing and shading (primary + shadow rays), excluding compilation.
    trace_seconds : float
        Wall time of the primary-ray trace alone.
    cost : (h, w, 3) uint8 or None
        False-colour image of ``steps`` on the fixed scale (when requested).
    """

    image: np.ndarray
    depth: np.ndarray
    face: np.ndarray
    steps: np.ndarray
    lost: int
    step_cap_hits: int
    seconds: float
    trace_seconds: float = 0.0
    cost: np.ndarray | None = None


def _face_normals(points, faces):
    p = points[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def shade(points, surface_faces, origins, directions, t, face, light, visible):
    """Lambert shading with a point light (two-sided), as RGB floats in [0, 1].

    Parameters
    ----------
    points : (n, 3) float64
    surface_faces : (f, 3) int
    origins, directions : (r, 3) float64
    t : (r,) float64
    face : (r,) int64, -1 = miss
    light : (3,) float64
    visible : (r,) bool
        The light is visible from the hit point.

    Returns
    -------
    (r, 3) float64, NaN for misses (the caller paints the background).
    """
    out = np.full((len(face), 3), np.nan)
    hit = face >= 0
    if not hit.any():
        return out
    n = _face_normals(points, surface_faces[face[hit]])
    d = directions[hit]
    flip = np.einsum("ij,ij->i", n, d) > 0
    n[flip] = -n[flip]
    p = origins[hit] + t[hit, None] * d
    lv = light[None, :] - p
    lv /= np.maximum(np.linalg.norm(lv, axis=1, keepdims=True), 1e-300)
    lam = np.clip(np.einsum("ij,ij->i", n, lv), 0.0, 1.0) * visible[hit]
    out[hit] = SURFACE_RGB[None, :] * (AMBIENT + (1.0 - AMBIENT) * lam[:, None])
    return out


def _to_image(rgb, h, w):
    img = np.empty((h * w, 3), dtype=np.uint8)
    miss = np.isnan(rgb[:, 0])
    img[miss] = BACKGROUND
    img[~miss] = np.clip(rgb[~miss] * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return img.reshape(h, w, 3)


def _light_side(points, surface_faces, directions, face, light, p):
    """Hit points whose light lies on the same side of the hit face as the viewer."""
    n = _face_normals(points, surface_faces[face])
    s_view = np.einsum("ij,ij->i", n, -directions)
    s_light = np.einsum("ij,ij->i", n, light[None, :] - p)
    return (s_view * s_light) > 0


_START_HINT: dict = {}


def render(mesh, camera, *, light=None, shadows: bool = True, precision: str = "float64",
           accelerator=None, cost_image: bool = False, cost_max: float = DEFAULT_COST_MAX,
           start_tet: int | None = None) -> RenderResult:
    """Render one frame of ``mesh`` (at its current points) seen by ``camera``.

    Parameters
    ----------
    mesh : TetMesh
    camera : Camera
    light : (3,) float, optional
        Point-light position (default: at the eye).
    shadows : bool
    precision : {"float64", "float32"}
        Precision of the tet walk (ignored with ``accelerator``).
    accelerator : object, optional
        Anything with ``intersect(origins, directions, t_max=None) -> (t, face)`` over
        ``mesh.surface_faces`` at the current points (a KdTree, an EmbreeScene); used instead of
        the walk for primary and shadow rays.
    cost_image : bool
        Also return the false-colour image of tets (or kd nodes) visited per ray.
    start_tet : int, optional
        Where the walk locating the eye starts (default: the tet found for the last frame).

    Returns
    -------
    RenderResult
    """
    h, w = camera.height, camera.width
    o, d = camera.rays()
    light = camera.eye if light is None else np.asarray(light, dtype=np.float64).reshape(3)
    if accelerator is not None:
        return _render_accel(mesh, camera, o, d, light, shadows, accelerator, cost_image,
                             cost_max)
    precision = _check_precision(precision)
    topo = _topology(mesh)
    pts64 = _points(mesh, "float64")
    pts = pts64 if precision == "float64" else _points(mesh, "float32")
    hint = start_tet if start_tet is not None else _START_HINT.get(id(mesh.tets))
    if hint is None or not 0 <= hint < mesh.n_tets:
        hint = mesh.n_tets // 2
    eye_tet = int(locate(mesh, camera.eye, start=hint))
    _START_HINT[id(mesh.tets)] = eye_tet
    n = len(d)
    start = np.full(n, eye_tet, dtype=np.int64)
    t_start = time.perf_counter()
    r = _trace_prepared(topo, pts, precision, o, d, start, np.full(n, np.inf), 100_000)
    trace_s = r["seconds"]
    t, face = r["t"], r["face"]
    lost = int((r["status"] == _k.ST_LOST).sum())
    cap = int((r["status"] == _k.ST_CAP).sum())
    visible = np.ones(n, dtype=bool)
    hit = np.flatnonzero(face >= 0)
    if shadows and len(hit):
        p = o[hit] + t[hit, None] * d[hit]
        lit_side = _light_side(mesh.points, mesh.surface_faces, d[hit], face[hit], light, p)
        visible[hit] = lit_side
        idx = hit[lit_side]
        if len(idx):
            sp = p[lit_side]
            sd = light[None, :] - sp
            dist = np.linalg.norm(sd, axis=1)
            sd /= dist[:, None]
            rs = _trace_prepared(topo, pts, precision, np.ascontiguousarray(sp),
                                 np.ascontiguousarray(sd), r["tet"][idx].astype(np.int64),
                                 dist, 100_000, start_face=r["lface"][idx].astype(np.int8),
                                 ignore_tri=face[idx].astype(np.int64))
            visible[idx] = rs["face"] < 0
            lost += int((rs["status"] == _k.ST_LOST).sum())
            cap += int((rs["status"] == _k.ST_CAP).sum())
    rgb = shade(mesh.points, mesh.surface_faces, o, d, t, face, light, visible)
    image = _to_image(rgb, h, w)
    seconds = time.perf_counter() - t_start
    steps = r["steps"].reshape(h, w)
    return RenderResult(image, t.reshape(h, w), face.reshape(h, w), steps, lost, cap,
                        seconds, trace_s,
                        cost_to_rgb(steps, cost_max) if cost_image else None)


def _render_accel(mesh, camera, o, d, light, shadows, acc, cost_image, cost_max):
    h, w = camera.height, camera.width
    t_start = time.perf_counter()
    stats = None
    try:
        t, face, stats = acc.intersect(o, d, return_stats=True)
    except TypeError:
        t, face = acc.intersect(o, d)
    trace_s = time.perf_counter() - t_start
    face = np.asarray(face, dtype=np.int64)
    n = len(d)
    visible = np.ones(n, dtype=bool)
    hit = np.flatnonzero(face >= 0)
    if shadows and len(hit):
        p = o[hit] + t[hit, None] * d[hit]
        lit_side = _light_side(mesh.points, mesh.surface_faces, d[hit], face[hit], light, p)
        visible[hit] = lit_side
        idx = hit[lit_side]
        if len(idx):
            lo, hi = mesh.points.min(axis=0), mesh.points.max(axis=0)
            eps = SHADOW_OFFSET_REL * float(np.linalg.norm(hi - lo))
            nrm = _face_normals(mesh.points, mesh.surface_faces[face[idx]])
            sp = p[lit_side]
            side = np.sign(np.einsum("ij,ij->i", nrm, light[None, :] - sp))[:, None]
            sp = sp + eps * side * nrm
            sd = light[None, :] - sp
            dist = np.linalg.norm(sd, axis=1)
            sd /= dist[:, None]
            ts, fs = acc.intersect(np.ascontiguousarray(sp), np.ascontiguousarray(sd), dist)
            visible[idx] = np.asarray(fs) < 0
    rgb = shade(mesh.points, mesh.surface_faces, o, d, t, face, light, visible)
    image = _to_image(rgb, h, w)
    seconds = time.perf_counter() - t_start
    nodes = getattr(stats, "nodes", None)
    steps = (np.zeros(n, np.int32) if nodes is None else np.asarray(nodes, np.int32)).reshape(h, w)
    return RenderResult(image, np.asarray(t, dtype=np.float64).reshape(h, w), face.reshape(h, w),
                        steps, 0, 0, seconds, trace_s,
                        cost_to_rgb(steps, cost_max) if cost_image else None)

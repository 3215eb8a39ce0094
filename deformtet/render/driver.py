"""Render a TetMesh frame: camera rays, the tet walk (or any accelerator), Lambert shading with a
point light and shadow rays, and the false-colour cost image.

Shading lives in :func:`shade` so that every accelerator (kd-tree, Embree) renders with exactly
the same camera, light and shading: ``render(mesh, camera, accelerator=tree)`` only swaps the ray
queries.

Shadow rays of the tet walk exploit ray connectivity (Lagae and Dutre 2008, section 5): a shadow
ray starts in the tet on the near side of the hit face -- the tet the primary ray was in when it
reached the surface -- entering that tet through the hit face, so it needs no point location and
cannot hit its own face again.  Accelerators get the classic offset origin instead.
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import numpy as np

from . import _kernels as _sk
from ..accel import tetwalk as _trace
from ..accel._kernels.walk import ST_CAP, ST_LOST
from .colormap import DEFAULT_COST_VMAX, cost_to_rgb

#: Shadow-ray origins of the tet walk are moved inside the hit triangle so that no barycentric
#: coordinate is below this (a relative quantity of the triangle, not a distance): the origin
#: then projects strictly inside the hit face for every light direction but grazing ones.
SHADOW_BARY_MIN = 1e-7
#: Shadow-ray origins of other accelerators are offset along the normal by this fraction of the
#: domain diagonal (their ray/triangle tests need the offset to leave the surface).
SHADOW_OFFSET_REL_DIAG = 1e-7
#: Ambient fraction of the Lambert shading (lets shadowed surfaces show).
AMBIENT = 0.12
#: Miss colour (linear RGB).
BACKGROUND = (0.10, 0.11, 0.14)
#: Surface colours (linear RGB) by surface id 1, 2, ... (cycled).
PALETTE = ((0.80, 0.72, 0.60), (0.55, 0.70, 0.88), (0.62, 0.82, 0.55), (0.88, 0.55, 0.52),
           (0.75, 0.62, 0.85), (0.85, 0.80, 0.45))
#: Display gamma of the 8-bit images.
GAMMA = 2.2
_GAMMA_THRESHOLDS = _sk.encode_thresholds(GAMMA)  # the 8-bit encoding's steps, in linear values
_PALETTE = np.asarray(PALETTE, dtype=np.float64)
_BACKGROUND = np.asarray(BACKGROUND, dtype=np.float64)
#: The walk traces camera rays in square tiles of this many pixels (then restores row-major
#: order): rays of one parallel task then share the tets they visit (about 15% faster than
#: image rows on the Armadillo benchmark).
TILE = 16
#: Side of the pixel tiles whose rays share a walk prefix (``render(tile_prefix=True)``).
PREFIX_TILE = 8


def tile_order(height: int, width: int, tile: int = TILE) -> np.ndarray:
    """Permutation of row-major pixel indices into tile-major order (tiles row by row, pixels
    row by row inside a tile).  Read-only: cached per image shape (one per animation)."""
    return _tile_order(int(height), int(width), int(tile))


@functools.lru_cache(maxsize=8)
def _tile_order(height: int, width: int, tile: int) -> np.ndarray:
    i, j = np.divmod(np.arange(height * width), width)
    ti, tj = i // tile, j // tile
    n_tj = -(-width // tile)
    key = ((ti * n_tj + tj) * tile + (i % tile)) * tile + (j % tile)
    out = np.argsort(key, kind="stable")
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=8)
def _tile_order_writable(height: int, width: int) -> np.ndarray:
    """:func:`tile_order` as a writable int64 array (the kernels take plain arrays); private
    and cached, never written."""
    return np.array(tile_order(height, width), dtype=np.int64)


@functools.lru_cache(maxsize=8)
def _prefix_tile_of_ray(height: int, width: int) -> np.ndarray:
    """The prefix tile (``PREFIX_TILE``) of every ray in tile order.  Read-only, cached."""
    out = _tile_corners(height, width, PREFIX_TILE, pixels=True)[tile_order(height, width)]
    out.flags.writeable = False
    return out


def _shade_to_pixels(order, face, normals, ldir, lit, visible, mesh, light, t, steps):
    """:func:`shade` of a walk's rays in tile order (``order[k]`` is the pixel of ray k),
    written in pixel order with the depth, face, steps and the shadowed mask (lit and not
    visible; None when visible is None): (rgb, t, face, steps, shadowed)."""
    n = len(order)
    t = np.ascontiguousarray(t, np.float64)
    face = np.ascontiguousarray(face, np.int64)
    steps = np.ascontiguousarray(steps, np.int32)
    o_rgb, o_t, o_face, o_steps = (np.empty((n, 3), np.uint8), np.empty(n), np.empty(n, np.int64),
                                   np.empty(n, np.int32))
    o_sh = np.empty(n if visible is not None else 1, np.bool_)
    vis = np.zeros(1, np.bool_) if visible is None else np.ascontiguousarray(visible, np.bool_)
    _sk.shade_to_pixels(order, face, normals, ldir, lit, vis, visible is not None,
                        np.ascontiguousarray(mesh.surface_ids, np.int64), True, _PALETTE,
                        float(light.intensity), float(AMBIENT), _BACKGROUND, _GAMMA_THRESHOLDS, t,
                        steps, o_rgb, o_t, o_face, o_steps, o_sh)
    return o_rgb, o_t, o_face, o_steps, (None if visible is None else o_sh)


@functools.lru_cache(maxsize=8)
def _corner_rows(n_tiles: int) -> np.ndarray:
    """(n_tiles, 4) int64 0, 1, ..., 4 n_tiles - 1: the rows of the tiles' corner directions
    when they are made in ``_tile_corners`` order.  Read-only, cached."""
    out = np.arange(4 * n_tiles, dtype=np.int64).reshape(n_tiles, 4)
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=16)
def _tile_corners(height: int, width: int, tile: int = TILE, pixels: bool = False):
    """(nt, 4) int64 row-major indices of each tile's corner pixels, tiles numbered row by row
    as in :func:`tile_order`; with ``pixels``, (n,) int64 the tile of each pixel instead.
    Read-only, cached."""
    n_ti, n_tj = -(-height // tile), -(-width // tile)
    if pixels:
        i, j = np.divmod(np.arange(height * width), width)
        out = ((i // tile) * n_tj + j // tile).astype(np.int64)
    else:
        ti, tj = np.divmod(np.arange(n_ti * n_tj), n_tj)
        r0, c0 = ti * tile, tj * tile
        r1, c1 = np.minimum(r0 + tile, height) - 1, np.minimum(c0 + tile, width) - 1
        out = np.stack([r0 * width + c0, r0 * width + c1, r1 * width + c0, r1 * width + c1],
                       axis=1).astype(np.int64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class PointLight:
    """A point light.

    Parameters
    ----------
    position : (3,) float64
    intensity : float
        Scale of the Lambert term (no distance fall-off: the images stay comparable when the
        light moves).
    """

    position: np.ndarray
    intensity: float = 1.0

    def __post_init__(self):
        p = np.asarray(self.position, dtype=np.float64)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"light position must be a finite 3-vector, got {self.position!r}")
        if not np.isfinite(self.intensity) or self.intensity < 0:
            raise ValueError(f"light intensity must be >= 0, got {self.intensity!r}")
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "intensity", float(self.intensity))


def default_light(camera) -> PointLight:
    """Above, right of and behind the eye: ``eye + 0.5 d (up + right / 2 - forward)``, d the eye
    to target distance."""
    fwd, right, up = camera.basis
    dist = float(np.linalg.norm(camera.target - camera.eye))
    return PointLight(camera.eye + 0.5 * dist * (up + 0.5 * right - fwd))


def _as_light(light, camera) -> PointLight:
    if light is None:
        return default_light(camera)
    if isinstance(light, PointLight):
        return light
    return PointLight(light)


@dataclass(frozen=True)
class RenderResult:
    """One rendered frame.

    Attributes
    ----------
    image : (h, w, 3) uint8
    depth : (h, w) float64
        Distance to the hit, inf for a miss.
    face : (h, w) int64
        Index into ``mesh.surface().faces``, -1 for a miss.
    steps : (h, w) int32
        Tets visited by each primary ray (for an accelerator: the nodes it reports visiting, or
        -1 when it reports none).
    lost : int
        Lost rays (primary and shadow); a lost primary ray is drawn as a miss, a lost shadow ray
        as lit.
    step_cap_hits : int
        Rays stopped by the step cap (primary and shadow), drawn likewise.
    seconds : float
        Wall time of the whole render (location, primary rays, shadow rays, shading).
    cost : (h, w, 3) uint8 or None
        ``cost_to_rgb(steps)`` when ``cost_image=True`` (None if the accelerator reports no
        counters).
    shadowed : (h, w) bool or None
        The hit point faces the light but a shadow ray found an occluder (None without
        shadows).
    timings : dict
        Seconds of ``locate``, ``coverage`` (the camera coverage cull's projection of the
        constrained triangles), ``tile_prefix`` (the tiles' shared walk prefixes), ``primary``,
        ``shadow``, ``shade`` and ``float32_check`` (with float32: the per-frame check,
        including copying the points in walk order).
    counters : dict
        ``primary_lost``, ``primary_step_cap_hits``, ``shadow_lost``, ``shadow_step_cap_hits``
        (after the float64 retry), ``start_searches``, ``shadow_rays``, ``shadow_steps`` (total
        tets visited by shadow rays), ``float32_retried`` (float32 rays, primary and shadow,
        that ended lost or at the step cap and were traced again in float64),
        ``precision_used`` (``"float64"`` when float32 was asked for but the frame failed
        :func:`deformtet.trace.check_float32`; ``"accelerator"`` with an accelerator),
        ``precision_reason`` (why, or ''), ``origin_on_surface`` (primary rays continued past
        a surface triangle through the eye), ``coverage_culled`` (primary rays whose pixel no
        constrained triangle's projection covers: misses with 0 tets visited, see
        ``coverage``), ``kdop_culled`` (without the coverage cull: primary rays missing the
        k-DOP bound of the surfaces, misses with 0 tets visited, see
        :func:`deformtet.trace.kdop_bounds`), ``tile_prefix_steps`` (primary-ray steps walked
        once per tile instead of once per ray, see ``tile_prefix``).
    eye_tet : int or None
        Mesh tet containing the eye (walk only): pass it as ``start_tet`` next frame.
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


# ----------------------------------------------------------------------------- shading
def facing_normals(points, faces, face, directions) -> np.ndarray:
    """Unit normals of the hit triangles, flipped to face the incoming rays.

    Parameters
    ----------
    points : (n, 3) float64
    faces : (f, 3) int
    face : (r,) int64
        Hit triangle per ray, -1 for a miss (its normal is 0).
    directions : (r, 3) float64

    Returns
    -------
    (r, 3) float64
    """
    face = np.ascontiguousarray(face, dtype=np.int64)
    out = np.empty((len(face), 3))
    _sk.facing_normals(np.ascontiguousarray(points, dtype=np.float64),
                       np.ascontiguousarray(faces, dtype=np.int64), face,
                       np.ascontiguousarray(directions, dtype=np.float64), out)
    return out


def light_directions(hit_points, light: PointLight):
    """(unit directions to the light (r, 3), distances (r,))."""
    p = np.ascontiguousarray(hit_points, dtype=np.float64).reshape(-1, 3)
    ldir = np.empty_like(p)
    dist = np.empty(len(p))
    _sk.light_directions(p, np.asarray(light.position, dtype=np.float64), ldir, dist)
    return ldir, dist


def shade(face, normals, light_dirs, visible, *, surface_ids=None, light_intensity=1.0,
          ambient=AMBIENT, background=BACKGROUND) -> np.ndarray:
    """Lambert shading with a point light, the same for every renderer.

    Parameters
    ----------
    face : (r,) int64
        Hit triangle per ray, -1 for a miss (drawn in ``background``).
    normals : (r, 3) float64
        Unit normals facing the viewer (:func:`facing_normals`).
    light_dirs : (r, 3) float64
        Unit directions from the hit points to the light (:func:`light_directions`).
    visible : (r,) bool or None
        The light is not occluded (shadow rays); None: no shadows.
    surface_ids : (f,) int, optional
        Surface (1-based) of each triangle, selecting the colour from ``PALETTE``.
    light_intensity, ambient : float
    background : (3,) float
        Linear RGB of a miss.

    Returns
    -------
    (r, 3) uint8
        ``albedo * (ambient + (1 - ambient) * intensity * max(0, n . l) * visible)``, clipped to
        [0, 1] and gamma-encoded (``GAMMA``).
    """
    face = np.ascontiguousarray(face, dtype=np.int64)
    out = np.empty((len(face), 3), dtype=np.uint8)
    vis = (np.zeros(1, dtype=np.bool_) if visible is None
           else np.ascontiguousarray(visible, dtype=np.bool_))
    sid = (np.zeros(1, dtype=np.int64) if surface_ids is None
           else np.ascontiguousarray(surface_ids, dtype=np.int64))
    _sk.shade(face, np.ascontiguousarray(normals, dtype=np.float64),
              np.ascontiguousarray(light_dirs, dtype=np.float64), vis, visible is not None, sid,
              surface_ids is not None, _PALETTE,
              float(light_intensity), float(ambient), np.asarray(background, dtype=np.float64),
              _GAMMA_THRESHOLDS, out)
    return out


# ----------------------------------------------------------------------------- render
def _call_accelerator(acc, origins, directions, t_max=None, stats=False):
    """(t, face, nodes or None) from any accelerator; counters when it can return them."""
    if stats:
        try:
            t, face, counters = acc.intersect(origins, directions, t_max, return_stats=True)
            nodes = getattr(counters, "nodes", None)
            return np.asarray(t, np.float64), np.asarray(face, np.int64), nodes
        except TypeError:
            pass
    t, face = acc.intersect(origins, directions, t_max)
    return np.asarray(t, np.float64), np.asarray(face, np.int64), None


def render(mesh, camera, *, light=None, shadows=True, precision="float64", accelerator=None,
           cost_image=False, start_tet=None, step_cap=None,
           cost_vmax=DEFAULT_COST_VMAX, fallback=True, tile_prefix=True,
           coverage=True) -> RenderResult:
    """Render one frame of ``mesh`` seen by ``camera``.

    Parameters
    ----------
    mesh : TetMesh
    camera : Camera
    light : PointLight or (3,) float64, optional
        Point light; default :func:`default_light`.
    shadows : bool
        Trace shadow rays.
    precision : {"float64", "float32"}
        Precision of the tet walk (ignored with an accelerator).
    accelerator : object, optional
        Anything with ``intersect(origins, directions, t_max=None) -> (t, face)`` over
        ``mesh.surface().faces`` (kd-tree, Embree, :class:`deformtet.trace.TetWalk`); used
        instead of the tet walk for primary and shadow rays.  If it accepts
        ``return_stats=True`` and returns counters with ``nodes``, those become ``steps``.
    cost_image : bool
        Also return the false-colour image of ``steps`` (fixed scale, ``cost_vmax``).
    start_tet : int, optional
        Where locating the eye starts (e.g. last frame's ``eye_tet``).
    step_cap : int, optional
        Tets per ray before a ray is stopped and counted (default ``trace.DEFAULT_STEP_CAP``).
        With the coverage cull, a camera ray it keeps that misses walks on to the domain
        boundary (no early exit), and so does one with ``coverage=False`` when the eye lies
        outside the constrained faces' k-DOP (the k-DOP cull then replaces the early exit):
        with a small cap such a ray may count as a step-cap hit.
    cost_vmax : float
        Top of the cost colour scale.
    fallback : {True, False, "rays"}
        With float32: trace the frame in float64 when :func:`deformtet.trace.check_float32`
        fails (``counters["precision_used"]``), and trace rays that end lost or at the step cap
        again in float64 from their start (``counters["float32_retried"]``).  ``"rays"`` only
        retries rays; False gives the raw float32 walk (both for measurements).
    tile_prefix : bool, default True
        float64 walk: the tets that every camera ray of an 8 x 8 pixel tile (``PREFIX_TILE``)
        walks in common (each step certified for the tile's whole cone of rays) are walked once
        per tile; the rays start their own walks where the tile's rays part
        (``counters["tile_prefix_steps"]``, included in ``steps``).  The results are the same;
        False walks every ray from the eye (for measurements and tests).
    coverage : bool, default True
        Walk only the camera rays whose pixel centre lies within a margin of the projection of
        a constrained triangle (:func:`deformtet.trace.camera_coverage`, once per frame); the
        others cannot hit anything and are misses with 0 tets visited
        (``counters["coverage_culled"]``); the k-DOP ray cull, which it subsumes, is then not
        run, nor the early exit beyond the surfaces' box (the rays kept almost all hit; one that
        misses walks on to the domain boundary, its tets counted in ``steps``).  The margin
        exceeds every rounding of the walk, so the images, depths and faces are the same; False
        walks every ray (for measurements and tests), with the k-DOP ray cull
        (``counters["kdop_culled"]``), and with the early exit only when the eye lies inside
        the k-DOP (see :func:`deformtet.trace.intersect`'s ``early_exit``).  No ray is culled
        when a triangle reaches the eye's plane.

    Returns
    -------
    RenderResult

    Raises
    ------
    ValueError
        The eye lies outside the domain, or bad arguments.
    """
    t_start = time.perf_counter()
    precision = _trace._check_precision(precision)
    fallback = _trace._check_fallback(fallback)
    light = _as_light(light, camera)
    h, w = camera.shape
    n = h * w
    timings = {"locate": 0.0, "coverage": 0.0, "tile_prefix": 0.0, "primary": 0.0,
               "shadow": 0.0, "shade": 0.0, "float32_check": 0.0}
    counters = {"primary_lost": 0, "primary_step_cap_hits": 0, "shadow_lost": 0,
                "shadow_step_cap_hits": 0, "start_searches": 0, "shadow_rays": 0,
                "shadow_steps": 0, "float32_retried": 0,
                "precision_used": precision if accelerator is None else "accelerator",
                "precision_reason": "", "origin_on_surface": 0, "kdop_culled": 0,
                "coverage_culled": 0, "tile_prefix_steps": 0}
    eye_tet = None
    cap = _trace.DEFAULT_STEP_CAP if step_cap is None else int(step_cap)

    if accelerator is None:
        topo = _trace._topology(mesh)
        t0 = time.perf_counter()
        pts64, pts, used, reason = _trace._frame_points(topo, mesh, precision, fallback)
        counters["precision_used"] = used
        counters["precision_reason"] = reason
        if precision == "float32":
            timings["float32_check"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        _, eye_l = _trace._start_tets(topo, pts64, camera.eye[None, :], start_tet)
        eye_tet = int(topo.tet_new2old[eye_l[0]])
        timings["locate"] = time.perf_counter() - t0
        cull = None  # the early-exit masks beyond the surfaces' k-DOP, once a trace needs them
        # the rays in tile order: neighbouring rays walk the same tets one after another, and the
        # kernel reads and writes its arrays in order (scattered writes cost 11% of the trace);
        # every per-ray array stays in tile order until the results are put back in pixel order
        order = _tile_order_writable(h, w)
        dirs = camera.directions(order)
        start = np.full(1, eye_l[0], dtype=np.int64)  # every camera ray starts in the eye's tet
        cov = None
        active = None
        # an eye inside its tet, clear of its faces by far more than any rounding, lies on no
        # constrained face: no float64 camera ray hits a surface at its origin (nothing to
        # continue; the float32 walk's rounded eye may lie exactly in a triangle's plane, and
        # the continuation runs for it)
        clear = _trace._eye_clear_of_its_tet(topo, pts64, eye_l[0], camera.eye, used)
        if coverage:  # the rays no constrained triangle can be hit by are not walked
            t0 = time.perf_counter()
            # in the rays' (tile) order, and (for the prefixes) the tiles holding a marked
            # pixel: tiles with no walked ray get no prefix
            pt = PREFIX_TILE if used == "float64" and tile_prefix else 0
            cov = _trace._frame_coverage(topo, mesh, pts64, eye_l[0], camera, used, clear,
                                         tile=TILE, prefix_tile=pt)
            if pt:
                cov, active = cov
            if cov is not None:
                counters["coverage_culled"] = int(n - np.count_nonzero(cov))
            timings["coverage"] = time.perf_counter() - t0
        # the rays the coverage cull keeps almost all hit: the early exit beyond the surfaces'
        # k-DOP would only cost them its test (3-5% of the trace); without the coverage cull,
        # the k-DOP ray cull replaces it when the eye is outside the k-DOP
        # (trace._kdop_replaces_masks); the shadow rays keep it
        hull = None
        if cov is None:
            hull = _trace.kdop_bounds(topo, pts, used, camera.eye[None, :])
            walk_cull = _trace._default_cull(topo, pts, n, hull, camera.eye[None, :])
            if len(walk_cull):
                cull = walk_cull
        else:
            walk_cull = _trace._no_cull(topo)
        prefix = None
        if used == "float64" and tile_prefix:
            # the tets every ray of a tile walks in common, certified once per tile
            t0 = time.perf_counter()
            # the tiles' corner rays made directly (the same values as their rows of dirs,
            # which a gather would read from scattered cache lines)
            corners = _tile_corners(h, w, PREFIX_TILE)
            prefix = _trace.tile_prefixes(topo, pts, camera.eye, eye_l[0],
                                          camera.directions(corners.reshape(-1)),
                                          _corner_rows(len(corners)), w, PREFIX_TILE,
                                          walk_cull,
                                          tiles=_prefix_tile_of_ray(h, w), active=active)
            timings["tile_prefix"] = time.perf_counter() - t0
        r, retried, passed = _trace._trace_rays_full(
            topo, pts64, pts, used, bool(fallback), np.ascontiguousarray(camera.eye[None, :]),
            dirs, start, _trace._constant_rays(n, np.inf, np.float64), cap,
            pass_origin=not (clear and used == "float64"),
            cull=walk_cull,
            prefix=prefix, coverage=cov,
            hull=hull if cov is None else False)  # the coverage cull subsumes the k-DOP's
        counters["float32_retried"] = retried
        counters["origin_on_surface"] = passed
        timings["primary"] = r["seconds"]
        st = r["status"]
        counters["primary_lost"] = int((st == ST_LOST).sum())
        counters["primary_step_cap_hits"] = int((st == ST_CAP).sum())
        counters["start_searches"] = r["searched"]
        counters["kdop_culled"] = r["culled"]
        if prefix is not None:  # the rays the k-DOP culls never take their tile's prefix
            walked = np.bincount(_prefix_tile_of_ray(h, w)[r["steps"] > 0],
                                 minlength=len(prefix[0]))
            counters["tile_prefix_steps"] = int(walked @ prefix[0][:, 2])
        t, face, steps = r["t"], r["face"], r["steps"]
        # normals, light directions and the lit mask in one pass, the hit points from the
        # walk's barycentrics (inside the hit triangle)
        t0 = time.perf_counter()
        normals, ldir, lit = np.empty((n, 3)), np.empty((n, 3)), np.empty(n, np.bool_)
        _sk.surface_terms(face, r["bary"], r["vid"], pts64,
                          np.ascontiguousarray(mesh.points, np.float64),
                          np.ascontiguousarray(mesh.surface_faces, np.int64), dirs,
                          np.asarray(light.position, np.float64), normals, ldir, lit)
        timings["shade"] += time.perf_counter() - t0
    else:
        origins, dirs = camera.rays()
        t0 = time.perf_counter()
        t, face, nodes = _call_accelerator(accelerator, origins, dirs, None, stats=True)
        timings["primary"] = time.perf_counter() - t0
        steps = (np.full(n, -1, np.int32) if nodes is None
                 else np.asarray(nodes, dtype=np.int32))
        hit = face >= 0
        hitp = np.full((n, 3), np.nan)
        hitp[hit] = origins[hit] + t[hit, None] * dirs[hit]
        t0 = time.perf_counter()
        normals = facing_normals(mesh.points, mesh.surface_faces, face, dirs)
        ldir, _ = light_directions(hitp, light)  # misses (NaN) get 0 directions
        lit = np.empty(n, dtype=np.bool_)
        _sk.lit_mask(np.ascontiguousarray(face, dtype=np.int64), normals, ldir, lit)
        timings["shade"] += time.perf_counter() - t0

    visible = None
    if shadows:
        visible = np.ones(n, dtype=bool)
        idx = np.flatnonzero(lit)  # (walk: in tile order, so neighbours walk the same tets)
        counters["shadow_rays"] = int(len(idx))
        if len(idx):
            if accelerator is None:
                # start on the hit face, in the tet the primary ray reached it from
                so = np.empty((len(idx), 3))
                sd = np.empty((len(idx), 3))
                sdist = np.empty(len(idx))
                _sk.shadow_starts(idx, r["bary"], r["vid"], pts64,
                                  np.asarray(light.position, dtype=np.float64),
                                  SHADOW_BARY_MIN, so, sd, sdist)
                sr, sretried, _ = _trace._trace_rays_full(
                    topo, pts64, pts, used, bool(fallback), so, sd, r["tet"][idx], sdist, cap,
                    start_face=r["lface"][idx].astype(np.int8), ignore_tri=face[idx],
                    pass_origin=False, cull=cull, hull=False)
                counters["float32_retried"] += sretried
                timings["shadow"] = sr["seconds"]
                sst = sr["status"]
                counters["shadow_lost"] = int((sst == ST_LOST).sum())
                counters["shadow_step_cap_hits"] = int((sst == ST_CAP).sum())
                counters["start_searches"] += sr["searched"]
                counters["shadow_steps"] = int(sr["steps"].sum())
                visible[idx] = sr["face"] < 0
            else:
                lo, hi = mesh.bounds
                eps = SHADOW_OFFSET_REL_DIAG * float(np.linalg.norm(hi - lo))
                nl = normals[idx]
                so = hitp[idx] + eps * nl
                sd, sdist = light_directions(so, light)
                t0 = time.perf_counter()
                _, sface, _ = _call_accelerator(accelerator, so, sd, sdist, stats=False)
                timings["shadow"] = time.perf_counter() - t0
                visible[idx] = (sface < 0) | (sface == face[idx])

    t0 = time.perf_counter()
    if accelerator is None:  # shaded and put back from tile order in pixel order in one pass
        rgb, t, face, steps, shadowed = _shade_to_pixels(order, face, normals, ldir, lit, visible,
                                                         mesh, light, t, steps)
    else:
        rgb = shade(face, normals, ldir, visible, surface_ids=mesh.surface_ids,
                    light_intensity=light.intensity)
        shadowed = None if visible is None else lit & ~visible
    cost = None
    if cost_image and not (accelerator is not None and (steps < 0).all()):
        cost = cost_to_rgb(steps.reshape(h, w), cost_vmax)
    timings["shade"] += time.perf_counter() - t0

    lost = counters["primary_lost"] + counters["shadow_lost"]
    capped = counters["primary_step_cap_hits"] + counters["shadow_step_cap_hits"]
    return RenderResult(
        image=rgb.reshape(h, w, 3), depth=np.asarray(t, np.float64).reshape(h, w),
        face=np.asarray(face, np.int64).reshape(h, w),
        steps=np.asarray(steps, np.int32).reshape(h, w), lost=lost, step_cap_hits=capped,
        seconds=time.perf_counter() - t_start, cost=cost,
        shadowed=None if shadowed is None else shadowed.reshape(h, w), timings=timings,
        counters=counters, eye_tet=eye_tet)

"""Culls: deciding rays that cannot hit anything without tracing them.

- The camera coverage cull (:func:`camera_coverage`, :func:`camera_view`): a screen-space pass
  that projects every constrained triangle into the image and marks the pixels within a margin
  of a projection; an unmarked pixel's ray is a miss.  The render driver runs it for every
  accelerator.
- The k-DOP ray cull (:func:`kdop_bounds`): a ray whose half-line misses the 26-plane k-DOP of
  the constrained faces is a miss (the walk tests it per ray).
- The early-exit masks (:func:`cull_masks`): a walk beyond one of the k-DOP's planes, moving
  away from it, has nothing left to hit.
- Tile prefixes (:func:`tile_prefixes`): the tets every camera ray of an image tile walks in
  common, certified for the tile's whole cone of rays, walked once per tile.

Every margin exceeds the rounding of the walk's decisions, so a culled ray is a miss for the
walk too: the culls change no result, only the work.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numba
import numpy as np

from ._kernels import coverage as _ck
from ._kernels import kdop as _kk
from ._kernels import locate as _kl
from ._kernels import tiles as _kt
from .locate import origin_tets
from .tiles import PREFIX_TILE, TILE
from .topology import WalkLayout, layout

PRECISIONS = ("float64", "float32")

#: Widening of the k-DOP ray cull's slabs, relative to the scene's coordinate scale (see
#: :func:`kdop_bounds`): 2^-30 (about 1e-9) in float64, 2^-16 (about 1.5e-5) in float32, far
#: above the walk's rounding in either precision and far below anything that changes which
#: rays cull.
KDOP_MARGIN = {"float64": 2.0**-30, "float32": 2.0**-16}
#: Longest tile prefix (tets shared by a tile's rays from the eye; see :func:`tile_prefixes`).
TILE_PREFIX_MAX = 4096
#: The camera coverage cull's slack: this many times the walk's unit roundoff (2^-53 or 2^-24)
#: times the scene's largest coordinate, a 3D distance above every rounding of the walk's
#: vertices, origin and projections.
COVERAGE_SLACK = 128.0
#: At most this many threads share the coverage cull's triangles (each marks its own copy of
#: the image, which are then ORed: the scratch grows with the chunks).
COVERAGE_CHUNKS = 4
UNIT_ROUNDOFF = {"float64": 2.0**-53, "float32": 2.0**-24}

NO_MASKS = np.empty(0, np.uint32)
NO_KDOP = np.empty(0, np.float64)
_NO_FLAGS = np.empty(0, np.uint8)
_NO_MODES = np.empty(0, np.int8)


def check_precision(precision) -> str:
    """``precision`` as "float64" or "float32" (a dtype is accepted too)."""
    p = np.dtype(precision).name if not isinstance(precision, str) else precision
    if p not in PRECISIONS:
        raise ValueError(f"precision must be 'float64' or 'float32', got {precision!r}")
    return p


# ----------------------------------------------------------------------------- k-DOP and masks
def cull_masks(lay: WalkLayout, pts) -> np.ndarray:
    """(n_points,) uint32 early-exit masks per vertex for these points (layout order).

    Bit 2p (2p + 1) of a vertex's entry is set when it lies above (below) the slab p of the
    constrained faces' 26-plane k-DOP (directions ``_kernels.kdop._KDOP_DIRS``: p < 3 are the
    bounding box's axes), the slabs widened by ``_kernels.kdop.BOX_MARGIN`` of the largest
    coordinate (float32: ``BOX_MARGIN_F32``) so that no rounding can mark a face beyond that
    is not.  A face's bits are the AND of its three vertices': a walk entering a tet through a
    face with bit 2p (2p + 1) while moving away from that plane (or parallel to it) has nothing
    left to hit and ends as a miss.  The walk forms the face's bits from the ids of the face it
    enters through, so the per-frame cost is one pass over the vertices.
    """
    out = np.empty(len(pts), np.uint32)
    _kk._vertex_masks(pts, lay.surf_verts, out)
    return out


def kdop_bounds(lay: WalkLayout, pts, precision, origins) -> np.ndarray:
    """(26,) float64: the widened 26-plane k-DOP of the constrained faces (layout points pts),
    for the walk's k-DOP ray cull; empty when there is no constrained face.

    The slabs are widened by ``KDOP_MARGIN[precision]`` times the larger of the largest
    ``|x| + |y| + |z|`` over the constrained vertices and over the ray origins: far above the
    rounding of the walk's projections (2^-53 in float64, 2^-24 in float32, relative), so a
    culled ray passes far from every constrained face.
    """
    if len(lay.surf_verts) == 0:
        return NO_KDOP
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    oscale = float(np.abs(o).sum(axis=1).max()) if len(o) else 0.0
    out = np.empty(2 * _kk.N_KDOP, np.float64)
    _kk._kdop_bounds(pts, lay.surf_verts, KDOP_MARGIN[precision], oscale, out)
    return out


def kdop_replaces_masks(kdop, origins) -> bool:
    """Whether a trace with the k-DOP ray cull ``kdop`` (:func:`kdop_bounds`; empty: none) from
    origins (m, 3) leaves the early-exit masks out: when every ray shares one origin outside the
    k-DOP.  Such a ray either misses the k-DOP, and the cull decides it without a walk, or walks
    through it; the masks would then only save the steps from where it leaves the k-DOP to the
    domain boundary, which cost less than the masked step's extra test on the camera rays of
    ``bench/bench_walk.py`` (see ``docs/perf-log.md``).  An origin inside the k-DOP keeps them:
    the cull then decides nothing, and the masks are the only early exit.  (A floating-point
    test on the widened k-DOP: it only chooses an optimisation.)"""
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    if len(kdop) != 2 * _kk.N_KDOP or len(o) != 1:
        return False
    dots = _kk._KDOP_DIRS @ o[0]
    return bool(np.any(dots < kdop[:_kk.N_KDOP]) or np.any(dots > kdop[_kk.N_KDOP:]))


def default_masks(lay: WalkLayout, pts, n_rays, kdop, origins) -> np.ndarray:
    """The early-exit masks of a trace that leaves the choice to the walk: none when the k-DOP
    cull replaces them (:func:`kdop_replaces_masks`) or when the rays are too few to repay the
    pass over the vertices (fewer than 1/16 as many rays as points), else :func:`cull_masks`."""
    if kdop_replaces_masks(kdop, origins):
        return NO_MASKS
    return cull_masks(lay, pts) if 16 * n_rays >= len(pts) else NO_MASKS


# ----------------------------------------------------------------------------- tile prefixes
def tile_prefixes(lay: WalkLayout, pts, eye, eye_tet, corner_dirs, width, tile, masks,
                  tiles=None, active=None):
    """The walk prefixes shared per image tile by rays from one eye (float64 walk only).

    ``corner_dirs`` (4 nt, 3): the directions of each tile's four corner rays, tile by tile
    (tiles of ``tile`` x ``tile`` pixels, row by row, of an image ``width`` wide).  Every ray of
    a tile walks, from eye_tet (layout index), the tets its tile's cone certainly walks
    (``_kernels.tiles._tile_prefixes``), then its own.  tiles (n,) int64: the tile of each ray
    when the rays are not in pixel order.  active (nt,) uint8: 0 for the tiles none of whose
    rays is walked (the coverage cull), which get no prefix; None for every tile.  masks: the
    early-exit masks the rays will be traced with (:func:`cull_masks`), or empty for none (a
    prefix then never stops at a face where some ray of its tile would exit early).  Returns
    ((nt, 3) int64 (start tet, entry face, tets before it) per tile, (width, tile, tiles per
    row), tiles or empty): the walk kernels' ``prefix`` arguments.
    """
    nt = len(corner_dirs) // 4
    out = np.empty((nt, 3), np.int64)
    c = np.ascontiguousarray(corner_dirs, dtype=np.float64)
    act = _NO_FLAGS if active is None else np.ascontiguousarray(active, np.uint8)
    _kt._tile_prefixes(lay.rec, pts, float(eye[0]), float(eye[1]), float(eye[2]),
                       int(eye_tet), c, masks, act, TILE_PREFIX_MAX, out)
    tl = np.empty(0, np.int64) if tiles is None else np.ascontiguousarray(tiles, np.int64)
    return out, np.array([width, tile, -(-width // tile)], np.int64), tl


# ----------------------------------------------------------------------------- camera coverage
def eye_clear_of_its_tet(lay: WalkLayout, pts64, eye_tet, eye, precision) -> bool:
    """Whether the eye lies inside its tet (layout id) farther from every face than 16 times the
    coverage slack: then every camera ray starts in that tet without a start search, so every
    walk reaches its first constrained face from a tet of the eye's component, which the
    coverage modes assume.  The eye then lies on no constrained face, so no float64 camera ray
    hits a surface at its origin (the float32 walk's rounded eye may lie exactly in a
    triangle's plane)."""
    return bool(_kl._eye_clear(np.ascontiguousarray(pts64, dtype=np.float64), lay.rec,
                               int(eye_tet), np.ascontiguousarray(eye, dtype=np.float64),
                               16.0 * COVERAGE_SLACK * UNIT_ROUNDOFF[precision] * 2.0))


def camera_coverage(points, faces, camera, precision="float64", modes=None):
    """The pixels whose camera rays may hit one of the triangles: the camera coverage cull.

    Every triangle in front of the eye is projected into the image and the pixel centres within
    a margin of its projection are marked.  The margin exceeds every rounding between this test
    and the walk's decisions in ``precision`` (``_kernels.coverage._coverage``), so a ray whose
    pixel is not marked is a miss for the walk too.

    Parameters
    ----------
    points : (m, 3) float64
    faces : (k, 3) int64
        The constrained triangles (``mesh.surface_faces``).
    camera : deformtet.Camera
    precision : {"float64", "float32"}
        The walk's precision (float32 needs a wider margin).
    modes : (k,) int8, optional
        Which triangles a walk from the eye can reach, and from which side
        (``WalkLayout.coverage_modes``): a triangle reached only from the side the eye is not
        on (by more than the walk's rounding: ``_kernels.coverage._beyond``), such as the back
        faces of a closed surface seen from outside, or from no side, is left out.  None: every
        triangle counts.

    Returns
    -------
    (height * width,) uint8 or None
        1 for the pixels (row-major) whose rays may hit a triangle; None when a triangle reaches
        the eye's plane (its projection is unbounded), so that every ray must be traced.

    Raises
    ------
    ValueError
        Points not finite or not of shape (m, 3), faces not (k, 3) indices into them, or
        ``modes`` not one per face.
    """
    from .bruteforce import as_mesh

    precision = check_precision(precision)
    P, F = as_mesh(points, faces)
    if modes is not None and len(modes) != len(F):
        raise ValueError(f"modes has {len(modes)} entries for {len(F)} triangles")
    return coverage_mask(P, F, camera, precision, modes)


def coverage_mask(points, faces, camera, precision, modes=None, tile=0, prefix_tile=0,
                  chunks=None):
    """:func:`camera_coverage` without its input checks.  tile > 0: the mask in the order of
    ``tiles.tile_order(h, w, tile)`` instead of row-major; prefix_tile > 0 (a divisor of tile):
    also the flags of the prefix tiles holding a marked pixel, as :func:`tiles_covered` gives
    them: (mask, flags), or (None, None).  chunks: the number of per-thread images ORed
    (default: the threads, at most ``COVERAGE_CHUNKS``; any number gives the same mask)."""
    P = np.ascontiguousarray(points, dtype=np.float64)
    F = np.asarray(faces)
    if F.dtype not in (np.int32, np.int64):
        F = F.astype(np.int64)
    F = np.ascontiguousarray(F)
    h, w = camera.shape
    out = np.zeros(h * w, np.uint8)
    act = _NO_FLAGS
    if prefix_tile > 0:
        if tile <= 0 or tile % prefix_tile:
            raise ValueError(f"prefix tiles of {prefix_tile} pixels need ray tiles of a "
                             f"multiple of it, got {tile}")
        act = np.zeros(-(-h // prefix_tile) * -(-w // prefix_tile), np.uint8)
    if len(F) == 0:
        return (out, act) if prefix_tile > 0 else out
    eye = np.ascontiguousarray(camera.eye, dtype=np.float64)
    tan_y = float(np.tan(np.radians(camera.fov_deg) / 2.0))
    tan_x = tan_y * w / h
    basis = np.ascontiguousarray(np.stack(camera.basis))
    M = _NO_MODES if modes is None else np.ascontiguousarray(modes, np.int8)
    nch = (max(1, min(numba.get_num_threads(), COVERAGE_CHUNKS)) if chunks is None
           else int(chunks))
    if _ck._coverage(P, F, M, eye, basis, tan_x, tan_y, w, h,
                     COVERAGE_SLACK * UNIT_ROUNDOFF[precision], nch, int(tile),
                     int(prefix_tile), out, act):
        return (None, None) if prefix_tile > 0 else None
    return (out, act) if prefix_tile > 0 else out


def tiles_covered(mask, height, width, tile):
    """(nt,) uint8: 1 for the image tiles (``tile`` x ``tile`` pixels, row by row) holding a
    pixel of ``mask`` ((height * width,) uint8, row-major; :func:`camera_coverage`).  The render
    driver gets these flags from the coverage kernel itself (:func:`coverage_mask`); this is
    their reference, for tests and for row-major masks."""
    out = np.zeros(-(-height // tile) * -(-width // tile), np.uint8)
    _ck._tiles_covered(np.ascontiguousarray(mask, np.uint8), int(height), int(width), int(tile),
                       out)
    return out


@dataclass(frozen=True, eq=False)
class CameraView:
    """What the render driver knows of a frame's eye before any ray is traced.

    Attributes
    ----------
    eye_tet : int
        The mesh tet holding the eye.
    eye_layout_tet : int
        The same tet in the walk's layout.
    eye_clear : bool
        See :func:`eye_clear_of_its_tet`.
    covered : (n,) uint8 or None
        The coverage mask in tile order (None: nothing culled).
    active_tiles : (nt,) uint8 or None
        Per prefix tile: 1 when it holds a covered ray.
    seconds : dict
        ``locate`` and ``coverage``.
    """

    eye_tet: int
    eye_layout_tet: int
    eye_clear: bool
    covered: np.ndarray | None
    active_tiles: np.ndarray | None
    seconds: dict


def camera_view(mesh, camera, precision="float64", start_tet=None, coverage=True) -> CameraView:
    """Locate the eye and run the camera coverage cull of a frame, in the render driver's tile
    order (``tiles.TILE``), with the flags of the prefix tiles (``tiles.PREFIX_TILE``).

    The triangles a walk from the eye cannot reach first (``WalkLayout.coverage_modes``) are
    left out when the eye is clear of its tet's faces (:func:`eye_clear_of_its_tet`); those are
    misses for every exact ray tracer, since a ray from the eye reaches a triangle's side only
    through the tets of the eye's component.

    Parameters
    ----------
    mesh : TetMesh
    camera : Camera
    precision : {"float64", "float32"}
        The arithmetic the cull's margin must exceed (the float32 walk's, or float64).
    start_tet : int, optional
        Where locating the eye starts (e.g. last frame's eye tet).
    coverage : bool
        False: no cull (every ray traced).

    Raises
    ------
    ValueError
        The eye lies outside the domain.
    """
    lay = layout(mesh)
    pts64 = lay.points(mesh, "float64")
    t0 = time.perf_counter()
    _, eye_l = origin_tets(lay, pts64, np.asarray(camera.eye, np.float64)[None, :], start_tet)
    eye_l = int(eye_l[0])
    t1 = time.perf_counter()
    clear = eye_clear_of_its_tet(lay, pts64, eye_l, camera.eye, precision)
    covered = active = None
    if coverage:
        modes = lay.coverage_modes(eye_l) if clear else None
        covered, active = coverage_mask(mesh.points, mesh.surface_faces, camera, precision,
                                        modes, TILE, PREFIX_TILE)
    t2 = time.perf_counter()
    return CameraView(eye_tet=int(lay.tet_new2old[eye_l]), eye_layout_tet=eye_l,
                      eye_clear=clear, covered=covered, active_tiles=active,
                      seconds={"locate": t1 - t0, "coverage": t2 - t1})

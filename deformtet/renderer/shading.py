"""Shading, the same for every accelerator: Lambert with ambient under one point light, hard
shadows, gamma-encoded 8-bit colour.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _kernels as _sk

#: Ambient fraction of the Lambert shading (lets shadowed surfaces show).
AMBIENT = 0.12
#: Miss colour (linear RGB).
BACKGROUND = (0.10, 0.11, 0.14)
#: Surface colours (linear RGB) by surface id 1, 2, ... (cycled).
PALETTE = ((0.80, 0.72, 0.60), (0.55, 0.70, 0.88), (0.62, 0.82, 0.55), (0.88, 0.55, 0.52),
           (0.75, 0.62, 0.85), (0.85, 0.80, 0.45))
#: Display gamma of the 8-bit images.
GAMMA = 2.2
#: The 8-bit encoding's steps, in linear values.
GAMMA_THRESHOLDS = _sk.encode_thresholds(GAMMA)
PALETTE_ARRAY = np.asarray(PALETTE, dtype=np.float64)
BACKGROUND_ARRAY = np.asarray(BACKGROUND, dtype=np.float64)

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
              surface_ids is not None, PALETTE_ARRAY,
              float(light_intensity), float(ambient), np.asarray(background, dtype=np.float64),
              GAMMA_THRESHOLDS, out)
    return out

"""A pinhole camera: the one source of rays for every renderer."""
from __future__ import annotations

import math

import numpy as np

from .surfaces import InputError


class Camera:
    """Pinhole camera.

    Pixel (row i, col j) is sampled at its centre; row 0 is the top of the image.

    Parameters
    ----------
    eye : (3,) float
        Centre of projection (must lie inside the tetrahedralized domain for the walk).
    target : (3,) float
        Point the camera looks at.
    up : (3,) float
        Approximate up direction (must not be parallel to ``target - eye``).
    fov_deg : float
        Vertical field of view in degrees, in (0, 180).
    width, height : int
        Image size in pixels.
    """

    def __init__(self, eye, target, up=(0.0, 1.0, 0.0), fov_deg: float = 40.0,
                 width: int = 512, height: int = 512):
        self.eye = np.asarray(eye, dtype=np.float64).reshape(3)
        self.target = np.asarray(target, dtype=np.float64).reshape(3)
        self.up = np.asarray(up, dtype=np.float64).reshape(3)
        if not (np.isfinite(self.eye).all() and np.isfinite(self.target).all()
                and np.isfinite(self.up).all()):
            raise InputError("camera eye, target and up must be finite")
        if not 0.0 < float(fov_deg) < 180.0:
            raise InputError(f"fov_deg must be in (0, 180), got {fov_deg}")
        if int(width) < 1 or int(height) < 1:
            raise InputError(f"image size must be positive, got {width}x{height}")
        self.fov_deg = float(fov_deg)
        self.width = int(width)
        self.height = int(height)
        fwd = self.target - self.eye
        n = np.linalg.norm(fwd)
        if n == 0.0:
            raise InputError("camera eye and target coincide; give a target away from the eye")
        self.forward = fwd / n
        right = np.cross(self.forward, self.up)
        if np.linalg.norm(right) < 1e-12:
            raise InputError("camera up is parallel to the viewing direction; choose another up")
        self.right = right / np.linalg.norm(right)
        self.true_up = np.cross(self.right, self.forward)

    def rays(self):
        """Primary rays in row-major pixel order.

        Returns
        -------
        origins : (h*w, 3) float64
            All equal to ``eye``.
        directions : (h*w, 3) float64
            Unit vectors through the pixel centres.
        """
        h, w = self.height, self.width
        tan = math.tan(math.radians(self.fov_deg) / 2.0)
        aspect = w / h
        ys = (1.0 - 2.0 * (np.arange(h) + 0.5) / h) * tan
        xs = (2.0 * (np.arange(w) + 0.5) / w - 1.0) * tan * aspect
        d = (self.forward[None, None, :] + xs[None, :, None] * self.right[None, None, :]
             + ys[:, None, None] * self.true_up[None, None, :]).reshape(-1, 3)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(self.eye, d.shape).copy()
        return o, d

    def __repr__(self) -> str:
        return (f"Camera(eye={self.eye.tolist()}, target={self.target.tolist()}, "
                f"fov_deg={self.fov_deg}, {self.width}x{self.height})")

"""Pinhole camera: the one source of primary rays for every renderer.

The tet walk, the kd-tree and Embree all take their rays from :meth:`Camera.rays`, so their
images can be compared pixel by pixel.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import _kernels as _sk


def _vec3(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ValueError(f"{name} must be a finite 3-vector, got {v!r}")
    return a


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking from ``eye`` at ``target``.

    Parameters
    ----------
    eye, target : (3,) float64
    up : (3,) float64
        Approximate up direction (must not be parallel to the view direction).
    fov_deg : float
        Vertical field of view in degrees, in (0, 180).
    width, height : int
        Image size in pixels.

    Notes
    -----
    Pixel (row i, column j) is sampled at its centre; row 0 is the top of the image and column 0
    its left.  The ray through it has direction ``normalize(forward + x * right + y * up)`` with
    ``x = (2 (j + 1/2) / width - 1) * tan(fov/2) * width / height`` and
    ``y = (1 - 2 (i + 1/2) / height) * tan(fov/2)``, where ``forward``, ``right`` and ``up`` are
    the orthonormal camera axes (:attr:`basis`).
    """

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    fov_deg: float = 45.0
    width: int = 512
    height: int = 512

    def __post_init__(self):
        eye = _vec3(self.eye, "eye")
        target = _vec3(self.target, "target")
        up = _vec3(self.up, "up")
        if not np.any(eye != target):
            raise ValueError("eye and target coincide; put the target somewhere in front of the "
                             "eye")
        fwd = (target - eye) / np.linalg.norm(target - eye)
        right = np.cross(fwd, up)
        if np.linalg.norm(up) == 0 or np.linalg.norm(right) < 1e-9 * np.linalg.norm(up):
            raise ValueError(f"up {up.tolist()} is parallel to the view direction; pass another "
                             "up vector, e.g. up=(0, 0, 1)")
        fov = float(self.fov_deg)
        if not 0.0 < fov < 180.0:
            raise ValueError(f"fov_deg must lie in (0, 180), got {self.fov_deg!r}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if int(v) != v or int(v) < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        object.__setattr__(self, "eye", eye)
        object.__setattr__(self, "target", target)
        object.__setattr__(self, "up", up)
        object.__setattr__(self, "fov_deg", fov)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        # the basis, computed once (a frame asks for it several times; read-only arrays)
        right /= np.linalg.norm(right)
        upv = np.cross(right, fwd)
        for a in (fwd, right, upv):
            a.flags.writeable = False
        object.__setattr__(self, "_basis", (fwd, right, upv))

    @classmethod
    def framing(cls, points, direction=(0.0, 0.0, -1.0), *, up=(0.0, 1.0, 0.0), fov_deg=30.0,
                width=512, height=512, fill=1.0, inside=None) -> "Camera":
        """A camera looking along ``direction`` whose view the points' bounding box fills.

        Parameters
        ----------
        points : (n, 3) float64
        direction : (3,) float64
            View direction (eye to target).
        fill : float
            How much of the view the points span: 1.0 puts the outermost point on the image
            border, larger values zoom in (cropping the points), smaller ones leave a margin.
        inside : TetMesh or (2, 3) float64, optional
            Keep the eye inside this mesh's domain (or this box), where every ray origin of the
            tet walk must be: when the framing distance would put the eye outside, the eye
            moves in along the view direction (1% of the box's diagonal inside it, and inside
            a tet of a deformed mesh, whose domain is not its bounding box) and the field of
            view widens (up to 170 degrees) so that the points still fill it.

        Raises
        ------
        ValueError
            The points are empty or not finite, ``up`` is parallel to ``direction``, or the
            eye cannot be inside ``inside`` in front of the points.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        d = _vec3(direction, "direction")
        d = d / np.linalg.norm(d)
        up_ = _vec3(up, "up")
        right = np.cross(d, up_)
        if np.linalg.norm(right) < 1e-9:
            raise ValueError("up is parallel to direction; pass another up vector")
        right /= np.linalg.norm(right)
        upv = np.cross(right, d)
        lo, hi = p.min(axis=0), p.max(axis=0)
        center = 0.5 * (lo + hi)
        rel = p - center
        if not (np.isfinite(fill) and float(fill) > 0.0):
            raise ValueError(f"fill must be a positive number, got {fill!r}")
        depth = rel @ d
        tan_y = np.tan(np.radians(fov_deg) / 2.0) * float(fill)
        tan_x = tan_y * width / height
        # the smallest eye distance from the centre at which every point is inside the view:
        # |x_i| <= tan_x (dist + depth_i) and likewise for y
        need = np.maximum(np.abs(rel @ right) / tan_x, np.abs(rel @ upv) / tan_y) - depth
        dist = max(float(need.max()), float((-depth).max()) * (1 + 1e-9) + 1e-12)
        if inside is not None:
            dist, fov_deg = _fit_inside(inside, center, d, dist, rel, depth, right, upv,
                                        float(fill), width / height, fov_deg)
        eye = center - dist * d
        return cls(eye, center, up=upv, fov_deg=fov_deg, width=width, height=height)

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width)."""
        return (self.height, self.width)

    @property
    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(forward, right, up): orthonormal, right-handed as right = forward x up (read-only
        (3,) arrays, computed once per camera)."""
        return self._basis

    def directions(self, pixels=None) -> np.ndarray:
        """Unit ray directions.

        Parameters
        ----------
        pixels : (k,) int64, optional
            Row-major pixel indices (such as a tile order): the directions of those pixels, in
            that order, bit for bit the rows of the full array.  Default: every pixel.

        Returns
        -------
        (height * width, 3) or (k, 3) float64
            In row-major pixel order, or in the order of ``pixels``.
        """
        fwd, right, up = self.basis
        tan_y = np.tan(np.radians(self.fov_deg) / 2.0)
        tan_x = tan_y * self.width / self.height
        x = (2.0 * (np.arange(self.width) + 0.5) / self.width - 1.0) * tan_x
        y = (1.0 - 2.0 * (np.arange(self.height) + 0.5) / self.height) * tan_y
        # normalize(fwd + x right + y up) per pixel, in one parallel pass
        if pixels is None:
            d = np.empty((self.width * self.height, 3))
            _sk.pinhole_directions(fwd, right, up, x, y, d)
            return d
        px = np.asarray(pixels)
        if px.dtype.kind not in "iu" or px.ndim != 1:
            raise ValueError(f"pixels must be a 1D array of integer pixel indices (row-major), "
                             f"got dtype {px.dtype} and shape {px.shape}")
        px = np.ascontiguousarray(px, dtype=np.int64)
        if len(px) and (px.min() < 0 or px.max() >= self.width * self.height):
            raise ValueError(f"pixels must be a 1D array of indices below "
                             f"{self.width * self.height} (row-major pixels of this camera)")
        d = np.empty((len(px), 3))
        _sk.pinhole_directions_at(fwd, right, up, x, y, px, d)
        return d

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Primary rays in row-major pixel order.

        Returns
        -------
        origins : (height * width, 3) float64
            All equal to ``eye`` (a read-only broadcast view).
        directions : (height * width, 3) float64
            Unit vectors.
        """
        d = self.directions()
        o = np.broadcast_to(self.eye, d.shape)
        return o, d

    def project(self, points) -> np.ndarray:
        """(n, 2) float64 (row, column) continuous pixel coordinates of world points.

        The inverse of :meth:`rays`: the centre of pixel (i, j) projects to (i + 0.5, j + 0.5).
        Points behind the eye get NaN.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3) - self.eye
        fwd, right, up = self.basis
        z = p @ fwd
        tan_y = np.tan(np.radians(self.fov_deg) / 2.0)
        tan_x = tan_y * self.width / self.height
        with np.errstate(divide="ignore", invalid="ignore"):
            x = (p @ right) / z / tan_x
            y = (p @ up) / z / tan_y
        col = (x + 1.0) * self.width / 2.0
        row = (1.0 - y) * self.height / 2.0
        out = np.stack([row, col], axis=1)
        out[z <= 0] = np.nan
        return out


def _fit_inside(inside, center, d, dist, rel, depth, right, upv, fill, aspect, fov_deg):
    """(eye distance, vertical fov in degrees) for :meth:`Camera.framing` with the eye kept
    1% of the box's diagonal inside ``inside`` (a TetMesh's point bounds or a (2, 3) box)."""
    box = inside.bounds if hasattr(inside, "bounds") else inside
    lo, hi = np.asarray(box, dtype=np.float64).reshape(2, 3)
    margin = 0.01 * float(np.linalg.norm(hi - lo))
    lo, hi = lo + margin, hi - margin
    if not ((center > lo).all() and (center < hi).all()):
        raise ValueError(f"the points' centre {center.tolist()} lies outside the box "
                         f"{[lo.tolist(), hi.tolist()]} the eye must stay in; frame points "
                         "inside the mesh's domain")
    # the largest s with center - s d inside the box (slab by slab)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_lo = np.where(d != 0, (center - lo) / d, np.inf)
        t_hi = np.where(d != 0, (center - hi) / d, np.inf)
    s_max = float(np.min(np.where(d > 0, t_lo, np.where(d < 0, t_hi, np.inf))))
    front = float((-depth).max()) * (1 + 1e-9)
    s = min(dist, s_max)
    if hasattr(inside, "tets"):
        # a deformed domain is not its bounding box: move in until the eye is in a tet
        from ..accel.locate import locate

        while s > front:
            try:
                locate(inside, center - s * d)
                break
            except ValueError:
                s = front + 0.9 * (s - front)
                if s - front <= 1e-9 * dist:
                    s = front
    if s <= front:
        raise ValueError("the eye cannot stay inside the domain in front of every point; "
                         "build the mesh with a larger domain (tetrahedralize(..., include=...)) "
                         "or frame fewer points")
    if s >= dist:
        return dist, fov_deg
    return s, _fov_of(rel, depth, right, upv, s, fill, aspect)


def _fov_of(rel, depth, right, upv, dist, fill, aspect):
    """The vertical fov (degrees) at which the points, seen from ``dist`` in front of their
    centre, fill the view by ``fill``."""
    z = dist + depth
    tan_y = float(np.max(np.maximum(np.abs(rel @ upv) / z, np.abs(rel @ right) / z / aspect)))
    tan_y = max(tan_y, 1e-12) / fill
    return float(min(np.degrees(2.0 * np.arctan(tan_y)), 170.0))

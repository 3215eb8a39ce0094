"""Scene declarations: what an animation script states, and the domain the scene requires.

A scene script (``animations/<name>.py``) defines ``scene()`` returning a :class:`Scene`. The
pipeline computes the domain from it: the bounds of the geometry swept over all frames (surface
vertices advected through the field) and of the camera path, padded.
"""
from __future__ import annotations

import importlib.util
import math
import sys
from dataclasses import dataclass, field as dc_field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..mesh.surfaces import InputError, load_surfaces

#: Domain padding: the required box is padded by this fraction of its diagonal on every side.
DEFAULT_DOMAIN_PADDING = 0.1


@dataclass(frozen=True)
class Orbit:
    """A camera path on a horizontal circle around ``target`` (y up).

    At time t the eye is at angle ``start_deg + degrees * (t - t0) / (t1 - t0)``.
    """

    target: tuple = (0.0, 0.0, 0.0)
    radius: float = 3.0
    height: float = 0.5
    start_deg: float = 0.0
    degrees: float = 0.0
    t0: float = 0.0
    t1: float = 1.0

    def eye(self, t: float) -> np.ndarray:
        s = 0.0 if self.t1 == self.t0 else (t - self.t0) / (self.t1 - self.t0)
        a = math.radians(self.start_deg + self.degrees * s)
        c = np.asarray(self.target, dtype=np.float64)
        return c + np.array([self.radius * math.sin(a), self.height, self.radius * math.cos(a)])


@dataclass(frozen=True)
class Scene:
    """What an animation declares. Only what the scene requires is modelled.

    Attributes
    ----------
    name : str
    surfaces : list
        Paths (or shipped mesh names), trimesh.Trimesh objects or (vertices, faces) pairs.
    field : fields.Field
        The deformation; it moves every tet vertex.
    camera : Orbit or (eye (3,), target (3,))
        A path, or a fixed eye and target.
    light : (3,) float, optional
        Point-light position; default: above and behind the camera at t0.
    frames : int
        Number of frames, at times ``t0 + (t1 - t0) * i / (frames - 1)``.
    t0, t1 : float
    width, height : int
    fov_deg : float
    build : dict
        Options for :func:`deformtet.tetrahedralize` (backend, quality, epsilon, ...).
    padding : float
        Domain padding (fraction of the required box's diagonal, each side).
    policy : {"stop", "substep", "rebuild"}
        What to do when a frame would invert a tet.
    reversible_tolerance : float, optional
        For a time-reversing field: the surface must return to its start within this fraction
        of the domain diagonal at ``t1``.
    check_frames, check_size : int
        The reduced frame count and image size used by ``deformtet check`` and the pytest plugin.
    domain : (2, 3) float, optional
        An explicit domain box (default: computed by :func:`required_domain`); the checks fail
        when it does not hold the camera path.
    """

    name: str
    surfaces: list
    field: Any
    camera: Any = None
    light: Any = None
    frames: int = 100
    t0: float = 0.0
    t1: float = 1.0
    width: int = 512
    height: int = 512
    fov_deg: float = 40.0
    build: dict = dc_field(default_factory=dict)
    padding: float = DEFAULT_DOMAIN_PADDING
    policy: str = "stop"
    reversible_tolerance: float | None = None
    check_frames: int = 4
    check_size: int = 48
    domain: Any = None

    def times(self) -> np.ndarray:
        """(frames,) float64 frame times."""
        if self.frames < 1:
            raise InputError(f"scene {self.name!r}: frames must be >= 1, got {self.frames}")
        if self.frames == 1:
            return np.array([float(self.t0)])
        return np.linspace(self.t0, self.t1, self.frames)

    def eye_target(self, t: float):
        """Eye and target at time t, (3,) float64 each."""
        if isinstance(self.camera, Orbit):
            return self.camera.eye(t), np.asarray(self.camera.target, dtype=np.float64)
        if self.camera is None:
            raise InputError(f"scene {self.name!r} declares no camera")
        eye, target = self.camera
        return np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)

    def camera_at(self, t: float, width: int | None = None, height: int | None = None):
        """The pinhole :class:`deformtet.Camera` at time t."""
        from ..renderer.camera import Camera

        eye, target = self.eye_target(t)
        return Camera(eye, target, fov_deg=self.fov_deg, width=width or self.width,
                      height=height or self.height)

    def light_at(self, t: float) -> np.ndarray:
        if self.light is not None:
            return np.asarray(self.light, dtype=np.float64)
        eye, target = self.eye_target(self.t0)
        back = eye - target
        return eye + 0.5 * back + np.array([0.0, np.linalg.norm(back), 0.0])

    def reduced(self, frames: int | None = None, size: int | None = None) -> "Scene":
        """A copy with fewer frames and/or a smaller (square) image."""
        kw = {}
        if frames is not None:
            kw["frames"] = int(frames)
        if size is not None:
            kw["width"] = kw["height"] = int(size)
        return replace(self, **kw)


#: Times at which :func:`required_domain` samples the sweep: this many, evenly over
#: [t0, t1], whatever the frame count, so that a scene has one domain (and one mesh) for every
#: ``--frames``, and its checks test the mesh its animation renders.
SWEEP_SAMPLES = 129


def required_domain(scene: Scene, n_sample: int = 20000, seed: int = 0) -> np.ndarray:
    """The box the scene requires: swept geometry and camera path, padded.

    The surfaces' vertices (a random sample of at most ``n_sample``, plus their bounding-box
    corners) are advected through the field over [t0, t1]; the domain holds them, the eye and
    the target at ``SWEEP_SAMPLES`` evenly spaced times (independent of ``scene.frames``),
    padded by ``scene.padding`` of its diagonal.  The animation checks that every frame's eye
    lies inside the mesh.

    Returns
    -------
    (2, 3) float64
    """
    import fields

    if scene.domain is not None:
        return np.asarray(scene.domain, dtype=np.float64).reshape(2, 3)
    surfs = load_surfaces(scene.surfaces)
    pts = np.concatenate([s.vertices for s in surfs])
    rng = np.random.default_rng(seed)
    if len(pts) > n_sample:
        pts = pts[rng.choice(len(pts), n_sample, replace=False)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    corners = np.array([[(hi if (i >> a) & 1 else lo)[a] for a in range(3)] for i in range(8)])
    p = np.concatenate([pts, corners])
    frame_times = scene.times()  # (validates the frame count)
    span = len(frame_times) > 1 and scene.t1 != scene.t0
    times = (np.linspace(float(scene.t0), float(scene.t1), SWEEP_SAMPLES) if span
             else frame_times)
    box_lo, box_hi = p.min(axis=0), p.max(axis=0)
    if scene.field is not None:  # otherwise nothing moves but the camera
        for t_prev, t in zip(times[:-1], times[1:]):
            p = fields.advect(scene.field, p, t_prev, t)
            box_lo = np.minimum(box_lo, p.min(axis=0))
            box_hi = np.maximum(box_hi, p.max(axis=0))
    for t in times:
        eye, target = scene.eye_target(t)
        box_lo = np.minimum(box_lo, np.minimum(eye, target))
        box_hi = np.maximum(box_hi, np.maximum(eye, target))
    pad = scene.padding * float(np.linalg.norm(box_hi - box_lo))
    return np.stack([box_lo - pad, box_hi + pad])


def load_scene_script(path) -> Scene:
    """Import an animation script and return its ``scene()``.

    Raises
    ------
    InputError
        The file does not exist or defines no ``scene()`` returning a Scene.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"scene script {str(path)!r} does not exist")
    if not path.is_file() or path.suffix != ".py":
        raise InputError(f"{str(path)!r} is not a scene script: give a .py file that defines "
                         "scene() returning a deformtet.Scene")
    mod_name = f"_deformtet_scene_{path.stem}"
    spec = importlib.util.spec_from_file_location(mod_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = module
    try:
        spec.loader.exec_module(module)
    except SyntaxError as exc:
        raise InputError(f"{path.name} has a syntax error at line {exc.lineno}: {exc.msg}; "
                         "fix the script") from None
    except Exception as exc:  # noqa: BLE001 - any failure of the user's script, named
        raise InputError(f"{path.name} failed while being imported: {type(exc).__name__}: "
                         f"{exc}") from exc
    fn: Callable | None = getattr(module, "scene", None)
    if fn is None:
        raise InputError(f"{path.name} defines no scene() function; a scene script must define "
                         "scene() returning a deformtet.Scene")
    try:
        sc = fn()
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - a failure inside the user's scene(), named
        raise InputError(f"{path.name}: scene() raised {type(exc).__name__}: {exc}") from exc
    if not isinstance(sc, Scene):
        raise InputError(f"{path.name}: scene() returned a {type(sc).__name__}, not a "
                         "deformtet.Scene")
    return sc

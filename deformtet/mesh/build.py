"""Build the scene's one constrained tetrahedralization.

The piecewise linear complex (PLC) handed to a mesher is the scene's surfaces plus the boundary of
the domain box. Backends:

- ``"tetgen"`` (extra ``tetgen``; TetGen is AGPL-licensed): constrained Delaunay
  (``quality=False``) or quality Delaunay (``quality=True``) tetrahedralization, with ``-Y`` so
  that every input triangle survives unsplit. Constrained faces are exactly the input triangles
  (matched by vertex indices, which TetGen keeps); labels come from a flood fill of the regions
  the constrained faces separate, each region labelled by one winding-number test.
- ``"ftetwild"`` (pytetwild): robust to self-intersections, open surfaces and polygon soup, but
  moves the surface within an envelope of relative size ``epsilon``. Every tet is labelled by the
  generalized winding number of each input surface at its centroid (the test fTetWild itself uses
  to keep tets); constrained faces are the faces where the label changes, so they always form the
  closed boundary of the labelled regions.
- ``"auto"`` (default): TetGen when it is installed and the input is clean (closed, consistently
  oriented), falling back to fTetWild on any refusal or crash; see :mod:`deformtet.robust`.

Native backends run in a child process: a segmentation fault there is reported as a
:class:`BackendCrash` naming the signal, and the caller survives.
"""
from __future__ import annotations

import hashlib
import json
import os
import signal
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from .. import __version__
from .winding import WindingNumber
from .surfaces import InputError, Surface, load_surfaces, surfaces_bounds
from .tetmesh import TetMesh, TetMeshError

#: Default domain: the surfaces' bounding box padded on every side by this fraction of its diagonal.
DEFAULT_DOMAIN_PADDING = 0.25

#: TetGen quality defaults: radius-edge ratio bound and minimum dihedral angle (degrees), TetGen's
#: ``-q ratio/angle`` (Si, "TetGen, a Delaunay-based quality tetrahedral mesh generator", ACM
#: TOMS 41, 2015; its own default is 2.0 / 0).  An empirical choice, measured against 2.0 / 0 on
#: the four shipped animations (docs/walk.md, "The default quality bound"): 18% fewer tets and
#: 22% fewer tets per hit ray on the Armadillo; the field-strength headroom before the first
#: inverted tet (the largest factor on each animation's field, to a bisection step of 0.055) 1.27
#: against 1.38 on elephant_bend, equal on knot_leveque and teapot_in_stadium, 4.39 against 4.12
#: on armadillo_twist (which ships 4.0 / 0).
TETGEN_MINRATIO = 6.0
TETGEN_MINDIHEDRAL = 8.0
#: Passes of sliver-removing smoothing of TetGen's Steiner points (0 = off); see _smooth.py.
TETGEN_SMOOTH_PASSES = 6

#: fTetWild defaults, relative to the SURFACE's bounding-box diagonal (not the domain's).
#: Chosen from the measurements in docs/build_options.md.
FTETWILD_DEFAULTS = {
    "epsilon": 2e-3,
    "edge_length": 0.1,
    "optimize": True,
    "num_opt_iter": 20,
    "stop_energy": 10.0,
    "coarsen": False,
    "simplify": True,
    "max_triangles": 12_000,
}

#: Surfaces smaller than this are never decimated (boxes, stadiums, low-polygon props).
DECIMATE_MIN_TRIANGLES = 1_000

BACKENDS = ("auto", "tetgen", "ftetwild")

#: Bumped whenever a change of the build code changes its output (invalidates the cache).
_CACHE_FORMAT = 5


class BackendError(RuntimeError):
    """A mesher refused the input or failed; the message carries the backend's and a hint."""


class BackendCrash(BackendError):
    """A native mesher died by a signal (in its child process)."""

    def __init__(self, backend: str, signum: int):
        self.backend = backend
        self.signum = signum
        try:
            name = signal.Signals(signum).name
        except ValueError:
            name = f"signal {signum}"
        self.signal_name = name
        super().__init__(f"{backend} crashed with {name}; the input probably breaks its "
                         "assumptions (self-intersections, open or non-manifold surfaces). Use "
                         "backend='ftetwild' or 'auto', which falls back to it")


def has_tetgen() -> bool:
    """True when the optional TetGen backend (extra ``tetgen``) is installed."""
    import importlib.util

    return importlib.util.find_spec("tetgen") is not None


# --------------------------------------------------------------------------- domain
def default_domain(surfaces, padding: float = DEFAULT_DOMAIN_PADDING) -> np.ndarray:
    """The surfaces' bounding box padded by ``padding`` times its diagonal on every side.

    Returns
    -------
    (2, 3) float64
        Min and max corner.
    """
    lo, hi = surfaces_bounds(load_surfaces(surfaces))
    pad = padding * float(np.linalg.norm(hi - lo))
    return np.stack([lo - pad, hi + pad])


def _check_domain(domain, surfaces: list[Surface]) -> np.ndarray:
    dom = np.asarray(domain, dtype=np.float64)
    if dom.shape != (2, 3) or not np.isfinite(dom).all():
        raise InputError(f"domain must be ((xmin, ymin, zmin), (xmax, ymax, zmax)) of finite "
                         f"numbers, got {domain!r}")
    if not (dom[1] > dom[0]).all():
        raise InputError(f"domain max corner {dom[1].tolist()} must exceed its min corner "
                         f"{dom[0].tolist()} on every axis")
    lo, hi = surfaces_bounds(surfaces)
    if (lo <= dom[0]).any() or (hi >= dom[1]).any():
        raise InputError(
            f"the domain {dom.tolist()} does not strictly contain the surfaces (bounds "
            f"{[lo.tolist(), hi.tolist()]}); enlarge it, or omit it to use the surfaces' bounds "
            f"padded by {DEFAULT_DOMAIN_PADDING}"
        )
    return dom


def box_surface(lo, hi, divisions=1):
    """Vertices and outward-oriented triangles of an axis-aligned box.

    Parameters
    ----------
    lo, hi : (3,) float
    divisions : int or (3,) int
        Grid cells per axis on the box faces (1: 8 corners and 12 triangles).
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    div = np.broadcast_to(np.asarray(divisions, dtype=np.int64), (3,))
    grids = [np.linspace(lo[a], hi[a], int(div[a]) + 1) for a in range(3)]
    verts, index = [], {}

    def vid(i, j, k):
        key = (i, j, k)
        if key not in index:
            index[key] = len(verts)
            verts.append((grids[0][i], grids[1][j], grids[2][k]))
        return index[key]

    faces = []
    n = [int(d) for d in div]
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        for side in (0, n[a]):
            for u in range(n[b]):
                for w in range(n[c]):
                    corner = []
                    for du, dw in ((0, 0), (1, 0), (1, 1), (0, 1)):
                        ijk = [0, 0, 0]
                        ijk[a], ijk[b], ijk[c] = side, u + du, w + dw
                        corner.append(vid(*ijk))
                    q0, q1, q2, q3 = corner
                    # (b, c, a) is right-handed: counter-clockwise in (b, c) faces +a
                    if side == n[a]:
                        faces += [(q0, q1, q2), (q0, q2, q3)]
                    else:
                        faces += [(q0, q2, q1), (q0, q3, q2)]
    return np.array(verts, dtype=np.float64), np.array(faces, dtype=np.int64)


#: TetGen keeps the box faces unsplit (``-Y``): they are pre-divided so that no boundary tet is
#: longer than about this fraction of the box's longest side.
BOX_CELL_REL = 0.125


def _box_divisions(domain, cell_rel):
    ext = domain[1] - domain[0]
    return np.clip(np.round(ext / (cell_rel * ext.max())), 1, 64).astype(int)


def _plc(surfaces: list[Surface], domain: np.ndarray, box_divisions=1):
    """Concatenate the surfaces and the domain box into one vertex/face list."""
    verts, faces, ids = [], [], []
    off = 0
    for k, s in enumerate(surfaces):
        verts.append(s.vertices)
        faces.append(s.faces + off)
        ids.append(np.full(len(s.faces), k + 1))
        off += len(s.vertices)
    bv, bf = box_surface(*domain, divisions=box_divisions)
    verts.append(bv)
    faces.append(bf + off)
    ids.append(np.zeros(len(bf), dtype=np.int64))
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(ids), off


# --------------------------------------------------------------------------- isolation
def _estimate_seconds(backend: str, n_tri: int, options: dict) -> float:
    """A rough run-time estimate for the progress display (measured on 2 cores)."""
    if backend == "tetgen":
        return 5e-5 * n_tri + (6e-4 * n_tri if options.get("quality") else 0.0)
    return 2e-3 * n_tri + 5.0


def run_isolated(backend: str, vertices, faces, options, *, desc: str | None = None,
                 progress: bool | None = None, timeout: float | None = None) -> dict:
    """Run a native backend in a child process; return its arrays.

    The child is a fresh interpreter running ``_backend_worker.py``; arrays travel through
    temporary npz files, so the caller's ``__main__`` is never re-imported.

    Raises
    ------
    BackendCrash
        The child died by a signal.
    BackendError
        The backend raised (its message is included), or ``timeout`` seconds passed.
    """
    import subprocess
    import tempfile

    worker = Path(__file__).with_name("_backend_worker.py")
    estimate = _estimate_seconds(backend, len(faces), options if isinstance(options, dict) else {})
    show = progress if progress is not None else estimate > 3.0
    with tempfile.TemporaryDirectory(prefix="deformtet-build-") as tmp:
        src, dst = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        np.savez(src, backend=np.array(backend), options=np.array(json.dumps(options)),
                 vertices=np.asarray(vertices, dtype=np.float64),
                 faces=np.asarray(faces, dtype=np.int64))
        bar = None
        if show:
            from tqdm.auto import tqdm

            bar = tqdm(total=round(estimate, 1), desc=desc or f"{backend} build", unit="s",
                       bar_format="{desc}: {elapsed} elapsed, estimate ~{total}s {bar}",
                       file=sys.stderr, leave=False, mininterval=1.0,
                       disable=None if progress is None else False)
        start = time.perf_counter()
        # cwd: fTetWild writes scratch STL files into the working directory
        proc = subprocess.Popen([sys.executable, str(worker), src, dst], cwd=tmp,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            while True:
                try:
                    _, err = proc.communicate(timeout=0.25)
                    break
                except subprocess.TimeoutExpired:
                    pass
                elapsed = time.perf_counter() - start
                if bar is not None:
                    bar.n = min(round(elapsed, 1), bar.total)
                    bar.refresh()
                if timeout is not None and elapsed > timeout:
                    proc.kill()
                    proc.wait()
                    raise BackendError(f"{backend} did not finish within {timeout:.0f} s; try a "
                                       "larger epsilon/edge length or the other backend")
        except BaseException:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            raise
        finally:
            if bar is not None:
                bar.close()
        code = proc.returncode
        if code < 0:
            raise BackendCrash(backend, -code)
        if code != 0 or not os.path.exists(dst):
            tail = (err or b"").decode(errors="replace").strip().splitlines()[-3:]
            raise BackendError(f"{backend} exited with status {code} without a result: "
                               + " | ".join(tail))
        with np.load(dst, allow_pickle=False) as z:
            if "error" in z:
                raise BackendError(f"{backend} failed: {z['error']}")
            return {k: z[k] for k in z.files}


#: Per-build time limit in seconds (None: no limit); set by tetrahedralize(timeout=...).
_TIMEOUT = {"seconds": None}


def _run(backend, vertices, faces, options, isolate, progress, desc):
    if isolate:
        return run_isolated(backend, vertices, faces, options, progress=progress, desc=desc,
                            timeout=_TIMEOUT["seconds"])
    from ._backend_worker import RUNNERS

    try:
        return RUNNERS[backend](vertices, faces, options)
    except Exception as exc:
        raise BackendError(f"{backend} failed: {type(exc).__name__}: {exc}") from exc


# --------------------------------------------------------------------------- labels
def _region_labels(surfaces: list[Surface], centroids: np.ndarray) -> np.ndarray:
    """Label of each query point: the highest-numbered surface whose winding number exceeds 1/2."""
    labels = np.zeros(len(centroids), dtype=np.int32)
    for k, s in enumerate(surfaces):
        w = WindingNumber(s.vertices, s.faces)(centroids)
        labels[np.abs(w) > 0.5] = k + 1  # abs: an inside-out surface still encloses
    return labels


def _flood_fill_labels(mesh: TetMesh, surfaces: list[Surface]) -> np.ndarray:
    """Label the regions separated by constrained faces: one winding test per region."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    i, k = np.nonzero((mesh.neighbors >= 0) & ~mesh.constrained)
    j = mesh.neighbors[i, k]
    m = mesh.n_tets
    graph = coo_matrix((np.ones(len(i), dtype=np.int8), (i, j)), shape=(m, m))
    n_regions, region = connected_components(graph, directed=False)
    # representative: the largest tet of each region (its centroid is far from the surface)
    vol = mesh.volumes()
    order = np.lexsort((-vol, region))
    first = order[np.r_[0, np.flatnonzero(np.diff(region[order])) + 1]]
    cen = mesh.points[mesh.tets[first]].mean(axis=1)
    region_label = _region_labels(surfaces, cen)
    return region_label[region]


# --------------------------------------------------------------------------- backends
def _build_tetgen(surfaces, domain, options, isolate, progress):
    quality = bool(options.get("quality", True))
    minratio = float(options.get("minratio", TETGEN_MINRATIO))
    mindihedral = float(options.get("mindihedral", TETGEN_MINDIHEDRAL))
    switches = options.get("switches")
    if switches is None:
        switches = f"pq{minratio:g}/{mindihedral:g}YQ" if quality else "pYQ"
    for s in surfaces:
        if not s.closed:
            raise InputError(f"surface {s.name!r} is open or inconsistently oriented; the tetgen "
                             "backend needs closed surfaces to label inside and outside. Use "
                             "backend='ftetwild' (or 'auto'), which accepts open surfaces")
    cell = float(options.get("box_cell", BOX_CELL_REL))
    if not (np.isfinite(cell) and 0.0 < cell <= 1.0):
        raise InputError(f"box_cell must be in (0, 1] (a fraction of the domain box's longest "
                         f"side), got {options.get('box_cell')!r}")
    verts, faces, ids, n_surf_verts = _plc(surfaces, domain, _box_divisions(domain, cell))
    out = _run("tetgen", verts, faces, switches, isolate, progress, "tetgen build")
    points, tets = out["points"], out["tets"]
    if len(points) < len(verts) or not np.array_equal(points[:len(verts)], verts):
        raise BackendError("tetgen moved or merged input vertices; the constrained faces cannot "
                           "be matched exactly. Remove duplicate vertices or use backend='ftetwild'")
    scene = ids > 0
    prelim = TetMesh.from_tets(points, tets, np.zeros(len(tets)),
                               constrained_faces=faces[scene], constrained_ids=ids[scene])
    n_found = len(prelim.surface_faces)
    if n_found != int(scene.sum()):
        raise BackendError(f"tetgen kept {n_found} of {int(scene.sum())} input triangles as tet "
                           "faces; the surface was not preserved. Use backend='ftetwild'")
    labels = _flood_fill_labels(prelim, surfaces)
    extra = {}
    n_smooth = int(options.get("smooth_passes", TETGEN_SMOOTH_PASSES))
    if n_smooth > 0:
        from .smoothing import smooth_free_vertices

        fixed = np.zeros(len(points), dtype=bool)
        fixed[:len(verts)] = True  # surface and box vertices: the PLC
        points, n_moves = smooth_free_vertices(points, prelim.tets, fixed, n_passes=n_smooth)
        extra["smooth_moves"] = n_moves
    mesh = TetMesh.from_tets(points, tets, labels, constrained_faces=faces[scene],
                             constrained_ids=ids[scene], reorder=True)
    extra.update({"switches": switches, "surface_error": {"hausdorff_rel": 0.0, "mean_rel": 0.0,
                                                          "exact": True}})
    return mesh, extra


def ftetwild_kwargs(surfaces, domain, options) -> dict:
    """pytetwild keyword arguments for our relative options (converted to the PLC's diagonal)."""
    opts = {**FTETWILD_DEFAULTS, **{k: v for k, v in options.items() if k in FTETWILD_DEFAULTS}}
    lo, hi = surfaces_bounds(surfaces)
    d_surf = float(np.linalg.norm(hi - lo))
    d_plc = float(np.linalg.norm(domain[1] - domain[0]))
    kw = {
        "epsilon": float(opts["epsilon"]) * d_surf / d_plc,
        "edge_length_abs": float(opts["edge_length"]) * d_surf,
        "optimize": bool(opts["optimize"]),
        "num_opt_iter": int(opts["num_opt_iter"]),
        "stop_energy": float(opts["stop_energy"]),
        "coarsen": bool(opts["coarsen"]),
        "simplify": bool(opts["simplify"]),
        "quiet": True,
        "num_threads": int(options.get("num_threads", 0)),
    }
    return kw


def decimate_surfaces(surfaces: list[Surface], max_triangles) -> tuple:
    """Quadric pre-decimation of the input for fTetWild (``max_triangles``; None = off).

    fTetWild's cost grows with the number of input surface vertices (envelope-checked
    collapses and smoothing; docs/build_options.md): on two cores the 52k-triangle Armadillo
    did not finish in 15 minutes, while its 10k-triangle decimation builds in under 2. When
    the surfaces hold more than ``max_triangles`` triangles in total, every surface larger
    than ``DECIMATE_MIN_TRIANGLES`` is reduced by the same factor with quadric error metrics
    (Garland and Heckbert, SIGGRAPH 1997; the fast-simplification package, through
    ``trimesh.Trimesh.simplify_quadric_decimation``). fTetWild's envelope then bounds the
    distance to the *decimated* surface; the error against the original input is measured
    and reported in ``stats["surface_error"]``.

    Returns
    -------
    (list of Surface, dict)
        The surfaces to mesh and what was done (``{}`` when nothing was decimated).
    """
    if max_triangles is None:
        return surfaces, {}
    max_triangles = int(max_triangles)
    if max_triangles < 100:
        raise ValueError(f"max_triangles={max_triangles} is too small to keep a shape; use "
                         "at least 100, or None to mesh the input as it is")
    total = sum(len(s.faces) for s in surfaces)
    if total <= max_triangles:
        return surfaces, {}
    import trimesh

    ratio = max_triangles / total
    out, before, after = [], [], []
    for s in surfaces:
        if len(s.faces) <= DECIMATE_MIN_TRIANGLES:
            out.append(s)
            continue
        target = max(DECIMATE_MIN_TRIANGLES, int(round(len(s.faces) * ratio)))
        try:
            d = trimesh.Trimesh(s.vertices, s.faces, process=False).simplify_quadric_decimation(
                face_count=target)
        except ImportError as exc:  # pragma: no cover - fast-simplification is a core dependency
            raise BackendError("decimating the input needs the fast-simplification package "
                               "(pip install fast-simplification), or pass max_triangles=None "
                               f"to mesh the full input ({exc})") from exc
        v = np.asarray(d.vertices, dtype=np.float64)
        f = np.asarray(d.faces, dtype=np.int64)
        # drop faces the collapse made degenerate (repeated vertex)
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
        if len(f) < 4:
            raise BackendError(f"decimating surface {s.name!r} to {target} triangles left "
                               f"{len(f)}; raise max_triangles")
        out.append(Surface(v, f, s.name, s.closed))
        before.append(len(s.faces))
        after.append(len(f))
    return out, {"decimated_from": int(sum(before)), "decimated_to": int(sum(after))}


def _build_ftetwild(surfaces, domain, options, isolate, progress):
    original = surfaces
    max_tri = {**FTETWILD_DEFAULTS, **options}.get("max_triangles")
    surfaces, decimation = decimate_surfaces(surfaces, max_tri)
    verts, faces, _ids, _ = _plc(surfaces, domain)
    kw = ftetwild_kwargs(surfaces, domain, options)
    out = _run("ftetwild", verts, faces, kw, isolate, progress, "ftetwild build")
    points, tets = out["points"], out["tets"]
    if len(tets) == 0:
        raise BackendError("ftetwild returned no tets; try a smaller epsilon or edge length")
    centroids = points[tets].mean(axis=1)
    labels = _region_labels(surfaces, centroids)
    from .manifold import make_manifold

    labels, relabelled = make_manifold(points, tets, labels)
    mesh = TetMesh.from_tets(points, tets, labels, reorder=True)
    inv = np.empty(len(tets), dtype=np.int64)
    inv[mesh.tet_order] = np.arange(len(tets))
    relabelled = np.sort(inv[relabelled])
    from .metrics import surface_error

    err = surface_error(mesh, original)
    if decimation:
        # the envelope bounds the distance to what fTetWild meshed; this is the part of the
        # error against the original that the decimation adds
        decimation["surface_error_to_decimated"] = surface_error(mesh, surfaces)
    return mesh, {"pytetwild_kwargs": kw, "surface_error": err, **decimation,
                  "n_relabelled_for_manifold": int(len(relabelled)),
                  "relabelled_for_manifold": relabelled[:10000].tolist()}


# --------------------------------------------------------------------------- cache
def default_cache_dir() -> Path:
    """``$DEFORMTET_CACHE`` or ``~/.cache/deformtet``."""
    env = os.environ.get("DEFORMTET_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "deformtet"


def _cache_key(surfaces, domain, backend, options) -> str:
    h = hashlib.sha256()
    defaults = {"tetgen": [TETGEN_MINRATIO, TETGEN_MINDIHEDRAL, TETGEN_SMOOTH_PASSES,
                           BOX_CELL_REL],
                "ftetwild": FTETWILD_DEFAULTS, "format": _CACHE_FORMAT}
    h.update(json.dumps({"v": __version__, "backend": backend, "options": options,
                         "defaults": defaults,
                         "domain": np.asarray(domain).tolist()}, sort_keys=True,
                        default=str).encode())
    for s in surfaces:
        h.update(np.ascontiguousarray(s.vertices, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(s.faces, dtype=np.int64).tobytes())
    return h.hexdigest()[:32]


def mesh_checksum(mesh: TetMesh) -> str:
    """sha256 over every array of the mesh (detects a corrupt or tampered cache entry)."""
    h = hashlib.sha256()
    for name in ("points", "rest_points", "tets", "neighbors", "constrained", "labels",
                 "tri_of_face", "surface_faces", "surface_ids"):
        h.update(np.ascontiguousarray(getattr(mesh, name)).tobytes())
    return h.hexdigest()


def _cache_load(path: Path, key: str):
    if not path.exists():
        return None
    try:
        mesh = TetMesh.load(path)
    except TetMeshError as exc:
        warnings.warn(f"ignoring corrupt cache entry {path.name}: {exc}; rebuilding", stacklevel=3)
        return None
    if mesh.stats.get("cache_key") != key or mesh.stats.get("checksum") != mesh_checksum(mesh):
        warnings.warn(f"ignoring stale or tampered cache entry {path.name}; rebuilding",
                      stacklevel=3)
        return None
    return mesh


# --------------------------------------------------------------------------- public
_TETGEN_OPTIONS = {"minratio", "mindihedral", "switches", "box_cell", "smooth_passes"}
_FTETWILD_OPTIONS = set(FTETWILD_DEFAULTS) | {"num_threads"}
_COMMON_OPTIONS = {"timeout", "repair"}
#: The keyword options each backend reads (anything else is refused: a misspelt option must
#: not be ignored silently).
BUILD_OPTIONS = {
    "tetgen": _TETGEN_OPTIONS | _COMMON_OPTIONS,
    "ftetwild": _FTETWILD_OPTIONS | _COMMON_OPTIONS,
    "auto": _TETGEN_OPTIONS | _FTETWILD_OPTIONS | _COMMON_OPTIONS,
}


def tetrahedralize(surfaces, *, domain=None, backend: str = "auto", quality: bool = True,
                   cache: bool = True, cache_dir=None, progress: bool | None = None,
                   isolate: bool = True, **options) -> TetMesh:
    """Build one constrained tetrahedralization of the scene.

    Parameters
    ----------
    surfaces : trimesh.Trimesh, str, Path, (vertices, faces), or a list of them
        The scene surfaces; a bare file name such as ``"elephant.off"`` names a shipped mesh.
    domain : (2, 3) float64, optional
        Min and max corner of the box to fill; it must strictly contain the surfaces. Default:
        their bounds padded by ``DEFAULT_DOMAIN_PADDING`` (0.25) of their diagonal each side.
    backend : {"auto", "tetgen", "ftetwild"}
    quality : bool
        tetgen: quality Delaunay (True) or plain constrained Delaunay (False).
    cache : bool
        Reuse a mesh built before from the same input and options (an on-disk npz, keyed by a
        hash of the input arrays and options, verified by a checksum).
    cache_dir : path, optional
        Default: ``$DEFORMTET_CACHE`` or ``~/.cache/deformtet``.
    progress : bool, optional
        Show a progress line (default: when the build is expected to take over 3 s).
    isolate : bool
        Run the native mesher in a child process so a crash cannot kill the caller.
    **options
        tetgen: ``minratio``, ``mindihedral``, ``switches``, ``smooth_passes`` (default
        ``TETGEN_SMOOTH_PASSES``), ``box_cell`` (the domain box faces are pre-divided into cells
        of this fraction of the box's longest side, default ``BOX_CELL_REL`` = 0.125; larger
        cells mean fewer tets per ray in empty space but larger tets there, which invert sooner
        under strong fields).
        ftetwild: ``epsilon`` (envelope, relative to the surfaces' bbox diagonal),
        ``edge_length`` (target, relative likewise), ``optimize``, ``num_opt_iter``,
        ``stop_energy``, ``coarsen``, ``simplify``, ``num_threads``, ``max_triangles``
        (quadric pre-decimation of larger inputs, default 12,000; None = off; see
        :func:`decimate_surfaces`).
        auto: all of these and ``repair`` (default True).
        Any backend: ``timeout`` (seconds per mesher run; a run past it is killed and reported
        as a BackendError). Any other name raises an InputError (``BUILD_OPTIONS`` lists them
        per backend).

    Returns
    -------
    TetMesh
        ``stats`` adds build_seconds, backend, backend_reason (auto), options, domain,
        surface_error (relative Hausdorff and mean distance of the constrained surface to the
        input), n_slivers, min_dihedral_deg, cache_key and checksum.

    Raises
    ------
    InputError
        Bad surfaces or domain (raised before anything is built or written).
    BackendError, BackendCrash
        The chosen backend failed (``auto`` falls back instead).
    """
    if backend not in BACKENDS:
        raise InputError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    if backend == "tetgen" and not has_tetgen():
        raise InputError("backend='tetgen' needs the optional TetGen package: "
                         "pip install 'deformtet[tetgen]' (or use backend='ftetwild')")
    known = BUILD_OPTIONS[backend]
    unknown = sorted(set(options) - known)
    if unknown:
        raise InputError(f"unknown build option(s) {unknown} for backend={backend!r}; the "
                         f"options are {sorted(known)} (see the tetrahedralize docstring)")
    repair = bool(options.pop("repair", backend == "auto"))
    timeout = options.pop("timeout", None)
    from .repair import prepare_surfaces

    surfs, repairs = prepare_surfaces(surfaces, repair=repair)
    dom = _check_domain(default_domain(surfs) if domain is None else domain, surfs)
    key_options = {"quality": bool(quality), **options, "repair": repair}
    key = _cache_key(surfs, dom, backend, key_options)
    cdir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = cdir / f"{key}.npz"
    if cache:
        mesh = _cache_load(path, key)
        if mesh is not None:
            mesh.stats["cache_hit"] = True
            return mesh

    start = time.perf_counter()
    opts = {"quality": bool(quality), **options}
    _TIMEOUT["seconds"] = None if timeout is None else float(timeout)
    if backend == "auto":
        from .repair import build_auto

        mesh, extra = build_auto(surfs, dom, opts, isolate, progress)
    elif backend == "tetgen":
        mesh, extra = _build_tetgen(surfs, dom, opts, isolate, progress)
        extra["backend"] = "tetgen"
    else:
        mesh, extra = _build_ftetwild(surfs, dom, opts, isolate, progress)
        extra["backend"] = "ftetwild"
    from .metrics import dihedral_stats

    mesh.stats.update(extra)
    mesh.stats.update(dihedral_stats(mesh))
    mesh.stats.update({
        "build_seconds": time.perf_counter() - start,
        "backend_requested": backend,
        "options": key_options,
        "repairs": repairs,
        "domain": dom.tolist(),
        "n_input_triangles": int(sum(len(s.faces) for s in surfs)),
        "surface_names": [s.name for s in surfs],
        "cache_key": key,
        "cache_hit": False,
    })
    mesh.stats["checksum"] = mesh_checksum(mesh)
    if cache:
        mesh.save(path)
    return mesh

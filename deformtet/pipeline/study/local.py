"""Local versus global geometric complexity: the seed paper's "teapot in a stadium".

Lagae and Dutre ("Accelerating Ray Tracing using Constrained Tetrahedralizations", EGSR 2008,
Figure 8 and its discussion) claim that the cost of walking a ray through a QUALITY constrained
tetrahedralization depends on the geometric complexity near the ray, not on that of the whole
scene: rays that pass far from a detailed model cost about as many tets as if the model were not
there, whereas a hierarchy (a kd-tree) pays for the whole scene.  Two experiments test this:

1. ``stadium``: a detailed model (the 52k-triangle Armadillo; an icosphere at ``level="tiny"``)
   standing in a low-polygon stadium (``animations/teapot_in_stadium.py``), at two model sizes,
   each tetrahedralized with and without the model in the same domain, by TetGen's quality
   tetrahedralization and by its plain constrained Delaunay tetrahedralization (the paper
   contrasts the two).  Two cameras (the animation's, close to the model, and a wide one from
   the far side of the stadium) trace the same rays in both scenes; rays are "far" when the
   segment from the eye to their hit in the stadium-only scene stays more than ``FAR_MARGIN``
   bounding radii R outside the model's inflated bounding sphere, "near" otherwise.
2. ``replication``: a small model (the elephant) replicated k times on a square grid, the camera
   close to one copy and facing away from the others, so the visible part of the scene is the
   same for every k while the scene's triangle count grows k-fold.

Both report tets visited per ray by the walk and kd-tree nodes visited per ray (SAH kd-tree over
the same triangles), median timings after a warm-up, and the agreement of the walk's hit faces
with the kd-tree's on the same rays.
"""
from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

from ...accel.kdtree import KdTree
from ...accel.tetwalk import WalkOptions, intersect
from ...accel.tiles import tile_order
from ...mesh import build as _build
from ...mesh.surfaces import InputError, data_path
from ..scene import Scene, required_domain
from ...renderer.camera import Camera
from ...renderer.colormap import DEFAULT_COST_VMAX, cost_to_rgb
from ...renderer.driver import render
from .common import StudyResult, check_level, median_seconds, savefig

#: A ray is "far" from the model when the segment from the eye to its hit in the stadium-only
#: scene stays more than this many bounding radii outside the model's inflated bounding sphere.
FAR_MARGIN = 1.0
#: The model's bounding sphere (centre of its bounding box, radius to its farthest vertex) is
#: inflated by this factor before distances are measured.
SPHERE_INFLATE = 1.05
#: Clearance bands (in bounding radii R) of the ``stadium_bands`` table; a first band holds the
#: rays that hit the model.
BANDS = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, np.inf)
#: Shells (distance of a tet's centroid from the model's centre, in R) of ``stadium_shells``.
SHELLS = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, np.inf)
#: Domain padding of the stadium scenes (fraction of the required box's diagonal, as the
#: animation's).
DOMAIN_PADDING = 0.02
#: The wide stadium camera (eye, target): low on the far side of the stadium, looking across it
#: at the model (the same for both model sizes).  The close camera is the animation's.
WIDE_CAMERA = ((0.0, 7.0, 38.0), (0.0, 1.0, 0.0))
#: Field of view (degrees) of the stadium cameras (as the animation's).
STADIUM_FOV = 50.0
#: Replication: copies (largest extent 2) on a square grid of this spacing in the x-z plane.
GRID_SPACING = 6.0
#: Replication: the eye is at copy 0's centre plus this offset (between copy 0 and its grid
#: neighbours), looking at copy 0 and so away from the grid: the other copies are beside or
#: behind the camera.
REPLICATION_EYE = (0.5 * GRID_SPACING, 0.6, 0.5 * GRID_SPACING)
REPLICATION_FOV = 30.0

_LEVELS = {
    "tiny": dict(model="icosphere", scales=(1.0, 4.0), size=32, meshes=("quality", "cdt"),
                 rep_model="icosphere-small", ks=(1, 4), rep_size=32, repeats=1, orders=3),
    "quick": dict(model="armadillo", scales=(1.0, 4.0), size=128, meshes=("quality", "cdt"),
                  rep_model="elephant", ks=(1, 4, 16), rep_size=128, repeats=5, orders=3),
    "full": dict(model="armadillo", scales=(1.0, 4.0), size=384, meshes=("quality", "cdt"),
                 rep_model="elephant", ks=(1, 4, 16, 64), rep_size=384, repeats=7, orders=5),
}
# orders: how many equivalent inputs the ``stadium_orders`` table measures (the input as given,
# then shuffled copies: TetGen's mesh of the same surfaces depends on their vertex and face order)

_ANIMATION = None


def _stadium_module():
    """``animations/teapot_in_stadium.py`` as a module (loaded once)."""
    global _ANIMATION
    if _ANIMATION is None:
        path = Path(__file__).resolve().parents[3] / "animations" / "teapot_in_stadium.py"
        if not path.exists():
            raise FileNotFoundError(
                f"the local-complexity study needs the scene script animations/{path.name} of "
                "the source checkout; run it from a checkout of the repository")
        spec = importlib.util.spec_from_file_location("_deformtet_teapot_in_stadium", path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
        _ANIMATION = module
    return _ANIMATION


def _model_mesh(name: str):
    import trimesh

    if name == "icosphere":
        return trimesh.creation.icosphere(subdivisions=3)
    if name == "icosphere-small":
        return trimesh.creation.icosphere(subdivisions=2)
    return trimesh.load(data_path(f"{name}.off"), process=False)


def _say(progress, msg):
    if progress:
        print(f"[local] {msg}", flush=True)


# ----------------------------------------------------------------------------- measurements
def _build_mesh(surfaces, domain, quality):
    return _build.tetrahedralize(surfaces, domain=domain, backend="tetgen", quality=quality,
                                 progress=False)


def _kd_tree(mesh):
    t0 = time.perf_counter()
    tree = KdTree(mesh)
    return tree, time.perf_counter() - t0


def _trace_both(mesh, cam, tree, repeats):
    """The walk (``render``, primary rays only) and the kd-tree on the camera's rays.

    Returns per-ray tets and kd nodes, both tracers' hits, and median times (the first walk
    render and the first kd trace are untimed warm-ups).
    """
    prim, total = [], []
    for i in range(repeats + 1):
        res = render(mesh, cam, shadows=False)
        if i:
            prim.append(res.timings["primary"])
            total.append(res.seconds)
    o, d = cam.rays()
    order = tile_order(*cam.shape)              # the walk's ray order, for the kd-tree too
    o_t, d_t = np.ascontiguousarray(o[order]), np.ascontiguousarray(d[order])
    kd_s, _ = median_seconds(lambda: tree.intersect(o_t, d_t), repeats=repeats)
    kd = tree.intersect(o, d)
    face = res.face.reshape(-1)
    # the seed's count: every ray walked to its end (no k-DOP cull and no early exit: both are
    # tests against a bound of all the surfaces, like the kd-tree's root box)
    walked = intersect(mesh, o, d, options=WalkOptions(early_exit=False))
    if not np.array_equal(walked.face, face):
        raise RuntimeError("the walk without the k-DOP cull hit other faces than render()")
    return dict(
        steps=res.steps.reshape(-1).astype(np.int64), face=face, lost=int(res.lost),
        steps_walked=np.asarray(walked.steps, np.int64),
        capped=int(res.step_cap_hits), kd_nodes=np.asarray(kd.cost, np.int64),
        kd_face=np.asarray(kd.face, np.int64), kd_t=np.asarray(kd.t, float),
        agreement=float(np.mean(face == kd.face)),
        walk_primary_ms=1e3 * float(np.median(prim)),
        walk_render_ms=1e3 * float(np.median(total)), kd_ms=1e3 * kd_s)


def ray_clearance(origins, directions, t_end, center, radius):
    """Smallest distance of each ray segment to a sphere.

    Parameters
    ----------
    origins, directions : (n, 3) float64
        Rays (unit directions).
    t_end : (n,) float64
        Segment ends (``inf``: the whole half-line).
    center : (3,) float64
    radius : float

    Returns
    -------
    (n,) float64
        Distance from the segment ``origin + t direction, 0 <= t <= t_end`` to the sphere's
        surface; 0 when the segment enters the sphere.
    """
    o = np.asarray(origins, float)
    d = np.asarray(directions, float)
    c = np.asarray(center, float)
    t = np.clip(np.einsum("ij,ij->i", c[None, :] - o, d), 0.0, np.asarray(t_end, float))
    closest = o + t[:, None] * d
    return np.maximum(np.linalg.norm(closest - c[None, :], axis=1) - float(radius), 0.0)


def _mean(a, mask):
    return float(a[mask].mean()) if mask.any() else float("nan")


def _tet_shells(mesh, center, radius):
    """Tet count and median edge length by distance of the tet centroid from ``center``."""
    p = mesh.points[mesh.tets]
    dist = np.linalg.norm(p.mean(axis=1) - center[None, :], axis=1) / radius
    i, j = np.array([0, 0, 0, 1, 1, 2]), np.array([1, 2, 3, 2, 3, 3])
    edge = np.linalg.norm(p[:, i] - p[:, j], axis=2).mean(axis=1)
    out = []
    for lo, hi in zip(SHELLS[:-1], SHELLS[1:]):
        k = (dist >= lo) & (dist < hi)
        out.append((int(k.sum()), float(np.median(edge[k])) if k.any() else float("nan")))
    return out


def equivalent_surface(mesh, seed: int):
    """The same closed surface with its vertices and faces in a random order and each face's
    vertices rotated cyclically (its winding kept): an equivalent input to a mesher.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    seed : int
        Seed of the permutations (``numpy.random.default_rng``).

    Returns
    -------
    trimesh.Trimesh
        The same triangles (as point triples, each in the same cyclic order) as ``mesh``.
    """
    import trimesh

    rng = np.random.default_rng(seed)
    v = np.asarray(mesh.vertices, float)
    f = np.asarray(mesh.faces, np.int64)
    perm = rng.permutation(len(v))          # new vertex k is old vertex perm[k]
    new_id = np.empty(len(v), np.int64)
    new_id[perm] = np.arange(len(v))
    f = new_id[f[rng.permutation(len(f))]]
    shift = rng.integers(0, 3, len(f))
    f = np.take_along_axis(f, (np.arange(3)[None, :] + shift[:, None]) % 3, axis=1)
    return trimesh.Trimesh(v[perm], f, process=False)


# ----------------------------------------------------------------------------- part 1: stadium
def _stadium_domain(surfaces, cameras):
    """The box the static scene requires for every camera (union of the required boxes)."""
    boxes = [required_domain(Scene(name="stadium_study", surfaces=surfaces, field=None,
                                   camera=cam, frames=1, padding=DOMAIN_PADDING))
             for cam in cameras]
    return np.stack([np.min([b[0] for b in boxes], axis=0),
                     np.max([b[1] for b in boxes], axis=0)])


def _stadium_case(cfg, tis, scale):
    """One model size of the stadium scenes: (surfaces with the model, model first; cameras
    {name: (eye, target)}; the domain, the same with and without the model; the centre and
    radius of the model's inflated bounding sphere)."""
    mm = None if cfg["model"] == "armadillo" else _model_mesh(cfg["model"])
    with_m = tis.surfaces(scale, True, model_mesh=mm)
    cameras = {"close": tis.camera(scale), "wide": WIDE_CAMERA}
    domain = _stadium_domain(with_m, cameras.values())
    model_v = np.asarray(with_m[0].vertices, float)
    center = 0.5 * (model_v.min(axis=0) + model_v.max(axis=0))
    radius = SPHERE_INFLATE * float(np.linalg.norm(model_v - center, axis=1).max())
    return with_m, cameras, domain, center, radius


def _stadium(cfg, progress):
    tis = _stadium_module()
    rows, bands, shells, panels = [], [], [], []
    for scale in cfg["scales"]:
        with_m, cameras, domain, center, radius = _stadium_case(cfg, tis, scale)
        without_m = tis.surfaces(scale, False)
        for kind in cfg["meshes"]:
            meshes = {}
            for label, surfs in (("with", with_m), ("without", without_m)):
                t0 = time.perf_counter()
                mesh = _build_mesh(surfs, domain, kind == "quality")
                tb = time.perf_counter() - t0
                tree, kd_build = _kd_tree(mesh)
                meshes[label] = (mesh, tree, kd_build)
                _say(progress, f"stadium, model scale {scale:g}, {kind}, {label} the model: "
                     f"{mesh.n_tets:,} tets (build or cache {tb:.1f} s, kd build "
                     f"{kd_build:.1f} s)")
            sh = {label: _tet_shells(m[0], center, radius) for label, m in meshes.items()}
            for b, (lo, hi) in enumerate(zip(SHELLS[:-1], SHELLS[1:])):
                shells.append({
                    "model_scale": scale, "mesh": kind, "from_R": lo, "to_R": hi,
                    "tets_with": sh["with"][b][0], "tets_without": sh["without"][b][0],
                    "median_edge_with": sh["with"][b][1],
                    "median_edge_without": sh["without"][b][1]})
            for cam_name, (eye, target) in cameras.items():
                cam = Camera(eye, target, fov_deg=STADIUM_FOV, width=cfg["size"],
                             height=cfg["size"])
                o, d = cam.rays()
                runs = {label: _trace_both(m, cam, tree, cfg["repeats"])
                        for label, (m, tree, _) in meshes.items()}
                # one classification of the rays for both scenes
                clear = ray_clearance(o, d, runs["without"]["kd_t"], center, radius)
                model_faces = np.flatnonzero(meshes["with"][0].surface_ids == 1)
                hit_model = np.isin(runs["with"]["face"], model_faces)
                far = clear > FAR_MARGIN * radius
                _say(progress, f"  {cam_name} camera, far rays {far.mean():.0%}: "
                     f"{_mean(runs['with']['steps'], far):.1f} tets with the model, "
                     f"{_mean(runs['without']['steps'], far):.1f} without; kd nodes "
                     f"{_mean(runs['with']['kd_nodes'], far):.1f} / "
                     f"{_mean(runs['without']['kd_nodes'], far):.1f}; walk = kd on "
                     f"{runs['with']['agreement']:.2%} / {runs['without']['agreement']:.2%}")
                ref = runs["without"]
                for label, r in runs.items():
                    mesh = meshes[label][0]
                    for g, mask in (("far", far), ("near", ~far), ("all", np.ones_like(far))):
                        tets, kd = _mean(r["steps"], mask), _mean(r["kd_nodes"], mask)
                        tets0, kd0 = _mean(ref["steps"], mask), _mean(ref["kd_nodes"], mask)
                        rows.append({
                            "model_scale": scale, "mesh": kind, "camera": cam_name,
                            "model": label, "rays": g, "n_rays": int(mask.sum()),
                            "ray_fraction": float(mask.mean()),
                            "tets_per_ray": tets, "tets_vs_without": tets / tets0,
                            "extra_tets": tets - tets0,
                            "kd_nodes_per_ray": kd, "kd_vs_without": kd / kd0,
                            "extra_kd_nodes": kd - kd0,
                            "agreement": _mean((r["face"] == r["kd_face"]).astype(float), mask),
                            "n_tets": int(mesh.n_tets),
                            "n_triangles": int(len(mesh.surface_faces)),
                            "lost": r["lost"], "step_cap_hits": r["capped"],
                            "walk_primary_ms": r["walk_primary_ms"], "kd_ms": r["kd_ms"],
                            "kd_build_ms": 1e3 * meshes[label][2],
                            "build_s": float(mesh.stats.get("build_seconds", float("nan"))),
                        })
                edges = np.asarray(BANDS) * radius
                for b in range(len(BANDS)):
                    if b == 0:
                        mask, lo, hi, name = hit_model, np.nan, np.nan, "hits the model"
                    else:
                        mask = (~hit_model) & (clear >= edges[b - 1]) & (clear < edges[b])
                        lo, hi = BANDS[b - 1], BANDS[b]
                        name = f">= {lo:g} R" if np.isinf(hi) else f"{lo:g}-{hi:g} R"
                    bands.append({
                        "model_scale": scale, "mesh": kind, "camera": cam_name,
                        "clearance": name, "clearance_from_R": lo, "clearance_to_R": hi,
                        "n_rays": int(mask.sum()),
                        "tets_with": _mean(runs["with"]["steps"], mask),
                        "tets_without": _mean(runs["without"]["steps"], mask),
                        "kd_nodes_with": _mean(runs["with"]["kd_nodes"], mask),
                        "kd_nodes_without": _mean(runs["without"]["kd_nodes"], mask),
                    })
                panels.append(dict(scale=scale, kind=kind, camera=cam_name, shape=cam.shape,
                                   far=far, costs=(runs["with"]["steps"],
                                                   runs["without"]["steps"],
                                                   runs["with"]["kd_nodes"],
                                                   runs["without"]["kd_nodes"])))
    return rows, bands, shells, panels


def _stadium_orders(cfg, progress):
    """The far-ray ratio of the quality mesh over equivalent inputs.

    For each model size, the scene with and without the model is meshed ``cfg["orders"]``
    times: as given (order 0, the ``stadium`` table's meshes), then with the model and the
    stadium each replaced by ``equivalent_surface`` (seeds 1, 2, ...; the stadium-only scene gets
    the same shuffled stadium).  Each camera renders both scenes once; the far rays are
    classified as in ``_stadium``, from the stadium-only scene's hit distances (the walk's
    here, equal to the kd-tree's to rounding).  The spread of the ratio over the orders is the
    error bar of the ``stadium`` table's single-order ratios.
    """
    tis = _stadium_module()
    rows = []
    for scale in cfg["scales"]:
        with_m, cameras, domain, center, radius = _stadium_case(cfg, tis, scale)
        for order in range(cfg["orders"]):
            surfs = with_m if order == 0 else [equivalent_surface(m, order) for m in with_m]
            meshes = {"with": _build_mesh(surfs, domain, True),
                      "without": _build_mesh(surfs[1:], domain, True)}
            for cam_name, (eye, target) in cameras.items():
                cam = Camera(eye, target, fov_deg=STADIUM_FOV, width=cfg["size"],
                             height=cfg["size"])
                o, d = cam.rays()
                res = {label: render(m, cam, shadows=False) for label, m in meshes.items()}
                clear = ray_clearance(o, d, res["without"].depth.reshape(-1), center, radius)
                far = clear > FAR_MARGIN * radius
                tw = _mean(res["with"].steps.reshape(-1).astype(float), far)
                to = _mean(res["without"].steps.reshape(-1).astype(float), far)
                rows.append({
                    "model_scale": scale, "camera": cam_name, "order": order,
                    "n_tets_with": int(meshes["with"].n_tets),
                    "n_tets_without": int(meshes["without"].n_tets),
                    "far_fraction": float(far.mean()), "far_tets_with": tw,
                    "far_tets_without": to, "far_vs_without": tw / to,
                    "lost": int(res["with"].lost + res["without"].lost),
                    "step_cap_hits": int(res["with"].step_cap_hits
                                         + res["without"].step_cap_hits)})
            _say(progress, f"stadium orders, model scale {scale:g}, order {order}: "
                 f"{meshes['with'].n_tets:,} / {meshes['without'].n_tets:,} tets; far rays x"
                 + ", x".join(f"{r['far_vs_without']:.2f}" for r in rows[-2:]))
    return rows


def _plot_stadium(panels, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    panels = sorted(panels, key=lambda p: (p["kind"] != "quality", p["kind"]))
    titles = ("walk tets, with model", "walk tets, without", "kd nodes, with model",
              "kd nodes, without")
    fig, axes = plt.subplots(len(panels), 4, figsize=(10.5, 2.75 * len(panels)),
                             squeeze=False, layout="constrained")
    for row, p in zip(axes, panels):
        h, w = p["shape"]
        for col, (ax, title, v) in enumerate(zip(row, titles, p["costs"])):
            ax.imshow(cost_to_rgb(v.reshape(h, w)), interpolation="nearest")
            if 0 < p["far"].mean() < 1:
                ax.contour(p["far"].reshape(h, w).astype(float), levels=[0.5],
                           colors="white", linewidths=0.7)
            ax.set_title(f"{title}\nfar rays: {_mean(v, p['far']):.1f}, all: {v.mean():.1f}",
                         fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
            if col == 0:
                ax.set_ylabel(f"{p['kind']}, scale {p['scale']:g}\n{p['camera']} camera",
                              fontsize=8)
    sm = ScalarMappable(norm=Normalize(0, DEFAULT_COST_VMAX), cmap="turbo")
    cb = fig.colorbar(sm, ax=axes, shrink=0.5, aspect=40)
    cb.set_label(f"tets (walk) or nodes (kd-tree) visited per ray; >= {DEFAULT_COST_VMAX} "
                 "saturates")
    fig.suptitle("Teapot in a stadium (Lagae and Dutre 2008, Fig. 8): cost per primary ray on "
                 "one fixed scale.\nInside the white line: rays passing within "
                 f"{FAR_MARGIN:g} R of the model's bounding sphere", fontsize=9)
    return savefig(fig, path)


# ----------------------------------------------------------------------------- part 2: replication
def replicated_surfaces(model, k: int, spacing: float = GRID_SPACING):
    """``k`` copies of ``model`` (centred, largest extent 2) on a square grid in the x-z plane.

    Parameters
    ----------
    model : trimesh.Trimesh
    k : int
        A perfect square (1, 4, 16, ...).
    spacing : float
        Grid spacing; copy ``(i, j)`` is centred at ``(i * spacing, 0, j * spacing)``.

    Returns
    -------
    list of trimesh.Trimesh
        Copy 0 (at the origin) first.

    Raises
    ------
    ValueError
        ``k`` is not a perfect square, or the spacing lets copies touch.
    """
    n = int(round(np.sqrt(k)))
    if k < 1 or n * n != k:
        raise ValueError(f"k must be a perfect square >= 1, got {k}")
    base = model.copy()
    base.apply_translation(-base.bounds.mean(axis=0))
    base.apply_scale(2.0 / base.extents.max())
    if spacing <= 2.0:
        raise ValueError(f"spacing must exceed the copies' extent 2, got {spacing}")
    out = []
    for i in range(n):
        for j in range(n):
            m = base.copy()
            m.apply_translation((i * spacing, 0.0, j * spacing))
            out.append(m)
    return out


def _replication(cfg, progress):
    model = _model_mesh(cfg["rep_model"])
    rows = []
    eye = np.asarray(REPLICATION_EYE, float)
    for k in cfg["ks"]:
        surfs = replicated_surfaces(model, k)
        # the domain's side in front of copy 0 (where the rays go) is the same for every k
        lo = surfs[0].bounds[0] - GRID_SPACING
        hi = np.max([s.bounds[1] for s in surfs], axis=0) + GRID_SPACING
        t0 = time.perf_counter()
        mesh = _build_mesh(surfs, np.stack([lo, hi]), True)
        tb = time.perf_counter() - t0
        kd_build_s, (tree, _) = median_seconds(lambda: _kd_tree(mesh), warmup=0,
                                               repeats=1 if k >= 16 else cfg["repeats"])
        cam = Camera(eye, np.zeros(3), fov_deg=REPLICATION_FOV, width=cfg["rep_size"],
                     height=cfg["rep_size"])
        r = _trace_both(mesh, cam, tree, cfg["repeats"])
        hit = r["face"] >= 0
        rows.append({
            "k": int(k), "n_triangles": int(len(mesh.surface_faces)), "n_tets": int(mesh.n_tets),
            "hit_fraction": float(hit.mean()),
            "tets_per_ray": float(r["steps"].mean()), "tets_per_hit_ray": _mean(r["steps"], hit),
            "tets_per_ray_no_kdop": float(r["steps_walked"].mean()),
            "kd_nodes_per_ray": float(r["kd_nodes"].mean()),
            "kd_nodes_per_hit_ray": _mean(r["kd_nodes"], hit),
            "walk_primary_ms": r["walk_primary_ms"], "walk_render_ms": r["walk_render_ms"],
            "kd_ms": r["kd_ms"], "kd_build_ms": 1e3 * kd_build_s,
            "build_s": float(mesh.stats.get("build_seconds", float("nan"))),
            "agreement": r["agreement"], "lost": r["lost"], "step_cap_hits": r["capped"],
        })
        _say(progress, f"replication k={k}: {len(mesh.surface_faces):,} triangles, "
             f"{mesh.n_tets:,} tets (build or cache {tb:.1f} s), {r['steps'].mean():.1f} "
             f"tets/ray, {r['kd_nodes'].mean():.1f} kd nodes/ray, walk = kd on "
             f"{r['agreement']:.2%}")
    return rows


def _plot_replication(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tri = [r["n_triangles"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    a.plot(tri, [r["tets_per_ray_no_kdop"] for r in rows], "o-", color="C0",
           label="walk: tets / ray (every ray walked)")
    a.plot(tri, [r["tets_per_ray"] for r in rows], "o:", color="C0",
           label="walk: tets / ray (with the culls)")
    a.plot(tri, [r["tets_per_hit_ray"] for r in rows], "o--", color="C0",
           label="walk: tets / ray hitting")
    a.plot(tri, [r["kd_nodes_per_ray"] for r in rows], "s-", color="C1",
           label="kd: nodes / ray")
    a.plot(tri, [r["kd_nodes_per_hit_ray"] for r in rows], "s--", color="C1",
           label="kd: nodes / ray hitting")
    a.set_ylim(bottom=0)
    a.set_ylabel("visited per primary ray")
    b.plot(tri, [r["walk_primary_ms"] for r in rows], "o-", color="C0",
           label="walk: primary rays")
    b.plot(tri, [r["kd_ms"] for r in rows], "s-", color="C1", label="kd: primary rays")
    b.plot(tri, [r["kd_build_ms"] for r in rows], "^:", color="C1", label="kd: build")
    b.set_yscale("log")
    b.set_ylabel("ms (median)")
    for ax in (a, b):
        ax.set_xscale("log")
        ax.set_xlabel("scene triangles (k = " + ", ".join(str(r["k"]) for r in rows)
                      + " copies)")
        ax.legend(fontsize=8)
    fig.suptitle(f"Replicated model, {rows[0]['n_triangles']:,} triangles per copy, camera on "
                 "one copy: cost against global complexity", fontsize=10)
    return savefig(fig, path)


# ----------------------------------------------------------------------------- notes
def _pick(rows, **kw):
    return [r for r in rows if all(r.get(k) == v for k, v in kw.items())]


def _span(values, fmt):
    """``"a"`` or ``"a to b"``: the range of values in one format."""
    lo, hi = format(min(values), fmt), format(max(values), fmt)
    return lo if lo == hi else f"{lo} to {hi}"


def _mesh_kind_note(cfg, stadium, kind) -> str:
    """Far and near rays of one mesh kind, walk against kd-tree, over every stadium case."""
    cases = len(cfg["scales"]) * 2
    far_w = _pick(stadium, mesh=kind, model="with", rays="far")
    near_w = _pick(stadium, mesh=kind, model="with", rays="near")
    return (
        f"Stadium, {kind} mesh ({cases} cases: model scales "
        f"{', '.join(f'{x:g}' for x in cfg['scales'])} x close and wide cameras): on the "
        f"rays far from the model ({_span([100 * r['ray_fraction'] for r in far_w], '.0f')}% "
        f"of the pixels) the walk visits {_span([r['tets_per_ray'] for r in far_w], '.1f')} "
        "tets per ray with the model against "
        f"{_span([r['tets_per_ray'] - r['extra_tets'] for r in far_w], '.1f')} without "
        f"(x{_span([r['tets_vs_without'] for r in far_w], '.2f')}, "
        f"{_span([r['extra_tets'] for r in far_w], '+.1f')} tets); on the rays near it "
        f"{_span([r['extra_tets'] for r in near_w], '+.1f')} tets. The kd-tree visits "
        f"x{_span([r['kd_vs_without'] for r in far_w], '.2f')} nodes on far rays "
        f"({_span([r['extra_kd_nodes'] for r in far_w], '+.1f')}) and "
        f"{_span([r['extra_kd_nodes'] for r in near_w], '+.1f')} on near rays.")


def _claim_notes(cfg, stadium, bands, shells, q_far, worst, orders) -> list:
    """Whether the quality mesh's far rays cost what the stadium alone costs (the paper's
    claim), and if not, why (the graded zone of the quality refinement)."""
    # over the equivalent inputs too (``stadium_orders``: the same scenes in other orders)
    worst_any = max([worst] + [r["far_vs_without"] for r in orders])
    if worst_any <= 1.25:
        also = (f" (within {100 * (worst_any - 1):.0f}% over the equivalent inputs of "
                "`stadium_orders`)" if worst_any > worst else "")
        return [
            f"With the quality mesh, far rays cost within {100 * (worst - 1):.0f}% of the "
            f"stadium-only tets{also}: the walk's cost follows local, not global, "
            "complexity, as the paper claims; the model's tets are paid by the rays near "
            "it."]
    deep = [b for b in _pick(bands, mesh="quality") if b["clearance_from_R"] == 8.0
            and b["n_rays"] > 0]
    out = [
        "The paper's claim is therefore not reproduced in its strict form: with the "
        f"quality mesh, far rays cost up to x{worst:.2f} the stadium-only tets"
        + (f" (x{worst_any:.2f} over the equivalent inputs of `stadium_orders`)"
           if worst_any > worst else "") + ". The "
        "excess is smaller than on near rays and falls with the rays' distance from "
        "the model (`stadium_bands`), but it does not vanish inside the stadium"
        + (": rays passing more than 8 R from the model still visit "
           f"{_span([b['tets_with'] for b in deep], '.1f')} tets against "
           f"{_span([b['tets_without'] for b in deep], '.1f')}." if deep else ".")]
    sh_q = [x for x in _pick(shells, mesh="quality") if x["from_R"] >= 4.0]
    alone = _pick(stadium, mesh="quality", model="without", rays="all")
    if sh_q and alone:
        n_w = sum(x["tets_with"] for x in sh_q) / len(cfg["scales"])
        n_o = sum(x["tets_without"] for x in sh_q) / len(cfg["scales"])
        out.append(
            f"Why: the stadium alone is a very coarse mesh ({alone[0]['n_tets']:,} "
            "tets), so a ray crosses a handful of huge tets. TetGen's quality "
            f"refinement (radius-edge ratio <= {_build.TETGEN_MINRATIO:g}, dihedral "
            f"angles >= {_build.TETGEN_MINDIHEDRAL:g} degrees) grades the "
            "tets from the model's small triangles up to the stadium's size over a zone "
            f"reaching well beyond the model: farther than 4 R from it there are "
            f"{n_w:,.0f} tets with the model against {n_o:,.0f} without (mean over the "
            "model sizes; `stadium_shells` gives the median edge lengths). A ray "
            "crossing that zone pays for it even when it never comes near the model.")
    return out


def _kd_far_notes(q_far, worst) -> list:
    """What the model costs the kd-tree on far rays, against the walk."""
    kd_far = [r["kd_vs_without"] for r in q_far]
    if max(kd_far) <= 1.5:
        return [
            "Nor does the kd-tree pay the model's global complexity on far rays "
            f"(x{_span(kd_far, '.2f')} nodes): the SAH build isolates the model in a "
            "subtree that rays passing outside its box skip. Its extra cost is on the rays "
            "near the model, as for the walk."]
    if max(kd_far) > worst:
        return [
            f"The kd-tree pays more for the model on far rays than the walk does: "
            f"x{_span(kd_far, '.2f')} nodes "
            f"({_span([r['extra_kd_nodes'] for r in q_far], '+.1f')}) against "
            f"x{_span([r['tets_vs_without'] for r in q_far], '.2f')} tets."]
    return []


def _floor_notes() -> list:
    """How the stadium's floor is built, and why its grading matters to the far rays."""
    rings = getattr(_stadium_module(), "FLOOR_RINGS", 0)
    if not rings:
        return []
    return [
        f"The stadium's floor is graded towards the model ({rings} rings of vertices "
        "at halving radii, `animations/teapot_in_stadium.py`), so the stadium itself is "
        "refined where the model stands and its own rays cost more than over a coarse "
        "floor. The grading keeps the model's tets near the model: TetGen (`-Y`) keeps every "
        "floor triangle a single tet face, so over one fan of 50-unit floor triangles under "
        "the model (`stadium_solid(floor_rings=0)`) tets fan out from the model's feet across "
        "the whole floor, and the far rays crossing them pay for the model."]


def _orders_notes(orders) -> list:
    """The spread of the far-ray ratio over equivalent inputs (``stadium_orders``)."""
    if len({r["order"] for r in orders}) <= 1:
        return []
    spans = []
    for sc_, cam_ in sorted({(r["model_scale"], r["camera"]) for r in orders}):
        v = [r["far_vs_without"] for r in _pick(orders, model_scale=sc_, camera=cam_)]
        spans.append(f"scale {sc_:g} {cam_}: x{_span(v, '.2f')}")
    n_ord = len({r["order"] for r in orders})
    allv = [r["far_vs_without"] for r in orders]
    return [
        f"Equivalent inputs (`stadium_orders`): meshing the same surfaces in {n_ord} "
        "vertex and face orders (the input as given, then shuffled with each face's "
        "vertices rotated, `equivalent_surface`), the quality mesh's far rays cost "
        f"x{_span(allv, '.2f')} the stadium-only tets ({'; '.join(spans)}): TetGen's "
        "mesh, and so each single ratio above, depends on the order of its input by "
        "about that much."]


def _cdt_notes(stadium, q_far, worst) -> list:
    """The constrained Delaunay mesh's far rays against the quality mesh's."""
    c_far = _pick(stadium, mesh="cdt", model="with", rays="far")
    if not c_far:
        return []
    better = max(r["tets_vs_without"] for r in c_far) > worst
    return [
        "The constrained Delaunay mesh (no Steiner points) charges far rays x"
        f"{_span([r['tets_vs_without'] for r in c_far], '.2f')} against x"
        f"{_span([r['tets_vs_without'] for r in q_far], '.2f')} with the quality mesh"
        + (": without refinement, long thin tets fan out from the model's vertices to "
           "the distant stadium, and the rays crossing them pay; for far rays the "
           "quality mesh is the better one, as the paper argues." if better else
           ": here the quality mesh is not the better one for far rays.")]


def _quality_notes(cfg, stadium, bands, shells, orders) -> list:
    """What the quality mesh's far rays show (empty without quality-mesh rows)."""
    q_far = _pick(stadium, mesh="quality", model="with", rays="far")
    if not q_far:
        return []
    worst = max(r["tets_vs_without"] for r in q_far)
    return (_claim_notes(cfg, stadium, bands, shells, q_far, worst, orders)
            + _kd_far_notes(q_far, worst) + _floor_notes() + _orders_notes(orders)
            + _cdt_notes(stadium, q_far, worst))


def _replication_cost_note(a, b, g_walk, g_kd) -> str:
    """Tets, nodes and times per ray from the fewest copies ``a`` to the most ``b``."""
    return (
        f"Replication, k = {a['k']} to {b['k']} copies ({a['n_triangles']:,} to "
        f"{b['n_triangles']:,} triangles, {a['n_tets']:,} to {b['n_tets']:,} tets), the "
        f"camera on one copy: walking every ray to its end (the seed's count, without the "
        f"k-DOP cull and the early exit) visits {a['tets_per_ray_no_kdop']:.1f} -> "
        f"{b['tets_per_ray_no_kdop']:.1f} "
        f"tets per ray (x{g_walk:.2f}; with them {a['tets_per_ray']:.1f} -> "
        f"{b['tets_per_ray']:.1f}, the single copy's bounds deciding the rays that miss it; "
        f"rays hitting the copy {a['tets_per_hit_ray']:.1f} -> "
        f"{b['tets_per_hit_ray']:.1f}), the kd-tree "
        f"{a['kd_nodes_per_ray']:.1f} -> {b['kd_nodes_per_ray']:.1f} nodes (x{g_kd:.2f}; "
        f"hitting rays {a['kd_nodes_per_hit_ray']:.1f} -> {b['kd_nodes_per_hit_ray']:.1f}). "
        f"Primary-ray time: walk {a['walk_primary_ms']:.1f} -> {b['walk_primary_ms']:.1f} "
        f"ms, kd-tree {a['kd_ms']:.1f} -> {b['kd_ms']:.1f} ms; kd build "
        f"{a['kd_build_ms']:.0f} -> {b['kd_build_ms']:.0f} ms.")


def _replication_trend_note(a, b, g_walk, g_kd) -> str:
    """Whether the walk's cost per ray follows the local complexity as the copies grow."""
    if g_walk > 1.15:
        return (f"The walk's tets per ray grow with k (x{g_walk:.2f}): for k > 1 the eye sits "
                "between copies, so the tets around it and along the start of every ray are "
                "refined by the neighbouring copies.")
    text = ("The walk's cost per ray follows the local complexity here: it stays flat "
            f"while the scene grows {b['n_triangles'] / a['n_triangles']:.0f}-fold")
    text += (", whereas the kd-tree's node count grows with the depth of its tree "
             "(logarithmically in the triangle count)." if g_kd > 1.15 else
             "; so does the kd-tree's.")
    if b["kd_ms"] < b["walk_primary_ms"]:
        text += (" At these sizes that growth does not make the kd-tree slower than the "
                 f"walk ({b['kd_ms']:.1f} against {b['walk_primary_ms']:.1f} ms at "
                 f"k = {b['k']}); what grows about linearly is the kd-tree's build "
                 "time.")
    t_walk = b["walk_primary_ms"] / a["walk_primary_ms"]
    if t_walk > 1.25:
        text += (f" The walk's time still grows x{t_walk:.2f} although its tets per ray "
                 "do not; the likely cause is memory locality (the mesh is "
                 f"{b['n_tets'] / a['n_tets']:.0f} times larger, so the tets a frame "
                 "touches are more spread out), besides timing noise on the shared "
                 "machine.")
    return text


def _replication_notes(replication) -> list:
    if not replication:
        return []
    a, b = replication[0], replication[-1]
    g_walk = b["tets_per_ray_no_kdop"] / a["tets_per_ray_no_kdop"]
    g_kd = b["kd_nodes_per_ray"] / a["kd_nodes_per_ray"]
    return [_replication_cost_note(a, b, g_walk, g_kd),
            _replication_trend_note(a, b, g_walk, g_kd)]


def _correctness_note(stadium, replication) -> str:
    """The walk's agreement with the kd-tree, and the rays lost or capped, over every scene."""
    agree = [r["agreement"] for r in stadium if r["rays"] == "all"]
    agree += [r["agreement"] for r in replication]
    bad = sum(r["lost"] + r["step_cap_hits"] for r in stadium if r["rays"] == "all")
    bad += sum(r["lost"] + r["step_cap_hits"] for r in replication)
    return (
        f"Correctness: the walk's hit face equals the kd-tree's on at least "
        f"{100 * min(agree):.3f}% of the rays of every scene and camera; {bad} rays were lost or "
        "stopped by the step cap. Times are medians after a warm-up on a shared 2-core machine "
        "(both tracers use all threads); the walk's time is its primary-ray kernel in "
        "`render()`.")


def _notes(cfg, stadium, bands, shells, replication, orders=()):
    """The part's findings as markdown bullet lines (no leading ``- ``): each mesh kind's far
    and near rays, what the quality mesh's far rays show, the replication, correctness."""
    notes = [_mesh_kind_note(cfg, stadium, kind) for kind in cfg["meshes"]]
    notes += _quality_notes(cfg, stadium, bands, shells, orders)
    notes += _replication_notes(replication)
    notes.append(_correctness_note(stadium, replication))
    return notes


# ----------------------------------------------------------------------------- entry point
def run(level, out, progress=True) -> StudyResult:
    """Run the local-versus-global complexity study (Lagae and Dutre 2008, Figure 8).

    Parameters
    ----------
    level : {"tiny", "quick", "full"}
        ``tiny``: an icosphere in the stadium, 32 x 32 rays, 1 and 4 replicated icospheres
        (seconds); ``quick``: the Armadillo, 128 x 128 rays, 1, 4 and 16 elephants; ``full``:
        384 x 384 rays, 1 to 64 elephants.
    out : path
        Folder for the PNGs (created): ``local_stadium_cost.png`` (cost images, one fixed
        scale) and ``local_replication.png``.
    progress : bool
        Print one line per measured scene.

    Returns
    -------
    StudyResult
        ``tables``: ``stadium`` (per model scale, mesh kind, camera, with/without the model and
        ray group far/near/all), ``stadium_bands`` (costs by the rays' clearance from the
        model), ``stadium_shells`` (tets by distance from the model), ``stadium_orders`` (the
        quality mesh's far-ray ratio over equivalent inputs: the same surfaces in other vertex
        and face orders, ``equivalent_surface``) and ``replication`` (per number of copies k).

    Raises
    ------
    ValueError
        Unknown level.
    InputError
        TetGen is not installed (the study measures TetGen's meshes).
    """
    level = check_level(level)
    if not _build.has_tetgen():
        raise InputError("the local-complexity study needs TetGen: pip install "
                         "'deformtet[tetgen]'")
    cfg = _LEVELS[level]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    stadium, bands, shells, panels = _stadium(cfg, progress)
    orders = _stadium_orders(cfg, progress) if "quality" in cfg["meshes"] else []
    replication = _replication(cfg, progress)
    plots = [_plot_stadium(panels, out / "local_stadium_cost.png"),
             _plot_replication(replication, out / "local_replication.png")]
    res = StudyResult(name="local",
                      tables={"stadium": stadium, "stadium_bands": bands,
                              "stadium_shells": shells, "stadium_orders": orders,
                              "replication": replication},
                      plots=plots, notes=_notes(cfg, stadium, bands, shells, replication,
                                                orders))
    res.seconds = time.perf_counter() - t0
    return res

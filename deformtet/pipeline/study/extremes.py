"""Numerical stability of the tet walk at the extremes (the ``extremes`` part of the study).

Every case traces rays through one TetMesh in float64 and in float32 and compares them with the
brute-force oracle (:func:`deformtet.accel.bruteforce.brute_force_intersect`, Woop, Benthin and
Wald's watertight test in float64 against every triangle) on the SAME triangles
(``mesh.points``, ``mesh.surface_faces``):

a. rays exactly through vertices, along edges and inside faces of a Kuhn (Freudenthal) grid
   with constrained faces (an axis-aligned box and a slanted wall ``x - y = 3``);
b. rays grazing a constrained face: in its plane, and at 1e-3 ... 1e-12 radians to it;
c. sliver tets: a twist integrated to just before the first tet inverts (minimum volume ratio
   1e-6 and 1e-9, and a frame whose sliver only float32 rounding inverts), rays aimed through
   the slivers;
d. the scene scaled by 1e-6 and 1e6 and moved 1e6 from the origin (mesh, camera and rays),
   traced by ``render``; a 10x smaller scene at 1e6 with random rays; the Kuhn grid at 1e6;
e. ray origins exactly on a vertex, an edge and a face of the tet mesh, constrained or not, and
   a camera on a constrained face looking both ways (``render``);
f. twists of increasing strength up to and past the first inversion, through the frame
   validation of the animation pipeline (``advance_frame``).

What counts as a wrong hit (:func:`compare_with_oracle`): the walk's answer ``(t_w, f_w)`` and
the oracle's ``(t_o, f_o)`` for one ray, with ``L`` the domain diagonal and a tolerance per
precision (:data:`TOLERANCES`: ``rel``, ``cond``, ``near``), ``tol(t) = rel t + cond L / |cos|``
the depth tolerance (``cos`` between the ray and the face normal):

- the same face: wrong if ``|t_w - t_o| > tol(t_o)`` (never a tie).  The second term is the
  conditioning of a hit: moving the geometry by ``delta`` moves a hit at a grazing angle by
  ``delta / |cos|``, so no method (the oracle included) gets a grazing depth better than that;
- different faces: a tie when the oracle's hit point lies within ``near L + tol`` of the walk's
  triangle and the depths agree within that (a ray through a shared edge or vertex may report
  either face);
- the walk hits, the oracle misses: a tie when the walk's hit point lies within
  ``near L + tol`` of its triangle (a ray touching a triangle's boundary may hit or miss it);
- anything else not yet a tie (the walk misses a hit of the oracle, say): a tie when the oracle
  gives the walk's answer for one of 17 nearby rays: 16 parallel rays moved by ``near L``
  perpendicular to the ray (a ray touching a silhouette edge or vertex) and the ray started
  ``near L`` further along (an origin on a surface, where the oracle's sign of t is rounding).
  "The walk's answer" is: both miss, or a hit at the walk's depth (within ``tol`` plus
  ``near L (1 + 1 / |cos|)``) on the walk's triangle or within ``near L + tol`` of it (a
  second tie further along the ray);
- a walk hit within ``near L`` of the ray's origin, on a triangle through the origin (a ray
  starting on a surface and reporting it), is a tie only by the ray started further along:
  hits need ``t > 0``.

Ties are counted separately.  float32 uses the same rules with its own, measured, tolerance.
"""
from __future__ import annotations

import contextlib
import itertools
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from .common import StudyResult, check_level

#: per precision: ``rel`` (relative depth), ``cond`` (times L / |cos|: conditioning of the hit
#: depth, 16 units of roundoff of the precision), ``near`` (times L: the tie distance).  The
#: float32 ``rel`` was chosen by this part of the study (``deformtet bench tradeoff --parts
#: extremes``, levels quick and full): it lies above the largest ``max_depth_err`` of the
#: float32 rows on non-grazing rays, which arise near the sphere's silhouette (its notes report
#: that maximum in every run; ``docs/perf-log.md``).
TOLERANCES = {
    "float64": {"rel": 1e-9, "cond": 16 * 2.0**-53, "near": 1e-9},
    "float32": {"rel": 1e-5, "cond": 16 * 2.0**-24, "near": 1e-5},
}

PRECISIONS = ("float64", "float32")

#: rays per sub-family of each case, and image size of the rendered cases, per level
_SIZES = {
    "tiny": {"rays": 150, "image": 24, "subdiv": 1, "sliver_rays": 300},
    "quick": {"rays": 2000, "image": 128, "subdiv": 2, "sliver_rays": 4000},
    "full": {"rays": 12000, "image": 512, "subdiv": 3, "sliver_rays": 30000},
}


# ============================================================================ oracle comparison
@dataclass
class Comparison:
    """A walk's hits against the oracle (see the module docstring for the rules).

    Attributes
    ----------
    n : int
        Rays.
    wrong : (n,) bool
        Wrong hits (hit/miss, face or depth).
    n_hitmiss, n_face, n_depth : int
        Wrong hits by kind.
    n_ties : int
        Disagreements that are ties (not wrong).
    max_depth_err : float
        Largest ``|t_w - t_o| / L`` over rays that hit the same face.
    """

    n: int
    wrong: np.ndarray
    n_hitmiss: int
    n_face: int
    n_depth: int
    n_ties: int
    max_depth_err: float

    @property
    def n_wrong(self) -> int:
        return int(self.wrong.sum())


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _segment_distance(p, a, b):
    ab = b - a
    den = np.einsum("ij,ij->i", ab, ab)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.clip(np.einsum("ij,ij->i", p - a, ab) / den, 0.0, 1.0)
    s = np.where(den > 0, s, 0.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def point_triangle_distance(p, a, b, c) -> np.ndarray:
    """Euclidean distance from points to (closed) triangles.

    Parameters
    ----------
    p, a, b, c : (k, 3) float64
        Points and the corners of their triangles.

    Returns
    -------
    (k,) float64
        The distance to the plane when the foot of the perpendicular lies in the triangle, else
        to the nearest edge (a degenerate triangle: its edges).
    """
    n = np.cross(b - a, c - a)
    nn = np.linalg.norm(n, axis=1)
    d_edges = np.minimum(np.minimum(_segment_distance(p, a, b), _segment_distance(p, b, c)),
                         _segment_distance(p, c, a))
    ok = nn > 0
    nh = np.where(ok[:, None], n / np.where(ok, nn, 1.0)[:, None], 0.0)
    h = np.einsum("ij,ij->i", p - a, nh)
    q = p - h[:, None] * nh
    # the foot is inside when it lies on the inner side of all three edges
    s1 = np.einsum("ij,ij->i", np.cross(b - a, q - a), nh)
    s2 = np.einsum("ij,ij->i", np.cross(c - b, q - b), nh)
    s3 = np.einsum("ij,ij->i", np.cross(a - c, q - c), nh)
    inside = ok & (s1 >= 0) & (s2 >= 0) & (s3 >= 0)
    return np.where(inside, np.abs(h), d_edges)


def _perpendicular_frame(d):
    """Two unit vectors perpendicular to each (unit) row of d and to each other."""
    a = np.where((np.abs(d[:, 0]) < 0.6)[:, None], [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = _unit(np.cross(d, a))
    return e1, np.cross(d, e1)


def compare_with_oracle(points, faces, origins, directions, t, face, *, precision="float64",
                        oracle=None) -> Comparison:
    """Classify a walk's hits against the brute-force oracle on the same triangles.

    Parameters
    ----------
    points : (n, 3) float64
        ``mesh.points``.
    faces : (f, 3) int
        ``mesh.surface_faces`` (the indices the walk reports).
    origins, directions : (r, 3) float64
    t : (r,) float64
        The walk's distances, inf for a miss.
    face : (r,) int
        The walk's faces, -1 for a miss.
    precision : {"float64", "float32"}
        Selects the tolerance (:data:`TOLERANCES`).
    oracle : (t_o, f_o), optional
        Precomputed oracle answers for these rays.

    Returns
    -------
    Comparison
    """
    from ...accel.bruteforce import brute_force_intersect

    tol = TOLERANCES[precision]
    P = np.asarray(points, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    o = np.ascontiguousarray(origins, dtype=np.float64)
    d = np.ascontiguousarray(directions, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    face = np.asarray(face, dtype=np.int64)
    L = float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))
    near = tol["near"] * L
    if oracle is None:
        t_o, f_o = brute_force_intersect(P, F, o, d)
    else:
        t_o, f_o = (np.asarray(a) for a in oracle)
    tri = P[F]
    nrm = _unit(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))

    def inv_cos(fi, idx):
        with np.errstate(divide="ignore"):
            return 1.0 / np.abs(np.einsum("ij,ij->i", nrm[fi], d[idx]))

    def depth_tol(fi, tref, idx):
        return tol["rel"] * np.abs(tref) + tol["cond"] * L * inv_cos(fi, idx)

    n = len(o)
    max_err = 0.0
    agree = (face == f_o) & (face < 0)
    same = (face == f_o) & (face >= 0)
    if same.any():
        i = np.flatnonzero(same)
        err = np.abs(t[i] - t_o[i])
        agree[i] = err <= depth_tol(face[i], t_o[i], i)
        max_err = float(err.max() / L)
    # (i) geometric ties: the walk's triangle passes (within the tie distance plus the depth
    # tolerance) through the oracle's hit point, or through the walk's own hit point when the
    # oracle misses
    tie = np.zeros(n, dtype=bool)
    # a walk hit at the ray's origin, on a triangle through the origin, is no edge or vertex
    # tie: only the oracle started a hair further along may explain it (below)
    at_origin = (face >= 0) & (t <= near)
    j = np.flatnonzero(at_origin)
    if len(j):
        tw = tri[face[j]]
        at_origin[j] = point_triangle_distance(o[j], tw[:, 0], tw[:, 1],
                                               tw[:, 2]) <= 64 * 2.0**-53 * L
    i = np.flatnonzero((face != f_o) & (face >= 0) & ~at_origin)
    if len(i):
        tw = tri[face[i]]
        tref = np.where(f_o[i] >= 0, t_o[i], t[i])
        p = o[i] + tref[:, None] * d[i]
        slack = near + depth_tol(face[i], tref, i)
        dist = point_triangle_distance(p, tw[:, 0], tw[:, 1], tw[:, 2])
        ok = (dist <= slack) & ((f_o[i] < 0) | (np.abs(t[i] - t_o[i]) <= slack))
        tie[i[ok]] = True
    # (ii) the walk's answer is the oracle's for a nearby ray: 16 parallel rays moved by the tie
    # distance, and the ray started the tie distance further along (an origin on a surface:
    # the oracle's sign of t is then rounding)
    i = np.flatnonzero(~agree & ~tie & ~same)  # a depth error on the right face is never a tie
    if len(i):
        e1, e2 = _perpendicular_frame(d[i])
        ang = np.arange(16) * (2 * np.pi / 16)
        shift = (np.cos(ang)[None, :, None] * e1[:, None, :]
                 + np.sin(ang)[None, :, None] * e2[:, None, :]) * near
        shift = np.concatenate([shift, near * d[i, None, :]], axis=1)  # (k, 17, 3)
        op = (o[i, None, :] + shift).reshape(-1, 3)
        dp = np.repeat(d[i], 17, axis=0)
        tp, fp = brute_force_intersect(P, F, op, dp)
        tp = tp.reshape(-1, 17)
        tp[:, 16] += near
        fp = fp.reshape(-1, 17)
        fp[at_origin[i], :16] = -2  # matches nothing
        fw = face[i][:, None]
        both_miss = (fw < 0) & (fp < 0)
        fi = np.maximum(face[i], 0)
        with np.errstate(invalid="ignore"):
            slack = np.where(face[i] >= 0, depth_tol(fi, t[i], i)
                             + near * (1.0 + inv_cos(fi, i)), 0.0)
            close = (fw >= 0) & (fp >= 0) & (np.abs(tp - t[i][:, None]) <= slack[:, None])
        # the moved ray's hit is the walk's: its face, or a point on the walk's triangle (a
        # second tie further along the ray, e.g. through another vertex)
        on_tri = fp == fw
        k, j = np.nonzero(close & ~on_tri)
        if len(k):
            tw = tri[face[i][k]]
            pp = op.reshape(-1, 17, 3)[k, j] + np.where(j == 16, -near, 0.0)[:, None] * d[i][k]
            pp = pp + tp[k, j, None] * d[i][k]
            dist = point_triangle_distance(pp, tw[:, 0], tw[:, 1], tw[:, 2])
            on_tri[k, j] = dist <= near + slack[k]
        tie[i[(both_miss | (close & on_tri)).any(axis=1)]] = True
    wrong = ~agree & ~tie
    hitmiss = wrong & ((face >= 0) != (f_o >= 0))
    wface = wrong & (face != f_o) & ~hitmiss
    wdepth = wrong & ~hitmiss & ~wface
    return Comparison(n=n, wrong=wrong, n_hitmiss=int(hitmiss.sum()), n_face=int(wface.sum()),
                      n_depth=int(wdepth.sum()), n_ties=int(tie.sum()), max_depth_err=max_err)


# ============================================================================ scenes
def kuhn_lattice(n: int):
    """Points (integer coordinates, float64) and tets of the Kuhn (Freudenthal) subdivision of
    [0, n]^3: each unit cube split into 6 tets along its main diagonal, one per permutation of
    the axes.

    Returns
    -------
    points : ((n + 1)^3, 3) float64
    tets : (6 n^3, 4) int64
    """
    g = np.arange(n + 1)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3).astype(float)

    def idx(c):
        return (c[0] * (n + 1) + c[1]) * (n + 1) + c[2]

    tets = []
    for cube in itertools.product(range(n), repeat=3):
        for perm in itertools.permutations(range(3)):
            c = list(cube)
            vs = [idx(c)]
            for ax in perm:
                c[ax] += 1
                vs.append(idx(c))
            tets.append(vs)
    return pts, np.asarray(tets, dtype=np.int64)


def kuhn_scene(n: int = 6):
    """TetMesh of the Kuhn (Freudenthal) subdivision of [0, n]^3 (6 tets per unit cube, integer
    vertices), label 1 inside the box [2, 4]^3 and label 2 where ``x - y > n / 2``: the box
    surface (axis-aligned) and the slanted wall ``x - y = n / 2`` are constrained, and every
    vertex, edge and face lies on exactly representable coordinates."""
    from ...mesh.tetmesh import TetMesh

    pts, tets = kuhn_lattice(n)
    cen = pts[tets].mean(axis=1)
    labels = ((cen > 2) & (cen < 4)).all(axis=1).astype(int)
    labels[cen[:, 0] - cen[:, 1] > n / 2] = 2
    return TetMesh.from_tets(pts, tets, labels)


def _kuhn_on_surface(p, n=6):
    """Points of the Kuhn scene lying on a constrained face (or on the domain boundary)."""
    in_box = ((p >= 2) & (p <= 4)).all(axis=1)
    on_box = in_box & ((p == 2) | (p == 4)).any(axis=1)
    on_wall = p[:, 0] - p[:, 1] == n / 2
    on_domain = ((p <= 0) | (p >= n)).any(axis=1)
    return on_box | on_wall | on_domain


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level prints on file descriptor 1 (TetGen's wrapper prints its progress)."""
    try:
        fd = os.dup(1)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)


def sphere_scene(subdiv: int = 2, half: float = 2.0):
    """TetMesh of a unit icosphere inside the box [-half, half]^3 (TetGen quality mesh)."""
    import tetgen
    import trimesh

    from ...mesh.tetmesh import TetMesh

    s = trimesh.creation.icosphere(subdivisions=subdiv, radius=1.0)
    box = trimesh.creation.box(bounds=[[-half] * 3, [half] * 3])
    v = np.vstack([s.vertices, box.vertices])
    f = np.vstack([s.faces, box.faces + len(s.vertices)])
    with _quiet_stdout():
        nodes, elems = tetgen.TetGen(v, f).tetrahedralize(switches="pq1.5YQ")[:2]
    cen = nodes[elems].mean(axis=1)
    labels = trimesh.Trimesh(s.vertices, s.faces, process=False).contains(cen).astype(int)
    return TetMesh.from_tets(nodes, elems, labels, constrained_faces=np.asarray(s.faces))


def transformed(mesh, scale=1.0, offset=0.0):
    """The same topology over ``points * scale + offset`` (also its rest positions)."""
    from ...mesh.tetmesh import TetMesh

    p = mesh.points * scale + np.asarray(offset, dtype=np.float64)
    return TetMesh(p, mesh.tets, mesh.neighbors, mesh.constrained, mesh.labels,
                   mesh.tri_of_face, mesh.surface_faces, mesh.surface_ids, dict(mesh.stats),
                   rest_points=p)


# ============================================================================ rays
#: integer directions with components in {0, +-1, +-2}: every ratio of two components is a power
#: of two, so the walk's shear (d_x / d_z, d_y / d_z) is exact and a ray aimed along one from a
#: dyadic origin passes EXACTLY through the lattice points on its line
DIRS_INT = np.array([v for v in itertools.product((0, 1, -1, 2, -2), repeat=3) if any(v)],
                    dtype=np.float64)
#: Kuhn edge directions (differences of vertices along a tet's monotone path)
KUHN_EDGES = np.array([(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1),
                       (1, 1, 1)], dtype=np.float64)


def _inside_not_on_surface(o, n=6):
    return ((o > 0) & (o < n)).all(axis=1) & ~_kuhn_on_surface(o, n)


def lattice_rays(rng, k: int, n: int = 6):
    """Case a: (origins, directions, family) of rays exactly through vertices, along edges and
    inside faces of the Kuhn scene; no origin lies on a constrained face."""
    fams = []
    # through vertices: o = v - s w, so the ray meets the lattice vertex v exactly
    v = rng.integers(1, n, (4 * k, 3)).astype(float)
    w = DIRS_INT[rng.integers(0, len(DIRS_INT), 4 * k)]
    s = rng.choice([0.25, 0.5, 0.75, 1.25], 4 * k)[:, None]
    o = v - s * w
    fams.append((o, w, "vertex"))
    # along edges: origin inside an edge, direction along it (either way)
    v = rng.integers(0, n, (4 * k, 3)).astype(float)
    e = KUHN_EDGES[rng.integers(0, len(KUHN_EDGES), 4 * k)]
    o = v + rng.choice([0.25, 0.5, 0.75], 4 * k)[:, None] * e
    fams.append((o, e * rng.choice([-1.0, 1.0], 4 * k)[:, None], "edge"))
    # inside faces: origin on a plane x_i = c or x_i - x_j = c, direction within it
    q = rng.integers(1, 4 * n, (4 * k, 3)) / 4.0
    w = DIRS_INT[rng.integers(0, len(DIRS_INT), 4 * k)].copy()
    kind = rng.integers(0, 2, 4 * k)
    axis = rng.integers(0, 3, 4 * k)
    r = np.arange(4 * k)
    ax2 = (axis + 1) % 3
    # x_axis = integer and w_axis = 0
    plane = kind == 0
    q[r[plane], axis[plane]] = np.round(q[r[plane], axis[plane]])
    w[r[plane], axis[plane]] = 0.0
    # x_axis - x_ax2 = integer and w_axis = w_ax2
    diag = kind == 1
    c = rng.integers(-n + 1, n, int(diag.sum()))
    q[r[diag], axis[diag]] = q[r[diag], ax2[diag]] + c
    w[r[diag], axis[diag]] = w[r[diag], ax2[diag]]
    ok = np.abs(w).sum(axis=1) > 0
    fams.append((q[ok], w[ok], "face"))
    out_o, out_d, out_f = [], [], []
    for o, w, name in fams:
        keep = _inside_not_on_surface(o, n)
        o, w = o[keep][:k], w[keep][:k]
        out_o.append(o)
        out_d.append(_unit(w))
        out_f += [name] * len(o)
    return np.vstack(out_o), np.vstack(out_d), np.asarray(out_f)


def grazing_rays(rng, k: int, angle: float, n: int = 6):
    """Case b: rays at ``angle`` (radians, 0 = in the plane) to the box's top face z = 4 and to
    the slanted wall x - y = 3, from both sides, aimed at points inside the faces."""
    os_, ds = [], []
    T = rng.uniform(0.5, 1.5, (k, 1))
    side = rng.choice([-1.0, 1.0], (k, 1))
    if angle == 0.0:
        # in the top plane, from outside the box's footprint, across it
        tgt = np.column_stack([rng.uniform(2.1, 3.9, (k, 2)), np.full(k, 4.0)])
        phi = rng.uniform(0, 2 * np.pi, k)
        d = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(k)])
        o = tgt - 2.5 * d
        o[:, 2] = 4.0
        os_.append(o)
        ds.append(d)
        # in the wall's plane: d_x == d_y exactly
        a = rng.normal(size=(k, 2))
        d = _unit(np.column_stack([a[:, 0], a[:, 0], a[:, 1]]))
        y = rng.uniform(0.5, 2.5, k)
        z = rng.uniform(0.5, 5.5, k)
        o = np.round((np.column_stack([y + 3.0, y, z]) - T * d) * 1024) / 1024
        o[:, 0] = o[:, 1] + 3.0  # exact: dyadic numbers with few bits
        os_.append(o)
        ds.append(d)
    else:
        c, s = math.cos(angle), math.sin(angle)
        phi = rng.uniform(0, 2 * np.pi, k)
        tgt = np.column_stack([rng.uniform(2.05, 3.95, (k, 2)), np.full(k, 4.0)])
        d = np.column_stack([c * np.cos(phi), c * np.sin(phi), -s * side[:, 0]])
        os_.append(tgt - T * d)
        ds.append(d)
        nrm = np.array([1.0, -1.0, 0.0]) / math.sqrt(2)
        t1 = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
        t2 = np.array([0.0, 0.0, 1.0])
        y = rng.uniform(0.3, 2.7, k)
        z = rng.uniform(0.3, 5.7, k)
        tgt = np.column_stack([y + 3.0, y, z])
        d = (c * (np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2)
             - s * side * nrm)
        os_.append(tgt - T * d)
        ds.append(d)
    o = np.vstack(os_)
    d = _unit(np.vstack(ds))
    keep = ((o > 0) & (o < n)).all(axis=1)
    return o[keep], d[keep]


def origin_rays(rng, k: int):
    """Case e: rays from origins exactly on a vertex, an edge and a face of the Kuhn scene's tet
    mesh, unconstrained and constrained; exact lattice directions and generic ones."""
    origins = {
        "tet vertex": (1.0, 1.0, 1.0),
        "tet edge": (1.5, 1.0, 1.0),
        "tet face": (1.75, 1.25, 1.0),
        "constrained face": (2.0, 2.75, 3.25),
        "constrained edge": (2.0, 3.0, 3.5),
        "constrained vertex": (2.0, 3.0, 3.0),
        "box corner": (2.0, 2.0, 2.0),
        "slanted wall face": (4.5, 1.5, 2.25),
    }
    dirs = np.vstack([_unit(DIRS_INT), _unit(rng.normal(size=(k, 3)))])
    o = np.repeat(np.array(list(origins.values())), len(dirs), axis=0)
    return o, np.tile(dirs, (len(origins), 1)), list(origins)


# ============================================================================ measuring
@dataclass
class Case:
    """Rays through one mesh, or a camera (traced by ``render``)."""

    name: str
    mesh: object
    origins: np.ndarray | None = None
    directions: np.ndarray | None = None
    camera: object = None
    light: object = None
    info: dict = field(default_factory=dict)


def _trace(case, precision, fallback):
    """(t, face, counters) of the case's rays."""
    from ...accel.tetwalk import WalkOptions, intersect
    from ...renderer.driver import render

    options = WalkOptions(fallback=fallback)
    if case.camera is None:
        r = intersect(case.mesh, case.origins, case.directions, precision=precision,
                      options=options)
        return r.t, r.face, {"lost": r.lost, "step_cap_hits": r.step_cap_hits,
                             "retried": r.retried, "precision_used": r.precision_used,
                             "reason": r.precision_reason, "seconds": r.seconds,
                             "origin_on_surface": r.origin_on_surface}
    res = render(case.mesh, case.camera, light=case.light, precision=precision,
                 options=options)
    c = res.counters
    return res.depth.reshape(-1), res.face.reshape(-1), {
        "lost": res.lost, "step_cap_hits": res.step_cap_hits, "retried": c["float32_retried"],
        "precision_used": c["precision_used"], "reason": c["precision_reason"],
        "seconds": res.seconds, "origin_on_surface": c["origin_on_surface"],
        "shadow_rays": c["shadow_rays"]}


def _rays(case):
    if case.camera is None:
        return case.origins, case.directions
    return case.camera.rays()


def measure_case(case, precision) -> dict:
    """One table row: the raw walk (no fallback) and the pipeline (with it) against the oracle.

    ``lost``, ``step_cap_hits``, ``wrong_hits``, ``ties`` and ``max_depth_err`` are those of the
    raw walk in ``precision``; ``retried``, ``precision_used`` and ``wrong_after_fallback`` those
    of the default pipeline (float32 falls back to float64 where it must).
    """
    from ...accel.bruteforce import brute_force_intersect

    t_start = time.perf_counter()
    o, d = _rays(case)
    oracle = brute_force_intersect(case.mesh.points, case.mesh.surface_faces, o, d)
    t, f, c = _trace(case, precision, fallback=False)
    cmp = compare_with_oracle(case.mesh.points, case.mesh.surface_faces, o, d, t, f,
                              precision=precision, oracle=oracle)
    row = {"case": case.name, "precision": precision, "rays": len(o), "lost": c["lost"],
           "step_cap_hits": c["step_cap_hits"], "wrong_hits": cmp.n_wrong,
           "wrong_hitmiss": cmp.n_hitmiss, "wrong_face": cmp.n_face, "wrong_depth": cmp.n_depth,
           "ties": cmp.n_ties, "max_depth_err": cmp.max_depth_err,
           "origin_on_surface": c["origin_on_surface"]}
    if precision == "float32":
        t2, f2, c2 = _trace(case, precision, fallback=True)
        cmp2 = compare_with_oracle(case.mesh.points, case.mesh.surface_faces, o, d, t2, f2,
                                   precision=precision, oracle=oracle)
        # the per-ray retry alone (no frame check)
        t3, f3, c3 = _trace(case, precision, fallback="rays")
        cmp3 = compare_with_oracle(case.mesh.points, case.mesh.surface_faces, o, d, t3, f3,
                                   precision=precision, oracle=oracle)
        row.update(ray_retry_only_retried=c3["retried"], ray_retry_only_wrong=cmp3.n_wrong,
                   ray_retry_only_lost=c3["lost"] + c3["step_cap_hits"])
    else:
        c2, cmp2 = c, cmp
    row.update(retried=c2["retried"], precision_used=c2["precision_used"],
               wrong_after_fallback=cmp2.n_wrong, lost_after_fallback=c2["lost"],
               cap_after_fallback=c2["step_cap_hits"])
    row["outcome"] = _outcome(row, c2["reason"])
    row["measure_seconds"] = time.perf_counter() - t_start
    return row


def _outcome(row, reason) -> str:
    bad_after = row["wrong_after_fallback"] + row["lost_after_fallback"] + \
        row["cap_after_fallback"]
    raw_bad = row["wrong_hits"] + row["lost"] + row["step_cap_hits"]
    if bad_after:
        return (f"WRONG: {row['wrong_after_fallback']} wrong hits, "
                f"{row['lost_after_fallback']} lost, {row['cap_after_fallback']} step-cap hits")
    if row["precision"] == "float32" and row["precision_used"] == "float64":
        out = f"correct: frame traced in float64 ({reason})"
    elif row["retried"]:
        out = f"correct after float64 retry of {row['retried']} rays"
    elif raw_bad:  # cannot happen: bad raw rays are retried or the frame is float64
        out = "correct after fallback"
    else:
        out = "correct"
    err = row.get("max_depth_err") or 0.0
    if row["precision_used"] == row["precision"] and err > TOLERANCES[row["precision"]]["rel"]:
        out += (f" (grazing: depths only within roundoff / angle, max error {err:.2g} of the "
                "diagonal)")
    return out


# ============================================================================ the cases
#: (axis, center) of the twists that push the sphere scene to inversion (radius 1.8, strength 1)
TWISTS = (((0.0, 0.0, 1.0), (0.0, 0.0, 0.0)), ((1.0, 0.0, 0.0), (0.0, 0.1, 0.0)),
          ((0.0, 1.0, 0.0), (0.1, 0.0, -0.1)), ((0.6, 0.0, 0.8), (0.0, -0.1, 0.1)))


def _twist_to_inversion(mesh, variant=0):
    """Frames of a twist on ``mesh`` (0.05 apart) up to the first invalid one: the last valid
    points, the first invalid points, the time of the last valid frame, the frame step."""
    import fields

    from ...exact.validate import validate

    axis, center = TWISTS[variant]
    fld = fields.Twist(axis=axis, center=center, radius=1.8, strength=1.0)
    p, t, dt = mesh.points, 0.0, 0.05
    while True:
        q = fields.advect(fld, p, t, t + dt)
        if not validate(mesh, q).ok:
            return p, q, t, dt
        p, t = q, t + dt
        if t > 50:
            raise RuntimeError("the twist did not invert the sphere scene")


def _rays_at_tets(rng, mesh, tets, n_rays):
    """Rays from random origins in the sphere scene's box aimed at random points of ``tets``."""
    corners = mesh.points[mesh.tets[tets]]  # (k, 4, 3)
    w = rng.dirichlet(np.ones(4), n_rays)
    tgt = np.einsum("rk,rkj->rj", w, corners[rng.integers(0, len(tets), n_rays)])
    o = rng.uniform(-1.9, 1.9, (n_rays, 3))
    return o, _unit(tgt - o)


def sliver_cases(mesh, rng, n_rays, ratios=(1e-6, 1e-9)) -> list:
    """Case c: the twisted sphere scene just before its first tet inverts.

    Between the last valid frame and the first invalid one the vertices move on straight lines;
    ``first_zero_volume_time`` gives the parameter at which the first tet flattens, and a
    bisection the frame whose minimum volume ratio is each target.  A last frame is one whose
    slivers are positive in float64 but inverted once rounded to float32, found by scanning
    towards the zero-volume time of up to four twists (``TWISTS``; whether rounding inverts the
    first sliver is a matter of its coordinates), if there is one.  Rays are aimed through the 8
    flattest tets.
    """
    from ...accel.tetwalk import check_float32
    from ...exact.validate import first_zero_volume_time, validate

    p, q, t, dt = _twist_to_inversion(mesh)
    s_star, _ = first_zero_volume_time(p, q, mesh.tets)
    rest = mesh.volumes(mesh.rest_points)
    cases = []

    def make(s, name, p=p, q=q):
        pts = (1 - s) * p + s * q
        rep = validate(mesh, pts)
        cur = mesh.with_points(pts)
        slivers = np.argsort(cur.volumes() / rest)[:8]
        o, d = _rays_at_tets(rng, cur, slivers, n_rays)
        chk = check_float32(cur)
        return Case(name, cur, o, d, info={
            "min_volume_ratio": rep.min_volume_ratio,
            "min_scaled_jacobian": rep.min_scaled_jacobian,
            "f32_inverted_tets": chk.n_nonpositive})

    for ratio in ratios:
        lo, hi = 0.0, s_star
        for _ in range(200):  # the largest s whose minimum volume ratio is above the target
            mid = 0.5 * (lo + hi)
            if mid in (lo, hi):
                break
            rep = validate(mesh, (1 - mid) * p + mid * q)
            if rep.ok and rep.min_volume_ratio > ratio:
                lo = mid
            else:
                hi = mid
        cases.append(make(lo, f"c sliver, min volume ratio {ratio:g}"))
    for variant in range(len(TWISTS)):
        if variant:
            p, q, t, dt = _twist_to_inversion(mesh, variant)
            s_star, _ = first_zero_volume_time(p, q, mesh.tets)
        for s in s_star * (1 - np.geomspace(1e-2, 1e-10, 300)):
            pts = (1 - s) * p + s * q
            cur = mesh.with_points(pts)
            if check_float32(cur).n_nonpositive and validate(mesh, pts).ok:
                cases.append(make(s, "c sliver inverted by float32 rounding", p, q))
                return cases
    return cases


def _inversion_rows(mesh, level, rng, progress) -> tuple:
    """Case f: twists of growing strength through ``advance_frame``; rows and the strength of
    the first inversion."""
    import fields

    from ...exact.validate import validate
    from ..policy import InvertedMeshError, advance_frame
    from ...renderer.camera import Camera
    from ...renderer.driver import render

    def field_of(s):
        return fields.Twist(axis=(0, 0, 1), center=(0, 0, 0), radius=1.8, strength=s)

    def inverts(s):
        return not validate(mesh, fields.advect(field_of(s), mesh.points, 0.0, 1.0)).ok

    lo, hi = 0.1, 0.2
    while not inverts(hi):
        lo, hi = hi, 2 * hi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if inverts(mid):
            hi = mid
        else:
            lo = mid
    s_first = hi
    size = _SIZES[level]["image"]
    cam = Camera((0.3, 0.4, 1.8), (0, 0, 0), fov_deg=60, width=size, height=size)
    rows = []
    for frac in (0.25, 0.5, 0.9, 0.999, 1.0, 2.0, 4.0):
        s = lo if frac == 0.999 else frac * s_first
        label = "just below the" if frac == 0.999 else f"{frac:g} x the"
        name = f"f twist {label} first inversion"
        fld = field_of(s)

        def advect_fn(pin, a, b, n_sub, _f=fld):
            return fields.advect(_f, pin, a, b)

        try:
            step = advance_frame(mesh, advect_fn, 0.0, 1.0, policy="stop", field=fld)
        except InvertedMeshError as exc:
            msg = str(exc)
            # what rendering the frame anyway would have given
            bad = mesh.with_points(fields.advect(fld, mesh.points, 0.0, 1.0))
            o, d = cam.rays()
            for precision in PRECISIONS:
                res = render(bad, cam, precision=precision)
                cmp = compare_with_oracle(bad.points, bad.surface_faces, o, d,
                                          res.depth.reshape(-1), res.face.reshape(-1),
                                          precision=precision)
                rows.append({"case": name, "precision": precision, "rays": 0, "lost": None,
                             "step_cap_hits": None, "wrong_hits": None, "retried": None,
                             "outcome": f"clear error: {msg}", "strength": s,
                             "n_inverted": exc.report.n_inverted,
                             "unvalidated_render_wrong_hits": cmp.n_wrong,
                             "unvalidated_render_lost": res.lost})
        else:
            for precision in PRECISIONS:
                row = measure_case(Case(name, step.mesh, camera=cam), precision)
                row["strength"] = s
                row["min_volume_ratio"] = step.report.min_volume_ratio
                rows.append(row)
        if progress:
            print(f"  {name}: {rows[-1]['outcome'][:100]}", flush=True)
    return rows, s_first


def build_cases(level: str, rng=None) -> list:
    """The ray cases a-e (case f runs through the frame validation, see ``run``)."""
    from ...renderer.camera import Camera

    check_level(level)
    rng = np.random.default_rng(2024) if rng is None else rng
    sz = _SIZES[level]
    k = sz["rays"]
    kuhn = kuhn_scene()
    cases = []
    o, d, _ = lattice_rays(rng, k)
    cases.append(Case("a lattice: through vertices, along edges, in faces", kuhn, o, d))
    for ang in (0.0, 1e-3, 1e-6, 1e-9, 1e-12):
        o, d = grazing_rays(rng, k // 2, ang)
        nm = "b grazing: in the face plane" if ang == 0 else f"b grazing at {ang:g} rad"
        cases.append(Case(nm, kuhn, o, d))
    sphere = sphere_scene(sz["subdiv"])
    cases += sliver_cases(sphere, rng, sz["sliver_rays"])
    size = sz["image"]
    for nm, scale, off in (("d scale 1e-6", 1e-6, 0.0), ("d scale 1e6", 1e6, 0.0),
                           ("d offset 1e6", 1.0, 1e6)):
        m = transformed(sphere, scale, off)
        cam = Camera(np.array([0.3, 0.4, 1.8]) * scale + off, np.zeros(3) * scale + off,
                     fov_deg=60, width=size, height=size)
        cases.append(Case(f"{nm} (render)", m, camera=cam,
                          light=np.array([1.0, 1.5, 1.2]) * scale + off))
    # a 10x smaller scene at 1e6, random rays from everywhere in it: float32 rounding wrecks
    # the mesh, and some float32 rays end lost or at the step cap
    m = transformed(sphere, 0.1, 1e6)
    o = rng.uniform(-0.19, 0.19, (4 * k, 3)) + 1e6
    cases.append(Case("d offset 1e6, scene 10x smaller, random rays", m, o,
                      _unit(rng.normal(size=(4 * k, 3)))))
    km = transformed(kuhn, 1.0, 1e6)
    o, d, _ = lattice_rays(rng, k)
    cases.append(Case("d offset 1e6, Kuhn lattice rays", km, o + 1e6, d))
    o, d, names = origin_rays(rng, max(16, k // 8))
    cases.append(Case("e origin on vertex/edge/face (" + ", ".join(names) + ")", kuhn, o, d))
    for tx, where in ((3.5, "into the box"), (0.5, "away from the box")):
        cam = Camera((2.0, 2.75, 3.25), (tx, 2.9, 3.1), fov_deg=90, width=size, height=size,
                     up=(0, 0, 1))
        cases.append(Case(f"e camera on a constrained face, looking {where} (render)", kuhn,
                          camera=cam, light=(0.5, 5.0, 5.0)))
    return cases


def run(level: str = "quick", out=None, progress: bool = True) -> StudyResult:
    """Measure every case in float64 and float32 (see the module docstring).

    Parameters
    ----------
    level : {"tiny", "quick", "full"}
        Rays per case and image size (tiny: seconds; quick: under a minute; full: 512 x 512).
    out : path, optional
        Output folder (unused: the orchestrator writes ``result.tables``).
    progress : bool
        Print one line per case.

    Returns
    -------
    StudyResult
        Table ``cases``: one row per (case, precision) with case, precision, rays, lost,
        step_cap_hits, wrong_hits (raw walk in that precision), retried, outcome (what the
        default pipeline did), and details (wrong hits by kind, ties, max_depth_err relative
        to the domain diagonal, precision_used, wrong_after_fallback).
    """
    check_level(level)
    t_start = time.perf_counter()
    rng = np.random.default_rng(2024)
    rows = []
    for case in build_cases(level, rng):
        for precision in PRECISIONS:
            row = measure_case(case, precision)
            row.update({k: v for k, v in case.info.items()})
            rows.append(row)
            if progress:
                print(f"  {case.name[:60]:60s} {precision}: {row['rays']} rays, "
                      f"{row['lost']} lost, {row['step_cap_hits']} capped, "
                      f"{row['wrong_hits']} wrong -> {row['outcome'][:60]} "
                      f"[{row['measure_seconds']:.1f} s]", flush=True)
    sphere = sphere_scene(_SIZES[level]["subdiv"])
    f_rows, s_first = _inversion_rows(sphere, level, rng, progress)
    rows += f_rows
    result = StudyResult(name="extremes", tables={"cases": rows},
                         seconds=time.perf_counter() - t_start)
    result.notes = _notes(rows, s_first)
    return result


def _notes(rows, s_first) -> list:
    r64 = [r for r in rows if r["precision"] == "float64" and r["rays"]]
    r32 = [r for r in rows if r["precision"] == "float32" and r["rays"]]
    bad64 = [r for r in r64 if r["wrong_hits"] or r["lost"] or r["step_cap_hits"]]
    notes = []
    n64 = sum(r["rays"] for r in r64)
    if not bad64:
        notes.append(f"float64: 0 lost, 0 step-cap hits and 0 wrong hits against the "
                     f"brute-force oracle over {n64} rays in every case a-f "
                     f"({sum(r['ties'] for r in r64)} ties at shared edges, vertices and "
                     "silhouettes)")
    else:
        notes.append("float64 is NOT clean in: " + "; ".join(
            f"{r['case']} ({r['wrong_hits']} wrong, {r['lost']} lost, "
            f"{r['step_cap_hits']} capped)" for r in bad64))
    for prec, rs in (("float64", r64), ("float32", r32)):
        graze = [r for r in rs if r["case"].startswith("b grazing at")]
        if graze:
            notes.append(f"grazing depth error, {prec} (max |t_walk - t_oracle| / diagonal): "
                         + ", ".join(f"{r['case'].split('at ')[1]} {r['max_depth_err']:.1e}"
                                     for r in graze)
                         + (": roundoff / angle, the conditioning of the hit itself"
                            if prec == "float64" else
                            ": the ray origin's rounding to float32 (2^-24 |o|) over the angle; "
                            "within the tolerance's conditioning term, so not counted wrong, "
                            "but float32 has no useful depth below ~1e-6 rad"))
    plain = [r["max_depth_err"] for r in r32 if not r["case"].startswith("b grazing")
             and r["precision_used"] == "float32"]
    if plain:
        notes.append(f"float32 depth error on non-grazing rays: at most {max(plain):.1e} of "
                     "the diagonal (tolerance 1e-5 t + 16 * 2^-24 diagonal / |cos|)")
    bad32 = [r for r in r32 if r["wrong_hits"] or r["lost"] or r["step_cap_hits"]]
    if bad32:
        notes.append("raw float32 (no fallback) fails in: " + "; ".join(
            f"{r['case']} ({r['wrong_hits']} wrong, {r['lost']} lost, "
            f"{r['step_cap_hits']} capped)" for r in bad32))
    fb = [r for r in r32 if r["precision_used"] == "float64"]
    if fb:
        notes.append("the per-frame float32 check traced these frames in float64: "
                     + "; ".join(r["case"] for r in fb))
    retry = [r for r in r32 if r.get("ray_retry_only_retried")]
    if retry:
        notes.append("the per-ray float64 retry alone (fallback='rays') repairs lost and capped "
                     "rays but not wrong ones: " + "; ".join(
                         f"{r['case']}: {r['ray_retry_only_retried']} retried, "
                         f"{r['ray_retry_only_wrong']} still wrong" for r in retry))
    if not any(r["retried"] for r in r32):
        notes.append("with the default fallback no ray was retried: no float32 ray was lost or "
                     "capped on a frame that passed the check")
    after = [r for r in r32 if r["wrong_after_fallback"] or r["lost_after_fallback"]
             or r["cap_after_fallback"]]
    notes.append("float32 with the fallback: " + (
        "0 wrong hits, 0 lost, 0 step-cap hits in every case" if not after else
        "still wrong in " + "; ".join(r["case"] for r in after)))
    errs = [r for r in rows if str(r.get("outcome", "")).startswith("clear error")
            and r["precision"] == "float64"]
    notes.append(f"case f: the first inversion is at twist strength {s_first:.4g}; below it "
                 "the frames validate and render correctly, from it on advance_frame raises "
                 "InvertedMeshError naming the inverted tets, where they are and the fix. "
                 "Rendering those frames anyway gives " + ", ".join(
                     f"{r['unvalidated_render_wrong_hits']} wrong hits at "
                     f"{r['strength'] / s_first:.2g}x" for r in errs)
                 + " (the first inverted tets lie away from the surface; later ones fold it)")
    return notes


def summary_tables(result: StudyResult) -> str:
    """The cases table's main columns as markdown (every column is in ``extremes_cases.csv``)."""
    from .common import markdown_table

    cols = ["case", "precision", "rays", "lost", "step_cap_hits", "wrong_hits", "ties",
            "max_depth_err", "precision_used", "wrong_after_fallback", "outcome"]
    fmt = {"max_depth_err": ".1e"}
    return ("### Cases (raw walk counts; `wrong_after_fallback` is what `render` / `intersect` "
            "return by default)\n\n" + markdown_table(result.tables["cases"], cols, fmt))

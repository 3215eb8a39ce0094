"""Point location (``deformtet.accel.locate``): exact, and complete in a deformed domain."""
from fractions import Fraction

import numpy as np
import pytest
import trimesh

import deformtet as dt
import fields
from deformtet.exact.predicates import orient3d_exact
from deformtet.mesh.tetmesh import FACE_VERTS


@pytest.fixture(scope="module")
def knot():
    pytest.importorskip("tetgen", reason="the tetgen extra builds the exact knot mesh")
    mesh = dt.tetrahedralize("knot.off", backend="tetgen")
    k = trimesh.load(str(dt.data_path("knot.off")), process=False)
    return mesh, np.asarray(k.vertices), np.asarray(k.faces)


def _exact_t(o, d, tri_points):
    """The exact distance (a Fraction) at which the ray o + t d meets the triangle, or None."""
    A, B, C = ([Fraction(float(x)) for x in p] for p in tri_points)
    O = [Fraction(float(x)) for x in o]
    D = [Fraction(float(x)) for x in d]

    def sub(p, q):
        return [p[i] - q[i] for i in range(3)]

    def cross(p, q):
        return [p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2], p[0] * q[1] - p[1] * q[0]]

    def dot(p, q):
        return sum(p[i] * q[i] for i in range(3))

    e1, e2 = sub(B, A), sub(C, A)
    pv = cross(D, e2)
    det = dot(e1, pv)
    if det == 0:
        return None
    tv = sub(O, A)
    u = dot(tv, pv) / det
    qv = cross(tv, e1)
    v = dot(D, qv) / det
    t = dot(e2, qv) / det
    if u < 0 or v < 0 or u + v > 1 or t <= 0:
        return None
    return t


def _hair_off_an_edge(knot):
    """The midpoint of an edge of knot.off's face 5: within rounding of the face's plane, and
    (exactly) on one side of it."""
    mesh, V, F = knot
    f = F[5]
    m = 0.5 * (V[f[0]] + V[f[2]])
    n = np.cross(V[f[1]] - V[f[0]], V[f[2]] - V[f[0]])
    n /= np.linalg.norm(n)
    assert orient3d_exact(V[f[0]], V[f[1]], V[f[2]], m) != 0  # off the plane, by a hair
    return m, n, V[f[0]] - V[f[2]]


def test_locate_puts_a_point_a_hair_off_a_face_on_its_exact_side(knot):
    mesh, _, _ = knot
    m, _, _ = _hair_off_an_edge(knot)
    t = dt.locate(mesh, m)
    tet = mesh.points[mesh.tets[t]]
    for k in range(4):  # no face of the located tet has the point strictly outside it
        a, b, c = tet[FACE_VERTS[k]]
        assert orient3d_exact(a, b, c, m) <= 0, k


def test_rays_from_a_hair_off_a_surface_edge_hit_what_exact_arithmetic_hits(knot):
    """Looking away from the near face the walk agrees with the kd-tree; looking across it,
    where the first hits lie within 1e-17 of the eye, each walk hit is a true hit no farther
    than the kd-tree's face is hit, in exact rational arithmetic (the kd-tree's float64 test
    cannot resolve such distances)."""
    mesh, _, _ = knot
    m, n, e = _hair_off_an_edge(knot)
    kd = dt.KdTree(mesh)
    away = dt.Camera(m, m + n + 0.3 * e, width=16, height=16, fov_deg=60)
    w = dt.render(mesh, away, shadows=False)
    k = dt.render(mesh, away, shadows=False, accelerator=kd)
    assert (w.face == k.face).all() and w.lost == 0
    across = dt.Camera(m, m - n + 0.3 * e, width=16, height=16, fov_deg=60)
    w = dt.render(mesh, across, shadows=False)
    k = dt.render(mesh, across, shadows=False, accelerator=kd)
    assert w.lost == 0 and (w.face >= 0).all()
    d = across.directions().reshape(16, 16, 3)
    P, SF = mesh.points, mesh.surface_faces
    for i, j in np.argwhere(w.face != k.face):
        tw = _exact_t(across.eye, d[i, j], P[SF[w.face[i, j]]])
        assert tw is not None, (i, j)
        if k.face[i, j] >= 0:
            tk = _exact_t(across.eye, d[i, j], P[SF[k.face[i, j]]])
            assert tk is None or tw <= tk, (i, j)


def test_locate_inside_a_deformed_domain_that_is_not_convex():
    """The LeVeque flow moves the knot scene's domain boundary, so the box is no longer
    convex and a visibility walk can leave it on the way to a point inside: every tet centroid
    is still found (in the tet it is the centroid of)."""
    sc = dt.load_scene_script("animations/knot_leveque.py")
    from deformtet.pipeline.animate import build_scene_mesh

    mesh, _ = build_scene_mesh(sc, progress=False)
    times = sc.times()
    cur = mesh.with_points(fields.advect(sc.field, mesh.points, float(times[0]),
                                         float(times[len(times) // 3])))
    boundary = np.flatnonzero((cur.neighbors < 0).any(axis=1))
    moved = np.abs(cur.points - mesh.points)[np.unique(mesh.tets[boundary])].max()
    assert moved > 1e-3  # the boundary did move
    rng = np.random.default_rng(1)
    ids = np.concatenate([boundary, rng.integers(0, cur.n_tets, 3000)])
    c = cur.points[cur.tets[ids]].mean(axis=1)
    # in lexicographic order, as intersect() locates its distinct origins: each walk starts
    # where the last one ended, and some leave the non-convex domain on their way
    order = np.lexsort(c.T[::-1])
    got = dt.locate(cur, c[order])
    assert (got == ids[order]).all(), int((got != ids[order]).sum())

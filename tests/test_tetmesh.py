"""TetMesh invariants on hand-made meshes (no mesher involved)."""
import numpy as np
import pytest

from deformtet import FACE_VERTS, TetMesh, TetMeshError
from deformtet.exact.predicates import orient_tets
from tests.conftest import kuhn_grid


def _box_labels(pts, tets, lo, hi):
    c = pts[tets].mean(axis=1)
    return ((c > lo) & (c < hi)).all(axis=1).astype(int)


def test_from_tets_flips_negative_and_builds_symmetric_neighbors():
    pts, tets = kuhn_grid(3)
    tets = tets.copy()
    tets[::2, [2, 3]] = tets[::2, [3, 2]]  # make half of them negative
    mesh = TetMesh.from_tets(pts, tets, _box_labels(pts, tets, 1, 2))
    signs, _, _ = orient_tets(mesh.points, mesh.tets)
    assert (signs == 1).all()
    nb = mesh.neighbors
    for i in range(mesh.n_tets):
        for k in range(4):
            j = nb[i, k]
            face = set(mesh.tets[i, FACE_VERTS[k]])
            if j < 0:
                continue
            kk = np.flatnonzero(nb[j] == i)
            assert len(kk) == 1
            assert set(mesh.tets[j, FACE_VERTS[kk[0]]]) == face
    assert (nb == -1).sum() == 6 * 9 * 2  # 2 boundary triangles per boundary square


def test_face_verts_are_outward():
    pts, tets = kuhn_grid(1)
    mesh = TetMesh.from_tets(pts, tets, np.zeros(len(tets)))
    p = mesh.points[mesh.tets]
    for k in range(4):
        a, b, c = (p[:, FACE_VERTS[k, i]] for i in range(3))
        n = np.cross(b - a, c - a)
        assert (np.einsum("ij,ij->i", n, p[:, k] - a) < 0).all()


def test_constrained_is_closed_cube_boundary():
    pts, tets = kuhn_grid(4)
    mesh = TetMesh.from_tets(pts, tets, _box_labels(pts, tets, 1, 3))
    f = mesh.surface_faces
    assert len(f) == 6 * 4 * 2  # a 2x2x2 cube: 6 sides of 4 squares of 2 triangles
    # every edge used exactly twice, in opposite directions (closed and oriented)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    fwd = set(map(tuple, e))
    assert len(fwd) == len(e)
    assert all((b, a) in fwd for a, b in e)
    # outward from the labelled region: the enclosed volume is positive
    surf = mesh.surface()
    assert surf.volume == pytest.approx(8.0)
    # both sides of a constrained face map to the same triangle
    ci, ck = np.nonzero(mesh.constrained)
    assert (mesh.tri_of_face[ci, ck] >= 0).all()
    assert (mesh.tri_of_face[~mesh.constrained] == -1).all()
    j = mesh.neighbors[ci, ck]
    inner = j >= 0
    for i, k, jj in zip(ci[inner], ck[inner], j[inner]):
        kk = np.flatnonzero(mesh.neighbors[jj] == i)[0]
        assert mesh.constrained[jj, kk]
        assert mesh.tri_of_face[jj, kk] == mesh.tri_of_face[i, k]


def test_zero_volume_tet_is_rejected():
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    with pytest.raises(TetMeshError, match="zero volume"):
        TetMesh.from_tets(pts, [[0, 1, 2, 3]], [0])


def test_save_load_roundtrip_bit_exact(tmp_path):
    pts, tets = kuhn_grid(3)
    mesh = TetMesh.from_tets(pts * np.pi, tets, _box_labels(pts, tets, 1, 2),
                             stats={"backend": "test"})
    mesh = mesh.with_points(mesh.points + 1e-3 * np.sin(mesh.points))
    path = tmp_path / "m.npz"
    mesh.save(path)
    back = TetMesh.load(path)
    for name in ("points", "rest_points", "tets", "neighbors", "constrained", "labels",
                 "tri_of_face", "surface_faces", "surface_ids"):
        a, b = getattr(mesh, name), getattr(back, name)
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.tobytes() == b.tobytes(), name
    assert back.stats == mesh.stats


def test_topology_cache_is_shared_by_every_frame():
    """Data built from the topology and rest points (the walk's layout, say) is built once per
    tetrahedralization: every ``with_points`` frame shares it, another mesh does not."""
    pts, tets = kuhn_grid(3)
    mesh = TetMesh.from_tets(pts, tets, _box_labels(pts, tets, 1, 2))
    built = []

    def build(m):
        built.append(m)
        return object()

    value = mesh.topology_cache("test", build)
    moved = mesh.with_points(mesh.points + 1e-2 * np.sin(mesh.points))
    again = moved.with_points(moved.points * 1.01)
    assert moved.topology_cache("test", build) is value
    assert again.topology_cache("test", build) is value
    assert built == [mesh]
    np.testing.assert_array_equal(again.rest_points, mesh.points)  # the rest points stay
    other = TetMesh.from_tets(pts, tets, _box_labels(pts, tets, 1, 2))
    assert other.topology_cache("test", build) is not value and len(built) == 2


def test_load_rejects_garbage(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"not a zip file")
    with pytest.raises(TetMeshError, match="not a readable TetMesh"):
        TetMesh.load(p)

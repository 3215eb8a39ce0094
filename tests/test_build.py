"""The builder: valid, constrained, labelled meshes; cache; clear errors on bad input."""
import numpy as np
import pytest
import trimesh

import deformtet as dt
from deformtet.mesh.build import BackendError, run_isolated
from deformtet.mesh.metrics import distance_to_mesh
from deformtet.mesh.surfaces import load_surface
from tests.meshcheck import check_closed_manifold, check_labels, check_neighbors, check_orientation

tetgen = pytest.importorskip("tetgen", reason="the tetgen extra is not installed "
                                               "(pip install 'deformtet[tetgen]')")


@pytest.fixture(scope="module")
def elephant():
    return load_surface("elephant.off")


@pytest.fixture(scope="module", params=[False, True], ids=["cdt", "quality"])
def tg_mesh(request, elephant):
    return dt.tetrahedralize(elephant, backend="tetgen", quality=request.param, cache=False)


@pytest.fixture(scope="module")
def sphere():
    s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    return load_surface(s, name="sphere")


@pytest.fixture(scope="module")
def ftw_mesh(sphere):
    return dt.tetrahedralize(sphere, backend="ftetwild", cache=False, epsilon=2e-3)


def test_tetgen_valid(tg_mesh, elephant):
    check_orientation(tg_mesh)
    check_neighbors(tg_mesh)
    check_closed_manifold(tg_mesh.surface_faces)
    check_labels(tg_mesh, [elephant])
    assert tg_mesh.stats["backend"] == "tetgen"
    for key in ("n_points", "n_tets", "n_faces", "n_constrained_faces", "weight",
                "build_seconds", "backend", "options"):
        assert key in tg_mesh.stats


def test_tetgen_constrained_faces_are_exactly_the_input(tg_mesh, elephant):
    got = {tuple(map(tuple, sorted(map(tuple, t)))) for t in tg_mesh.points[tg_mesh.surface_faces]}
    want = {tuple(map(tuple, sorted(map(tuple, t)))) for t in elephant.vertices[elephant.faces]}
    assert len(tg_mesh.surface_faces) == len(elephant.faces)
    assert got == want


def test_quality_has_more_tets_than_cdt(elephant):
    cdt = dt.tetrahedralize(elephant, backend="tetgen", quality=False)
    q = dt.tetrahedralize(elephant, backend="tetgen", quality=True)
    assert q.n_tets > cdt.n_tets
    assert q.stats["min_dihedral_deg"] >= 0


def test_ftetwild_valid_and_within_envelope(ftw_mesh, sphere):
    m = ftw_mesh
    check_orientation(m)
    check_neighbors(m)
    check_closed_manifold(m.surface_faces)
    check_labels(m, [sphere])
    # every constrained-surface vertex lies within the envelope (exact distance, all faces)
    v = m.points[np.unique(m.surface_faces)]
    d = distance_to_mesh(v, sphere.vertices, sphere.faces, k=len(sphere.faces))
    eps = m.stats["options"]["epsilon"] * sphere.diagonal
    assert d.max() <= eps * (1 + 1e-9), (d.max(), eps)
    assert m.stats["surface_error"]["hausdorff_rel"] < 5 * m.stats["options"]["epsilon"]


def test_two_objects_get_two_labels(tmp_path):
    a = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    b = trimesh.creation.box(extents=(1, 1, 1))
    b.apply_translation((3, 0, 0))
    m = dt.tetrahedralize([a, b], backend="tetgen", cache_dir=tmp_path)
    surfaces = [load_surface(a), load_surface(b)]
    check_labels(m, surfaces)
    assert set(np.unique(m.labels)) == {0, 1, 2}
    assert set(np.unique(m.surface_ids)) == {1, 2}
    assert (m.surface_ids == 1).sum() == len(a.faces)


def test_domain_is_respected(elephant):
    lo, hi = elephant.bounds
    dom = np.stack([lo - 1.0, hi + 2.0])
    m = dt.tetrahedralize(elephant, backend="tetgen", quality=False, domain=dom)
    assert np.allclose(m.points.min(axis=0), dom[0])
    assert np.allclose(m.points.max(axis=0), dom[1])
    assert m.stats["domain"] == dom.tolist()


def test_cache_hit_and_tamper_detection(elephant, tmp_path):
    m1 = dt.tetrahedralize(elephant, backend="tetgen", quality=False, cache_dir=tmp_path)
    assert m1.stats["cache_hit"] is False
    m2 = dt.tetrahedralize(elephant, backend="tetgen", quality=False, cache_dir=tmp_path)
    assert m2.stats["cache_hit"] is True
    assert m2.tets.tobytes() == m1.tets.tobytes()
    (entry,) = list(tmp_path.glob("*.npz"))
    # tamper: move one point, rewrite the file with the old checksum
    z = dict(np.load(entry))
    z["points"] = z["points"].copy()
    z["points"][0, 0] += 1e-6
    np.savez(entry, **z)
    with pytest.warns(UserWarning, match="stale or tampered"):
        m3 = dt.tetrahedralize(elephant, backend="tetgen", quality=False, cache_dir=tmp_path)
    assert m3.stats["cache_hit"] is False
    assert m3.points.tobytes() == m1.points.tobytes()
    # corrupt bytes
    entry.write_bytes(entry.read_bytes()[:100])
    with pytest.warns(UserWarning, match="corrupt"):
        m4 = dt.tetrahedralize(elephant, backend="tetgen", quality=False, cache_dir=tmp_path)
    assert m4.stats["cache_hit"] is False


# ------------------------------------------------------------------ bad input
def _tri():
    return np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float), \
        np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


@pytest.mark.parametrize("mutate, match", [
    (lambda v, f: (v[:0], f[:0]), "empty"),
    (lambda v, f: (v, np.array([[0, 1, 2, 3]])), "not triangles"),
    (lambda v, f: (np.where(np.arange(4)[:, None] == 1, np.nan, v), f), "NaN or inf"),
    (lambda v, f: (np.where(np.arange(4)[:, None] == 1, np.inf, v), f), "NaN or inf"),
    (lambda v, f: (v, np.vstack([f, [[0, 1, 1]]])), "degenerate"),
    (lambda v, f: (v, f + 10), "outside"),
])
def test_bad_surfaces_raise_clear_errors(mutate, match, tmp_path):
    v, f = mutate(*_tri())
    with pytest.raises(dt.InputError, match=match):
        dt.tetrahedralize((v, f), backend="tetgen", cache_dir=tmp_path)
    assert not list(tmp_path.iterdir()), "nothing may be written on bad input"


def test_open_surface_to_tetgen_names_the_other_backend(tmp_path):
    v, f = _tri()
    with pytest.raises(dt.InputError, match="ftetwild"):
        dt.tetrahedralize((v, f[:3]), backend="tetgen", cache_dir=tmp_path)
    assert not list(tmp_path.iterdir())


def test_domain_must_contain_surfaces(tmp_path):
    v, f = _tri()
    with pytest.raises(dt.InputError, match="does not strictly contain"):
        dt.tetrahedralize((v, f), backend="tetgen", domain=[[0.1, -1, -1], [2, 2, 2]],
                          cache_dir=tmp_path)
    with pytest.raises(dt.InputError, match="must exceed"):
        dt.tetrahedralize((v, f), backend="tetgen", domain=[[1, 1, 1], [-1, 2, 2]])
    with pytest.raises(dt.InputError, match="unknown backend"):
        dt.tetrahedralize((v, f), backend="nope")
    assert not list(tmp_path.iterdir())


def test_box_cell_sets_the_domain_box_division(tmp_path):
    """box_cell is the box-face cell size relative to the box's longest side: coarser cells put
    fewer vertices on the domain boundary; a value outside (0, 1] is refused before building."""
    v, f = _tri()
    dom = np.array([[-3.0, -3.0, -3.0], [3.0, 3.0, 3.0]])

    def boundary_vertices(m):
        p = np.asarray(m.points)
        return int(np.isclose(np.abs(p), 3.0).any(axis=1).sum())

    fine = dt.tetrahedralize((v, f), backend="tetgen", domain=dom, cache=False, box_cell=0.125)
    coarse = dt.tetrahedralize((v, f), backend="tetgen", domain=dom, cache=False, box_cell=0.5)
    # 8 x 8 cells per face (9^3 - 7^3 = 386 grid vertices) against 2 x 2 (3^3 - 1 = 26)
    assert boundary_vertices(fine) >= 386 > 26 == boundary_vertices(coarse)
    with pytest.raises(dt.InputError, match=r"unknown build option.*box_cel"):
        dt.tetrahedralize((v, f), backend="tetgen", domain=dom, cache_dir=tmp_path,
                          box_cel=0.5)  # misspelt: refused, not ignored
    with pytest.raises(dt.InputError, match="unknown build option"):
        dt.tetrahedralize((v, f), backend="ftetwild", cache_dir=tmp_path, minratio=1.5)
    for bad in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(dt.InputError, match="box_cell"):
            dt.tetrahedralize((v, f), backend="tetgen", domain=dom, cache_dir=tmp_path,
                              box_cell=bad)
    assert not list(tmp_path.iterdir())


def test_missing_file_and_bad_type():
    with pytest.raises(dt.InputError, match="no shipped mesh"):
        dt.tetrahedralize("no_such_mesh.off")
    with pytest.raises(dt.InputError, match="cannot use"):
        dt.tetrahedralize([42])


def test_backend_failure_reraised_with_message():
    v, f = _tri()
    with pytest.raises(BackendError, match="fail failed: RuntimeError: mesher says no"):
        run_isolated("fail", v, f, "mesher says no", progress=False)


def test_an_input_that_vanishes_in_the_build_is_an_error(tmp_path):
    """A lone triangle encloses no volume: fTetWild (the auto path for open input) keeps no
    surface from it. That must be an error naming the problem, not a mesh without a surface
    (nothing to hit), and nothing is cached."""
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    f = np.array([[0, 1, 2]])
    with pytest.raises(dt.InputError, match="kept none of the input's 1 triangle"):
        dt.tetrahedralize((v, f), cache_dir=tmp_path)
    assert not list(tmp_path.iterdir())


def test_a_cache_that_cannot_be_written_warns_and_the_mesh_still_comes_back(tmp_path):
    """A build cache folder that cannot be created or written (here: a file in its place; as
    root, permissions would not stop the write) is a warning, not an error after the build, and
    the CLI still writes the --out file it was asked for."""
    from deformtet.pipeline.cli import main

    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x")
    with pytest.warns(UserWarning, match="cannot be written.*DEFORMTET_CACHE"):
        mesh = dt.tetrahedralize("elephant.off", backend="tetgen", cache_dir=blocker / "cache")
    assert mesh.n_tets > 0 and len(mesh.surface_faces) == 5558
    out = tmp_path / "m.npz"
    import os
    old = os.environ.get("DEFORMTET_CACHE")
    os.environ["DEFORMTET_CACHE"] = str(blocker / "cache")
    try:
        with pytest.warns(UserWarning, match="cannot be written"):
            assert main(["build", "elephant.off", "--backend", "tetgen", "--out", str(out)]) == 0
    finally:
        if old is None:
            os.environ.pop("DEFORMTET_CACHE")
        else:
            os.environ["DEFORMTET_CACHE"] = old
    assert dt.TetMesh.load(out).n_tets == mesh.n_tets
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]  # no temp file left


def test_messages_say_what_is_wrong_with_the_input(tmp_path):
    """(vertices, faces) as plain lists is a surface, not a list of two; a duplicate triangle
    given to tetgen is named as such (it used to be called 'open or inconsistently oriented')."""
    box = trimesh.creation.box()
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    mesh = dt.tetrahedralize((v.tolist(), f.tolist()), backend="tetgen", cache_dir=tmp_path)
    assert len(mesh.surface_faces) == len(f)
    with pytest.raises(dt.InputError, match="1 duplicate triangle"):
        dt.tetrahedralize((v, np.vstack([f, f[:1]])), backend="tetgen", repair=False,
                          cache_dir=tmp_path)

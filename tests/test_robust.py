"""The default build on dirty real-world input, and surviving a crashing backend."""
import signal

import numpy as np
import pytest
import trimesh

import deformtet as dt
from deformtet.mesh.backends import BackendCrash, isolate
from deformtet.mesh.backends.isolate import run_isolated
from deformtet.mesh.surfaces import load_surface
from tests.meshcheck import check_closed_manifold, check_labels, check_neighbors, check_orientation

FAST = dict(edge_length=0.2, epsilon=4e-3)  # coarse fTetWild settings: quick tests


def _valid(mesh, surfaces, min_agree=1.0):
    check_orientation(mesh)
    check_neighbors(mesh)
    check_closed_manifold(mesh.surface_faces)
    return check_labels(mesh, surfaces, min_agree=min_agree)


def test_child_killed_by_signal_is_reported_and_we_survive():
    v = np.eye(3)
    with pytest.raises(BackendCrash, match="SIGSEGV") as info:
        run_isolated("crash", v, np.array([[0, 1, 2]]), int(signal.SIGSEGV), progress=False)
    assert info.value.signal_name == "SIGSEGV"


@pytest.mark.skipif(not dt.has_tetgen(), reason="needs the tetgen extra to exercise the fallback")
def test_auto_falls_back_when_tetgen_crashes(monkeypatch, tmp_path):
    real_run = isolate.run_backend

    def crashing_run(backend, vertices, faces, options, in_child, progress, desc):
        if backend == "tetgen":
            return run_isolated("crash", vertices, faces, int(signal.SIGSEGV), progress=False)
        return real_run(backend, vertices, faces, options, in_child, progress, desc)

    monkeypatch.setattr(isolate, "run_backend", crashing_run)
    sph = trimesh.creation.icosphere(subdivisions=2)
    m = dt.tetrahedralize(sph, cache_dir=tmp_path, **FAST)
    assert m.stats["backend"] == "ftetwild"
    assert "SIGSEGV" in m.stats["backend_reason"]
    assert m.stats["attempts"][0]["ok"] is False
    _valid(m, [load_surface(sph)])


@pytest.mark.skipif(not dt.has_tetgen(), reason="needs the tetgen extra for the exact path")
def test_auto_takes_exact_path_on_clean_input(tmp_path):
    m = dt.tetrahedralize("elephant.off", cache_dir=tmp_path)
    assert m.stats["backend"] == "tetgen"
    assert m.stats["surface_error"]["hausdorff_rel"] == 0.0


def test_self_intersecting_bull(tmp_path):
    m = dt.tetrahedralize("bull.off", cache_dir=tmp_path)  # default options
    assert m.stats["backend"] == "ftetwild"
    # labels follow the input's winding number, which a self-intersecting surface makes 2 in
    # places; compare with the same rule, allowing the thin overlap regions to differ
    _valid(m, [load_surface("bull.off")], min_agree=0.99)
    assert m.stats["surface_error"]["hausdorff_rel"] < 0.05


def test_open_elephant_with_holes(tmp_path):
    m = dt.tetrahedralize("elephant-with-holes.off", cache_dir=tmp_path)  # default options
    assert m.stats["backend"] == "ftetwild"
    assert "open" in m.stats["backend_reason"]
    check_orientation(m)
    check_neighbors(m)
    check_closed_manifold(m.surface_faces)
    # an independent winding-number test on the open input (exact sum, threshold 1/2)
    from deformtet.mesh.winding import winding_number_exact

    s = load_surface("elephant-with-holes.off")
    idx = np.random.default_rng(0).choice(m.n_tets, 2000, replace=False)
    w = winding_number_exact(s.vertices, s.faces, m.points[m.tets[idx]].mean(axis=1))
    skip = np.isin(idx, m.stats["relabelled_for_manifold"])
    assert m.stats["n_relabelled_for_manifold"] < 0.01 * m.n_tets
    agree = ((np.abs(w) > 0.5).astype(int) == m.labels[idx])[~skip]
    assert agree.all(), f"{int((~agree).sum())} labels disagree with the exact winding number"


def _soup_variants():
    base = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(base.vertices), np.asarray(base.faces)
    rng = np.random.default_rng(1)
    # duplicated vertices (each face gets its own copies) and duplicated faces
    dup_v = v[f].reshape(-1, 3)
    dup_f = np.arange(len(dup_v)).reshape(-1, 3)
    dup_f = np.vstack([dup_f, dup_f[:10]])
    # flipped faces: inconsistent orientation
    flip = f.copy()
    sel = rng.random(len(f)) < 0.3
    flip[sel] = flip[sel][:, ::-1]
    # inside out
    inside_out = f[:, ::-1]
    # degenerate triangles added
    degen = np.vstack([f, [[0, 0, 1], [2, 2, 2]]])
    return {
        "duplicated": (dup_v, dup_f),
        "flipped": (v, flip),
        "inside_out": (v, inside_out),
        "degenerate": (v, degen),
    }


@pytest.mark.parametrize("name", list(_soup_variants()))
def test_dirty_variants_are_repaired(name, tmp_path):
    v, f = _soup_variants()[name]
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = dt.tetrahedralize((v, f), cache_dir=tmp_path, **FAST)
    base = trimesh.creation.icosphere(subdivisions=2)
    _valid(m, [load_surface(base)])
    assert m.stats["repairs"] or name == "duplicated"  # duplicates merge on load
    # a change of the input is never silent: each repair is named in a warning
    said = " ".join(str(w.message) for w in caught if "were repaired" in str(w.message))
    for what in m.stats["repairs"].get("mesh", {}):
        assert what.replace("_", " ") in said, (what, said)
    if dt.has_tetgen():
        assert m.stats["backend"] == "tetgen", m.stats["backend_reason"]


def test_non_manifold_and_overlapping_objects(tmp_path):
    a = trimesh.creation.box(extents=(1, 1, 1))
    b = trimesh.creation.box(extents=(1, 1, 1))
    b.apply_translation((0.5, 0.5, 0.5))  # overlapping
    c = trimesh.creation.box(extents=(1, 1, 1))
    c.apply_translation((1.0, -1.5, 0))   # touching nothing, tiny component below
    tiny = trimesh.creation.icosphere(subdivisions=1, radius=0.05)
    tiny.apply_translation((2.5, 2.5, 2.5))
    m = dt.tetrahedralize([a, b, c, tiny], cache_dir=tmp_path, **FAST)
    check_orientation(m)
    check_neighbors(m)
    assert set(np.unique(m.labels)) >= {0, 1, 2, 3}


@pytest.mark.parametrize("name", ["knot.off", "fandisk.off", "armadillo.off"])
def test_default_build_of_other_shipped_meshes(name, tmp_path):
    m = dt.tetrahedralize(name, cache_dir=tmp_path)
    s = load_surface(name)
    _valid(m, [s])
    if dt.has_tetgen():
        assert m.stats["backend"] == "tetgen"


def test_non_manifold_edge_goes_to_the_robust_path(tmp_path):
    """Two closed tetrahedra sharing one edge: that edge has four faces (non-manifold)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, 0.4, 1],
                  [0.5, -1, 0.1], [0.5, -0.4, -1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2],
                  [0, 1, 4], [0, 5, 1], [1, 5, 4], [0, 4, 5]])
    m = dt.tetrahedralize((v, f), cache_dir=tmp_path, **FAST)
    assert m.stats["backend"] == "ftetwild"
    assert "open or non-manifold" in m.stats["backend_reason"]
    check_orientation(m)
    check_neighbors(m)
    assert (m.labels > 0).any()


def test_ftetwild_pre_decimation(tmp_path):
    """An input above max_triangles is quadric-decimated before fTetWild, and the error
    against the ORIGINAL input is measured and stays near the envelope."""
    sph = trimesh.creation.icosphere(subdivisions=4)  # 5120 triangles
    with pytest.warns(UserWarning, match="decimated from 5,120 to"):
        m = dt.tetrahedralize(sph, backend="ftetwild", cache_dir=tmp_path, max_triangles=1500,
                              **FAST)
    assert m.stats["decimated_from"] == 5120
    assert 1000 <= m.stats["decimated_to"] <= 1600
    check_orientation(m)
    check_neighbors(m)
    check_closed_manifold(m.surface_faces)
    # independent: distance of every constrained-surface vertex to the original sphere
    r = np.linalg.norm(m.points[np.unique(m.surface_faces)], axis=1)
    diag = float(np.linalg.norm(np.ptp(sph.vertices, axis=0)))
    assert np.abs(r - 1.0).max() < 3 * FAST["epsilon"] * diag
    err = m.stats["surface_error"]["hausdorff_rel"]
    assert err >= m.stats["surface_error_to_decimated"]["hausdorff_rel"] * 0.5
    assert err < 3 * FAST["epsilon"]


def test_decimation_bad_budget():
    from deformtet.mesh.backends.ftetwild import decimate_surfaces

    s = load_surface(trimesh.creation.icosphere(subdivisions=3))
    with pytest.raises(ValueError, match="max_triangles"):
        decimate_surfaces([s], 10)
    same, info = decimate_surfaces([s], None)
    assert same[0] is s and info == {}

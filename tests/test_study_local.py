"""The local-complexity study (teapot in a stadium, Lagae and Dutre 2008 Fig. 8) at level tiny."""
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from deformtet import has_tetgen
from deformtet.pipeline.study import local
from deformtet.pipeline.study.common import StudyResult

pytestmark = pytest.mark.skipif(not has_tetgen(), reason="the study measures TetGen meshes")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    return local.run("tiny", out, progress=False), out


def _animation():
    spec = importlib.util.spec_from_file_location(
        "_test_teapot_in_stadium", ROOT / "animations" / "teapot_in_stadium.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_tables_have_every_case(tiny):
    res, _ = tiny
    assert isinstance(res, StudyResult) and res.name == "local"
    assert set(res.tables) == {"stadium", "stadium_bands", "stadium_shells", "stadium_orders",
                               "replication"}
    cfg = local._LEVELS["tiny"]
    rows = res.tables["stadium"]
    keys = {(r["model_scale"], r["mesh"], r["camera"], r["model"], r["rays"]) for r in rows}
    want = {(s, m, c, w, g) for s in cfg["scales"] for m in cfg["meshes"]
            for c in ("close", "wide") for w in ("with", "without") for g in ("far", "near", "all")}
    assert keys == want and len(rows) == len(want)
    for r in rows:
        for k in ("tets_per_ray", "kd_nodes_per_ray", "tets_vs_without", "agreement",
                  "n_tets", "walk_primary_ms", "kd_ms", "kd_build_ms", "n_rays"):
            assert k in r
    assert [r["k"] for r in res.tables["replication"]] == list(cfg["ks"])
    assert res.notes and all(isinstance(n, str) and not n.startswith("- ") for n in res.notes)
    assert res.seconds > 0


def test_ray_groups_partition_the_image(tiny):
    res, _ = tiny
    n = local._LEVELS["tiny"]["size"] ** 2
    for r in res.tables["stadium"]:
        if r["rays"] == "all":
            far = next(x for x in res.tables["stadium"] if x["rays"] == "far" and all(
                x[k] == r[k] for k in ("model_scale", "mesh", "camera", "model")))
            near = next(x for x in res.tables["stadium"] if x["rays"] == "near" and all(
                x[k] == r[k] for k in ("model_scale", "mesh", "camera", "model")))
            assert r["n_rays"] == n == far["n_rays"] + near["n_rays"]
            assert far["n_rays"] > 0.5 * n          # most rays pass far from the model
            assert near["n_rays"] > 0
    # the bands also cover every ray exactly once
    for key in {(b["model_scale"], b["mesh"], b["camera"]) for b in res.tables["stadium_bands"]}:
        total = sum(b["n_rays"] for b in res.tables["stadium_bands"]
                    if (b["model_scale"], b["mesh"], b["camera"]) == key)
        assert total == n


def test_numbers_are_finite_and_positive(tiny):
    res, _ = tiny
    for r in res.tables["stadium"]:
        for k in ("tets_per_ray", "kd_nodes_per_ray", "walk_primary_ms", "kd_ms", "n_tets"):
            assert math.isfinite(r[k]) and r[k] > 0, (k, r)
        assert r["lost"] == 0 and r["step_cap_hits"] == 0
    for r in res.tables["replication"]:
        for k in ("n_triangles", "n_tets", "tets_per_ray", "kd_nodes_per_ray", "walk_primary_ms",
                  "kd_ms", "kd_build_ms", "tets_per_hit_ray", "tets_per_ray_no_kdop"):
            assert math.isfinite(r[k]) and r[k] > 0, (k, r)
        assert r["lost"] == 0 and r["step_cap_hits"] == 0
        # the culls only remove walking: every ray walked to its end visits at least as many
        assert r["tets_per_ray_no_kdop"] >= r["tets_per_ray"]
    rep = res.tables["replication"]
    assert rep[1]["n_triangles"] == 4 * rep[0]["n_triangles"]


def test_walk_agrees_with_kdtree(tiny):
    res, _ = tiny
    for r in res.tables["stadium"] + res.tables["replication"]:
        assert r["agreement"] >= 0.999, r


def test_far_rays_cost_about_the_same_with_and_without_the_model(tiny):
    res, _ = tiny
    rows = res.tables["stadium"]
    for r in rows:
        if r["model"] != "with" or r["mesh"] != "quality":
            continue
        assert r["model"] == "with"
        if r["rays"] == "far":
            # the same rays: a few extra tets at most, nothing like the model's own cost (the
            # paper's claim; it needs the stadium's graded floor: over one fan of 50-unit floor
            # triangles under the model, tets fan out from its feet across the whole floor)
            assert 0.5 < r["tets_vs_without"] < 1.5, r
            assert 0.5 < r["kd_vs_without"] < 2.0, r
            near = next(x for x in rows if x["rays"] == "near" and all(
                x[k] == r[k] for k in ("model_scale", "mesh", "camera", "model")))
            # rays near the model pay more tets than rays far from it
            assert near["tets_per_ray"] > r["tets_per_ray"]
    # without the model both meshes are the stadium alone, the same rays in the same order:
    # the quality mesh's refinement saves tets on them (CDT's thin tets fan out from the floor's
    # rings), as the paper argues
    for g in ("far", "all"):
        q = [r["tets_per_ray"] for r in rows if r["model"] == "without" and r["rays"] == g
             and r["mesh"] == "quality"]
        c = [r["tets_per_ray"] for r in rows if r["model"] == "without" and r["rays"] == g
             and r["mesh"] == "cdt"]
        assert len(q) == len(c) == 4 and all(a < b for a, b in zip(q, c)), (q, c)


def test_equivalent_inputs_table(tiny):
    """stadium_orders: every scale, camera and order; order 0 is the stadium table's quality
    mesh (the same far-ray costs); the shuffled inputs are meshed and traced soundly."""
    res, _ = tiny
    cfg = local._LEVELS["tiny"]
    rows = res.tables["stadium_orders"]
    keys = {(r["model_scale"], r["camera"], r["order"]) for r in rows}
    assert keys == {(s, c, k) for s in cfg["scales"] for c in ("close", "wide")
                    for k in range(cfg["orders"])} and len(rows) == len(keys)
    for r in rows:
        assert r["lost"] == 0 and r["step_cap_hits"] == 0, r
        assert 0.5 < r["far_vs_without"] < 1.5, r
        if r["order"] == 0:
            main = {x["model"]: x for x in res.tables["stadium"] if x["mesh"] == "quality"
                    and x["rays"] == "far" and x["model_scale"] == r["model_scale"]
                    and x["camera"] == r["camera"]}
            assert r["far_tets_with"] == pytest.approx(main["with"]["tets_per_ray"], rel=1e-9)
            assert r["far_tets_without"] == pytest.approx(main["without"]["tets_per_ray"],
                                                          rel=1e-9)
            assert r["n_tets_with"] == main["with"]["n_tets"]
    # every order is another input: TetGen meshes each (the model scene and the stadium alone)
    # differently (a property of these fixed seeds, which a missing or repeated shuffle breaks)
    for scale in cfg["scales"]:
        per = {r["order"]: r for r in rows if r["model_scale"] == scale and r["camera"] == "wide"}
        assert len({per[k]["n_tets_with"] for k in per}) == cfg["orders"], per
        assert len({per[k]["n_tets_without"] for k in per}) == cfg["orders"], per
    note = next(n for n in res.notes if "Equivalent inputs" in n)
    ratios = [r["far_vs_without"] for r in rows]
    assert f"x{min(ratios):.2f} to {max(ratios):.2f}" in note, note


def test_equivalent_surface_keeps_the_triangles_and_their_winding():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    e = local.equivalent_surface(m, 3)
    assert not np.array_equal(e.faces, m.faces) and not np.array_equal(e.vertices, m.vertices)

    def triangles(t):  # each triangle as its point triple, rotated to start at its least point
        tri = np.asarray(t.vertices)[np.asarray(t.faces)]
        out = []
        for p in tri:
            k = min(range(3), key=lambda i: tuple(p[i]))
            out.append(tuple(map(tuple, np.roll(p, -k, axis=0))))
        return sorted(out)

    assert triangles(e) == triangles(m)           # same triangles, same cyclic order
    # back in the original vertex ids: the faces are reordered, and rotated
    orig = {tuple(p): k for k, p in enumerate(np.asarray(m.vertices))}
    back = np.array([[orig[tuple(p)] for p in np.asarray(e.vertices)[f]] for f in e.faces])
    key = {tuple(np.roll(f, -int(np.argmin(f)))): k for k, f in enumerate(m.faces)}
    where = [key[tuple(np.roll(f, -int(np.argmin(f))))] for f in back]
    assert sorted(where) == list(range(len(m.faces))) and where != sorted(where)
    shifts = [int(np.flatnonzero(m.faces[k] == f[0])[0]) for k, f in zip(where, back)]
    assert set(shifts) == {0, 1, 2}
    assert e.is_watertight and e.volume == pytest.approx(m.volume, rel=1e-12)
    flipped = trimesh.Trimesh(m.vertices, m.faces[:, ::-1], process=False)
    assert triangles(flipped) != triangles(m)     # the comparison sees a winding change


def test_cost_png_is_written(tiny):
    res, out = tiny
    import matplotlib.image as mpimg

    names = {p.name for p in res.plots}
    assert names == {"local_stadium_cost.png", "local_replication.png"}
    for p in res.plots:
        assert Path(p).parent == Path(out) and Path(p).stat().st_size > 10_000
    img = mpimg.imread(Path(out) / "local_stadium_cost.png")
    assert img.ndim == 3 and img.shape[0] > 400 and img.shape[1] > 400
    assert img[..., :3].std() > 0.05                 # not a blank canvas


def test_ray_clearance():
    o = np.zeros((4, 3))
    d = np.array([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0], [1.0, 0, 0]])
    c = np.array([5.0, 3.0, 0.0])
    t_end = np.array([np.inf, np.inf, np.inf, 2.0])
    got = local.ray_clearance(o, d, t_end, c, 1.0)
    # closest points: (5,0,0) -> 3; (0,3,0) -> 5; the origin (behind) -> sqrt 34; (2,0,0)
    want = np.array([2.0, 4.0, np.sqrt(34.0) - 1, np.sqrt(9 + 9) - 1])
    np.testing.assert_allclose(got, want)
    assert local.ray_clearance(o[:1], d[:1], [np.inf], c, 4.0)[0] == 0.0   # enters it


def test_replicated_surfaces():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=1)
    surfs = local.replicated_surfaces(m, 9)
    assert len(surfs) == 9
    centres = np.array([s.bounds.mean(axis=0) for s in surfs])
    np.testing.assert_allclose(centres[0], 0.0, atol=1e-12)
    assert np.allclose(surfs[0].extents.max(), 2.0)
    assert len({tuple(np.round(c, 9)) for c in centres}) == 9
    with pytest.raises(ValueError, match="perfect square"):
        local.replicated_surfaces(m, 3)
    with pytest.raises(ValueError, match="spacing"):
        local.replicated_surfaces(m, 4, spacing=1.5)


def test_bad_level_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="level must be one of"):
        local.run("huge", tmp_path)


def test_stadium_solid_is_the_union_of_floor_and_stands():
    tis = _animation()
    solid = tis.stadium_solid()
    parts = tis.stadium()
    assert solid.is_watertight and solid.is_winding_consistent and solid.volume > 0
    # the ring stands on the slab: the union's volume is the sum of the parts'
    assert np.isclose(solid.volume, sum(p.volume for p in parts), rtol=1e-9)
    np.testing.assert_allclose(solid.bounds, np.stack([
        np.min([p.bounds[0] for p in parts], axis=0),
        np.max([p.bounds[1] for p in parts], axis=0)]))
    with pytest.raises(ValueError, match="multiple of 8"):
        tis.stadium_solid(sections=12)
    with pytest.raises(ValueError, match="floor_rings"):
        tis.stadium_solid(floor_rings=-1)
    # the floor is graded towards its centre, where the model stands: on the slab's top and
    # bottom, the triangles at the centre have edges below 0.06 (about three of the model's
    # median edges at scale 1), those wholly within 1 unit of it below half a unit; with no
    # rings a fan of 50-unit triangles meets there
    for rings in (tis.FLOOR_RINGS, 0):
        m = solid if rings else tis.stadium_solid(floor_rings=0)
        v = m.vertices[m.faces]
        flat = np.all(np.isin(np.round(v[:, :, 1], 12), (-1.0, -2.0)), axis=1)
        r = np.linalg.norm(v[:, :, [0, 2]], axis=2)
        edges = np.linalg.norm(v - np.roll(v, 1, axis=1), axis=2).max(axis=1)
        at_centre = flat & (r.min(axis=1) == 0.0)
        assert at_centre.sum() == 2 * 24
        if rings:
            assert edges[at_centre].max() < 0.06
            near = flat & (r.max(axis=1) < 1.0)
            assert near.sum() > 2 * 24 and edges[near].max() < 0.5
        else:
            assert edges[at_centre].min() > 49.0
        assert np.isclose(m.volume, sum(p.volume for p in parts), rtol=1e-9)
        assert m.is_watertight and m.is_winding_consistent  # as built: no normals repaired
    # the animation uses the same input as the study: the model and the closed stadium solid
    sc = tis.scene(2.0)
    assert sc.camera == tis.camera(2.0) and len(sc.surfaces) == 2
    assert np.isclose(sc.surfaces[1].volume, solid.volume, rtol=1e-12)
    assert len(tis.scene(2.0, with_model=False).surfaces) == 1

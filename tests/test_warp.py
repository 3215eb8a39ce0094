"""The refit-BVH baseline (``deformtet.accel.warp.WarpBVH``, NVIDIA Warp on its CPU device)."""
import numpy as np
import pytest

import deformtet as dt
import fields
from deformtet.accel import warp as dwarp
from deformtet.accel.bruteforce import brute_force_intersect

pytestmark = pytest.mark.skipif(not dwarp.has_warp(),
                                reason="the warp extra (pip install 'deformtet[warp]') is not "
                                       "installed: no Warp baseline to test")

SCENES = ("armadillo_twist", "elephant_bend", "knot_leveque", "teapot_in_stadium")


@pytest.fixture(scope="module")
def scene_meshes():
    from deformtet.pipeline.animate import build_scene_mesh

    out = {}
    for name in SCENES:
        sc = dt.load_scene_script(f"animations/{name}.py")
        out[name] = (sc, build_scene_mesh(sc, progress=False)[0])
    return out


@pytest.mark.parametrize("name", SCENES)
def test_warp_agrees_with_kdtree_embree_and_the_walk(scene_meshes, name):
    """On every shipped scene, at rest and at two deformed frames reached by refits, Warp's
    refit tree sees what the kd-tree, Embree (fresh builds) and the walk see: the same hit faces
    on >= 99.99% of pixels, depths within float64 refinement of each other."""
    sc, mesh = scene_meshes[name]
    times = sc.times()
    warp = dt.WarpBVH(mesh)
    kd = dt.KdTree(mesh)
    emb = dt.EmbreeBVH(mesh) if dt.has_embree() else None
    cur = mesh
    t_prev = float(times[0])
    for k in (0, len(times) // 3, len(times) // 2):
        t = float(times[k])
        if t != t_prev:
            cur = cur.with_points(fields.advect(sc.field, cur.points, t_prev, t))
            t_prev = t
        cam = sc.camera_at(t, 160, 160)
        light = sc.light_at(t)
        walk = dt.render(cur, cam, light=light, shadows=False)
        res = {}
        for acc in [warp, kd] + ([emb] if emb else []):
            acc.update(cur)
            res[acc.name] = dt.render(cur, cam, light=light, shadows=False, accelerator=acc)
        w = res["warp"]
        for other in [walk] + [r for n, r in res.items() if n != "warp"]:
            assert (w.face == other.face).mean() >= 0.9999, (name, k)
        hit = walk.face >= 0
        assert hit.sum() > 100, "the view shows the model"
        same = hit & (w.face == walk.face)
        assert same.sum() >= 0.9999 * hit.sum(), (name, k)
        np.testing.assert_allclose(w.depth[same], walk.depth[same], rtol=1e-9)
        assert w.counters["coverage_culled"] == walk.counters["coverage_culled"]
    assert warp.n_rebuilds == 1 and warp.n_updates == 3  # one build, then refits only


def _sphere():
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    return np.asarray(s.vertices, np.float64), np.asarray(s.faces, np.int64)


def test_refit_and_rebuild_modes_answer_for_the_new_points():
    """update() refits (the default), rebuilds every k-th update, or every time with
    refit=False; whichever, the answers are those of the moved triangles (a tree kept stale
    would report the old hit distances)."""
    v, f = _sphere()
    rng = np.random.default_rng(3)
    o = rng.uniform(-0.2, 0.2, (2000, 3))
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for opts, rebuilds in (({}, 1), ({"rebuild_every": 2}, 3), ({"refit": False}, 5)):
        acc = dt.WarpBVH.from_triangles(v, f, **opts)
        for step in range(1, 5):
            vs = v * (1.0 + 0.1 * step)  # the sphere grows: every hit moves out
            acc.update(acc.mesh.__class__(vs, f))
            h = acc.intersect(o, d)
            tb, fb = brute_force_intersect(vs, f, o, d)
            assert (h.face == fb).mean() >= 0.999
            both = (h.face >= 0) & (h.face == fb)
            np.testing.assert_allclose(h.t[both], tb[both], rtol=1e-9)
        assert acc.n_rebuilds == rebuilds, (opts, acc.n_rebuilds)
        assert acc.timings["update"] > 0


def test_occluded_is_warps_any_hit_and_honours_t_max():
    v, f = _sphere()
    acc = dt.WarpBVH.from_triangles(v, f)
    rng = np.random.default_rng(4)
    o = rng.uniform(-3.0, 3.0, (4000, 3))
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tb, _ = brute_force_intersect(v, f, o, d)
    tmax = np.where(np.isfinite(tb), tb * rng.choice([0.5, 2.0], len(tb)), 10.0)
    occ = acc.occluded(o, d, tmax)
    want = tb < tmax
    assert want.any() and (~want).any()
    # float32 queries: disagreements only where the hit is within float32 rounding of t_max
    off = occ != want
    near = np.abs(tb - tmax) <= 1e-5 * np.maximum(tmax, 1.0)
    assert not (off & ~near).any(), int((off & ~near).sum())
    h = acc.intersect(o, d, tmax)
    assert ((h.face >= 0) == occ).mean() >= 0.999


def test_intersect_hits_and_misses_like_brute_force():
    v, f = _sphere()
    acc = dt.WarpBVH.from_triangles(v, f)
    rng = np.random.default_rng(5)
    o = rng.uniform(-3.0, 3.0, (3000, 3))
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    h = acc.intersect(o, d)
    tb, fb = brute_force_intersect(v, f, o, d)
    assert (h.face == fb).mean() >= 0.999
    assert np.isinf(h.t[h.face < 0]).all() and np.isfinite(h.t[h.face >= 0]).all()
    assert h.cost is None and h.counters.rays == 3000
    # one shared origin, and a single ray
    h1 = acc.intersect(np.zeros(3), d[:1])
    t1, f1 = brute_force_intersect(v, f, np.zeros((1, 3)), d[:1])
    assert h1.face[0] == f1[0] and np.isclose(h1.t[0], t1[0], rtol=1e-9)
    assert acc.bounds().shape == (2, 3)
    assert np.allclose(acc.bounds(), [v.min(axis=0), v.max(axis=0)])


def test_bad_options_and_the_missing_extra(monkeypatch):
    v, f = _sphere()
    with pytest.raises(ValueError, match="builder"):
        dt.WarpBVH.from_triangles(v, f, builder="octree")
    with pytest.raises(ValueError, match="rebuild_every"):
        dt.WarpBVH.from_triangles(v, f, rebuild_every=0)
    monkeypatch.setattr(dwarp, "HAS_WARP", False)
    with pytest.raises(ImportError, match=r"deformtet\[warp\]"):
        dt.WarpBVH.from_triangles(v, f)


def test_animation_times_warp_beside_the_other_baselines(tmp_path):
    """The animation's report has the Warp keys on every frame (the fresh tree every
    WARP_FRESH_EVERY frames), its totals and the printed row; baselines choose by name."""
    from deformtet.pipeline import animate as an
    from deformtet.pipeline.outputs import print_table

    scene = dt.Scene(name="warp_twist", surfaces=["elephant.off"],
                     field=fields.Twist(axis=(0, 1, 0), radius=0.8, strength=0.4),
                     camera=((0.4, 0.3, 1.2), (0.0, 0.0, 0.0)), frames=12, width=32,
                     height=32, build={"backend": "tetgen"})
    res = dt.animate(scene, tmp_path / "a", progress=False, gif=False, baselines="kd,warp")
    rep = res.report
    assert rep["options"]["baselines"] == ["kd", "warp"]
    for r in rep["frames"]:
        assert r["warp_update_s"] > 0 and r["warp_render_s"] > 0
        assert r["agreement_warp"] >= 0.999
        assert r["embree_build_s"] is None
        assert (r["warp_fresh_render_s"] is not None) == (r["frame"] % an.WARP_FRESH_EVERY == 0)
        assert r["surface_deform_s"] >= 0 and (r["frame"] == 0) == (r["surface_deform_s"] == 0)
    t = rep["totals"]
    want = sum(r["surface_deform_s"] + r["warp_update_s"] + r["warp_render_s"]
               for r in rep["frames"])
    assert t["warp_total_s"] == pytest.approx(want)
    assert t["warp_over_tet"] == pytest.approx(want / t["tet_total_s"])
    assert t["embree_total_s"] is None
    assert t["best_baseline"] in ("kd", "warp")
    text = print_table(rep)
    assert "Warp refit: deform surface+refit+render" in text and "Embree" not in text
    assert (tmp_path / "a" / "times.png").stat().st_size > 1000
    with pytest.raises(dt.InputError, match="unknown baseline"):
        dt.animate(scene, tmp_path / "b", progress=False, baselines="kd,optix")
    assert not (tmp_path / "b").exists()  # refused before anything was written

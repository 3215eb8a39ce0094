"""End-to-end animation: files, report keys, agreement, resume, the viewer."""
import json

import numpy as np
import pytest

import deformtet as dt
import fields
from deformtet.pipeline.animate import REPORT_FRAME_KEYS, animate

pytest.importorskip("tetgen", reason="the tetgen extra builds the small test scene quickly")


def _scene(strength=0.4, frames=4):
    return dt.Scene(
        name="tiny_twist",
        surfaces=["elephant.off"],
        field=fields.Twist(axis=(0, 1, 0), radius=0.8, strength=strength).modulated(
            fields.TimeReversal(period=1.0)),
        camera=((0.4, 0.3, 1.2), (0.0, 0.0, 0.0)),
        frames=frames, width=48, height=48,
        build={"backend": "tetgen"},
    )


def test_small_animation_end_to_end_and_resume(tmp_path):
    out = tmp_path / "anim"
    res = animate(_scene(), out, progress=False)
    assert res.rendered == [0, 1, 2, 3]
    for i in range(4):
        assert (out / "frames" / f"tet_{i:04d}.png").stat().st_size > 0
    assert (out / "animation.gif").stat().st_size > 0
    assert (out / "times.png").stat().st_size > 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["frames_done"] == 4
    for fr in rep["frames"]:
        for key in REPORT_FRAME_KEYS:
            assert key in fr, key
        assert fr["agreement"] >= 0.9999
        assert fr["lost_rays"] == 0 and fr["step_cap_hits"] == 0
        assert fr["n_inverted"] == 0
        assert fr["kd_build_s"] is not None and fr["tet_render_s"] > 0
    for key in ("build_s", "tet_total_s", "kd_total_s", "embree_total_s", "kd_over_tet"):
        assert key in rep["totals"]
    assert rep["mesh"]["n_tets"] > 0
    # the frames moved: the middle frame differs from the first
    import imageio.v3 as iio

    a = iio.imread(out / "frames" / "tet_0000.png")
    b = iio.imread(out / "frames" / "tet_0002.png")
    assert (a != b).any()
    # a second run over the same folder renders nothing again
    before = (out / "frames" / "tet_0001.png").stat().st_mtime_ns
    res2 = animate(_scene(), out, progress=False)
    assert res2.rendered == []
    assert (out / "frames" / "tet_0001.png").stat().st_mtime_ns == before


def test_interrupted_run_resumes_from_the_last_frame(tmp_path):
    out = tmp_path / "anim"
    first = animate(_scene(frames=4), out, progress=False, stop_after=2)
    assert first.rendered == [0, 1]
    assert json.loads((out / "report.json").read_text())["frames_done"] == 2
    res = animate(_scene(frames=4), out, progress=False)
    assert res.rendered == [2, 3]
    rep = json.loads((out / "report.json").read_text())
    assert [f["frame"] for f in rep["frames"]] == [0, 1, 2, 3]
    # the resumed frames continue from the saved state: same result as one uninterrupted run
    whole = animate(_scene(frames=4), tmp_path / "whole", progress=False)
    import imageio.v3 as iio

    assert np.array_equal(iio.imread(out / "frames" / "tet_0003.png"),
                          iio.imread(tmp_path / "whole" / "frames" / "tet_0003.png"))
    assert whole.rendered == [0, 1, 2, 3]
    # a different frame count has other frame times: nothing is reused, and the folder does
    # not keep the other run's frames beside the new ones
    with pytest.warns(UserWarning, match="starting over .its 4 frame images are removed"):
        other = animate(_scene(frames=3), out, progress=False)
    assert other.rendered == [0, 1, 2]
    assert sorted(p.name for p in (out / "frames").glob("tet_*.png")) == [
        "tet_0000.png", "tet_0001.png", "tet_0002.png"]


@pytest.mark.parametrize("which, content", [
    ("report.json", b"[1, 2]"), ("report.json", b"{not json"), ("state.npz", b"PK\x03\x04trunc")])
def test_a_corrupt_report_or_state_is_ignored_with_a_warning(tmp_path, which, content):
    """A report.json that is not a report, or a truncated state.npz, in the output folder: the
    run warns naming the file and starts over (it used to stop with an AttributeError or
    BadZipFile, leaving the user to delete files by hand)."""
    out = tmp_path / "anim"
    animate(_scene(frames=3), out, progress=False, stop_after=2, baselines=False)
    (out / which).write_bytes(content)
    with pytest.warns(UserWarning, match=f"ignoring the unreadable .*{which.split('.')[0]}"):
        res = animate(_scene(frames=3), out, progress=False, baselines=False)
    assert res.rendered == [0, 1, 2]


def test_one_output_folder_holds_one_run_at_a_time(tmp_path):
    """A second run into a folder another live run holds is refused before it writes, naming
    the owner; a lock left by a run that died is taken over; no temporary file is left."""
    import os
    import subprocess
    import sys

    from deformtet.pipeline.outputs import OutputLock

    out = tmp_path / "anim"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / OutputLock.NAME).write_text(str(holder.pid))
        with pytest.raises(dt.InputError, match=f"in use by another deformtet run .pid {holder.pid}"):
            animate(_scene(frames=2), out, progress=False, baselines=False)
        assert not (out / "frames").exists()
    finally:
        holder.kill()
        holder.wait()
    # the holder is gone: its lock is stale and is taken over
    res = animate(_scene(frames=2), out, progress=False, baselines=False)
    assert res.rendered == [0, 1]
    assert not (out / OutputLock.NAME).exists()  # released
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]
    with OutputLock(out):
        assert (out / OutputLock.NAME).read_text() == str(os.getpid())


def test_inverting_field_stops_before_writing_the_bad_frame(tmp_path):
    out = tmp_path / "anim"
    with pytest.raises(dt.InvertedMeshError, match="frame"):
        animate(_scene(strength=60.0, frames=6), out, progress=False, baselines=False)
    written = sorted(p.name for p in (out / "frames").glob("tet_*.png"))
    rep = json.loads((out / "report.json").read_text())
    # every written frame is a validated one, and the failing frame is not among them
    assert len(written) == rep["frames_done"] < 6
    assert all(f["n_inverted"] == 0 for f in rep["frames"])


def test_camera_outside_the_domain_is_refused_before_output(tmp_path):
    sc = _scene()
    sc = dt.Scene(**{**sc.__dict__, "camera": ((50.0, 0.0, 0.0), (0, 0, 0)), "padding": 0.01})
    # the scene's own domain always holds its camera path; a mesh built for another domain
    # does not, and the pipeline refuses it before writing anything
    from deformtet.pipeline.animate import _check_camera_inside

    mesh = dt.tetrahedralize("elephant.off", backend="tetgen")
    with pytest.raises(dt.InputError, match="outside the tetrahedralized domain"):
        _check_camera_inside(mesh, sc, sc.times())


def test_view_screenshot_off_screen(tmp_path, capfd):
    pytest.importorskip("pyvista")
    from deformtet.pipeline.cli import main

    png = tmp_path / "view.png"
    mesh = dt.tetrahedralize("elephant.off", backend="tetgen")
    mesh.save(tmp_path / "m.npz")
    assert main(["view", str(tmp_path / "m.npz"), "--screenshot", str(png)]) == 0
    assert "X server" not in capfd.readouterr().err  # no display warning off-screen
    import imageio.v3 as iio

    img = iio.imread(png)
    assert img.ndim == 3 and img.shape[0] > 100
    assert img.reshape(-1, img.shape[2]).std(axis=0).max() > 5  # not a blank image



_WARM_UP_PROBE = """
import json, sys

import deformtet as dt
import fields

an = sys.modules["deformtet.pipeline.animate"]  # (the package exports the function animate too)


def compiled():
    out = {}
    for mod_name, mod in list(sys.modules.items()):
        if mod_name.split(".")[0] in ("deformtet", "fields"):
            for name, obj in list(vars(mod).items()):
                if hasattr(obj, "py_func") and hasattr(obj, "signatures"):
                    out[mod_name + "." + name] = len(obj.signatures)
    return out


seen = {"new": {}}
warm_up, save_state = an._Methods.warm_up, an.save_state


def spy_warm_up(self, *a, **k):
    warm_up(self, *a, **k)
    seen["base"] = compiled()


def spy_save_state(path, mesh, next_frame, **kw):
    now = compiled()
    seen["new"][next_frame - 1] = sorted(k for k, n in now.items() if n > seen["base"].get(k, 0))
    save_state(path, mesh, next_frame, **kw)


an._Methods.warm_up, an.save_state = spy_warm_up, spy_save_state
policy = sys.argv[2]
# "stop": a twist that never inverts a tet; "rebuild": one strong enough that frames are
# re-tetrahedralized (a new topology: new walk layout, cull masks and kd-tree inputs)
scene = dt.Scene(name="tiny_twist", surfaces=["elephant.off"],
                 field=fields.Twist(axis=(0, 1, 0), radius=0.8,
                                    strength=0.4 if policy == "stop" else 5.0).modulated(
                     fields.TimeReversal(period=1.0)),
                 camera=((0.4, 0.3, 1.2), (0.0, 0.0, 0.0)),
                 frames=4 if policy == "stop" else 20, width=48, height=48,
                 build={"backend": "tetgen"}, policy=policy)
res = an.animate(scene, sys.argv[1], progress=False, gif=False)
print(json.dumps({"rendered": res.rendered, "n_dispatchers": len(seen["base"]),
                  "new": seen["new"], "rebuilds": res.report["totals"]["rebuilds"]}))
"""


@pytest.mark.parametrize("policy", ["stop", "rebuild"])
def test_warm_up_compiles_every_kernel_a_frame_uses(tmp_path, policy):
    """Compilation is excluded from the timings: after the animation's warm-up, no frame
    (deform, validate, walk render, kd-tree and Embree rebuild and render; under 'rebuild' also
    the re-tetrahedralization and its new layout) compiles a kernel specialisation, or loads
    one from numba's cache, that the warm-up did not.  In a fresh interpreter: earlier tests of
    this session would have compiled them already."""
    import subprocess
    import sys

    import os
    from pathlib import Path

    script = tmp_path / "probe.py"
    script.write_text(_WARM_UP_PROBE)
    roots = {str(Path(m.__file__).resolve().parents[1]) for m in (dt, fields)}
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [*sorted(roots), *filter(None, [os.environ.get("PYTHONPATH")])])}
    run = subprocess.run([sys.executable, str(script), str(tmp_path / "anim"), policy],
                         capture_output=True, text=True, timeout=600, env=env)
    assert run.returncode == 0, run.stderr[-3000:]
    got = json.loads(run.stdout.strip().splitlines()[-1])
    frames = list(range(4 if policy == "stop" else 20))
    assert got["rendered"] == frames and sorted(map(int, got["new"])) == frames
    assert got["n_dispatchers"] > 20  # the kernels were found
    assert all(not v for v in got["new"].values()), got["new"]
    assert (got["rebuilds"] > 0) == (policy == "rebuild"), got["rebuilds"]


def test_a_scene_without_a_field_animates_its_camera_only(tmp_path):
    """field=None: nothing deforms (every frame validates as the rest mesh), the frames are
    rendered; it used to write frame 0 and then fail at frame 1."""
    scene = dt.Scene(name="still", surfaces=["elephant.off"], field=None,
                     camera=dt.Orbit(target=(0, 0, 0), radius=1.2, height=0.3, degrees=40),
                     frames=3, width=24, height=24, build={"backend": "tetgen"})
    import imageio.v3 as iio

    res = animate(scene, tmp_path / "a", progress=False, gif=False, baselines="kd")
    assert res.rendered == [0, 1, 2]
    assert all(r["deform_steps"] == 0 and r["n_inverted"] == 0 for r in res.report["frames"])
    imgs = [iio.imread(tmp_path / "a" / "frames" / f"tet_{i:04d}.png") for i in range(3)]
    assert not np.array_equal(imgs[0], imgs[2])  # the camera moved


@pytest.mark.parametrize("bad, match", [
    ({"camera": dt.Orbit(target=(0, 0, 0), radius=1.2, height=0.3, degrees=180),
      "domain": [[-1.5, -1.5, -1.0], [1.5, 1.5, 1.35]]}, "outside the tetrahedralized domain"),
    ({"width": 0}, "width must be a positive integer"),
    ({"camera": ((0.0, 0.0, 1.0), (0.0, 0.0, 1.0))}, "eye and target coincide"),
    ({"policy": "retry"}, "unknown inversion policy"),
    ({"field": "twist"}, "field must be a fields.Field"),
])
def test_a_bad_scene_is_refused_before_anything_is_written(tmp_path, bad, match):
    """Every frame's camera, the image size, the policy and the field are checked before the
    first file: a camera that leaves an explicit domain after frame 0 used to write frame 0
    and then fail at frame 1."""
    kw = dict(name="bad", surfaces=["elephant.off"], field=None,
              camera=((0.0, 0.0, 1.2), (0.0, 0.0, 0.0)), frames=4, width=16, height=16,
              build={"backend": "tetgen"})
    kw.update(bad)
    scene = dt.Scene(**kw)
    with pytest.raises(dt.InputError, match=match):
        animate(scene, tmp_path / "out", progress=False, gif=False)
    assert not (tmp_path / "out").exists()


def test_a_run_interrupted_after_a_rebuild_resumes_on_the_rebuilt_mesh(tmp_path):
    """Under policy 'rebuild' the mesh is replaced mid-run; the resume state keeps the rebuilt
    mesh, so a re-run keeps the finished frames (it used to start over: the rebuilt points
    no longer matched the rest mesh) and ends with the frames of an uninterrupted run."""
    import imageio.v3 as iio

    scene = dt.Scene(name="rebuild_twist", surfaces=["elephant.off"],
                     field=fields.Twist(axis=(0, 1, 0), radius=0.8, strength=5.0).modulated(
                         fields.TimeReversal(period=1.0)),
                     camera=((0.4, 0.3, 1.2), (0.0, 0.0, 0.0)), frames=20, width=24,
                     height=24, build={"backend": "tetgen"}, policy="rebuild")
    whole = animate(scene, tmp_path / "whole", progress=False, gif=False, baselines=False)
    first = next(r["frame"] for r in whole.report["frames"] if r["rebuilds"] > 0)
    assert first < 18
    out = tmp_path / "cut"
    part = animate(scene, out, progress=False, gif=False, baselines=False,
                   stop_after=first + 2)
    assert part.rendered == list(range(first + 2))
    rest = animate(scene, out, progress=False, gif=False, baselines=False)
    assert rest.rendered == list(range(first + 2, 20))
    assert rest.report["totals"]["rebuilds"] == whole.report["totals"]["rebuilds"]
    for i in (first + 2, 19):
        assert np.array_equal(iio.imread(out / "frames" / f"tet_{i:04d}.png"),
                              iio.imread(tmp_path / "whole" / "frames" / f"tet_{i:04d}.png"))


def test_a_rebuild_that_changes_the_surface_says_so(monkeypatch):
    """Policy 'rebuild' with backend 'auto' falls back to fTetWild where TetGen refuses the
    deformed surface, and fTetWild remeshes it (a 53k-triangle model came back with 4k): the
    frames from then on show another surface, which must not pass silently."""
    import deformtet.mesh.build as build
    from deformtet.pipeline.animate import _rebuild_fn

    elephant = dt.tetrahedralize("elephant.off", backend="tetgen")
    other = dt.tetrahedralize("knot.off", backend="tetgen")
    monkeypatch.setattr(build, "tetrahedralize", lambda *a, **k: other)
    scene = dt.Scene(name="s", surfaces=["elephant.off"], field=None,
                     camera=((0.0, 0.0, 1.2), (0.0, 0.0, 0.0)))
    with pytest.warns(UserWarning, match="changed the surface from 5,558 to 4,160 triangles"):
        assert _rebuild_fn(scene)(elephant, 0.5) is other

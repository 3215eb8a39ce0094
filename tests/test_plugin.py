"""The pytest plugin itself, through pytester: good, inverting, camera-outside, broken scenes."""
import textwrap

import pytest

pytest.importorskip("tetgen", reason="the test scenes build with the tetgen extra")

HEADER = """
import fields
import deformtet as dt
"""

GOOD = HEADER + """
def scene():
    return dt.Scene(name="good", surfaces=["elephant.off"],
                    field=fields.Twist(axis=(0, 1, 0), radius=0.8, strength=0.05),
                    camera=((0.4, 0.3, 1.2), (0, 0, 0)), frames=20,
                    build={"backend": "tetgen"}, check_frames=3, check_size=24)
"""

STRONG = HEADER + """
def scene():
    return dt.Scene(name="too_strong", surfaces=["elephant.off"],
                    field=fields.Twist(axis=(0, 1, 0), radius=0.8, strength=80.0),
                    camera=((0.4, 0.3, 1.2), (0, 0, 0)), frames=20,
                    build={"backend": "tetgen"}, check_frames=6, check_size=24)
"""

OUTSIDE = HEADER + """
def scene():
    return dt.Scene(name="camera_out", surfaces=["elephant.off"],
                    field=fields.Twist(axis=(0, 1, 0), radius=0.8, strength=0.3),
                    camera=((0.4, 0.3, 3.0), (0, 0, 0)), frames=20,
                    domain=[[-1, -1, -1], [1, 1, 1]],
                    build={"backend": "tetgen"}, check_frames=2, check_size=24)
"""

BROKEN = HEADER + """
import no_such_module_anywhere
def scene():
    pass
"""


def _run(pytester, files):
    d = pytester.mkdir("scenes")
    for name, text in files.items():
        (d / name).write_text(textwrap.dedent(text))
    return pytester.runpytest("-p", "deformtet.pipeline.pytest_plugin", "--scenes", str(d), "-q",
                              "-p", "no:cacheprovider")


def test_good_scene_passes(pytester):
    res = _run(pytester, {"good.py": GOOD})
    res.assert_outcomes(passed=3, skipped=1)  # no reversible field: that check skips


def test_inverting_scene_names_the_first_bad_frame(pytester):
    res = _run(pytester, {"strong.py": STRONG})
    out = res.stdout.str()
    assert "too_strong" in out and "frame" in out and "inverted" in out
    assert "Lower the field strength" in out
    res.assert_outcomes(passed=1, failed=3)


def test_camera_leaving_the_domain_fails_clearly(pytester):
    res = _run(pytester, {"outside.py": OUTSIDE})
    out = res.stdout.str()
    assert "outside the domain" in out and "camera" in out
    res.assert_outcomes(failed=4)


def test_broken_script_is_one_failure_and_others_still_run(pytester):
    res = _run(pytester, {"broken.py": BROKEN, "good.py": GOOD})
    out = res.stdout.str()
    assert "broken.py could not be loaded" in out and "no_such_module_anywhere" in out
    res.assert_outcomes(passed=3, skipped=1, failed=1)


def test_frames_between_check_frames_are_validated():
    """A reversible field that inverts tets mid-animation and undoes them by t1: the check renders
    only t0 and t1 (check_frames=2), yet it must validate every frame the animation renders and
    name the first invalid one."""
    import fields

    import deformtet as dt
    from deformtet.pipeline.animate import build_scene_mesh
    from deformtet.pipeline.check import check_scene
    from deformtet.exact.validate import validate

    twist = fields.Twist(axis=(0, 1, 0), radius=0.8, strength=5.0)
    sc = dt.Scene(name="inverts_and_returns", surfaces=["elephant.off"],
                  field=twist.modulated(fields.TimeReversal(period=1.0)),
                  camera=((0.4, 0.3, 1.2), (0, 0, 0)), frames=20, build={"backend": "tetgen"},
                  reversible_tolerance=1e-6, check_frames=2, check_size=16)
    mesh, _ = build_scene_mesh(sc, progress=False)
    # at t1 the mesh is valid again: checking the two rendered frames alone would pass
    back = validate(mesh.with_points(fields.advect(sc.field, mesh.points, 0.0, 1.0)))
    assert back.ok and back.min_volume_ratio > 0.99
    res = {r.check: r for r in check_scene(sc)}
    fv = res["frames_valid"]
    assert not fv.ok
    first = fv.numbers["first_bad"]  # "frame k of 20"
    assert first.startswith("frame ") and first.endswith(" of 20") and 0.0 < fv.numbers["t"] < 0.5
    k = int(first.split()[1])
    assert fv.numbers["frames_validated"] == k + 1  # frames 0..k, then it stopped
    assert fv.numbers["frames_rendered"] == 1  # t0; the other check frame, t1, is after k
    assert "inverted" in fv.message and "Lower the field strength" in fv.message
    assert not res["walk_matches_kdtree"].ok and "not run" in res["walk_matches_kdtree"].message


def _inverting_scene(policy, backwards=False):
    """test_frames_between_check_frames_are_validated's scene under an inversion policy (from
    t = 1 back to 0 with backwards)."""
    import fields

    import deformtet as dt

    twist = fields.Twist(axis=(0, 1, 0), radius=0.8, strength=5.0)
    return dt.Scene(name="inverts_and_returns", surfaces=["elephant.off"],
                    field=twist.modulated(fields.TimeReversal(period=1.0)),
                    camera=((0.4, 0.3, 1.2), (0, 0, 0)), frames=20, build={"backend": "tetgen"},
                    reversible_tolerance=1e-6, check_frames=2, check_size=16, policy=policy,
                    t0=1.0 if backwards else 0.0, t1=0.0 if backwards else 1.0)


def test_checks_apply_the_scenes_inversion_policy():
    """The checks advance the frames as the animation does, under scene.policy: 'substep'
    retries with smaller steps, then fails with the policy's own diagnosis; 'rebuild'
    re-tetrahedralizes where tets would invert, so every frame is valid and rendered frames
    still match the kd-tree, and the reversible check says why it cannot apply."""
    from deformtet.pipeline.check import check_scene

    for backwards in (False, True):  # substeps of a backwards frame step backwards too
        res = {r.check: r for r in check_scene(_inverting_scene("substep", backwards))}
        fv = res["frames_valid"]
        assert not fv.ok and fv.numbers["policy"] == "substep"
        assert fv.numbers["substep_retries"] >= 1 and fv.numbers["rebuilds"] == 0
        assert fv.numbers["first_bad"].startswith("frame ")
        assert fv.numbers["min_volume_ratio"] < 0
        assert "policy 'substep'" in fv.message and "substeps" in fv.message
        assert "Field(5*twist)" in fv.message  # the field named by its terms, not its type

    res = {r.check: r for r in check_scene(_inverting_scene("rebuild"))}
    fv = res["frames_valid"]
    assert fv.ok, fv.message
    assert fv.numbers["rebuilds"] >= 1 and fv.numbers["frames_validated"] == 20
    assert fv.numbers["check_time_rebuilds"] == 0  # both check times are animation frames
    assert fv.numbers["frames_rendered"] == 2 and fv.numbers["min_volume_ratio"] > 0
    assert res["walk_matches_kdtree"].ok, res["walk_matches_kdtree"].message
    rv = res["reversible"]
    assert rv.skipped and "replaced the mesh" in rv.message


def test_check_frame_times_follow_the_animation():
    """The times a scene check visits: the animation's frames in its own order (t1 < t0 runs
    backwards), check frames snapped onto the animation's frames they equal up to rounding."""
    import numpy as np

    from deformtet.pipeline.check import _frame_events

    anim = np.linspace(0.0, 1.0, 16)
    times, in_anim, rendered = _frame_events(anim, np.linspace(0.0, 1.0, 6))
    assert np.linspace(0.0, 1.0, 6)[3] != anim[9]  # 0.6 against 0.6000000000000001
    np.testing.assert_array_equal(times, anim)  # every check time is one of the frames
    np.testing.assert_array_equal(in_anim, np.arange(16))
    assert [int(k) for k in np.flatnonzero(rendered >= 0)] == [0, 3, 6, 9, 12, 15]
    times, in_anim, rendered = _frame_events(np.linspace(1.0, 0.0, 5), np.array([1.0, 0.1]))
    np.testing.assert_allclose(times, [1.0, 0.75, 0.5, 0.25, 0.1, 0.0])  # backwards
    assert in_anim.tolist() == [0, 1, 2, 3, -1, 4] and rendered.tolist() == [0, -1, -1, -1, 1, -1]


def test_check_table_says_why_a_check_failed_or_was_skipped():
    """``deformtet check``'s table: a failure's and a skip's message are printed under their row,
    an ok check's row stands alone."""
    from deformtet.pipeline.check import CheckResult, format_table

    rows = [CheckResult("s", "build", True, message="unused", numbers={"n_tets": 10}),
            CheckResult("s", "reversible", True, skipped=True, message="declares no field"),
            CheckResult("s", "frames_valid", False, message="tet 3 inverted at frame 2")]
    lines = format_table(rows).splitlines()
    assert len(lines) == 1 + 3 + 2
    assert lines[1].split()[:3] == ["s", "build", "ok"] and "n_tets=10" in lines[1]
    assert "unused" not in "\n".join(lines)
    assert lines[2].split()[2] == "skip" and lines[3].strip() == "declares no field"
    assert lines[4].split()[2] == "FAIL" and lines[5].strip() == "tet 3 inverted at frame 2"

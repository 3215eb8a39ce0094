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
    return pytester.runpytest("-p", "deformtet.pytest_plugin", "--scenes", str(d), "-q",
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

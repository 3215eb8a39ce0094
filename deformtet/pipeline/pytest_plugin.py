"""pytest plugin: ``pytest --scenes DIR`` checks every scene script in DIR.

Registered through the ``pytest11`` entry point. Each script defining ``scene()`` gives one test
item per check (see :mod:`deformtet.check`), run at the scene's reduced check size (override with
``--scene-frames`` and ``--scene-size``). A script that fails to import is one failed item; the
other scripts are still checked.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from .check import CHECKS, SceneRun


def pytest_addoption(parser):
    group = parser.getgroup("deformtet", "deformtet scene checks")
    group.addoption("--scenes", action="append", default=[], metavar="DIR",
                    help="check every scene script (a .py defining scene()) in DIR")
    group.addoption("--scene-frames", type=int, default=None,
                    help="frames per scene check (default: each scene's check_frames)")
    group.addoption("--scene-size", type=int, default=None,
                    help="image size per scene check (default: each scene's check_size)")


class SceneCheckFailure(Exception):
    """A scene check failed; the message says where and what to change."""


class SceneScript(pytest.File):
    def collect(self):
        from .scene import load_scene_script

        try:
            scene = load_scene_script(self.path)
        except Exception as exc:  # noqa: BLE001 - reported as one failed item
            yield SceneImportError.from_parent(self, name="import", error=exc)
            return
        cfg = self.config
        run = SceneRun(scene, cfg.getoption("--scene-frames"), cfg.getoption("--scene-size"))
        for check in CHECKS:
            yield SceneCheck.from_parent(self, name=f"{scene.name}::{check}", run=run,
                                         check=check)


class SceneImportError(pytest.Item):
    def __init__(self, *, error, **kw):
        super().__init__(**kw)
        self.error = error

    def runtest(self):
        raise SceneCheckFailure(f"{self.path.name} could not be loaded: "
                                f"{type(self.error).__name__}: {self.error}")

    def repr_failure(self, excinfo, style=None):
        if isinstance(excinfo.value, SceneCheckFailure):
            return str(excinfo.value)
        return super().repr_failure(excinfo)

    def reportinfo(self):
        return self.path, 0, f"{self.path.name}::import"


class SceneCheck(pytest.Item):
    def __init__(self, *, run: SceneRun, check: str, **kw):
        super().__init__(**kw)
        self.run = run
        self.check = check

    def runtest(self):
        res = self.run.run()[self.check]
        text = ", ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}"
                         for k, v in res.numbers.items())
        if text:
            self.add_report_section("call", "numbers", text)
            self.user_properties.extend(res.numbers.items())
        if res.skipped:
            pytest.skip(res.message)
        if not res.ok:
            raise SceneCheckFailure(res.message + (f" [{text}]" if text else ""))

    def repr_failure(self, excinfo, style=None):
        if isinstance(excinfo.value, SceneCheckFailure):
            return str(excinfo.value)
        return super().repr_failure(excinfo)

    def reportinfo(self):
        return self.path, 0, f"{self.path.name}::{self.name}"


def _scene_files(config):
    seen = set()
    for d in config.getoption("--scenes") or []:
        p = Path(d)
        if not p.is_absolute():
            p = Path(config.invocation_params.dir) / p
        if not p.exists():
            raise pytest.UsageError(f"--scenes {d}: no such folder")
        files = [p] if p.is_file() else sorted(p.glob("*.py"))
        for f in files:
            if f.name.startswith("_") or f.resolve() in seen:
                continue
            seen.add(f.resolve())
            yield f


def pytest_collection_modifyitems(session, config, items):
    extra = []
    for f in _scene_files(config):
        node = SceneScript.from_parent(session, path=f)
        extra.extend(node.collect())
    items.extend(extra)

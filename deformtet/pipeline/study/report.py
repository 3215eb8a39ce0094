"""Run the parts of the trade-off study and write their tables, plots and one markdown report."""
from __future__ import annotations

import importlib
import json
import platform
import time
from pathlib import Path

from .common import check_level, markdown_table, write_table

#: the parts, in the order they run (the cheapest first, so a quick run fails fast)
PARTS = ("extremes", "integration", "tetra", "local", "refit")

_TITLES = {
    "tetra": "Tetrahedralization settings, walk precision and the weight heuristic",
    "local": "Local against global complexity (teapot in a stadium)",
    "integration": "Time integration",
    "extremes": "Numerical stability at the extremes",
    "refit": "Deforming meshes: the tet walk against refit and rebuilt BVHs",
}


def _load(name):
    try:
        return importlib.import_module(f"deformtet.pipeline.study.{name}")
    except ModuleNotFoundError as exc:
        if exc.name == f"deformtet.pipeline.study.{name}":
            return None
        raise


def _save_result(res, seconds, level, out: Path) -> None:
    from .common import _clean

    data = {"name": res.name, "level": level, "seconds": seconds, "notes": res.notes,
            "plots": [Path(p).name for p in res.plots],
            "tables": {k: [{c: _clean(v) for c, v in r.items()} for r in rows]
                       for k, rows in res.tables.items()}}
    (out / f"{res.name}_result.json").write_text(json.dumps(data, indent=1) + "\n")


def _load_result(name, level, out: Path):
    """(StudyResult, seconds) of a part saved in ``out`` at ``level``, or None."""
    from .common import StudyResult

    path = out / f"{name}_result.json"
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except ValueError:
        return None
    if data.get("level") != level:
        return None
    res = StudyResult(name, data["tables"], [out / p for p in data["plots"]], data["notes"],
                      data["seconds"])
    return res, float(data["seconds"])


def run_study(level: str = "quick", out="out/tradeoff", parts=PARTS, progress: bool = True,
              command: str | None = None) -> dict:
    """Run the study and write ``out/REPORT.md``, ``out/<part>_<table>.csv|json`` and plots.

    Parameters
    ----------
    level : {"tiny", "quick", "full"}
        ``quick`` fits in 10 minutes on 2 cores; ``full`` makes the tables in docs/tradeoff/.
    out : path
        Output folder (created).
    parts : sequence of str
        Any of ``PARTS``.
    progress : bool
        Print a line per part (and per build inside parts).
    command : str, optional
        The command line to print in the report (how to regenerate it).

    Returns
    -------
    dict
        ``{"parts": {name: StudyResult}, "seconds": {name: float}, "report": Path}``.
    """
    level = check_level(level)
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        raise ValueError(f"unknown study part(s) {unknown}; choose from {list(PARTS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results, seconds, missing = {}, {}, []
    t_all = time.perf_counter()
    for name in [p for p in PARTS if p in parts]:
        mod = _load(name)
        if mod is None:
            missing.append(name)
            continue
        if progress:
            print(f"[{name}] {_TITLES[name]} ({level})", flush=True)
        t0 = time.perf_counter()
        res = mod.run(level, out, progress=progress)
        seconds[name] = time.perf_counter() - t0
        results[name] = res
        for tname, rows in res.tables.items():
            write_table(rows, out / f"{name}_{tname}")
        _save_result(res, seconds[name], level, out)
        if progress:
            print(f"[{name}] done in {seconds[name]:.0f} s", flush=True)
    total = time.perf_counter() - t_all
    # parts run earlier into the same folder at the same level stay in the report
    for name in PARTS:
        if name not in results:
            old = _load_result(name, level, out)
            if old is not None:
                results[name], seconds[name] = old
                missing = [m for m in missing if m != name]
    report = out / "REPORT.md"
    report.write_text(_markdown(results, seconds, total, level, missing, out, command))
    (out / "summary.json").write_text(json.dumps(
        {"level": level, "seconds": seconds, "total_seconds": total, "missing_parts": missing,
         "notes": {k: r.notes for k, r in results.items()}}, indent=1) + "\n")
    return {"parts": results, "seconds": seconds, "report": report, "total_seconds": total}


def _markdown(results, seconds, total, level, missing, out, command) -> str:
    import numba

    lines = [f"# Trade-off study ({level})", ""]
    if command:
        lines += ["Regenerate with:", "", "```", command, "```", ""]
    lines += [f"Machine: {platform.machine()}, {numba.config.NUMBA_NUM_THREADS} threads; "
              f"total {sum(seconds.values()) / 60:.1f} min ("
              + ", ".join(f"{k} {v:.0f} s" for k, v in seconds.items()) + "). "
              "Times are medians after a warm-up (numba compilation excluded) on a shared "
              "machine: compare rows within a table, not across runs.", ""]
    if missing:
        lines += [f"Parts not available in this installation: {', '.join(missing)}.", ""]
    for name in PARTS:
        if name not in results:
            continue
        res = results[name]
        lines += [f"## {_TITLES[name]}", ""]
        lines += [f"- {n}" for n in res.notes] + [""]
        mod = _load(name)
        if hasattr(mod, "summary_tables"):
            lines += [mod.summary_tables(res)]
        else:
            for tname, rows in res.tables.items():
                lines += [f"### {tname}", "", markdown_table(rows)]
        for p in res.plots:
            try:
                rel = Path(p).resolve().relative_to(Path(out).resolve()).as_posix()
            except ValueError:  # a plot outside the output folder
                rel = Path(p).as_posix()
            lines += [f"![{Path(p).stem}]({rel})", ""]
    return "\n".join(lines) + "\n"

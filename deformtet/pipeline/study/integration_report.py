"""What the time integration part writes from its tables: the two plots and the REPORT.md notes.

:mod:`deformtet.pipeline.study.integration` measures (tables ``rk4``, ``inversion``, ``split`` and
``equal_cost``, documented there); :func:`plots` draws them and :func:`notes` states what they
show, one helper per kind of finding.  The notes quote the numbers of the run that wrote them.
"""
from __future__ import annotations

import math
from pathlib import Path

from .common import savefig

__all__ = ["notes", "plots"]

#: image-space tolerances of the recommendations, in pixels at the camera's target distance
_PREVIEW_PX = 0.1
_FINAL_PX = 0.01
#: the same in units of the diagonal, for cases without a camera (the synthetic grid)
_PREVIEW_REL = 1e-4
_FINAL_REL = 1e-6
#: plotted errors are clipped to this from below (a log axis has no 0)
_PLOT_FLOOR = 1e-17
#: (method, line style) of the splitting curves
_SPLIT_STYLES = (("rk4", "o-"), ("split", "^-"), ("split4", "s-"))


# ================================================================================== plots
def _log_axes(ax):
    """Plain ``%g`` labels at 1, 2, 5 x 10^k on a narrow log axis, decades on a wide one, no
    minor labels (matplotlib's default mathtext labels of minor ticks overlap and are slow)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

    fmt = FuncFormatter(lambda v, _pos: f"{v:g}")
    for axis, lim in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
        lo, hi = sorted(lim)
        if not lo > 0:
            continue
        subs = (1.0,) if hi / lo >= 100.0 else (1.0, 2.0, 5.0)
        axis.set_major_locator(LogLocator(base=10.0, subs=subs, numticks=8))
        axis.set_major_formatter(fmt)
        axis.set_minor_locator(NullLocator())


def _in_group(r, key) -> bool:
    return (r["case"], r["part"], r["strength_scale"]) == key


def _rk4_panel(ax, rk4, key):
    """Error against advection time of one (case, part, strength) group of RK4 rows."""
    case, part, scale = key
    floor = _PLOT_FLOOR
    grp = [r for r in rk4 if _in_group(r, key) and r["status"] == "ok"]
    for prefix, style, label in (("n_steps=", "o-", "rk4, fixed n_steps"),
                                 ("cfl=", "s--", "rk4, automatic (cfl)")):
        g = sorted((r for r in grp if r["setting"].startswith(prefix)),
                   key=lambda r: (r["evals_per_vertex_per_frame"],
                                  -float(r["setting"].split("=")[1])))
        if g:
            ax.loglog([1e3 * r["seconds_per_frame"] for r in g],
                      [max(r["err_max"], floor) for r in g], style, label=label)
            for r in g:
                ax.annotate(r["setting"].split("=")[1],
                            (1e3 * r["seconds_per_frame"], max(r["err_max"], floor)),
                            fontsize=6, xytext=(2, 2), textcoords="offset points")
    ref = [r for r in rk4 if _in_group(r, key) and r["status"] == "reference"]
    if ref and ref[0]["err_max"]:
        ax.axhline(ref[0]["err_max"], color="gray", lw=0.8, ls=":", label="reference gap")
    _log_axes(ax)
    ax.set_title(f"{case} x{scale:g}, {part}", fontsize=9)
    ax.set_xlabel("advection ms / frame")
    ax.set_ylabel("max position error / diagonal")
    ax.legend(fontsize=7)


def _split_panel(ax, split, case):
    """Error against advection time of RK4 and the splittings on one case."""
    for m, style in _SPLIT_STYLES:
        g = sorted((r for r in split if r["case"] == case and r["method"] == m
                    and r.get("err_max") is not None), key=lambda r: r["n_steps"])
        if g:
            ax.loglog([1e3 * r["seconds_per_frame"] for r in g],
                      [max(r["err_max"], _PLOT_FLOOR) for r in g], style, label=m)
    _log_axes(ax)
    ax.set_title(f"{case}: splitting vs RK4, animation", fontsize=9)
    ax.set_xlabel("advection ms / frame")
    ax.set_ylabel("max position error / diagonal")
    ax.legend(fontsize=7)


def _error_vs_cost_plot(path: Path, rk4, split, groups, split_cases) -> Path:
    import matplotlib.pyplot as plt

    n = len(groups) + len(split_cases)
    ncol = min(3, n)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.7 * nrow), squeeze=False)
    for ax, key in zip(axes.flat, groups):
        _rk4_panel(ax, rk4, key)
    for ax, case in zip(list(axes.flat)[len(groups):], split_cases):
        _split_panel(ax, split, case)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("time integration: error against cost", fontsize=10)
    fig.tight_layout()
    return savefig(fig, path)


def _volume_plot(path: Path, rk4, split, groups, split_cases) -> Path:
    import matplotlib.pyplot as plt

    floor = _PLOT_FLOOR
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.5))
    for key in groups:
        case, part, scale = key
        g = sorted((r for r in rk4 if _in_group(r, key) and r["status"] == "ok"
                    and r["setting"].startswith("n_steps=")),
                   key=lambda r: r["courant"])
        if not g:
            continue
        x = [r["courant"] for r in g]
        line, = a1.loglog(x, [max(r["vol_err_vs_ref"], floor) for r in g], "o-",
                          label=f"{case} x{scale:g} {part}: integration (vs reference)")
        a1.loglog(x, [max(r["vol_ratio_maxdev"], floor) for r in g], "x--",
                  color=line.get_color(), label="   total (vs rest)", lw=0.8)
    a1.set_xlabel("step size h |grad v| (Courant number)")
    a1.set_ylabel("max per-tet |dV| / V_rest")
    a1.set_title("RK4: per-tet volume drift", fontsize=9)
    a1.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    for case in split_cases:
        for m, style in _SPLIT_STYLES:
            g = sorted((r for r in split if r["case"] == case and r["method"] == m
                        and r.get("det_dev") is not None), key=lambda r: r["step"])
            if g:
                a2.loglog([r["courant"] for r in g], [max(r["det_dev"], floor) for r in g],
                          style, label=f"{case} {m}: |det D(map) - 1|")
        fl = [r["fd_floor"] for r in split if r["case"] == case and r.get("fd_floor")]
        if fl:
            a2.axhline(max(fl), color="gray", lw=0.8, ls=":",
                       label=f"{case}: finite-difference floor")
    a2.set_xlabel("step size h |grad v| (Courant number)")
    a2.set_ylabel("max |det D(map) - 1| over the animation")
    a2.set_title("volume preservation of the integrator's map", fontsize=9)
    a2.legend(fontsize=6)
    for ax in (a1, a2):
        if ax.get_lines():
            _log_axes(ax)
    fig.tight_layout()
    return savefig(fig, path)


def plots(out: Path, rk4, split) -> list:
    """``integration_error_vs_cost.png`` (error against advection time, a panel per RK4 group
    and per splitting case) and ``integration_volume_vs_step.png`` (volume drift against the
    Courant number) in ``out``; returns the two paths."""
    import matplotlib

    matplotlib.use("Agg")
    out = Path(out)
    groups = list(dict.fromkeys((r["case"], r["part"], r["strength_scale"]) for r in rk4))
    split_cases = list(dict.fromkeys(r["case"] for r in split))
    return [_error_vs_cost_plot(out / "integration_error_vs_cost.png", rk4, split, groups,
                                split_cases),
            _volume_plot(out / "integration_volume_vs_step.png", rk4, split, groups,
                         split_cases)]


# ================================================================================== notes
def _fmt(x, spec=".2g"):
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else format(x, spec)


def _group(rk4, name, part, scale) -> list:
    return [r for r in rk4 if _in_group(r, (name, part, scale))]


def _shipped_notes(rk4, c) -> list:
    """Accuracy, volume and cost of one scene as shipped (strength 1)."""
    anim = [r for r in _group(rk4, c.name, "animation", 1.0) if r["status"] == "ok"]
    frame = [r for r in _group(rk4, c.name, "frame", 1.0) if r["status"] == "ok"]
    ref = [r for r in _group(rk4, c.name, "animation", 1.0) if r["status"] == "reference"]
    if not anim or not frame:
        return []
    unit = "err_px" if math.isfinite(c.pixel) else "err_max"
    u = "px" if unit == "err_px" else "of the diagonal"
    d = next((r for r in anim if r["setting"] == "cfl=0.5"), anim[0])
    n1 = next((r for r in frame if r["setting"] == "n_steps=1"), frame[0])
    worst = max(anim, key=lambda r: r["err_max"])
    out = [
        f"`{c.name}` as shipped ({len(c.times) - 1} frames): one RK4 step per frame has "
        f"h |grad v| = {_fmt(n1['courant'])}, so the default control (cfl 0.5) takes "
        f"{_fmt(d['steps_per_frame'], '.3g')} step(s) per frame (one step per frame: "
        f"{_fmt(1e3 * n1['seconds_per_frame'], '.3g')} ms for {n1['points']}); over "
        f"the animation ({c.sample}) its largest position error is {_fmt(d['err_max'])} of "
        f"the diagonal" + (f" = {_fmt(d['err_px'])} px" if d.get("err_px") is not None else "")
        + f", and the worst setting measured (`{worst['setting']}`) is off by "
        f"{_fmt(worst[unit])} {u}: more steps buy nothing visible. The two references "
        f"agree to {_fmt(ref[0]['err_max'] if ref else None)}."]
    if ref:
        r0 = ref[0]
        out.append(
            f"`{c.name}` volume: the converged reference itself changes tet volumes by up to "
            f"{_fmt(r0['vol_ratio_maxdev'])} (min volume ratio "
            f"{_fmt(r0['min_volume_ratio'], '.3g')} on these tets; total volume "
            f"{_fmt(r0['vol_total_drift'])}): straight-edged tets in a curved flow (and a "
            f"moving domain boundary), not the integrator. The integration part at the "
            f"default is {_fmt(d['vol_err_vs_ref'])} of the rest volume.")
    if n1["bound_seconds"] and n1["seconds_per_frame"]:
        out.append(
            f"`{c.name}` cost: at one step per frame the Jacobian bound (computed even for "
            f"a fixed n_steps, for the stability check) is "
            f"{_fmt(100 * n1['bound_seconds'] / n1['seconds_per_frame'], '.2g')}% of the "
            f"frame's advection time ({_fmt(1e3 * n1['bound_seconds'], '.3g')} of "
            f"{_fmt(1e3 * n1['seconds_per_frame'], '.3g')} ms).")
    return out


def _stressed_note(rk4, key, cflr, unit, u) -> str:
    """Refusals, observed order and automatic control of one stressed (case, strength)."""
    grp = _group(rk4, key[0], "frame", key[1])
    refused = [r["setting"] for r in grp if r["status"] == "refused"]
    orders = [r["order"] for r in grp if r.get("order") is not None]
    base = next((r for r in _group(rk4, key[0], "frame", 1.0) if r["setting"] == "n_steps=1"),
                None)
    s = (f"`{key[0]}` with the field x{key[1]:g} (one step per frame would be h |grad v| = "
         f"{_fmt(base['courant'] * key[1] if base else None)}): ")
    s += (f"{', '.join(refused)} refused by the stability limit; " if refused else
          "nothing refused; ")
    if orders:
        s += (f"RK4's observed order on doubling n_steps is {_fmt(min(orders), '.2f')} to "
              f"{_fmt(max(orders), '.2f')}")
    if cflr:
        s += "; per frame, automatic control gives " + ", ".join(
            f"cfl {r['setting'][4:]}: {_fmt(r['steps_per_frame'], '.0f')} steps, "
            f"{_fmt(r[unit])} {u}" for r in cflr)
    return s + "."


def _recommendation_note(name, recs) -> str:
    """The cfl recommended for ``name`` ("preview" or "final") frames, from what each stressed
    case needs: ``recs`` holds (cfl or None, case label, tolerance, unit, frames, error)."""
    vals = [r[0] for r in recs if r[0] is not None]
    why = "; ".join(
        f"`{r[1]}: {r[2]:g} {r[3]} over {r[4]} frames that strong needs "
        + (f"cfl <= {r[0]:g} ({_fmt(r[5])} {r[3]} per frame)" if r[0] is not None
           else "a smaller cfl than measured") for r in recs)
    pick = min(vals) if len(vals) == len(recs) else None
    return (f"Recommended for {name} frames: "
            + (f"`cfl={pick:g}`" if pick is not None else "a cfl below the measured range")
            + f" (derived: {why}; every frame assumed as strong as the first). At the shipped "
            "strengths any cfl gives one step per frame, so this only matters for stronger "
            "fields or fewer frames.")


def _stress_notes(rk4, cases) -> list:
    """Stressed frames (order, refusals, automatic control) and the recommended cfl per
    tolerance."""
    out = []
    recs = {"preview": [], "final": []}
    for key in dict.fromkeys((r["case"], r["strength_scale"]) for r in rk4
                             if r["part"] == "frame" and r["strength_scale"] != 1.0):
        grp = _group(rk4, key[0], "frame", key[1])
        cflr = sorted((r for r in grp if r["status"] == "ok" and r["setting"].startswith("cfl=")),
                      key=lambda r: -float(r["setting"][4:]))
        case = next((c for c in cases if c.name == key[0]), None)
        n_frames = len(case.times) - 1 if case is not None else 1
        pix = bool(cflr) and cflr[0].get("err_px") is not None
        unit, u = ("err_px", "px") if pix else ("err_max", "of the diagonal")
        out.append(_stressed_note(rk4, key, cflr, unit, u))
        for name, lim in (("preview", _PREVIEW_PX if pix else _PREVIEW_REL),
                          ("final", _FINAL_PX if pix else _FINAL_REL)):
            good = [r for r in cflr if r[unit] is not None and r[unit] * n_frames <= lim]
            if good:
                recs[name].append((float(good[0]["setting"][4:]), f"{key[0]}` x{key[1]:g}", lim,
                                   u, n_frames, good[0][unit]))
            else:
                recs[name].append((None, f"{key[0]}` x{key[1]:g}", lim, u, n_frames, None))
    out += [_recommendation_note(name, recs[name]) for name in ("preview", "final")
            if recs[name]]
    return out


def _inversion_note(inv, case) -> str:
    """When a tet first inverts on one case, and whether finer steps delay it."""
    g = [r for r in inv if r["case"] == case]
    first = [r for r in g if r["first_inversion_frame"] is not None]
    none = [r["strength_scale"] for r in g if r["first_inversion_frame"] is None]
    s = f"`{case}` inversion: "
    if none:
        s += f"no tet inverts up to x{max(none):g} (min volume ratio " + ", ".join(
            f"x{r['strength_scale']:g}: {_fmt(r['min_volume_ratio_before'], '.3g')}"
            for r in g if r["first_inversion_frame"] is None) + "); "
    pairs = {}
    for r in first:
        pairs.setdefault(r["strength_scale"], []).append(r)
    parts = []
    same = True
    for sc, rs in pairs.items():
        fr = [r["first_inversion_frame"] for r in rs]
        same &= len(set(fr)) == 1
        parts.append(f"x{sc:g} first at frame {fr[0]} "
                     f"(t = {_fmt(rs[0]['first_zero_t'], '.4g')})"
                     + (f", {'the same' if len(set(fr)) == 1 else 'frame ' + str(fr[-1])} "
                        f"with {rs[-1]['setting']} ({_fmt(rs[-1]['steps_per_frame'], '.3g')} "
                        f"steps/frame)" if len(rs) > 1 else ""))
    s += "; ".join(parts)
    if pairs:
        s += (". Finer steps do not delay the first inversion: it is the mesh (its worst tets "
              "in the field's curvature), not the integrator" if same else
              ". Finer steps change the first inverted frame: the integration matters there")
    return s + "."


def _split_volume_note(case, g) -> str:
    """Volume preservation and reversibility of the splittings' map against RK4's."""
    by = {m: [r for r in g if r["method"] == m] for m in ("rk4", "split", "split4")}
    dd = {m: max((r["det_dev"] for r in v), default=None) for m, v in by.items()}
    rev = {m: max((r["reversibility"] for r in v), default=None) for m, v in by.items()}
    floor = max((r["fd_floor"] for r in g), default=None)
    vd = {m: max((r["vol_ratio_maxdev"] for r in v), default=None) for m, v in by.items()}
    exact = all(dd[m] is not None and dd[m] <= max(3.0 * (floor or 0.0), 1e-10)
                for m in ("split", "split4"))
    return (
        f"`{case}` volume of the map: |det D(map) - 1| over the animation is at most "
        f"{_fmt(dd['split'])} (split) and {_fmt(dd['split4'])} (split4) against a "
        f"finite-difference floor of {_fmt(floor)}"
        + (", i.e. volume preserved to rounding" if exact else
           ", ABOVE the measurement floor") + f"; RK4 reaches {_fmt(dd['rk4'])}. Forward "
        f"then back over the animation returns to {_fmt(rev['split'])} (split), "
        f"{_fmt(rev['split4'])} (split4) and {_fmt(rev['rk4'])} (RK4, worst row) of the "
        "diagonal. The tets' volumes drift all the same (largest per-tet |V / V_rest - 1|: "
        + ", ".join(f"{m} {_fmt(vd[m])}" for m in ("split", "split4", "rk4"))
        + "; that is the mesh part), and splitting's larger position error shows in "
        "`vol_err_vs_ref`.")


def _equal_cost_note(case, eq) -> list:
    """The splittings' error over RK4's at the same cost (empty when nothing interpolates)."""
    e = [r for r in eq if r["case"] == case]
    parts = []
    for m, name in (("split4", "split4"), ("split", "Strang")):
        for basis in ("evals", "seconds"):
            k = f"{m}_err_at_equal_{basis}"
            ratios = [r[k] / r["rk4_err_max"] for r in e if r.get(k) and r["rk4_err_max"]]
            what = "field evaluations" if basis == "evals" else "seconds"
            if ratios:
                parts.append(f"{name} at equal {what}: {_fmt(min(ratios))} to "
                             f"{_fmt(max(ratios))}")
    if not parts:
        return []
    return [f"`{case}` error of splitting / error of RK4 at the same cost per frame "
            f"(interpolated, log-log): " + "; ".join(parts) + " (a ratio above 1 "
            "means RK4 is more accurate for the cost; the seconds are noisier)."]


def _split_notes(split, eq) -> list:
    out = []
    for case in dict.fromkeys(r["case"] for r in split):
        g = [r for r in split if r["case"] == case and r.get("err_max") is not None
             and r["method"] != "reference"]
        if g:
            out.append(_split_volume_note(case, g))
            out += _equal_cost_note(case, eq)
    return out


def notes(rk4, inv, split, eq, cases) -> list:
    """The part's findings as markdown bullet lines (no leading ``- ``), from its tables and
    the animation cases (``name``, ``pixel``, ``times``, ``sample``): the scenes as shipped,
    the stressed frames and the recommended cfl, the first inversions, and splitting against
    RK4."""
    out = []
    for c in cases:
        out += _shipped_notes(rk4, c)
    out += _stress_notes(rk4, cases)
    out += [_inversion_note(inv, case) for case in dict.fromkeys(r["case"] for r in inv)]
    out += _split_notes(split, eq)
    return out

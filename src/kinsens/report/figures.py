"""Figures. Every function takes results (or frames) and an optional ``ax``,
returns the Figure, and never calls ``plt.show()``."""

from __future__ import annotations

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from kinsens.compare.convergence import convergence_output, convergence_stability
from kinsens.indices.design import SCENARIOS

__all__ = ["index_bars", "points_profile", "design_bars", "si_map", "sobol_bars", "dominant_map", "error_histograms",
           "study_figures"]

MODEL_COLORS = {"chain-sum": "#1f77b4", "closed-loop": "#d62728"}
SCENARIO_COLORS = {"baseline": "#1f77b4", "vital_reduced": "#2ca02c", "nonvital_reduced": "#d62728"}
UNIT = {"linear": "mm/mm", "angular": "mm/rad"}
#: output directions in rad (orientation groups); every other direction is a position in mm
ORIENTATION_DIRECTIONS = ("rx", "ry", "rz", "phi", "rot_norm")


def unit_of(direction: str, group: str) -> str:
    """Unit of G (output unit per source unit) for an output direction and a source group."""
    out = "rad" if direction in ORIENTATION_DIRECTIONS else "mm"
    return f"{out}/{'mm' if group == 'linear' else 'rad'}"
#: smallest font (pt) of any text at the displayed size
FONT = 9
#: CSS pixels per figure inch in the report: every figure is displayed at its own size (1 in = 96 CSS px,
#: the CSS inch), so a font of FONT pt is displayed at FONT pt
DISPLAY_DPI = 96
#: widest figure (in): 11 in = 1056 CSS px fits the report's 1116 px column unscaled
MAX_WIDTH_IN = 11.0
#: PNG resolution (dpi): twice the displayed size, sharp on high-density screens (the report shows each PNG at
#: half its pixel size); saved as a 256-colour palette PNG (:func:`save_png`)
DPI = 2 * DISPLAY_DPI
#: one style for every figure, set once per rendering (:func:`style`)
STYLE = {"font.size": 10, "axes.titlesize": 10, "axes.labelsize": 10, "xtick.labelsize": FONT,
         "ytick.labelsize": FONT, "legend.fontsize": FONT, "figure.titlesize": 11, "savefig.dpi": DPI}


def _subplots(*args, figsize=None, **kwargs):
    """``plt.subplots`` without pyplot: a Figure that belongs to no backend or global state."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kwargs)


def index_bars(indices, which: str = "G"):
    """Paper Figs. 6-9: G (or VG) per source, one panel per unit group × direction,
    the models side by side. ``indices`` is the indices.csv frame."""
    df = indices[~indices["direction"].isin(["norm", "rot_norm"])]
    groups = list(dict.fromkeys(df["group"]))
    dirs = list(dict.fromkeys(df["direction"]))
    models = list(dict.fromkeys(df["model"]))
    fig, axes = _subplots(len(groups), len(dirs), figsize=(min(5.2 * len(dirs), MAX_WIDTH_IN), 3.4 * len(groups)),
                             squeeze=False)
    width = 0.8 / len(models)
    for r, g in enumerate(groups):
        for c, d in enumerate(dirs):
            ax = axes[r, c]
            sub = df[(df["group"] == g) & (df["direction"] == d)]
            srcs = list(dict.fromkeys(sub["source"]))
            xpos = np.arange(len(srcs))
            for m_i, m in enumerate(models):
                vals = sub[sub["model"] == m].set_index("source").loc[srcs, which].to_numpy()
                ax.bar(xpos + (m_i - (len(models) - 1) / 2) * width, vals, width, label=m,
                       color=MODEL_COLORS.get(m))
            ax.set_xticks(xpos, srcs, rotation=45)
            ax.axhline(0, color="k", lw=0.6)
            unit = unit_of(d, g) if which == "G" else f"({unit_of(d, g)})²"
            ax.set_title(f"{which}_{d}, {g} sources")
            ax.set_ylabel(f"{which} [{unit}]")
            ax.grid(axis="y", alpha=0.3)
    axes[0, -1].legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the bars
    fig.suptitle(f"{'Workspace mean' if which == 'G' else 'Workspace variance'} of SI (eq. {23 if which == 'G' else 24})")
    fig.tight_layout()
    return fig


def points_profile(points, evaluation: str = "deterministic"):
    """Paper Figs. 10-12: error norm at each representative point, per scenario
    (one panel per model). ``points`` is the points.csv frame."""
    df = points[points["evaluation"] == evaluation]
    models = list(dict.fromkeys(df["model"]))
    fig, axes = _subplots(1, len(models), figsize=(min(5.5 * len(models), MAX_WIDTH_IN), 3.6), squeeze=False,
                             sharey=True)
    for ax, m in zip(axes[0], models):
        for s in SCENARIOS:
            sub = df[(df["model"] == m) & (df["scenario"] == s)]
            ax.plot(sub["point"], sub["error_mm"], "o-", label=s, color=SCENARIO_COLORS[s])
        ax.set_title(f"{m} ({evaluation})")
        ax.set_xlabel("representative point")
        ax.set_ylabel("position error norm [mm]")
        ax.tick_params(axis="x", rotation=60)
        ax.grid(alpha=0.3)
    axes[0, -1].legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the data
    fig.tight_layout()
    return fig


def design_bars(design):
    """Paper Fig. 14: mean error over the points, with and without precision design,
    for every model and evaluation. ``design`` is the precision_design.csv frame."""
    combos = list(dict.fromkeys(zip(design["model"], design["evaluation"])))
    fig, ax = _subplots(figsize=(min(max(5.0, 1.8 * len(combos) + 2), MAX_WIDTH_IN), 3.8))
    width = 0.8 / len(SCENARIOS)
    xpos = np.arange(len(combos))
    for i, s in enumerate(SCENARIOS):
        vals = [design[(design["model"] == m) & (design["evaluation"] == e) & (design["scenario"] == s)]
                ["mean_error_mm"].iloc[0] for m, e in combos]
        bars = ax.bar(xpos + (i - 1) * width, vals, width, label=s, color=SCENARIO_COLORS[s])
        ax.bar_label(bars, fmt="%.3g", fontsize=FONT)
    ax.set_xticks(xpos, [f"{m}\n{e}" for m, e in combos])
    ax.set_ylabel("mean position error [mm]")
    ax.set_title("Precision design (paper Fig. 14)")
    ax.legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the bars
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def si_map(result, workspace, direction: str | None = None):
    """SI over a rectangular workspace, one panel per source.

    ``direction`` is an output name, or None for the norm over directions.
    """
    if not workspace.is_map:
        raise ValueError("si_map needs a two-dimensional workspace grid.")
    nx, nz = workspace.grid_shape
    c0, c1 = workspace.map_columns()
    SI = result.SI
    if direction is None:
        vals, label = np.linalg.norm(SI, axis=1), "||SI||"
    else:
        vals, label = SI[:, list(result.outputs).index(direction), :], f"SI_{direction}"
    n = len(result.sources)
    ncol = min(n, 4)
    nrow = int(np.ceil(n / ncol))
    fig, axes = _subplots(nrow, ncol, figsize=(MAX_WIDTH_IN / 4 * ncol, 2.5 * nrow + 0.6), squeeze=False)
    P = workspace.points
    ext = [P[:, c0].min(), P[:, c0].max(), P[:, c1].max(), P[:, c1].min()]
    for j in range(nrow * ncol):
        ax = axes.flat[j]
        if j >= n:
            ax.axis("off")
            continue
        img = vals[:, j].reshape(nx, nz).T
        im = ax.imshow(img, extent=ext, aspect="auto", cmap="viridis")
        ax.set_title(f"{result.sources[j]} [{UNIT[result.groups[j]]}]", fontsize=FONT)
        ax.tick_params(labelsize=FONT)
        ax.locator_params(axis="both", nbins=3)
        cb = fig.colorbar(im, ax=ax, fraction=0.046)
        cb.ax.tick_params(labelsize=FONT)
        cb.ax.locator_params(nbins=4)
    fig.suptitle(f"{label} over the workspace ({result.model}); x [mm] across, z [mm] down", fontsize=FONT + 1)
    fig.tight_layout()
    return fig


def figure_jobs(ctx) -> dict:
    """Every figure of a study whose data exist: ``{file stem: builder}``.

    The builders are zero-argument callables returning a Figure, so that a
    caller can render any subset (e.g. in parallel worker processes).
    """
    jobs = {}
    f = ctx.frames
    jobs["fig_sketch"] = lambda: mechanism_sketch(ctx.mechanism, ctx.workspace, ctx.points)
    jobs["fig_G"] = lambda: index_bars(f["indices"], "G")
    jobs["fig_VG"] = lambda: index_bars(f["indices"], "VG")
    for ev in dict.fromkeys(f["points"]["evaluation"]):
        jobs[f"fig_points_{ev}"] = lambda ev=ev: points_profile(f["points"], ev)
    jobs["fig_precision_design"] = lambda: design_bars(f["precision_design"])
    if ctx.workspace.is_map:
        for model in ctx.spec.models:
            jobs[f"fig_SI_map_{model}"] = lambda model=model: si_map(ctx.results[("indices", model)], ctx.workspace)
    if "gsa" in f and (f["gsa"]["method"] == "sobol").any():
        jobs["fig_sobol"] = lambda: sobol_bars(f["gsa"])
        mc = [ctx.results[("mc", m, "workspace")] for m in ctx.spec.models if ("mc", m, "workspace") in ctx.results]
        if ctx.workspace.is_map and mc and "sobol_ST" in mc[0].per_pose:
            jobs["fig_dominant_source"] = lambda: dominant_map(mc, ctx.workspace)
    if "gsa" in f and (f["gsa"]["method"] == "morris").any():
        jobs["fig_morris"] = lambda: morris_plot(f["gsa"])
    if "gsa" in f and f["gsa"]["method"].isin(["efast", "delta"]).any():
        jobs["fig_efast_delta"] = lambda: efast_delta_bars(f["gsa"])
    mcd = [ctx.results[("design", m, "monte-carlo")] for m in ctx.spec.models
           if ("design", m, "monte-carlo") in ctx.results]
    if mcd:
        jobs["fig_error_histograms"] = lambda: error_histograms(mcd, spec_mm=ctx.spec.spec_mm)
    jobs.update(report_figure_jobs(ctx))
    jobs.update(calibration_figure_jobs(ctx))
    jobs.update(allocation_figure_jobs(ctx))
    return jobs


def style():
    """A context in which figures are built with :data:`STYLE` (matplotlib's global rcParams are restored)."""
    return matplotlib.rc_context(STYLE)


def study_figures(ctx) -> dict:
    """Every figure of a study, keyed by file stem (built now)."""
    with style():
        return {name: build() for name, build in figure_jobs(ctx).items()}


def save_png(fig, path, dpi: int = DPI) -> None:
    """Draw ``fig`` once on an Agg canvas at ``dpi`` and save it as a 256-colour palette PNG.

    The palette (Pillow's fast octree quantiser) keeps a 2x PNG smaller than the 1x RGBA PNG it replaces
    (flagship: 0.97 MB for 16 figures at 192 dpi against 1.28 MB at 100 dpi); the figures are flat colours,
    anti-aliased edges and colour maps, which 256 colours hold without visible banding.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    canvas = FigureCanvasAgg(fig)
    fig.set_dpi(dpi)
    canvas.draw()
    rgb = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
    img = rgb.convert("RGB").quantize(256, method=Image.Quantize.FASTOCTREE)
    img.save(path, format="png", dpi=(dpi, dpi))


def render_figures(ctx, names, folder, dpi: int = DPI) -> list:
    """Build the figures ``names`` of ``ctx`` and save them as ``folder/<name>.png`` (:func:`save_png`)."""
    jobs = figure_jobs(ctx)
    with style():
        for name in names:
            save_png(jobs[name](), f"{folder}/{name}.png", dpi)
    return list(names)


def sobol_bars(gsa, aggregation: str = "gamboa"):
    """Workspace-aggregated Sobol S1 and ST with bootstrap intervals, both models,
    one panel per output. ``gsa`` is the gsa.csv frame."""
    df = gsa[(gsa["method"] == "sobol") & (gsa["aggregation"] == aggregation)]
    outputs = list(dict.fromkeys(df["output"]))
    models = list(dict.fromkeys(df["model"]))
    fig, axes = _subplots(len(outputs), 1, figsize=(11, 2.9 * len(outputs)), squeeze=False)
    combos = [(m, i) for m in models for i in ("S1", "ST")]
    width = 0.8 / len(combos)
    for ax, out in zip(axes[:, 0], outputs):
        sub = df[df["output"] == out]
        srcs = list(dict.fromkeys(sub["source"]))
        xpos = np.arange(len(srcs))
        for c, (m, idx) in enumerate(combos):
            s = sub[(sub["model"] == m) & (sub["index"] == idx)].set_index("source").loc[srcs]
            ax.bar(xpos + (c - (len(combos) - 1) / 2) * width, s["value"], width, yerr=s["conf"], capsize=2,
                   color=MODEL_COLORS.get(m), alpha=1.0 if idx == "ST" else 0.55, label=f"{m} {idx}")
        ax.set_xticks(xpos, srcs, rotation=45)
        ax.set_ylabel(f"Sobol index ({out})")
        ax.set_ylim(bottom=0)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=FONT, ncol=len(combos), loc="upper center", bbox_to_anchor=(0.5, 0.955))
    fig.suptitle(f"Sobol indices of the exact error, workspace-aggregated ({aggregation}); bars: 95 % bootstrap "
                 f"intervals", fontsize=FONT + 1)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.75 / fig.get_figheight()))
    return fig


def dominant_map(results, workspace, output: str = "norm", index: str = "ST"):
    """Workspace map of the source with the largest Sobol index, one panel per model."""
    if not workspace.is_map:
        raise ValueError("dominant_map needs a two-dimensional workspace grid.")
    nx, nz = workspace.grid_shape
    c0, c1 = workspace.map_columns()
    fig, axes = _subplots(1, len(results), figsize=(min(5.4 * len(results), MAX_WIDTH_IN), 3.6), squeeze=False)
    P = workspace.points
    ext = [P[:, c0].min(), P[:, c0].max(), P[:, c1].max(), P[:, c1].min()]
    cmap = matplotlib.colormaps.get_cmap("tab20")
    for ax, res in zip(axes[0], results):
        k = list(res.outputs).index(output)
        S = res.per_pose[f"sobol_{index}"][:, k, :]
        dom = np.where(np.isnan(S).all(axis=1), -1, np.nanargmax(np.nan_to_num(S, nan=-1.0), axis=1))
        img = dom.reshape(nx, nz).T
        ax.imshow(img, extent=ext, aspect="auto", cmap=cmap, vmin=0, vmax=19, interpolation="nearest")
        present = sorted(set(dom.tolist()) - {-1})
        handles = [Rectangle((0, 0), 1, 1, color=cmap(j)) for j in present]
        ax.legend(handles, [res.sources[j] for j in present], fontsize=FONT, loc="upper left",
                  bbox_to_anchor=(1.01, 1.0), title="dominant", title_fontsize=FONT)
        ax.set_title(f"{res.model}: argmax {index} of {output}", fontsize=FONT)
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("z [mm] (down)")
    fig.tight_layout()
    return fig


def error_histograms(design_results, labels=None, spec_mm=None):
    """Exact error norm of sampled machines vs the linear prediction ||J δP||,
    at the centre point and the worst point, per model (baseline tolerances).

    The worst point is the representative point with the largest P95 of the
    exact error norm (:func:`kinsens.compare.worst.worst_index`, the one
    definition of the worst pose). Every panel marks the P95 (dashed) and,
    when given, the spec ``spec_mm`` (solid red).
    """
    from kinsens.compare.worst import worst_index

    fig, axes = _subplots(len(design_results), 2, figsize=(MAX_WIDTH_IN, 3.2 * len(design_results)), squeeze=False)
    for row, res in zip(axes, design_results):
        smp = res.baseline_samples
        p95 = (res.p95["baseline"] if res.p95 is not None
               else np.nanpercentile(smp["norm"], 95, axis=1))
        worst = worst_index(p95, labels=res.labels)
        for ax, p in zip(row, (0, worst)):
            exact, lin = smp["norm"][p], smp["linear_norm"][p]
            top = np.nanmax([np.nanmax(exact), lin.max()] + ([spec_mm] if spec_mm else []))
            bins = np.linspace(0, top * 1.02, 50)
            ax.hist(exact[np.isfinite(exact)], bins=bins, alpha=0.6, color=MODEL_COLORS.get(res.model),
                    label="exact FK")
            ax.hist(lin, bins=bins, histtype="step", color="k", label="linear ||J δP||")
            q = float(np.nanpercentile(exact, 95))
            ax.axvline(q, color="k", ls="--", lw=1.0, label=f"P95 {q:.3g} mm")
            if spec_mm:
                ax.axvline(spec_mm, color="#b3261e", lw=1.4, label=f"spec {spec_mm:g} mm")
            what = "centre" if p == 0 else "worst: largest P95"
            ax.set_title(f"{res.model}, {res.labels[p]} ({what})", fontsize=10)
            ax.set_xlabel("error norm [mm]", fontsize=10)
            ax.set_ylabel("machines", fontsize=10)
            ax.tick_params(labelsize=9)
            ax.legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the bins
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- #
# ranking comparison, design review and convergence figures (issue 4)
# --------------------------------------------------------------------------- #
__all__ += ["rank_chart", "agreement_heatmap", "tornado", "p95_map", "stack_plot", "convergence_plot",
            "report_figures"]


def _panels(n, ax, figsize, nrows=None):
    """``n`` axes: a new figure, or ``ax`` (one axes, or a sequence of ``n``) on an existing one."""
    if ax is None:
        nrows = nrows or 1
        fig, axes = _subplots(nrows, int(np.ceil(n / nrows)), figsize=figsize, squeeze=False)
        axes = list(axes.flat)
        for a in axes[n:]:
            a.axis("off")
        return fig, axes[:n]
    axes = list(np.atleast_1d(ax))
    if len(axes) != n:
        raise ValueError(f"The 'ax' parameter must hold {n} axes (one per model). Got {len(axes)} instead.")
    return axes[0].figure, axes


def rank_chart(ranking, ax=None):
    """Rank comparison across methods: one heatmap per model.

    Rows are the sources (grouped by unit group, ordered by their mean rank
    over the methods), columns the ranking methods. The paper's G/VG columns
    show the rank within the unit group (they mix units); every other column
    the rank over all sources (one scale), as the vital sets are chosen. A
    ``=`` marks a tie (tied sources share one place), a ``?`` and a missing
    frame an entry that is not statistically resolved (its interval overlaps
    a source outside its tie group); ``–`` a missing score. ``ranking`` is
    the ranking.csv frame.
    """
    from kinsens.compare.scores import unit_group_method

    models = list(dict.fromkeys(ranking["model"]))
    methods = list(dict.fromkeys(ranking["method"]))
    n_src = ranking["source"].nunique()
    cell = min(0.62, (MAX_WIDTH_IN - 3.0) / max(len(methods), 1))
    fig, axes = _panels(len(models), ax, (cell * len(methods) + 3.0, (0.34 * n_src + 1.6) * len(models)),
                        nrows=len(models))
    cmap = matplotlib.colormaps.get_cmap("viridis").with_extremes(bad="#dddddd")
    ranking = ranking.assign(shown=np.where([unit_group_method(m) for m in ranking["method"]],
                                            ranking["rank_in_group"], ranking["rank"]))
    for a, m in zip(axes, models):
        sub = ranking[ranking["model"] == m]
        order = (sub.groupby(["group", "source"], sort=False)["shown"].mean().reset_index())
        group_order = {g: i for i, g in enumerate(dict.fromkeys(sub["group"].sort_values(key=lambda s: s != "linear")))}
        order["g"] = order["group"].map(group_order)
        order = order.sort_values(["g", "shown", "source"], kind="stable")
        srcs = list(order["source"])
        piv = sub.pivot_table(index="source", columns="method", values="shown", aggfunc="first")
        piv = piv.reindex(index=srcs, columns=methods)
        res = sub.pivot_table(index="source", columns="method", values="resolved", aggfunc="first")
        res = res.reindex(index=srcs, columns=methods)
        tie = sub.pivot_table(index="source", columns="method", values="tied", aggfunc="first")
        tie = tie.reindex(index=srcs, columns=methods)
        vals = piv.to_numpy(dtype=float)
        vmax = np.nanmax(vals) if np.isfinite(vals).any() else 1.0
        a.imshow(np.ma.masked_invalid(vals), cmap=cmap, vmin=1, vmax=max(vmax, 2), aspect="auto",
                 interpolation="nearest")
        for i in range(len(srcs)):
            for j in range(len(methods)):
                v = vals[i, j]
                if not np.isfinite(v):
                    a.text(j, i, "–", ha="center", va="center", fontsize=9, color="k")
                    continue
                ok = bool(res.iat[i, j]) if res.iat[i, j] == res.iat[i, j] else False
                tied = bool(tie.iat[i, j]) if tie.iat[i, j] == tie.iat[i, j] else False
                frac = (v - 1) / max(vmax - 1, 1)
                a.text(j, i, f"{int(v)}{'=' if tied else ''}{'' if ok else '?'}", ha="center", va="center",
                       fontsize=9, color="white" if frac < 0.55 else "black", fontweight="bold" if ok else "normal")
                if ok:  # resolved entries framed; unresolved ones carry the '?'
                    a.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=1.4, edgecolor="k"))
        groups = list(order["group"])
        for i in range(1, len(groups)):
            if groups[i] != groups[i - 1]:
                a.axhline(i - 0.5, color="k", lw=1.5)
        labels = [f"{meth} (in group)" if unit_group_method(meth) else meth for meth in methods]
        a.set_xticks(range(len(methods)), labels, rotation=45, ha="right", fontsize=9)
        a.set_yticks(range(len(srcs)), [f"{s} ({g[:3]})" for s, g in zip(srcs, groups)], fontsize=9)
        a.set_title(f"{m}: rank (1 = most important; G/VG within the unit group, others over all sources; "
                    f"'=' tie, '?' not resolved)", fontsize=9)
    if ax is None:  # room for the rotated method names between the panels (no tight_layout: many texts)
        fig.subplots_adjust(hspace=1.6 / (0.34 * n_src + 1.6) + 0.12, left=0.12, right=0.98)
    return fig


def agreement_heatmap(agreement, ax=None):
    """Kendall τ between the rankings of every (model, method) pair.

    ``agreement`` is the agreement.csv frame (one row per unordered pair);
    the matrix is symmetric with a unit diagonal; blank cells are undefined
    (constant ranking).
    """
    combos = list(dict.fromkeys(list(zip(agreement["model_a"], agreement["method_a"]))
                                + list(zip(agreement["model_b"], agreement["method_b"]))))
    model_order = {m: i for i, m in enumerate(dict.fromkeys(c[0] for c in combos))}
    combos = sorted(combos, key=lambda c: model_order[c[0]])  # stable: methods keep their order
    idx = {c: i for i, c in enumerate(combos)}
    n = len(combos)
    M = np.full((n, n), np.nan)
    np.fill_diagonal(M, 1.0)
    for r in agreement.itertuples():
        i, j = idx[(r.model_a, r.method_a)], idx[(r.model_b, r.method_b)]
        M[i, j] = M[j, i] = r.kendall_tau
    cell = min(0.5, (MAX_WIDTH_IN - 3.0) / max(n, 1))  # inches per cell: the figure fits the report column
    own = ax is None
    if own:
        fig, ax = _subplots(figsize=(cell * n + 3.0, cell * n + 2.6))
    else:
        fig = ax.figure
    cmap = matplotlib.colormaps.get_cmap("RdBu").with_extremes(bad="#eeeeee")
    im = ax.imshow(np.ma.masked_invalid(M), cmap=cmap, vmin=-1, vmax=1, interpolation="nearest")
    fmt = "{:.2f}" if cell >= 0.45 else "{:.1f}"  # what fits a cell at FONT
    if n <= 30:  # the lower triangle carries the numbers (the matrix is symmetric)
        for i in range(n):
            for j in range(i):
                if np.isfinite(M[i, j]):
                    ax.text(j, i, fmt.format(M[i, j]), ha="center", va="center", fontsize=FONT,
                            color="white" if abs(M[i, j]) > 0.6 else "black")
    models = [c[0] for c in combos]
    for i in range(1, n):
        if models[i] != models[i - 1]:
            ax.axhline(i - 0.5, color="k", lw=1.2)
            ax.axvline(i - 0.5, color="k", lw=1.2)
    labels = [f"{m} · {meth}" for m, meth in combos]
    ax.set_xticks(range(n), labels, rotation=60, ha="right", fontsize=FONT)
    ax.set_yticks(range(n), labels, fontsize=FONT)
    cb = fig.colorbar(im, ax=ax, fraction=0.04)
    cb.set_label("Kendall τ (tau-b)", fontsize=FONT)
    cb.ax.tick_params(labelsize=FONT)
    ax.set_title("Agreement of the rankings: Kendall τ of every (model, method) pair", fontsize=FONT + 1)
    if own:
        fig.tight_layout()
    return fig


def tornado(contributors, ax=None):
    """Contributor chart at the worst pose of each model (design review).

    Horizontal bars, sorted: the Sobol total index of the error norm with its
    bootstrap half-width, and beside it the linearised variance contribution
    (error components jointly). ``contributors`` is the contributors.csv frame.

    The two are different quantities and the axis says so: the linear
    contributions are shares of the error variance (they sum to 1), the Sobol
    total indices are not (each counts the interactions it takes part in, so
    they sum to 1 or more); their sum is printed in the legend.
    """
    models = list(dict.fromkeys(contributors["model"]))
    n_src = contributors["source"].nunique()
    fig, axes = _panels(len(models), ax, (min(5.5 * len(models), MAX_WIDTH_IN), 0.34 * n_src + 2.4))
    has_sobol = "sobol_ST_norm" in contributors
    for a, m in zip(axes, models):
        sub = contributors[contributors["model"] == m]
        key = "sobol_ST_norm" if has_sobol else "linear"
        sub = sub.assign(_k=-sub[key].to_numpy(dtype=float)).sort_values(["_k", "source"]).iloc[::-1]
        y = np.arange(len(sub))
        h = 0.4 if has_sobol else 0.7
        if has_sobol:
            err = sub["sobol_ST_norm_conf"].to_numpy(dtype=float)
            total = float(np.nansum(sub["sobol_ST_norm"].to_numpy(dtype=float)))
            a.barh(y + h / 2, sub["sobol_ST_norm"], h, xerr=np.nan_to_num(err), capsize=2,
                   color=MODEL_COLORS.get(m, "#555555"),
                   label=f"Sobol ST of the error norm (± half-width); sum {total:.2f}, not a share")
        lin_total = float(np.nansum(sub["linear"].to_numpy(dtype=float)))
        a.barh(y - h / 2 if has_sobol else y, sub["linear"], h, color="#aaaaaa", edgecolor="k", lw=0.4,
               label=f"linear share of the variance J²σ²/ΣJ²σ² (components); sum {lin_total:.2f}")
        a.set_yticks(y, sub["source"], fontsize=9)
        a.tick_params(axis="x", labelsize=9)
        a.set_xlim(left=0)
        a.axvline(0, color="k", lw=0.6)
        a.grid(axis="x", alpha=0.3)
        a.set_xlabel("Sobol total index ST (not additive) / linear variance share" if has_sobol
                     else "linear share of the error variance", fontsize=9)
        a.set_title(f"{m}: contributors at the worst pose {sub['pose'].iloc[0]}", fontsize=9)
        a.legend(fontsize=FONT, loc="upper center", bbox_to_anchor=(0.5, -0.1 - 0.5 / (0.34 * n_src + 2.6)),
                 framealpha=0.9)
    fig.tight_layout()
    return fig


def _grid_coords(workspace):
    nx, nz = workspace.grid_shape
    c0, c1 = workspace.map_columns()
    P = np.asarray(workspace.points)
    return P[:, c0].reshape(nx, nz), P[:, c1].reshape(nx, nz)


def p95_map(review, workspace, ax=None):
    """P95 error norm over the rectangular workspace, per model, with the spec
    contour (``p95 = spec_mm``) and the worst pose marked. ``review`` is the
    design_review.csv frame."""
    if not workspace.is_map:
        raise ValueError("p95_map needs a two-dimensional workspace grid.")
    X, Z = _grid_coords(workspace)
    models = list(dict.fromkeys(review["model"]))
    fig, axes = _panels(len(models), ax, (min(5.4 * len(models), MAX_WIDTH_IN), 4.2))
    labels = list(workspace.labels)
    for a, m in zip(axes, models):
        sub = review[review["model"] == m].set_index("pose")
        p95 = sub["p95_mm"].reindex(labels).to_numpy(dtype=float).reshape(X.shape)
        spec = float(sub["spec_mm"].iloc[0])
        im = a.pcolormesh(X, Z, p95, shading="nearest", cmap="magma_r")
        fig.colorbar(im, ax=a, label="P95 error norm [mm]")
        finite = p95[np.isfinite(p95)]
        if X.shape[0] > 1 and X.shape[1] > 1 and finite.size and finite.min() < spec < finite.max():
            cs = a.contour(X, Z, p95, levels=[spec], colors="cyan", linewidths=1.5)
            a.clabel(cs, fmt=f"spec {spec:g} mm", fontsize=FONT)
        worst = sub[sub["worst"].astype(bool)]
        if len(worst):
            w = labels.index(worst.index[0])
            c0, c1 = workspace.map_columns()
            a.plot(np.asarray(workspace.points)[w, c0], np.asarray(workspace.points)[w, c1], marker="X", ms=12,
                   color="cyan", mec="k", ls="none",
                   label=f"worst pose: largest P95 = {worst['p95_mm'].iloc[0]:.3g} mm")
            a.legend(fontsize=9, loc="upper center", bbox_to_anchor=(0.5, -0.18), framealpha=0.9)
        where = "everywhere above" if finite.size and finite.min() >= spec else (
            "everywhere below" if finite.size and finite.max() <= spec else "contour at")
        a.set_title(f"{m}: P95 of the error norm (spec {spec:g} mm: {where})", fontsize=9)
        a.set_xlabel("x [mm]")
        a.set_ylabel("z [mm] (down)")
        if not a.yaxis_inverted():
            a.invert_yaxis()
    fig.tight_layout()
    return fig


def convergence_plot(convergence, output=None, index="ST", k=None, ax=None, gsa=None):
    """Aggregated Sobol index versus the base sample size N (log2 axis), one
    panel per model, one line per source; the dashed line marks the N from
    which the top-``k`` set no longer changes (:func:`convergence_stability`).

    With ``gsa`` (the gsa.csv frame) the top-``k`` sources carry a band of the
    95 % bootstrap half-width: the half-width of the full design (gsa.csv,
    ``conf``) scaled by √(N_max / N), the 1/√N law of a Monte-Carlo estimate
    (convergence.csv itself has no intervals).

    ``output`` defaults to the joint components output (e.g. ``"xz"``) when
    convergence.csv has it, else the error norm.
    """
    output = output or convergence_output(convergence)
    df = convergence[(convergence["output"] == output) & (convergence["index"] == index)]
    models = list(dict.fromkeys(df["model"]))
    stab = convergence_stability(convergence, output, index, k).set_index("model")
    fig, axes = _panels(len(models), ax, (min(5.5 * len(models), MAX_WIDTH_IN), 5.2))
    cmap = matplotlib.colormaps.get_cmap("tab20")
    conf = None
    if gsa is not None:
        g = gsa[(gsa["method"] == "sobol") & (gsa["output"] == output) & (gsa["index"] == index)
                & (gsa["aggregation"] == "gamboa") & (gsa.get("poses", "workspace") == "workspace")]
        conf = g.set_index(["model", "source"])["conf"]
    for a, m in zip(axes, models):
        sub = df[df["model"] == m]
        srcs = list(dict.fromkeys(sub["source"]))
        n_max = sub["N"].max()
        final = sub[sub["N"] == n_max].set_index("source")["value"]
        top = set(final.reset_index().assign(_k=lambda x: -x["value"]).sort_values(["_k", "source"])
                  ["source"].iloc[: int(stab.loc[m, "k"])])
        for j, s in enumerate(srcs):
            line = sub[sub["source"] == s].sort_values("N")
            a.plot(line["N"], line["value"], "o-" if s in top else ".-", color=cmap(j % 20), ms=4 if s in top else 3,
                   lw=1.6 if s in top else 0.8, label=s)
            h = conf.get((m, s), np.nan) if conf is not None and s in top else np.nan
            if np.isfinite(h) and h > 0:
                n = line["N"].to_numpy(dtype=float)
                half = h * np.sqrt(n_max / n)
                a.fill_between(n, line["value"] - half, line["value"] + half, color=cmap(j % 20), alpha=0.18, lw=0)
        a.set_xscale("log", base=2)
        n_stab = int(stab.loc[m, "N_topk_stable"])
        a.axvline(n_stab, color="k", ls="--", lw=0.8)
        right = n_stab >= n_max / 2
        a.annotate(f"top-{int(stab.loc[m, 'k'])} fixed from N = {n_stab}", (n_stab, 1.0),
                   xycoords=("data", "axes fraction"), xytext=(-3 if right else 3, -10), textcoords="offset points",
                   fontsize=FONT, ha="right" if right else "left")
        a.set_xlabel("base sample size N (sub-samples of the same design)")
        a.set_ylabel(f"aggregated Sobol {index} ({output})")
        a.set_title(f"{m}: Sobol {index} of '{output}' vs N" + ("; bands: 95 % half-width × √(N_max/N)"
                                                                if conf is not None else ""), fontsize=FONT)
        a.grid(alpha=0.3)
        a.legend(fontsize=FONT, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.2), columnspacing=0.8,
                 handlelength=1.2)
    fig.tight_layout()
    return fig


def stack_plot(stack, spec_mm=None, ax=None):
    """Worst case, RSS, +t and Monte-Carlo P95 of the error norm at every workspace pose, per model.

    Poses are sorted by the Monte-Carlo P95 (or by the worst case without a
    Monte-Carlo run). ``stack`` is the tolerance_stack.csv frame.
    """
    models = list(dict.fromkeys(stack["model"]))
    fig, axes = _panels(len(models), ax, (min(5.5 * len(models), MAX_WIDTH_IN), 4.4))
    lines = (("worst_case_norm_mm", "worst case (box)", "#b3261e", "-"), ("plus_t_norm_mm", "+t on every source",
             "#7f7f7f", ":"), ("rss_norm_mm", "RSS √Σ(J t)²", "#1f5fa8", "--"),
             ("mc_p95_mm", "Monte-Carlo P95 (exact)", "k", "-"))
    for a, m in zip(axes, models):
        sub = stack[stack["model"] == m]
        key = "mc_p95_mm" if sub["mc_p95_mm"].notna().any() else "worst_case_norm_mm"
        sub = sub.assign(_k=sub[key].to_numpy(dtype=float)).sort_values(["_k", "pose"])
        x = np.arange(len(sub))
        for col, label, color, ls in lines:
            v = sub[col].to_numpy(dtype=float)
            if np.isfinite(v).any():
                a.plot(x, v, ls=ls, color=color, lw=1.8 if col == "mc_p95_mm" else 1.3, label=label)
        if spec_mm:
            a.axhline(spec_mm, color="#2ca02c", lw=1.4, label=f"spec {spec_mm:g} mm")
        a.set_ylim(bottom=0)
        a.set_xlabel(f"workspace pose (sorted by {'Monte-Carlo P95' if key == 'mc_p95_mm' else 'worst case'})",
                     fontsize=FONT)
        a.set_ylabel("error norm [mm]", fontsize=FONT)
        a.tick_params(labelsize=FONT)
        a.set_title(f"{m}: tolerance stacks over the workspace", fontsize=FONT + 1)
        a.grid(alpha=0.3)
        a.legend(fontsize=FONT, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)
    fig.tight_layout()
    return fig


def report_figure_jobs(ctx) -> dict:
    """Builders of the ranking, design-review and convergence figures (those whose data exist)."""
    jobs = {}
    f = ctx.frames
    k = int(np.count_nonzero(ctx.vital_mask)) if ctx.vital_mask is not None else None
    if "ranking" in f and len(f["ranking"]):
        jobs["fig_rank_chart"] = lambda: rank_chart(f["ranking"])
    if "agreement" in f and len(f["agreement"]):
        jobs["fig_agreement"] = lambda: agreement_heatmap(f["agreement"])
    if "contributors" in f and len(f["contributors"]):
        jobs["fig_tornado"] = lambda: tornado(f["contributors"])
    if "tolerance_stack" in f and len(f["tolerance_stack"]):
        jobs["fig_tolerance_stack"] = lambda: stack_plot(f["tolerance_stack"], ctx.spec.spec_mm)
    if "design_review" in f and len(f["design_review"]) and ctx.workspace.is_map:
        jobs["fig_p95_map"] = lambda: p95_map(f["design_review"], ctx.workspace)
    if "convergence" in f and len(f["convergence"]):
        n_src = f["convergence"]["source"].nunique()
        jobs["fig_convergence"] = lambda: convergence_plot(f["convergence"], k=min(k, n_src) if k else None,
                                                           gsa=f.get("gsa"))
    return jobs


def report_figures(ctx) -> dict:
    """The ranking, design-review and convergence figures of a study (built now)."""
    return {name: build() for name, build in report_figure_jobs(ctx).items()}


# --------------------------------------------------------------------------- #
# calibration figures (issue 10)
# --------------------------------------------------------------------------- #
__all__ += ["calibration_errors", "calibration_figure_jobs", "calibration_gsa_plot", "calibration_spectrum",
            "calibration_sweep_plot"]

ARCSEC_PER_RAD = 180.0 / np.pi * 3600.0


def _same_curves(frame, models, key, value):
    """True when every model's ``value`` column equals the first model's (within 1e-9, relative)."""
    first = frame[frame["model"] == models[0]].sort_values(key)[value].to_numpy(dtype=float)
    for m in models[1:]:
        other = frame[frame["model"] == m].sort_values(key)[value].to_numpy(dtype=float)
        if other.shape != first.shape or not np.allclose(other, first, rtol=1e-9, atol=0.0):
            return False
    return True


def calibration_spectrum(spectrum, thresholds=None, ax=None):
    """Singular values of the scaled identification Jacobian (log scale), one line per model, the rank
    threshold dashed. ``spectrum`` is the calibration_singular_values.csv frame; ``thresholds`` maps a model
    to its absolute threshold (default: ``1e-8`` times the largest singular value, the default of
    :func:`kinsens.calibration.analyse`)."""
    models = list(dict.fromkeys(spectrum["model"]))
    same = _same_curves(spectrum, models, "index", "singular_value")
    shown = models[:1] if same else models
    own = ax is None
    if own:
        fig, ax = _subplots(figsize=(min(MAX_WIDTH_IN, 8.5), 4.2))
    else:
        fig = ax.figure
    markers = ("o", "x", "s", "^")
    for i, m in enumerate(shown):
        sub = spectrum[spectrum["model"] == m].sort_values("index")
        sv = sub["singular_value"].to_numpy(dtype=float)
        in_rank = sub["in_rank"].astype(str).str.lower().isin(("true", "1")).to_numpy()
        rank = int(in_rank.sum())
        floor = 1e-20 * float(np.nanmax(sv)) if len(sv) else np.finfo(float).tiny
        y = np.maximum(sv, floor)  # rounding-level values drawn at the bottom of the axis
        if (sv < floor).any():
            ax.annotate(f"{int((sv < floor).sum())} below {floor:.1g} drawn here", (float(sub['index'].iloc[-1]),
                        floor), xytext=(-4, 6), textcoords="offset points", ha="right", fontsize=FONT)
        label = " = ".join(models) if same else m
        color = MODEL_COLORS.get(m, "#555555")
        ax.semilogy(sub["index"], y, marker=markers[i % 4], ls="-", lw=1.0, ms=4, color=color,
                    label=f"{label}: rank {rank} of {len(sv)}")
        thr = (thresholds or {}).get(m, 1e-8 * float(np.nanmax(sv)) if len(sv) else np.nan)
        if np.isfinite(thr) and thr > 0:
            ax.axhline(thr, color=color, ls="--", lw=1.0, label=f"rank threshold {thr:.2g} ({label})")
        if 0 < rank < len(sv):
            ax.axvline(rank + 0.5, color=color, ls=":", lw=1.0)
    ax.set_xlabel("singular value index (descending)", fontsize=FONT)
    ax.set_ylabel("singular value (noise σ per tolerance σ)", fontsize=FONT)
    ax.tick_params(labelsize=FONT)
    ax.grid(alpha=0.3, which="both")
    ax.set_title("Spectrum of the scaled identification Jacobian W J S", fontsize=FONT + 1)
    ax.legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the spectrum
    if own:
        fig.tight_layout()
    return fig


def _group_scale(unit):
    """Display factor and unit of an output group: rad shown in arcsec."""
    return (ARCSEC_PER_RAD, "arcsec") if unit == "rad" else (1.0, unit)


def calibration_errors(calibration):
    """Error before and after the simulated calibration, per output group (one panel each): mean, RMS, P95
    and max of the error norm over the workspace poses and machines, every model. Log scale.
    ``calibration`` is the calibration.csv frame (orientation shown in arcsec)."""
    groups = list(dict.fromkeys(calibration["group"]))
    models = list(dict.fromkeys(calibration["model"]))
    stats = ("mean", "rms", "p95", "max")
    fig, axes = _subplots(1, len(groups), figsize=(min(5.4 * len(groups), MAX_WIDTH_IN), 4.2), squeeze=False)
    combos = [(m, s) for m in models for s in ("before", "after")]
    width = 0.8 / len(combos)
    xpos = np.arange(len(stats))
    for ax, g in zip(axes[0], groups):
        sub = calibration[calibration["group"] == g]
        factor, unit = _group_scale(str(sub["unit"].iloc[0]))
        for c, (m, stage) in enumerate(combos):
            row = sub[(sub["model"] == m) & (sub["stage"] == stage)]
            if not len(row):
                continue
            vals = np.array([float(row[s].iloc[0]) * factor for s in stats])
            ax.bar(xpos + (c - (len(combos) - 1) / 2) * width, vals, width, color=MODEL_COLORS.get(m, "#555555"),
                   alpha=1.0 if stage == "before" else 0.45, edgecolor="k", lw=0.4, label=f"{m} {stage}")
        ax.set_yscale("log")
        vals = sub[list(stats)].to_numpy(dtype=float) * factor
        low = vals[np.isfinite(vals) & (vals > 0)]
        if low.size:  # every bar visibly above the axis bottom
            ax.set_ylim(bottom=float(low.min()) / 3)
        ax.set_xticks(xpos, ["mean", "RMS", "P95", "max"])
        ax.set_ylabel(f"{g} error norm [{unit}]", fontsize=FONT)
        ax.tick_params(labelsize=FONT)
        ax.grid(axis="y", alpha=0.3, which="both")
        ax.set_title(f"{g}: before / after calibration", fontsize=FONT + 1)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=FONT, ncol=len(combos), loc="upper center", bbox_to_anchor=(0.5, 1.0))
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.4 / fig.get_figheight()))
    return fig


def calibration_sweep_plot(sweep, stat="rms"):
    """Residual after calibration versus the number of measurement poses (log-log), one line per noise level,
    one panel per output group; dotted: the error before calibration. ``sweep`` is the calibration_sweep.csv
    frame (the first model when the models coincide, else one line style per model)."""
    groups = list(dict.fromkeys(sweep["group"]))
    models = list(dict.fromkeys(sweep["model"]))
    same = _same_curves(sweep.assign(_k=sweep["n_poses"].astype(str) + sweep["noise_mm"].astype(str)
                                     + sweep["group"]), models, "_k", stat) if len(models) > 1 else True
    shown = models[:1] if same else models
    noises = sorted(dict.fromkeys(sweep["noise_mm"].astype(float)))
    cmap = matplotlib.colormaps.get_cmap("viridis")
    styles = ("-", "--", "-.", ":")
    fig, axes = _subplots(1, len(groups), figsize=(min(5.4 * len(groups), MAX_WIDTH_IN), 4.4), squeeze=False)
    for ax, g in zip(axes[0], groups):
        sub = sweep[sweep["group"] == g]
        factor, unit = _group_scale(str(sub["unit"].iloc[0]))
        for mi, m in enumerate(shown):
            sm = sub[sub["model"] == m]
            for k, nz in enumerate(noises):
                line = sm[np.isclose(sm["noise_mm"].astype(float), nz)].sort_values("n_poses")
                nr = float(line["noise_rad"].iloc[0]) * ARCSEC_PER_RAD if len(line) else np.nan
                lab = f"noise {nz:g} mm, {nr:.3g} arcsec" + ("" if len(shown) == 1 else f" ({m})")
                ax.plot(line["n_poses"], line[stat] * factor, marker="o", ms=4, ls=styles[mi % 4],
                        color=cmap(k / max(len(noises) - 1, 1) * 0.85), label=lab)
            before = float(sm["rms_before"].max()) * factor
            ax.axhline(before, color="k", ls=":", lw=1.0, label=f"RMS before {before:.3g} {unit}"
                       + ("" if len(shown) == 1 else f" ({m})"))
        ax.set_xscale("log")
        ax.set_yscale("log")
        ns = sorted(dict.fromkeys(sub["n_poses"].astype(int)))
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.set_xlabel("measurement poses", fontsize=FONT)
        ax.set_ylabel(f"{stat.upper()} residual, {g} [{unit}]", fontsize=FONT)
        ax.tick_params(labelsize=FONT)
        ax.grid(alpha=0.3, which="both")
        ax.set_title(f"{g}: residual vs poses and noise" + (f" ({' = '.join(models)})" if same and len(models) > 1
                                                             else ""), fontsize=FONT + 1)
        ax.legend(fontsize=FONT, loc="upper center", bbox_to_anchor=(0.5, -0.2))  # off the curves
    fig.tight_layout()
    return fig


def calibration_gsa_plot(gsa, model=None, top=20):
    """Total Sobol index (ST) of the error norm before (dark) and after calibration (light) per source, with
    the bootstrap half-widths, one panel per output group: what still matters on a calibrated machine.
    ``gsa`` is the calibration_gsa.csv frame; ``model`` (default: ``closed-loop`` if present, else the first);
    the ``top`` sources by their larger ST, and the measurement noise, are shown."""
    models = list(dict.fromkeys(gsa["model"]))
    model = model or ("closed-loop" if "closed-loop" in models else models[0])
    st = gsa[(gsa["model"] == model) & (gsa["index"] == "ST")]
    groups = list(dict.fromkeys(st["group"]))
    tabs = {g: st[st["group"] == g].pivot_table(index="source", columns="stage", values=["value", "conf"],
                                                 sort=False) for g in groups}
    n_show = max(min(top, len(t)) for t in tabs.values()) + 1
    fig, axes = _subplots(1, len(groups), figsize=(min(5.4 * len(groups), MAX_WIDTH_IN), 1.2 + 0.24 * n_show),
                          squeeze=False)
    for ax, g in zip(axes[0], groups):
        t = tabs[g]
        v = t["value"].reindex(columns=["before", "after"])
        c = t["conf"].reindex(columns=["before", "after"])
        order = v.drop(index="noise", errors="ignore").max(axis=1).fillna(0).sort_values(ascending=False)
        shown = list(order.index[:top]) + (["noise"] if "noise" in v.index else [])
        hidden = len(order) - min(top, len(order))
        y = np.arange(len(shown))[::-1]
        for k, (stage, alpha) in enumerate((("before", 1.0), ("after", 0.45))):
            ax.barh(y + (0.2 if k == 0 else -0.2), v.loc[shown, stage].to_numpy(dtype=float), 0.4,
                    xerr=c.loc[shown, stage].to_numpy(dtype=float), color=MODEL_COLORS.get(model, "#555555"),
                    alpha=alpha, edgecolor="k", lw=0.4, error_kw={"lw": 0.8}, label=f"{stage} calibration")
        ax.set_yticks(y, shown)
        ax.set_xlabel(f"ST of the {g} error norm (Gamboa over the workspace)", fontsize=FONT)
        ax.tick_params(labelsize=FONT)
        ax.grid(axis="x", alpha=0.3)
        ax.set_xlim(left=0)
        ax.set_title(f"{g}, {model}" + (f" (top {top}; {hidden} smaller not shown)" if hidden else ""),
                     fontsize=FONT + 1)
        ax.legend(fontsize=FONT, loc="best", framealpha=0.9)
    fig.tight_layout()
    return fig


def calibration_figure_jobs(ctx) -> dict:
    """Builders of the calibration figures (only those whose frames exist)."""
    jobs = {}
    f = ctx.frames
    if "calibration_singular_values" in f and len(f["calibration_singular_values"]):
        thr = {}
        for key, res in (getattr(ctx, "results", None) or {}).items():
            ident = getattr(res, "identifiability", None) if key[0] == "calibration" else None
            if ident is not None:
                thr[key[1]] = float(ident.threshold)
        jobs["fig_calibration_spectrum"] = lambda: calibration_spectrum(f["calibration_singular_values"], thr)
    if "calibration" in f and len(f["calibration"]):
        jobs["fig_calibration_errors"] = lambda: calibration_errors(f["calibration"])
    if "calibration_sweep" in f and len(f["calibration_sweep"]):
        jobs["fig_calibration_sweep"] = lambda: calibration_sweep_plot(f["calibration_sweep"])
    if "calibration_gsa" in f and len(f["calibration_gsa"]):
        jobs["fig_calibration_gsa"] = lambda: calibration_gsa_plot(f["calibration_gsa"])
    return jobs


def allocation_bars(allocation, whatif, target_level=None):
    """The allocation (allocation.csv, allocation_whatif.csv): left, every source's tolerance after / before
    (log scale; below 1 tightened, above 1 loosened, the bound marked); right, cost against the verified yield
    of every what-if scenario, with the target."""
    fig, (ax, bx) = _subplots(1, 2, figsize=(MAX_WIDTH_IN, 4.2), gridspec_kw={"width_ratios": [1.6, 1.0]})
    a = allocation[allocation["bound"] != "fixed"]
    f = a["factor"].to_numpy(dtype=float)
    x = np.arange(len(a))
    ax.bar(x, f - 1.0, bottom=1.0, color=np.where(f < 1, "#b3261e", "#1e7b34"), edgecolor="k", lw=0.4)
    for xi, fi, b in zip(x, f, a["bound"]):
        if b in ("lower", "upper"):
            ax.annotate(b, (xi, fi), ha="center", va="bottom" if fi >= 1 else "top", fontsize=FONT)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_yscale("log")
    ax.set_xticks(x, list(a["source"]), rotation=60, ha="right", fontsize=FONT)
    ax.set_ylabel("tolerance after / before", fontsize=FONT)
    ax.set_title(f"allocated tolerances ({a['model'].iloc[0]})", fontsize=FONT + 1)
    ax.tick_params(labelsize=FONT)
    ax.grid(axis="y", alpha=0.3, which="both")
    marks = {"initial": ("s", "#555555"), "top_k": ("o", "#1f5fa8"), "uniform": ("D", "#a87800"),
             "allocated": ("*", "#b3261e")}
    for sc, (m, col) in marks.items():
        sub = whatif[whatif["scenario"] == sc]
        if not len(sub):
            continue
        y = sub["yield"].to_numpy(dtype=float)
        err = np.vstack([y - sub["yield_lo"].to_numpy(dtype=float), sub["yield_hi"].to_numpy(dtype=float) - y])
        bx.errorbar(sub["cost"], 100 * y, yerr=100 * err, fmt=m, color=col, ms=11 if sc == "allocated" else 6,
                    capsize=2, lw=0.8, label=sc.replace("_", "-"))
        if sc == "top_k":
            for k, c, yy in zip(sub["k"], sub["cost"], y):
                bx.annotate(str(k), (c, 100 * yy), xytext=(4, -10), textcoords="offset points", fontsize=FONT)
    if target_level is not None:
        bx.axhline(100 * target_level, color="#b3261e", ls="--", lw=0.9, label=f"target {100 * target_level:g} %")
    bx.set_xlabel("cost (a + b / t summed)", fontsize=FONT)
    bx.set_ylabel("yield, smallest over the poses [%]", fontsize=FONT)
    bx.set_title("cost and verified yield", fontsize=FONT + 1)
    bx.tick_params(labelsize=FONT)
    bx.grid(alpha=0.3)
    bx.legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- #
# Morris, eFAST / delta, and the mechanism sketch
# --------------------------------------------------------------------------- #
__all__ += ["morris_plot", "efast_delta_bars", "mechanism_sketch", "sketch_segments"]


def morris_plot(gsa, output: str = "norm"):
    """Morris μ*–σ plane of the error ``output`` (default the position norm), one panel per model.

    μ* (mean |elementary effect|) says how much a source moves the error, σ (spread of the effects) how much
    that effect depends on the other sources and the pose (interactions, non-linearity). Sources above the
    line σ = μ* act mostly through interactions. ``gsa`` is the gsa.csv frame (method ``morris``).
    """
    df = gsa[(gsa["method"] == "morris") & (gsa["output"] == output)]
    models = list(dict.fromkeys(df["model"]))
    fig, axes = _subplots(1, len(models), figsize=(min(5.4 * len(models), MAX_WIDTH_IN), 4.4), squeeze=False)
    for a, m in zip(axes[0], models):
        sub = df[df["model"] == m]
        mu = sub[sub["index"] == "mu_star"].set_index("source")["value"]
        sg = sub[sub["index"] == "sigma"].set_index("source")["value"].reindex(mu.index)
        a.scatter(mu, sg, s=22, color=MODEL_COLORS.get(m, "#555555"), zorder=3)
        top = float(np.nanmax(np.r_[mu.to_numpy(dtype=float), sg.to_numpy(dtype=float), 1e-300]))
        a.plot([0, top * 1.1], [0, top * 1.1], color="#888888", ls="--", lw=0.8)
        named = []  # the 8 largest effects named; sources at one spot (within 3 % of the axis) share a label
        for s in mu.sort_values(ascending=False, kind="stable").index[:8]:
            near = next((n for n in named if abs(mu[n[0]] - mu[s]) < 0.03 * top and abs(sg[n[0]] - sg[s]) < 0.03 * top),
                        None)
            near.append(s) if near is not None else named.append([s])
        for n in named:
            a.annotate(", ".join(n), (mu[n[0]], sg[n[0]]), xytext=(4, 3), textcoords="offset points", fontsize=FONT)
        a.set_xlim(0, top * 1.15)
        a.set_ylim(0, top * 1.15)
        a.set_xlabel(f"μ* of '{output}' [mm]")
        a.set_ylabel(f"σ of '{output}' [mm]")
        a.set_title(f"{m}: Morris screening (dashed: σ = μ*)", fontsize=FONT + 1)
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def efast_delta_bars(gsa, output: str = "norm"):
    """eFAST (S1, ST) and delta (δ) indices of the error ``output`` at the representative points (mean over the
    points), with their bootstrap half-widths, both models; one panel per method that ran."""
    df = gsa[gsa["method"].isin(["efast", "delta"]) & (gsa["output"] == output) & (gsa["aggregation"] == "mean")]
    methods = [m for m in ("efast", "delta") if (df["method"] == m).any()]
    models = list(dict.fromkeys(df["model"]))
    fig, axes = _subplots(len(methods), 1, figsize=(MAX_WIDTH_IN, 3.3 * len(methods) + 0.3), squeeze=False)
    for a, meth in zip(axes[:, 0], methods):
        sub = df[df["method"] == meth]
        idxs = ("S1", "ST") if meth == "efast" else ("delta",)
        srcs = list(dict.fromkeys(sub["source"]))
        xpos = np.arange(len(srcs))
        combos = [(m, i) for m in models for i in idxs]
        width = 0.8 / len(combos)
        for c, (m, idx) in enumerate(combos):
            s = sub[(sub["model"] == m) & (sub["index"] == idx)].set_index("source").reindex(srcs)
            a.bar(xpos + (c - (len(combos) - 1) / 2) * width, s["value"], width, yerr=s["conf"].fillna(0),
                  capsize=2, color=MODEL_COLORS.get(m, "#555555"), alpha=1.0 if idx != "S1" else 0.55,
                  label=f"{m} {'δ' if idx == 'delta' else idx}")
        a.set_xticks(xpos, srcs, rotation=45)
        a.set_ylabel(f"{'eFAST' if meth == 'efast' else 'delta'} index ({output})")
        a.set_ylim(bottom=0)
        a.grid(axis="y", alpha=0.3)
        a.set_title(f"{'eFAST S1 (light) and ST' if meth == 'efast' else 'Borgonovo δ (moment-independent)'} of "
                    f"the error '{output}', mean over the representative points; bars: 95 % bootstrap intervals",
                    fontsize=FONT + 1)
        a.legend(fontsize=FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return fig


def sketch_segments(mech, pose=None):
    """The nominal machine as line segments in task coordinates (mm): ``[(points (k, 3) or (k, 2), style)]``,
    ``style`` one of ``"link"``, ``"platform"``, ``"base"``; [] for a machine drawn by its workspace only.

    ``pose`` is a task pose of a parallel machine (default its home / workspace centre). PAR2 is drawn from its
    geometry and inverse kinematics; the 3-RPR and the hexapod from their joint coordinates.
    """
    name = getattr(mech, "name", "")
    if name == "par2":
        g = mech.geometry()
        p = np.asarray(pose if pose is not None else (0.0, 560.0), dtype=float)[:2]
        f11, f21, f12, f22 = mech.inverse(p[None])[0]
        A1, A2 = np.array([g["D1"], 0.0]), np.array([-g["D2"], 0.0])
        B1 = A1 + g["La1"] * np.array([np.cos(f11), -np.sin(f11)])
        C1 = B1 + g["Lb1"] * np.array([-np.cos(f21), -np.sin(f21)])
        B2 = A2 + g["La2"] * np.array([-np.cos(f12), -np.sin(f12)])
        C2 = B2 + g["Lb2"] * np.array([np.cos(f22), -np.sin(f22)])
        return [(np.array([A1, B1, C1]), "link"), (np.array([A2, B2, C2]), "link"), (np.array([C1, C2]), "platform"),
                (np.array([A1, A2]), "base")]
    if name == "3-rpr":
        x, y, phi = np.asarray(pose if pose is not None else mech.home_pose, dtype=float)[:3]
        R = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        base, plat = mech._a, np.array([x, y]) + mech._b @ R.T
        segs = [(np.array([base[i], plat[i]]), "link") for i in range(len(base))]
        return segs + [(np.vstack([plat, plat[:1]]), "platform"), (np.vstack([base, base[:1]]), "base")]
    if name == "gough-stewart":
        pose = np.asarray(pose if pose is not None else mech.home_pose, dtype=float)[None]
        o, _, RQ = mech._nominal_parts(pose)
        base, plat = mech.base_joints, o[0] + RQ[0]
        segs = [(np.array([base[i], plat[i]]), "link") for i in range(len(base))]
        return segs + [(np.vstack([plat, plat[:1]]), "platform"), (np.vstack([base, base[:1]]), "base")]
    return []


def _positions(mech, ws):
    """Task positions (n, k) in mm of a workspace's poses: its points, or the forward kinematics of a joint-space
    workspace; and the coordinate names."""
    names = tuple(mech.output_groups[0].outputs)
    if getattr(mech, "task_space", False):
        cols = [list(mech.task_coordinates).index(c) for c in names]
        return np.asarray(ws.points, dtype=float)[:, cols], names
    return np.asarray(mech.forward(ws.q), dtype=float)[:, :len(names)], names


def mechanism_sketch(mech, workspace, points):
    """The nominal machine at its home pose (where the geometry allows), the workspace poses (grey: the grid or
    samples, dashed: their bounding box) and the representative points (numbered, as in points.csv), as the
    x–z (PAR2) or x–y projection; a spatial machine has a second, x–z panel."""
    W, names = _positions(mech, workspace)
    P, _ = _positions(mech, points)
    planes = [(0, 1)] if len(names) == 2 else [(0, 1), (0, 2)]
    fig, axes = _subplots(1, len(planes), figsize=(min(5.4 * len(planes), MAX_WIDTH_IN), 4.6), squeeze=False)
    try:
        segs = sketch_segments(mech, W.mean(axis=0) if mech.name == "par2" else None)
    except Exception:  # a machine whose home pose cannot be drawn: its workspace still can
        segs = []
    style = {"link": dict(color="#333333", lw=2.0, marker="o", ms=4), "platform": dict(color="#d62728", lw=2.4),
             "base": dict(color="#7f7f7f", lw=1.4, ls="--")}
    for a, (i, j) in zip(axes[0], planes):
        for pts, kind in segs:
            a.plot(pts[:, i], pts[:, j], **style[kind])
        a.plot(W[:, i], W[:, j], ".", color="#9aa6b2", ms=3, label=f"workspace ({len(W)} poses)")
        lo, hi = W.min(axis=0), W.max(axis=0)
        a.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], fill=False, ls="--", lw=0.9,
                              edgecolor="#1f5fa8"))
        a.plot(P[:, i], P[:, j], "D", color="#1f5fa8", ms=5, label=f"representative points ({len(P)})")
        if len(P) <= 20:
            for k in range(len(P)):
                a.annotate(str(k + 1), (P[k, i], P[k, j]), xytext=(3, 3), textcoords="offset points", fontsize=FONT)
        a.set_xlabel(f"{names[i]} [mm]")
        a.set_ylabel(f"{names[j]} [mm]" + (" (down)" if mech.name == "par2" and names[j] == "z" else ""))
        a.set_aspect("equal", adjustable="datalim")
        if mech.name == "par2" and names[j] == "z" and not a.yaxis_inverted():
            a.invert_yaxis()
        a.grid(alpha=0.3)
        a.set_title(f"{names[i]}–{names[j]} projection" + (", nominal machine at home" if segs else ""),
                    fontsize=FONT + 1)
    axes[0, 0].legend(fontsize=FONT, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    fig.tight_layout()
    return fig


def allocation_figure_jobs(ctx) -> dict:
    """The allocation figure, when the study has an [allocation] table."""
    f = ctx.frames
    if "allocation" not in f or "allocation_whatif" not in f:
        return {}
    al = ctx.spec.allocation or {}
    level = al.get("yield") if al.get("target") == "yield" else None
    return {"fig_allocation": lambda: allocation_bars(f["allocation"], f["allocation_whatif"], level)}

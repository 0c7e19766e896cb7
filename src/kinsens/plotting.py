"""Figures. Every function takes results (or frames) and an optional ``ax``,
returns the Figure, and never calls ``plt.show()``."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .design import SCENARIOS  # noqa: E402

__all__ = ["index_bars", "points_profile", "design_bars", "si_map", "sobol_bars", "dominant_map", "error_histograms",
           "study_figures"]

MODEL_COLORS = {"chain-sum": "#1f77b4", "closed-loop": "#d62728"}
SCENARIO_COLORS = {"baseline": "#1f77b4", "vital_reduced": "#2ca02c", "nonvital_reduced": "#d62728"}
UNIT = {"linear": "mm/mm", "angular": "mm/rad"}


def index_bars(indices, which: str = "G"):
    """Paper Figs. 6-9: G (or VG) per source, one panel per unit group × direction,
    the models side by side. ``indices`` is the indices.csv frame."""
    df = indices[indices["direction"] != "norm"]
    groups = list(dict.fromkeys(df["group"]))
    dirs = list(dict.fromkeys(df["direction"]))
    models = list(dict.fromkeys(df["model"]))
    fig, axes = plt.subplots(len(groups), len(dirs), figsize=(5.2 * len(dirs), 3.4 * len(groups)), squeeze=False)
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
            unit = UNIT[g] if which == "G" else f"({UNIT[g]})²"
            ax.set_title(f"{which}_{d}, {g} sources")
            ax.set_ylabel(f"{which} [{unit}]")
            ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{'Workspace mean' if which == 'G' else 'Workspace variance'} of SI (eq. {23 if which == 'G' else 24})")
    fig.tight_layout()
    return fig


def points_profile(points, evaluation: str = "deterministic"):
    """Paper Figs. 10-12: error norm at each representative point, per scenario
    (one panel per model). ``points`` is the points.csv frame."""
    df = points[points["evaluation"] == evaluation]
    models = list(dict.fromkeys(df["model"]))
    fig, axes = plt.subplots(1, len(models), figsize=(5.5 * len(models), 3.6), squeeze=False, sharey=True)
    for ax, m in zip(axes[0], models):
        for s in SCENARIOS:
            sub = df[(df["model"] == m) & (df["scenario"] == s)]
            ax.plot(sub["point"], sub["error_mm"], "o-", label=s, color=SCENARIO_COLORS[s])
        ax.set_title(f"{m} ({evaluation})")
        ax.set_xlabel("representative point")
        ax.set_ylabel("position error norm [mm]")
        ax.tick_params(axis="x", rotation=60)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def design_bars(design):
    """Paper Fig. 14: mean error over the points, with and without precision design,
    for every model and evaluation. ``design`` is the precision_design.csv frame."""
    combos = list(dict.fromkeys(zip(design["model"], design["evaluation"])))
    fig, ax = plt.subplots(figsize=(max(5.0, 1.8 * len(combos) + 2), 3.8))
    width = 0.8 / len(SCENARIOS)
    xpos = np.arange(len(combos))
    for i, s in enumerate(SCENARIOS):
        vals = [design[(design["model"] == m) & (design["evaluation"] == e) & (design["scenario"] == s)]
                ["mean_error_mm"].iloc[0] for m, e in combos]
        bars = ax.bar(xpos + (i - 1) * width, vals, width, label=s, color=SCENARIO_COLORS[s])
        ax.bar_label(bars, fmt="%.3g", fontsize=7)
    ax.set_xticks(xpos, [f"{m}\n{e}" for m, e in combos])
    ax.set_ylabel("mean position error [mm]")
    ax.set_title("Precision design (paper Fig. 14)")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def si_map(result, workspace, direction: str | None = None):
    """SI over a rectangular workspace, one panel per source.

    ``direction`` is an output name, or None for the norm over directions.
    """
    if workspace.grid_shape is None:
        raise ValueError("si_map needs a rectangular workspace grid.")
    nx, nz = workspace.grid_shape
    SI = result.SI
    if direction is None:
        vals, label = np.linalg.norm(SI, axis=1), "||SI||"
    else:
        vals, label = SI[:, list(result.outputs).index(direction), :], f"SI_{direction}"
    n = len(result.sources)
    ncol = 6 if n > 6 else n
    nrow = int(np.ceil(n / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.3 * ncol, 2.1 * nrow + 0.6), squeeze=False)
    P = workspace.points
    ext = [P[:, 0].min(), P[:, 0].max(), P[:, 1].max(), P[:, 1].min()]
    for j in range(nrow * ncol):
        ax = axes.flat[j]
        if j >= n:
            ax.axis("off")
            continue
        img = vals[:, j].reshape(nx, nz).T
        im = ax.imshow(img, extent=ext, aspect="auto", cmap="viridis")
        ax.set_title(f"{result.sources[j]} [{UNIT[result.groups[j]]}]", fontsize=8)
        ax.tick_params(labelsize=6)
        fig.colorbar(im, ax=ax, fraction=0.046).ax.tick_params(labelsize=6)
    fig.suptitle(f"{label} over the workspace ({result.model}); x [mm] across, z [mm] down", fontsize=9)
    fig.tight_layout()
    return fig


def study_figures(ctx) -> dict:
    """Every figure of a study, keyed by file stem."""
    figs = {}
    f = ctx.frames
    figs["fig_G"] = index_bars(f["indices"], "G")
    figs["fig_VG"] = index_bars(f["indices"], "VG")
    for ev in dict.fromkeys(f["points"]["evaluation"]):
        figs[f"fig_points_{ev}"] = points_profile(f["points"], ev)
    figs["fig_precision_design"] = design_bars(f["precision_design"])
    if ctx.workspace.grid_shape is not None:
        for model in ctx.spec.models:
            figs[f"fig_SI_map_{model}"] = si_map(ctx.results[("indices", model)], ctx.workspace)
    if "gsa" in f and (f["gsa"]["method"] == "sobol").any():
        figs["fig_sobol"] = sobol_bars(f["gsa"])
        mc = [ctx.results[("mc", m, "workspace")] for m in ctx.spec.models if ("mc", m, "workspace") in ctx.results]
        if ctx.workspace.grid_shape is not None and mc and "sobol_ST" in mc[0].per_pose:
            figs["fig_dominant_source"] = dominant_map(mc, ctx.workspace)
    mcd = [ctx.results[("design", m, "monte-carlo")] for m in ctx.spec.models
           if ("design", m, "monte-carlo") in ctx.results]
    if mcd:
        figs["fig_error_histograms"] = error_histograms(mcd)
    return figs


def sobol_bars(gsa, aggregation: str = "gamboa"):
    """Workspace-aggregated Sobol S1 and ST with bootstrap intervals, both models,
    one panel per output. ``gsa`` is the gsa.csv frame."""
    df = gsa[(gsa["method"] == "sobol") & (gsa["aggregation"] == aggregation)]
    outputs = list(dict.fromkeys(df["output"]))
    models = list(dict.fromkeys(df["model"]))
    fig, axes = plt.subplots(len(outputs), 1, figsize=(11, 2.9 * len(outputs)), squeeze=False)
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
    axes[0, 0].legend(fontsize=7, ncol=len(combos))
    fig.suptitle(f"Sobol indices of the exact error, workspace-aggregated ({aggregation}); bars: 95 % bootstrap "
                 f"intervals", fontsize=9)
    fig.tight_layout()
    return fig


def dominant_map(results, workspace, output: str = "norm", index: str = "ST"):
    """Workspace map of the source with the largest Sobol index, one panel per model."""
    if workspace.grid_shape is None:
        raise ValueError("dominant_map needs a rectangular workspace grid.")
    nx, nz = workspace.grid_shape
    fig, axes = plt.subplots(1, len(results), figsize=(5.2 * len(results), 3.4), squeeze=False)
    P = workspace.points
    ext = [P[:, 0].min(), P[:, 0].max(), P[:, 1].max(), P[:, 1].min()]
    cmap = plt.get_cmap("tab20")
    for ax, res in zip(axes[0], results):
        k = list(res.outputs).index(output)
        S = res.per_pose[f"sobol_{index}"][:, k, :]
        dom = np.where(np.isnan(S).all(axis=1), -1, np.nanargmax(np.nan_to_num(S, nan=-1.0), axis=1))
        img = dom.reshape(nx, nz).T
        ax.imshow(img, extent=ext, aspect="auto", cmap=cmap, vmin=0, vmax=19, interpolation="nearest")
        present = sorted(set(dom.tolist()) - {-1})
        handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(j)) for j in present]
        ax.legend(handles, [res.sources[j] for j in present], fontsize=7, loc="upper right", title="dominant",
                  title_fontsize=7)
        ax.set_title(f"{res.model}: argmax {index} of {output}", fontsize=9)
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("z [mm] (down)")
    fig.tight_layout()
    return fig


def error_histograms(design_results, labels=None):
    """Exact error norm of sampled machines vs the linear prediction ||J δP||,
    at the centre point and the worst point, per model (baseline tolerances)."""
    fig, axes = plt.subplots(len(design_results), 2, figsize=(10, 3.0 * len(design_results)), squeeze=False)
    for row, res in zip(axes, design_results):
        smp = res.baseline_samples
        worst = int(np.nanargmax(res.errors["baseline"]))
        for ax, p in zip(row, (0, worst)):
            exact, lin = smp["norm"][p], smp["linear_norm"][p]
            bins = np.linspace(0, np.nanmax([np.nanmax(exact), lin.max()]) * 1.02, 50)
            ax.hist(exact[np.isfinite(exact)], bins=bins, alpha=0.6, color=MODEL_COLORS.get(res.model),
                    label="exact FK")
            ax.hist(lin, bins=bins, histtype="step", color="k", label="linear ||J δP||")
            ax.set_title(f"{res.model}, {res.labels[p]} ({'centre' if p == 0 else 'worst mean error'})", fontsize=9)
            ax.set_xlabel("error norm [mm]")
            ax.set_ylabel("machines")
            ax.legend(fontsize=7)
    fig.tight_layout()
    return fig

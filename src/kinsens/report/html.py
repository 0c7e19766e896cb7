"""The study report: ``report.html`` (self-contained) and ``summary.md``.

:func:`write_report` is called once the folder holds every CSV of
``ctx.frames`` (``<key>.csv``) and every figure of ``ctx.figure_files``. Every table
of the report is rendered from the same DataFrame as a CSV of the folder and
names it in its caption; every number in the prose is read from those frames
(and names the CSV). Figures are embedded as base64 data URIs and the CSS is
inline, so the page opens offline and can be mailed as one file.
"""

from __future__ import annotations

import base64
import html
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd

from kinsens.compare.decision import decision_sentences, exact_model, group_sentences
from kinsens.compare.findings import (
    PAPER_FIG14,
    models_coincide,
    paper_setting,
    zero_columns,
)
from kinsens.compare.ranking import overlapping
from kinsens.compare.scores import design_statements
from kinsens.compare.worst import WORST_POSE_RULE, least_likely_clause
from kinsens.mechanisms.par2 import PAR2

__all__ = ["write_report", "summary_text", "PAPER_FIG14", "SECTIONS", "CALIBRATION_SECTION", "GLOSSARY",
           "report_sections"]

GEOMETRY_NOTE = PAR2.geometry_note  # the flagship's; every mechanism states its own (Mechanism.geometry_note)
SECTIONS = ("1. Study and assumptions", "2. Deterministic indices", "3. Monte-Carlo validation",
            "4. Ranking comparison", "5. Verdict", "6. Precision design", "7. Design review", "8. Convergence")
#: the paper's index (the verdict reports it first), then the Monte-Carlo reference
PAPER_METHODS = ("G_norm", "G_z")
MC_METHOD = "sobol_ST"

MODEL_TEXT = {
    "chain-sum": ("the paper's model (eq. 25–30): every kinematic chain is treated as an open serial chain; each "
                  "source moves the end-effector by its own chain's derivative and the contributions of the chains "
                  "are added."),
    "closed-loop": ("the physical machine: the motors are held at their nominal inverse-kinematics angles, the "
                    "geometry is perturbed, and the end-effector is where the closure of the perturbed machine puts "
                    "it (a machine that cannot assemble is counted as a failure). Linearised by the implicit-function "
                    "theorem."),
}

FIGURE_TEXT = {
    "fig_G": "Workspace mean G of SI per source (paper eq. 23, Figs. 6–9), both models side by side. G is signed: "
             "mirrored sources cancel in x. Units mm/mm (linear sources) and mm/rad (angular sources).",
    "fig_VG": "Workspace variance VG of SI per source (paper eq. 24), both models side by side.",
    "fig_SI_map": "‖SI‖ of every source over the workspace grid ({model} model); x across, z down.",
    "fig_sobol": "Workspace-aggregated Sobol S1 (light) and ST (dark) of the exact error, both models, with "
                 "bootstrap intervals; one panel per output (the joint components output is the multivariate index "
                 "over the components and the poses).",
    "fig_dominant_source": "Source with the largest Sobol ST of the error norm at every pose of the grid.",
    "fig_error_histograms": "Exact error norm of the sampled machines (filled) against the linear prediction "
                            "‖J δP‖ of the same machines (line), at the centre point and at the representative point "
                            "with the largest P95 (the worst pose, same definition as the design review), baseline "
                            "tolerances; dashed: P95, red: the spec.",
    "fig_rank_chart": "Rank of every source per method (columns) and model (panels): within the unit group for the "
                      "paper's G/VG (they mix mm/mm and mm/rad), over all sources for every other method. '=' marks "
                      "a tie (tied sources share one place); '?' a rank that is not statistically resolved (its "
                      "bootstrap interval overlaps that of a source outside its tie group); framed cells are "
                      "resolved, exactly-zero sources included.",
    "fig_agreement": "Kendall τ (tau-b) between the rankings of every (model, method) pair; 1 = same order.",
    "fig_precision_design": "Mean error over the representative points with every source at its tolerance "
                            "(baseline), with the claimed vital sources reduced, and with the others reduced "
                            "(paper Fig. 14), every model and evaluation.",
    "fig_points_deterministic": "Error norm at each representative point per scenario, deterministic evaluation "
                                "‖J δP‖ with δP = +t (paper Figs. 10–12).",
    "fig_points_monte-carlo": "Mean exact error norm of the sampled machines at each representative point per "
                              "scenario (Monte-Carlo evaluation).",
    "fig_p95_map": "95th percentile of the error norm over the workspace, per model, with the contour "
                   "P95 = spec and the worst pose (largest P95, the one definition used throughout) marked.",
    "fig_tornado": "Contributors at the worst pose (largest P95) of each model: Sobol ST of the error norm with its "
                   "bootstrap half-width, and the linearised variance share of the error components beside it. ST is "
                   "a total index, not a share: each source's ST counts the interactions it takes part in, so the "
                   "ST values sum to 1 or more (the sum is in the legend); the linear shares sum to 1.",
    "fig_allocation": "Left: every toleranced source's allocated tolerance over the study's (log scale; red: "
                      "tightened, green: loosened; 'upper'/'lower': at a bound). Right: cost against the yield verified "
                      "on the exact model (the smallest share of machines meeting the spec over the poses, with its "
                      "Clopper–Pearson interval) for the study's tolerances, the top-k contributors tightened (k "
                      "marked), the cheapest uniform scaling and the allocation; dashed: the target.",
    "fig_tolerance_stack": "Error norm at every workspace pose by the three readings of the tolerances: worst case "
                           "over the tolerance box, the paper's +t corner, the RSS stack (all linearised) and the P95 "
                           "of the exact Monte-Carlo error; poses sorted by the Monte-Carlo P95.",
    "fig_convergence": "Workspace-aggregated Sobol ST versus the base sample size N (sub-samples of the same "
                       "design, log2 axis), one line per source; the dashed line marks the N from which the top-k "
                       "set no longer changes. Bands: the 95 % bootstrap half-width of the full design (gsa.csv) "
                       "scaled by √(N_max/N); read: where the bands of two sources still overlap at the largest N, "
                       "their order is not settled.",
    "fig_sketch": "The nominal machine at the workspace centre (PAR2) or its home pose (3-RPR, hexapod), the "
                  "workspace poses (grey dots, dashed box) and the representative points numbered in points.csv "
                  "order; read: where the analysis looks, relative to the machine.",
    "fig_morris": "Morris screening of the error norm, one panel per model: μ* (mean |elementary effect|, mm) "
                  "across, σ (their spread, mm) up; read: sources far right matter, sources above the dashed "
                  "line σ = μ* act through interactions or non-linearity, sources near the origin can be left "
                  "at their tolerances.",
    "fig_efast_delta": "eFAST S1/ST and Borgonovo's δ of the error norm, mean over the representative points, with "
                       "95 % bootstrap intervals; read: a source ranked high here and by Sobol ST (above) is "
                       "important whatever the estimator.",
}

#: every term of the report, defined once (rendered as the report's glossary)
GLOSSARY = {
    "chain-sum model": "The paper's model: each kinematic chain is treated as an open serial chain and the chains' "
                       "contributions are added.",
    "closed-loop model": "The physical machine: motors at their nominal angles, geometry perturbed, end-effector "
                         "where the perturbed machine closes. The exact machine of the decision.",
    "G, VG, ‖G‖ (G_norm)": "The paper's indices: workspace mean (G) and variance (VG) of the sensitivity index SI of "
                           "a source (eq. 23–24); ‖G‖ is the norm over the directions. Tolerance-free; mm/mm for "
                           "linear and mm/rad for angular sources.",
    "G_x, G_z, G_<direction>": "G of one output direction (the x or z error component, for example); the paper "
                               "ranks its vital sources by G_z. Signed: a source moving the end-effector one way at "
                               "some poses and the other way at others averages towards zero.",
    "unit group": "The sources sharing a unit (linear: mm, angular: rad). G and VG are only comparable within a unit "
                  "group. 'Linear sources' always means this group (lengths); the first-order model is called the "
                  "linearised model.",
    "Sobol S1 / ST": "Variance-based indices of the exact error: S1 is the share of the error variance a source "
                     "explains alone, ST (total) adds every interaction it takes part in. S1 values sum to at most "
                     "1; ST values sum to 1 or more, so ST is not a share.",
    "joint output (Gamboa)": "The multivariate Sobol index over the error components and the workspace poses together "
                             "(Gamboa et al.): the variance shares of the whole error vector field. Named by its "
                             "components: 'xz' for PAR2's planar position, 'xyz' for a spatial position (the target "
                             "of a position group), 'rot' for an orientation.",
    "SI (sensitivity index)": "The paper's dimensionless index of a source at one pose: how far the end-effector "
                              "moves per unit error of that source (the source's Jacobian column), in mm/mm or "
                              "mm/rad. G and VG average it over the workspace.",
    "Morris μ*": "Mean absolute elementary effect of a source on the error norm, in mm per full tolerance range.",
    "Morris σ": "Standard deviation of the elementary effects of a source (mm): large against μ* when the effect "
                "depends on the other errors or the pose (interactions, non-linearity).",
    "bootstrap half-width (±)": "Half the width of the 95 % bootstrap interval of an estimate; values are printed "
                                "to the resolution it allows (two significant digits of the half-width).",
    "eFAST, delta": "eFAST: Fourier estimate of the total index. Delta: a moment-independent index (how much the "
                    "whole error distribution changes when the source is known).",
    "linear contribution": "J²σ² / ΣJ²σ²: the variance share of a source in the linearised (first-order) model.",
    "Kendall τ (tau-b)": "Rank correlation of two rankings, tie-corrected: 1 = same order, −1 = reversed.",
    "top-k Jaccard": "|A ∩ B| / |A ∪ B| of the top-k sets of two rankings.",
    "tied": "Scores equal within one part per million of the largest score of the ranking; tied sources share "
            "one rank.",
    "resolved": "The source's bootstrap interval overlaps no interval outside its tie group, so its place is "
                "statistically determined; exact scores, including exact zeros, are resolved.",
    "rank interval (rank_best – rank_worst)": "The ranks the bootstrap intervals allow.",
    "vital set": "A method's own set of important sources. G/VG: the top k_g of every unit group (k_g = number of "
                 "claimed sources in the group). Every other method: the fewest sources, by decreasing score, "
                 "holding the vital share (90 % by default) of its total score.",
    "confirmed / refuted / unresolved / added": "The verdict on a source: a claimed source surely in the method's "
                                                "vital set is confirmed, surely out is refuted, either way within "
                                                "the intervals is unresolved; a source the method puts in its set "
                                                "without being claimed is added.",
    "status": "Of a (model, method) verdict: confirmed (all claimed confirmed, nothing added), refuted (none "
              "confirmed), unresolved (a claimed source unresolved), partial (otherwise).",
    "worst pose": "The pose with the largest P95 of the error norm (ties: lowest p_meet, then name); the same pose "
                  "in every table and figure.",
    "P95, p_meet": "95th percentile of the error norm of the sampled machines; probability that a sampled machine "
                   "meets the spec at a pose.",
    "yield, Clopper–Pearson bounds": "Yield: the share of machines meeting the spec at a pose. Its Clopper–Pearson "
                                     "interval is the exact binomial confidence interval of that share from the "
                                     "independent machines sampled; with none failing among N, a defect rate below "
                                     "≈ 3/N cannot be resolved (the rule of three).",
    "Cpk, percentile Cpk": "Capability of a signed error against ±spec: min(spec − μ, spec + μ) / 3σ; the percentile "
                           "form replaces μ ± 3σ by the median and the 0.135 % / 99.865 % points (no normality "
                           "assumed).",
    "tolerance allocation": "The cheapest tolerances (cost a + b/t per source) meeting the target at every pose: "
                            "optimised on the linearised model, verified and corrected by Monte-Carlo on the exact "
                            "model (docs/allocation.md).",
    "worst case, RSS, +t sum": "Tolerance stacks of the linearised error: worst case = the largest norm over the "
                               "tolerance box; RSS = √Σ(J t)²; +t sum = every source at +t (the paper's "
                               "deterministic computation, sign-dependent).",
}

CSS = """
:root { --ink:#1d232b; --mute:#5b6673; --line:#d7dde4; --accent:#1f5fa8; --warn-bg:#fff6d6; --warn:#a87800;
        --ok:#1e7b34; --bad:#b3261e; }
* { box-sizing: border-box; }
body { font: 15px/1.5 -apple-system, "Segoe UI", Roboto, "DejaVu Sans", Helvetica, Arial, sans-serif;
       color: var(--ink); margin: 0; background: #f4f6f8; }
main { max-width: 1180px; margin: 0 auto; padding: 24px 32px 64px; background: #fff; }
h1 { font-size: 26px; margin: 8px 0 4px; }
h2 { font-size: 21px; margin: 40px 0 10px; padding-top: 10px; border-top: 2px solid var(--line); color: var(--accent); }
h3 { font-size: 16px; margin: 22px 0 6px; }
p, li { max-width: 980px; }
.sub { color: var(--mute); margin-top: 0; }
.note { background: var(--warn-bg); border-left: 5px solid var(--warn); padding: 10px 14px; margin: 14px 0;
        font-weight: 600; }
.info { background: #eef4fb; border-left: 5px solid var(--accent); padding: 8px 14px; margin: 12px 0; }
.decision { border: 2px solid var(--accent); border-radius: 6px; padding: 4px 18px 8px; margin: 14px 0;
            background: #f3f8fe; font-size: 16px; }
.decision h3 { margin: 8px 0 4px; color: var(--accent); }
.decision p { max-width: none; margin: 4px 0; }
.glance { border: 1px solid var(--line); border-radius: 6px; padding: 6px 18px; margin: 16px 0; background: #fbfcfd; }
.glance li { margin: 3px 0; }
nav ol { columns: 2; margin: 6px 0; }
nav a, a { color: var(--accent); text-decoration: none; }
blockquote { margin: 8px 0; padding: 6px 14px; border-left: 4px solid var(--line); color: var(--mute);
             white-space: pre-wrap; font-size: 13px; }
figure { margin: 14px 0 22px; }
figure.fig img { max-width: 100%; height: auto; display: block; border: 1px solid var(--line); }
figcaption { font-size: 12.5px; color: var(--mute); margin-top: 4px; }
.scroll { overflow-x: auto; max-width: 100%; }
table.data { border-collapse: collapse; font-size: 12.5px; margin: 4px 0; }
table.data th, table.data td { border: 1px solid var(--line); padding: 3px 7px; text-align: left;
                               vertical-align: top; }
table.data td:first-child { white-space: nowrap; }
table.data td.n { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
table.data th { background: #eef1f4; font-weight: 600; }
.row { display: flex; flex-wrap: wrap; gap: 0 36px; align-items: flex-start; }
.row > figure.tbl { display: table; margin-top: 4px; }
.row > figure.tbl > figcaption { display: table-caption; caption-side: bottom; }
table.data tbody tr:nth-child(even) { background: #f8f9fa; }
details { margin: 8px 0 16px; }
details > summary { cursor: pointer; color: var(--accent); font-size: 13.5px; }
code { background: #f0f2f4; padding: 0 4px; border-radius: 3px; font-size: 13px; }
.status-confirmed { color: var(--ok); font-weight: 600; }
.status-refuted { color: var(--bad); font-weight: 600; }
dl.glossary dt { font-weight: 600; margin-top: 6px; }
dl.glossary dd { margin: 0 0 0 18px; max-width: 980px; }
footer { margin-top: 40px; font-size: 12.5px; color: var(--mute); }
"""


# --------------------------------------------------------------------------- #
# small helpers
# --------------------------------------------------------------------------- #
def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _num(v, digits: int = 4) -> str:
    """A number with ``digits`` significant digits ('–' for NaN/None)."""
    if v is None:
        return "–"
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not np.isfinite(f):
        return "–"
    if abs(f) < 1e-15:  # numerical zero (e.g. -5e-33 from a cancelling sum)
        return "0"
    if abs(f) >= 1e5 or abs(f) < 1e-3:
        return f"{f:.{digits - 1}e}"
    return f"{f:.{digits}g}"




def _pm(v, c, d: int = 3) -> str:
    """``v ± c`` printed to the resolution of ``c`` (two significant digits of the half-width, the value to
    the same decimal place); an exact value (``c`` 0, NaN or None) with ``d`` significant digits."""
    if c is None or not np.isfinite(c) or c <= 0:
        return _num(v, d)
    dec = max(0, 1 - int(np.floor(np.log10(c))))
    return f"{v:.{dec}f} ± {c:.{dec}f}"


#: stands for the run's wall time while the report is rendered (the time includes the rendering)
_WALL = "\x00kinsens-wall-time\x00"


def _wall_text(ctx) -> str:
    """The run's one wall time as the report and the summary print it ('' without a timed run)."""
    if getattr(ctx, "total_time_s", None) is not None:
        return f"{ctx.total_time_s:.1f} s"
    return _WALL if getattr(ctx, "t0", 0.0) else ""


def _names(cell) -> list[str]:
    """A comma-separated source list of verdict.csv ('' / NaN = none)."""
    if cell is None or (isinstance(cell, float) and np.isnan(cell)):
        return []
    return [s for s in str(cell).split(",") if s]


def _md(text: str) -> str:
    """Escape ``text`` for HTML and render its ``*emphasis*``."""
    return re.sub(r"\*([^*]+)\*", r"<em>\1</em>", _e(text))


def _list(names) -> str:
    names = list(names)
    return ", ".join(names) if names else "none"


def _better(pct: float) -> str:
    """An improvement percentage in words."""
    if not np.isfinite(pct):
        return "–"
    return f"{pct:.1f} % lower" if pct >= 0 else f"{-pct:.1f} % higher (worse)"


def _joint(mech) -> str:
    """The position group's joint Sobol target (xz, xyz): the one the scores and the verdict use."""
    return mech.output_groups[0].joint


def _claimed(ctx) -> list[str]:
    if ctx.vital_mask is None:
        return []
    return [n for n, v in zip(ctx.mechanism.source_names, ctx.vital_mask) if v]


def _study_comment(text: str) -> str:
    """The leading comment block of the study file (what the study asks)."""
    lines = []
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("#"):
            lines.append(s.lstrip("#").strip())
        elif s == "" and lines:
            break
        elif s:
            break
    return "\n".join(lines).strip()


def _coords(frame: pd.DataFrame, mech) -> list[str]:
    return [f"{o}_mm" for o in mech.outputs if f"{o}_mm" in frame.columns]


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _html_table(frame: pd.DataFrame, digits: int = 4) -> str:
    """``frame`` as an HTML table: escaped text left-aligned, numbers right-aligned with ``digits``
    significant digits, '–' for missing values."""
    head = "".join(f"<th>{_e(c)}</th>" for c in frame.columns)
    rows = []
    for rec in frame.itertuples(index=False, name=None):
        cells = []
        for v in rec:
            if v is None or (isinstance(v, float) and np.isnan(v)) or v is pd.NA:
                cells.append('<td class="n">–</td>')
            elif _is_number(v):
                cells.append(f'<td class="n">{_e(_num(v, digits))}</td>')
            else:
                cells.append(f"<td>{_e(v).replace(',', ',<wbr>')}</td>")
        rows.append(f"<tr>{''.join(cells)}</tr>")
    return f'<table class="data"><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody></table>'


def _columns(frame: pd.DataFrame, max_rows: int = 8) -> pd.DataFrame:
    """A long two-column (name, value) table folded into side-by-side column pairs."""
    n = len(frame)
    if n <= max_rows + 2:
        return frame
    k = int(np.ceil(n / max_rows))
    parts = []
    for i in range(k):
        part = frame.iloc[i * max_rows:(i + 1) * max_rows].reset_index(drop=True)
        part.columns = [f"{c}{' ' * i}" for c in frame.columns]  # unique, same header text
        parts.append(part)
    return pd.concat(parts, axis=1).astype(object).where(lambda x: x.notna(), "")


def _text_values(rows) -> pd.DataFrame:
    """A (setting, value) table with every value as text (left-aligned)."""
    return pd.DataFrame([(k, _num(v, 6) if _is_number(v) else str(v)) for k, v in rows], columns=["setting", "value"])


def _png_size(raw: bytes) -> str:
    """``width`` and ``height`` attributes showing a PNG at its figure size: the figures are rendered at
    ``DPI`` = 2 × ``DISPLAY_DPI`` (one figure inch = 96 CSS px), so a 9 pt font is displayed at 9 pt."""
    from kinsens.report.figures import DISPLAY_DPI, DPI

    if raw[:8] != b"\x89PNG\r\n\x1a\n":
        return ""
    w, h = int.from_bytes(raw[16:20], "big"), int.from_bytes(raw[20:24], "big")
    return f'width="{round(w * DISPLAY_DPI / DPI)}" height="{round(h * DISPLAY_DPI / DPI)}" '


#: stands for a figure's ``width``/``height`` attributes and base64 data while it is being drawn
_FIG = "\x00kinsens-figure:{}\x00"


def _embed(page: str, folder: Path, names) -> str:
    """``page`` with every deferred figure of ``names`` (file names in ``folder``) filled in."""
    for name in names:
        token = _FIG.format(name)
        if token in page:
            path = folder / name
            if not path.is_file():
                raise FileNotFoundError(f"The report shows figure {name}, which was not written into {folder}.")
            raw = path.read_bytes()
            page = page.replace(token, f'{_png_size(raw)}src="data:image/png;base64,'
                                       f'{base64.b64encode(raw).decode("ascii")}"')
    return page


class _Doc:
    """Collects the HTML and the CSV files its captions cite.

    With ``defer``, a figure of ``figures`` is shown whether or not its file is written yet: its bytes are
    filled in afterwards (:func:`_embed`), so that the report can be rendered while the figures are drawn.
    """

    def __init__(self, folder: Path, figures: dict, defer: bool = False):
        self.folder, self.figures, self.defer = folder, figures, defer
        self.parts: list[str] = []
        self.cited: set[str] = set()
        self.shown: list[str] = []

    def add(self, s: str) -> None:
        self.parts.append(s)

    def p(self, text: str, cls: str | None = None) -> None:
        self.add(f'<p{f" class={chr(34)}{cls}{chr(34)}" if cls else ""}>{text}</p>')

    def h(self, level: int, text: str, ident: str | None = None) -> None:
        self.add(f'<h{level}{f" id={chr(34)}{ident}{chr(34)}" if ident else ""}>{_e(text)}</h{level}>')

    def table(self, frame: pd.DataFrame, source: str, caption: str = "", *, digits: int = 4, index: bool = False,
              details: str | None = None) -> None:
        """A table rendered from ``frame``; ``source`` names the CSV (or the file) it comes from."""
        for name in re.findall(r"[\w.-]+\.csv", source):
            self.cited.add(name)
        body = _html_table(frame.reset_index() if index else frame, digits)
        cap = f"{_e(caption)} " if caption else ""
        block = (f'<figure class="tbl"><div class="scroll">{body}</div>'
                 f"<figcaption>{cap}Source: {_e(source)}</figcaption></figure>")
        if details:
            block = f"<details><summary>{_e(details)}</summary>{block}</details>"
        self.add(block)

    def figure(self, key: str, caption: str | None = None) -> bool:
        """Embed ``key``'s PNG as a data URI; False (nothing added) when the study has no such figure."""
        name = self.figures.get(key)
        if not name or not (self.defer or (self.folder / name).is_file()):
            return False
        cap = caption if caption is not None else FIGURE_TEXT.get(key, "")
        self.add(f'<figure class="fig"><img alt="{_e(key)}" {_FIG.format(name)}>'
                 f"<figcaption>{_e(cap)} File: {_e(name)}</figcaption></figure>")
        self.shown.append(key)
        return True

    def row(self, open_: bool = True) -> None:
        """Start (or end) a row of side-by-side blocks."""
        self.add('<div class="row">' if open_ else "</div>")

    def html(self) -> str:
        return "\n".join(self.parts)


# --------------------------------------------------------------------------- #
# facts read from the frames (shared by the report and the summary)
# --------------------------------------------------------------------------- #
def _design_row(design: pd.DataFrame, model: str, evaluation: str) -> dict | None:
    sub = design[(design["model"] == model) & (design["evaluation"] == evaluation)].set_index("scenario")
    if not len(sub):
        return None
    return {"baseline_mm": float(sub.loc["baseline", "mean_error_mm"]),
            "vital_reduced_pct": float(sub.loc["vital_reduced", "improvement_pct"]),
            "nonvital_reduced_pct": float(sub.loc["nonvital_reduced", "improvement_pct"])}


def _paper_setting(ctx) -> tuple[bool, list[str]]:
    return paper_setting(ctx.mechanism, ctx.spec, ctx.tolerances, _claimed(ctx))


def _gsa_joint(ctx, model: str, method: str, index: str, output: str | None = None) -> pd.DataFrame:
    """gsa.csv's workspace-aggregated (Gamboa) rows of one model, method and index, for ``output`` (default the
    mechanism's joint position target)."""
    gsa = ctx.frames.get("gsa")
    if gsa is None:
        return gsa
    sub = gsa[(gsa["model"] == model) & (gsa["method"] == method) & (gsa["index"] == index)
              & (gsa["output"] == (output or _joint(ctx.mechanism))) & (gsa["aggregation"] == "gamboa")]
    if "poses" in sub:
        sub = sub[sub["poses"] == "workspace"]
    return sub


def _top_sobol(ctx, model: str, n: int = 3) -> list[tuple[str, float, float]]:
    sub = _gsa_joint(ctx, model, "sobol", "ST")
    if sub is None or not len(sub):
        return []
    sub = sub[np.isfinite(sub["value"].to_numpy(dtype=float))]  # undefined (failed machines): not a "top" source
    sub = sub.assign(_k=-sub["value"].to_numpy(dtype=float)).sort_values(["_k", "source"]).head(n)
    return [(r.source, float(r.value), float(r.conf)) for r in sub.itertuples()]


def _vital_set_text(ctx, model: str, method: str, row) -> str:
    """How the method's own vital set was chosen, and what it holds (vital_sets.csv)."""
    vs = ctx.frames.get("vital_sets")
    if vs is None or getattr(row, "rule", None) != "share":
        return ""
    sub = vs[(vs["model"] == model) & (vs["method"] == method) & vs["in_set"].astype(bool)]
    if not len(sub):
        return ""
    share = float(getattr(row, "vital_share", np.nan))
    held = float(sub["share"].sum())
    return (f"its vital set (the fewest sources holding ≥ {100 * share:.0f} % of its total score) is "
            f"{_list(sub['source'])}, holding {100 * held:.1f} %")


def _verdict_sentence(row, ctx=None, model=None, method=None) -> str:
    """One verdict in the one vocabulary of verdict.csv: confirmed, refuted, unresolved, added."""
    conf, ref, unres, add = (_names(getattr(row, c, None)) for c in ("confirmed", "refuted", "unresolved", "added"))
    shares = {}
    vs = ctx.frames.get("vital_sets") if ctx is not None else None
    if vs is not None and getattr(row, "rule", None) == "share":
        sub = vs[(vs["model"] == model) & (vs["method"] == method)]
        shares = dict(zip(sub["source"], sub["share"]))

    def named(names):  # with the share of the method's total score, where the vital set is chosen by share
        return _list(f"{n} ({100 * shares[n]:.2g} %)" if n in shares and np.isfinite(shares[n]) else n
                     for n in names)

    claimed = set(_claimed(ctx)) if ctx is not None else None
    parts = [f"confirmed {int(row.n_confirmed)} of {int(row.k)} claimed ({named(conf) if conf else 'none'})"]
    if ref:
        parts.append(f"refuted {named(ref)}")
    if unres and claimed is not None:  # verdict.csv's unresolved holds claimed and unclaimed sources alike
        mine = [n for n in unres if n in claimed]
        others = [n for n in unres if n not in claimed]
        if mine:
            parts.append(f"unresolved {named(mine)}")
        if others:
            parts.append(f"unresolved (not claimed) {named(others)}")
    elif unres:
        parts.append(f"unresolved {named(unres)}")
    if add:
        parts.append(f"added {named(add)}")
    s = "; ".join(parts)
    if ctx is not None:
        how = _vital_set_text(ctx, model, method, row)
        if how:
            s += f"; {how}"
    why = ""
    if row.status == "partial" and int(row.n_confirmed) == int(row.k):  # every claimed source is in
        why = " (the vital set holds more than the claimed set)"
    return s + f" — {row.status}{why}"


#: the further Monte-Carlo verdicts the report and the summary list after the reference method's, where run
OTHER_MC_METHODS = ("sobol_ST_norm", "morris", "efast_ST", "delta")


def _verdict_rows(ctx, model: str, others: bool = False):
    """(method, verdict.csv row) of ``model``: the paper's indices and the reference method, then (``others``)
    :data:`OTHER_MC_METHODS` where they were run."""
    v = ctx.frames.get("verdict")
    if v is None:
        return []
    sub = v[v["model"] == model].set_index("method", drop=False)
    out = []
    for m in (*PAPER_METHODS, MC_METHOD, *(OTHER_MC_METHODS if others else ())):
        if m in sub.index:
            out.append((m, sub.loc[m]))
    return out


def _method_label(method: str, ctx) -> str:
    if method in PAPER_METHODS:
        return f"the paper's index {method}"
    if method == MC_METHOD:
        return f"Sobol ST ({_joint(ctx.mechanism)}, exact error)"
    return method


def _decision(ctx) -> list[str]:
    """The answer-first paragraph (plain text), built from the frames (kinsens.compare.decision)."""
    spec = ctx.spec
    cfg = getattr(ctx, "mc_config", None)
    reduced = bool(getattr(ctx, "quick", False)) or (cfg is not None and spec.methods and cfg.samples < spec.samples)
    out = decision_sentences(ctx.frames, spec.models, _claimed(ctx), reduce_factor=spec.reduce_factor,
                             spec_mm=spec.spec_mm, reduced_run=bool(reduced),
                             samples=cfg.samples if (cfg is not None and spec.methods) else None,
                             mc_design_samples=getattr(ctx, "mc_design_samples", None),
                             spec_arcsec=spec.spec_arcsec)
    mech_groups = ctx.mechanism.output_groups
    per_group = group_sentences(ctx.frames, [(g.name, g.joint, g.norm) for g in mech_groups],
                                exact_model(spec.models), share=spec.vital_share, dominant=len(mech_groups) > 1)
    out = out[:1] + per_group + out[1:]
    if _has_allocation(ctx):  # the study's own question first
        out = out[:1] + [_allocation_lines(ctx)[0]] + out[1:]
    rob = _robust_answer(ctx)
    if rob:
        out = out[:1] + [rob] + out[1:]
    cal = _cal_answer(ctx)
    return out + [cal] if cal else out


def _robust_answer(ctx) -> str:
    """One sentence: how often the headline conclusions hold over the [robustness] geometries."""
    rs = ctx.frames.get("robustness_summary")
    if rs is None or not len(rs):
        return ""
    nb = rs[(rs["set"] == "neighbourhood") & (rs["geometries"] > 0)]
    if not len(nb):
        return ""
    always = list(nb.loc[nb["holds"] == nb["geometries"], "conclusion"])
    other = nb[nb["holds"] < nb["geometries"]]
    parts = ([f"{_list(always)} hold at every one"] if always else []) + [
        f"{r.conclusion} at {int(r.holds)} of {int(r.geometries)}" for r in other.itertuples()]
    return (f"Over {int(nb['geometries'].max())} geometries drawn around the inferred one (the robustness sweep, "
            f"robustness_summary.csv): " + "; ".join(parts) + ".")


def _headlines(ctx) -> list[str]:
    """Plain sentences with the main results; markdown-ish text (no HTML)."""
    f, spec = ctx.frames, ctx.spec
    out = []
    design = f.get("precision_design")
    if design is not None:
        for ev, note in (("monte-carlo", " — the design to design with"),
                         ("deterministic", "; every source at +t, so the figure depends on the signs chosen")):
            for model in spec.models:
                r = _design_row(design, model, ev)
                if r:
                    out.append(f"{model}, {ev} precision design: baseline {r['baseline_mm']:.3f} mm; reducing the "
                               f"claimed vital set makes the mean error {_better(r['vital_reduced_pct'])}, reducing "
                               f"the others {_better(r['nonvital_reduced_pct'])} (precision_design.csv{note}).")
    claimed = _claimed(ctx)
    for model in spec.models:
        for m, row in _verdict_rows(ctx, model):
            if m == "G_z" and "G_norm" in [x for x, _ in _verdict_rows(ctx, model)]:
                continue
            out.append(f"{model}: {_method_label(m, ctx)}: {_verdict_sentence(row)} (verdict.csv).")
    zc = zero_columns(f["indices"]) if "indices" in f else {}
    for model, srcs in zc.items():
        hit = [s for s in srcs if s in claimed]
        out.append(f"{model}: {_list(srcs)} have identically zero columns (G = VG = 0 in every direction, "
                   f"indices.csv)" + (f"; {_list(hit)} are claimed vital — on this model they cannot move the "
                                      f"end-effector at all." if hit else "."))
    c = f.get("contributors")
    if c is not None and len(c):
        for model, sub in c.groupby("model", sort=False):
            out.append(f"{model}: {100 * float(sub['p_meet_all_poses'].iloc[0]):.1f} % of the sampled machines meet "
                       f"the {spec.spec_mm:g} mm requirement at every pose (contributors.csv p_meet_all_poses).")
    if _has_allocation(ctx):
        out.append(_allocation_lines(ctx)[0])
    return out


# --------------------------------------------------------------------------- #
# sections
# --------------------------------------------------------------------------- #
def _sec_study(d: _Doc, ctx, manifest: dict | None) -> None:
    spec, mech, f = ctx.spec, ctx.mechanism, ctx.frames
    d.h(2, SECTIONS[0], "s1")
    asks = spec.description or _study_comment(spec.text)
    if asks:
        d.add(f"<blockquote>{_e(asks)}</blockquote>")
    d.h(3, "Mechanism, geometry and workspace")
    if mech.default_geometry_inferred:
        d.add(f'<div class="note">⚠ {_e(ctx.mechanism.geometry_note)}</div>')
    d.p(f"Mechanism <code>{_e(mech.describe())}</code>; outputs {_e(', '.join(mech.outputs))} (mm); poses given in "
        f"{'task space (solved by inverse kinematics)' if mech.task_space else 'joint space'}.")
    geo = _columns(pd.DataFrame({"parameter": list(mech.geometry()), "value": list(mech.geometry().values())}))
    d.row()
    d.table(geo, "manifest.json (mechanism)", "Nominal geometry (lengths mm, angles rad).", digits=6)
    ws = ctx.workspace
    wrows = [(k, ", ".join(_num(x, 6) for x in v) if isinstance(v, (list, tuple)) else v)
             for k, v in spec.workspace.items() if v is not None]
    wrows.append(("poses (quadrature nodes)", ws.n_poses))
    wrows.append(("grid (nodes per varying coordinate)", "×".join(map(str, ws.grid_shape)) if ws.grid_shape else "no"))
    d.table(_text_values(wrows), f"study file {spec.path} [workspace]",
            "Workspace on which G, VG and the Monte-Carlo indices are computed.")
    d.row(False)
    d.figure("fig_sketch")
    pts = f.get("points")
    if pts is not None and len(pts):
        tab = pts.drop_duplicates("point")[["point", *_coords(pts, mech)]]
        d.table(tab, "points.csv", f"The {len(tab)} representative points of the precision design (mm).",
                digits=6, details=f"The {len(tab)} representative points (click to show)")
    viol = ctx.workspace.violations() + ctx.points.violations()
    if viol:
        d.p(f"<b>{len(viol)} poses violate a joint limit</b> (reported, not hidden; they stay in the analysis):")
        d.table(pd.DataFrame(viol, columns=["pose", "violation"]), "manifest.json (limit_violations)")
    else:
        d.p("No workspace pose or representative point violates a joint limit (manifest.json limit_violations).")

    d.h(3, "Models, error sources and tolerances")
    items = "".join(f"<li><b>{_e(m)}</b> — {_e(MODEL_TEXT.get(m, ''))}</li>" for m in spec.models)
    d.add(f"<ul>{items}</ul>")
    if "indices" in f and models_coincide(f["indices"]):
        d.add('<div class="info">For this mechanism the models give identical indices (indices.csv): it is an open '
              "serial chain with no closure, so chain-sum and closed-loop coincide.</div>")
    tol = ctx.tolerances.to_frame()
    src = pd.DataFrame([(s.name, s.description, s.closed_loop or "same as chain-sum") for s in mech.sources],
                       columns=["source", "chain-sum: the source is", "closed-loop: physically perturbs"])
    d.table(tol.merge(src, on="source", how="left"), f"study file {spec.path} [tolerances]; mechanism definition "
            "(kinsens list)", "Every error source: its tolerance half-width t (mm or deg), distribution, standard "
            "deviation (same unit; k: t = kσ for normal tolerances), and what it perturbs in each model.")
    claimed = _claimed(ctx)
    how = ("the top sources of each unit group by ‖G‖ of the chain-sum model (\"auto\")" if spec.vital == "auto"
           else "given in the study file")
    d.p(f"Claimed vital set ({how}): <b>{_e(_list(claimed))}</b>; precision design reduces tolerances by a factor "
        f"{spec.reduce_factor:g}." + (f" Accuracy requirement for the design review: {spec.spec_mm:g} mm on the error "
                                       f"norm." if spec.spec_mm is not None else ""))

    d.h(3, "Sample sizes, seed, versions")
    cfg = getattr(ctx, "mc_config", None)
    rows = [("seed", spec.seed), ("study file", spec.path), ("study file sha256", spec.sha256),
            ("Monte-Carlo methods", ", ".join(spec.methods) or "none (deterministic study)")]
    if spec.methods and cfg is not None:
        rows += [("Saltelli base sample N", cfg.samples), ("bootstrap resamples", cfg.bootstrap),
                 ("confidence level", cfg.conf_level), ("Morris trajectories / levels",
                                                       f"{cfg.trajectories} / {cfg.morris_levels}"),
                 ("second-order Sobol", cfg.second_order), ("convergence sub-samples", cfg.convergence)]
        for m in spec.models:
            for where in ("workspace", "points"):
                res = ctx.results.get(("mc", m, where))
                if res is not None:
                    rows.append((f"machines per pose, {m} ({where})",
                                 ", ".join(f"{k}: {v}" for k, v in res.n_rows.items() if not k.startswith("_"))))
        mcd = [ctx.results[("design", m, "monte-carlo")] for m in spec.models
               if ("design", m, "monte-carlo") in ctx.results]
        if mcd:
            rows.append(("Monte-Carlo precision design: machines per scenario", mcd[0].n_samples))
        reduced = []
        if cfg.samples < spec.samples:
            reduced.append(f"N = {cfg.samples} instead of {spec.samples}")
        if cfg.bootstrap < spec.bootstrap:
            reduced.append(f"{cfg.bootstrap} bootstrap resamples instead of {spec.bootstrap}")
        if mcd and mcd[0].n_samples < spec.mc_samples:
            reduced.append(f"{mcd[0].n_samples} precision-design machines instead of {spec.mc_samples}")
        if reduced or getattr(ctx, "quick", False):
            how = "<code>--quick</code>" if getattr(ctx, "quick", False) else "<code>--samples</code>"
            d.add(f'<div class="info">Reduced run ({how}): {_e("; ".join(reduced) or "sample sizes capped")}. '
                  "Intervals are wider than in the full study.</div>")
    wall = _wall_text(ctx)
    if wall:
        rows.append(("wall time of the run", wall))
    versions, vsrc = None, "manifest.json (versions)"
    if manifest is not None:
        versions = manifest.get("versions")
    else:
        try:
            from kinsens.output import versions as _versions

            versions, vsrc = _versions(), "the running interpreter (manifest.json not yet written)"
        except Exception:  # pragma: no cover - defensive
            versions = None
    rows += [(f"version: {k}", v) for k, v in (versions or {}).items()]
    d.table(_text_values(rows), f"study file {spec.path} [analysis]; wall time: manifest.json total_time_s"
            + (f"; versions: {vsrc}" if versions else ""))


def _sec_indices(d: _Doc, ctx) -> None:
    f = ctx.frames
    d.h(2, SECTIONS[1], "s2")
    d.p("SI<sub>k</sub>(δP<sub>j</sub>) = Se<sub>j</sub> · J[k, j], with Se<sub>j</sub> the column norm over the norm "
        "of the sum of the columns of the source's unit group; G and VG are the workspace mean and variance of SI "
        "(paper eq. 23–24). SI is dimensionless for linear sources and in mm/rad for angular sources, so G is "
        "compared within each unit group only. Se normalises by a <i>signed</i> sum of columns, so it depends on the "
        "sign convention of every source: flipping the positive direction of one source changes Se, and so SI, G "
        "and VG, of every source of its unit group — a property of the paper's index, which the Monte-Carlo "
        "indices do not share (they see only the distribution of the error).")
    und = f.get("undefined")
    if und is not None and len(und):
        for r in und.itertuples():
            d.p(f"<b>{_e(r.model)}</b>, {_e(r.output_group)} outputs, {_e(r.source_group)} sources: Se is undefined at "
                f"{int(r.undefined_poses)} of {int(r.poses)} poses ({_e(r.reason)}); there SI is left out and G and "
                "VG are taken over the remaining poses (undefined.csv). Because the denominator is a signed sum, "
                "this depends on the sources' sign conventions too.")
    ind = f["indices"]
    for model in dict.fromkeys(ind["model"]):
        sub = ind[(ind["model"] == model) & (ind["direction"] == "norm")]
        parts = []
        for g, gs in sub.groupby("group", sort=False):
            a = gs["G"].abs()
            top = gs[a >= a.max() * (1 - 1e-9)]
            parts.append(f"{g}: {_e(_list(top['source']))} (‖G‖ = {_num(float(a.max()))})")
        d.p(f"<b>{_e(model)}</b> — largest ‖G‖ per unit group: {'; '.join(parts)} (indices.csv, direction norm).")
    for model, srcs in zero_columns(ind).items():
        d.p(f"<b>{_e(model)}</b>: {_e(_list(srcs))} have identically zero columns (G = VG = 0 in every direction, "
            "indices.csv).")
    d.figure("fig_G")
    d.figure("fig_VG")
    for model in ctx.spec.models:
        d.figure(f"fig_SI_map_{model}", FIGURE_TEXT["fig_SI_map"].format(model=model))
    if not ctx.workspace.is_map:
        d.p("The workspace is not a two-dimensional task-space grid, so no SI maps are drawn.")
    order = list(dict.fromkeys(ind["source"]))
    for val in ("G", "VG"):
        piv = ind.pivot_table(index=["source", "group"], columns=["model", "direction"], values=val, aggfunc="first",
                              sort=False)
        piv = piv.reindex(index=[(s, dict(zip(ind["source"], ind["group"]))[s]) for s in order])
        piv.columns = [f"{m} {dd}" for m, dd in piv.columns]
        d.table(piv.reset_index(), "indices.csv (pivoted)",
                f"{val} per source, model and direction ({'signed; ' if val == 'G' else ''}mm/mm or mm/rad"
                f"{'' if val == 'G' else ', squared'}).")


def _sec_mc(d: _Doc, ctx) -> None:
    f, mech, spec = ctx.frames, ctx.mechanism, ctx.spec
    d.h(2, SECTIONS[2], "s3")
    if "gsa" not in f:
        d.p("This study ran no Monte-Carlo methods (<code>[analysis] methods</code> is empty): the indices above are "
            "the deterministic ones only, and neither the linearity nor the intervals of the ranking are checked. "
            "Add <code>methods = [\"sobol\", \"morris\"]</code> to validate them.")
        return
    joint = _joint(mech)
    d.p(f"Every sampled machine is evaluated through the exact kinematics of each model at every workspace pose; "
        f"the same machines are used for every model. Indices of the joint output <code>{_e(joint)}</code> are the "
        f"multivariate (Gamboa) indices over the error components and the poses.")
    d.figure("fig_sobol")
    d.h(3, "Linearity check")
    err = f.get("errors")
    for model in spec.models:
        lin = _gsa_joint(ctx, model, "linear", "S1")
        if lin is None or not len(lin):
            continue
        tab = pd.DataFrame({"source": lin["source"].to_numpy(), "linear S1": lin["value"].to_numpy()})
        for idx in ("S1", "ST"):
            s = _gsa_joint(ctx, model, "sobol", idx)
            if s is not None and len(s):
                s = s.set_index("source").reindex(tab["source"])
                tab[f"Sobol {idx}"] = s["value"].to_numpy()
                tab[f"Sobol {idx} ±"] = s["conf"].to_numpy()
        if "Sobol S1" in tab:
            tab["Sobol S1 − linear"] = tab["Sobol S1"] - tab["linear S1"]
            dmax = _nanmax(np.abs(tab["Sobol S1 − linear"]))
            inside = int((np.abs(tab["Sobol S1 − linear"]) <= tab["Sobol S1 ±"] + 1e-12).sum())
            txt = (f"largest |Sobol S1 − linear| = {dmax:.3f}; {inside} of {len(tab)} sources lie within the "
                   f"bootstrap half-width (gsa.csv)")
        else:
            txt = "no Sobol indices in this study (gsa.csv)"
        if err is not None and len(err[err["model"] == model]):
            e = err[err["model"] == model]
            txt += (f"; the exact error departs from the linear prediction J δP by at most "
                    f"{100 * _nanmax(e['linearisation_rel']):.3g} % of its RMS and "
                    f"{_num(_nanmax(e['linearisation_max_mm']), 3)} mm at worst (errors.csv "
                    f"linearisation_rel, linearisation_max_mm)")
        d.p(f"<b>{_e(model)}</b>: {_e(txt)}. For a linear map the linear contribution equals Sobol S1 = ST.")
        d.table(tab, "gsa.csv", f"{model}: linearised variance contribution vs Sobol indices of the exact error, "
                                f"output {joint}, Gamboa aggregation over the workspace.", digits=3)
    if err is not None:
        rows = []
        for model, e in err.groupby("model", sort=False):
            rows.append({"model": model, "poses": len(e), "machines per pose": int(e["n_samples"].max()),
                         "failed machines (sum over poses)": int(e["n_failed"].sum()),
                         "poses with failures": int((e["n_failed"] > 0).sum()),
                         "mean error [mm] (mean over poses)": float(e["mean_mm"].mean()),
                         "P95 [mm] (max over poses)": float(e["p95_mm"].max()),
                         "linearisation_rel (max)": _nanmax(e["linearisation_rel"])})
        tab = pd.DataFrame(rows)
        nf = int(tab["failed machines (sum over poses)"].sum())
        d.p(("No sampled machine failed to assemble" if nf == 0 else
             f"{nf} machine evaluations failed to assemble (their poses get undefined indices and are left out of "
             f"the aggregates)") + " (errors.csv n_failed).")
        d.table(tab, "errors.csv (aggregated per model)", "Error statistics of the sampled machines.")
    d.figure("fig_error_histograms")
    d.figure("fig_dominant_source")
    d.figure("fig_morris")
    d.figure("fig_efast_delta")


def _sec_ranking(d: _Doc, ctx) -> None:
    f = ctx.frames
    d.h(2, SECTIONS[3], "s4")
    r = f.get("ranking")
    if r is None or not len(r):
        d.p("No ranking was computed.")
        return
    n_res = int(r["resolved"].astype(bool).sum())
    d.p(f"Every method ranks the sources of each model (1 = most important); {n_res} of {len(r)} ranked entries "
        f"are statistically resolved and {int(r['tied'].astype(bool).sum())} are tied (ranking.csv resolved, tied). "
        "Scores equal to one part per million of the largest score are ties (mirrored chains of a symmetric machine); "
        "a tie shares one place, and that place is resolved when no interval outside the tie overlaps it. "
        "rank_best – rank_worst is the rank interval the bootstrap half-widths allow (ranking.csv).")
    d.figure("fig_rank_chart")
    d.figure("fig_agreement")
    a = f.get("agreement")
    if a is not None and len(a):
        models = list(ctx.spec.models)
        ref = ("chain-sum" if "chain-sum" in models else models[0], "G_norm")
        sel = a[((a["model_a"] == ref[0]) & (a["method_a"] == ref[1])) | ((a["model_b"] == ref[0])
                                                                            & (a["method_b"] == ref[1]))]
        if len(sel):
            d.table(sel.reset_index(drop=True), "agreement.csv",
                    f"Agreement of the paper's index ({ref[0]} · {ref[1]}) with every other ranking; k = size of "
                    f"the claimed vital set.", digits=3)
        cross = a[(a["model_a"] != a["model_b"]) & (a["method_a"] == a["method_b"])]
        if len(cross):
            d.table(cross.reset_index(drop=True), "agreement.csv", "The same method on different models.", digits=3)
        d.table(a, "agreement.csv", "Every pair.", digits=3, details=f"All {len(a)} pairs of agreement.csv")
    piv = r.pivot_table(index="source", columns=["model", "method"], values="score", aggfunc="first", sort=False)
    piv = piv.reindex(index=list(dict.fromkeys(ctx.mechanism.source_names)))
    piv.columns = [f"{m} · {meth}" for m, meth in piv.columns]
    d.table(piv.reset_index(), "ranking.csv (score, pivoted)", "The score every method gives every source.",
            digits=3, details="Scores of every method (click to show)")


def _sec_verdict(d: _Doc, ctx) -> None:
    f, spec = ctx.frames, ctx.spec
    d.h(2, SECTIONS[4], "s5")
    claimed = _claimed(ctx)
    v = f.get("verdict")
    if v is None or not len(v):
        d.p("No verdict was computed.")
        return
    share = v["vital_share"].dropna() if "vital_share" in v else pd.Series(dtype=float)
    pct = f"{100 * float(share.iloc[0]):.0f} %" if len(share) else "90 %"
    d.p(f"Claimed vital set: <b>{_e(_list(claimed))}</b>. How a method chooses its own vital set depends on what its "
        "scores measure. The paper's G and VG mix units (mm/mm against mm/rad), so they are compared within each "
        "unit group: the top k<sub>g</sub> sources of every group g, with k<sub>g</sub> the number of claimed "
        "sources in g (rule <code>unit_group_top_k</code>). Every other method scores all sources on one scale "
        "(Sobol, eFAST and delta indices are shares of the error's variance or distribution, Morris μ* is in mm per "
        f"full tolerance range), so its vital set is chosen across all sources: the fewest sources, by decreasing "
        f"score, holding {pct} of the method's total score (rule <code>share</code>; vital_sets.csv). "
        "Every claimed source is then <i>confirmed</i> (surely in the method's vital set), <i>refuted</i> (surely "
        "out) or <i>unresolved</i> (the bootstrap intervals, or a tie at the boundary, allow both); a source the "
        "method puts in its set without being claimed is <i>added</i> (or unresolved). Surely in/out: still so with "
        "the source at the unfavourable end of its interval and every competitor at its favourable end.")
    items = []
    for model in spec.models:
        vr = _verdict_rows(ctx, model)
        if not vr:
            continue
        rows = dict(vr)
        k = int(vr[0][1].k)
        head = [f"the paper's own index {m} confirms {int(rows[m].n_confirmed)}" for m in PAPER_METHODS if m in rows]
        if MC_METHOD in rows:
            head.append(f"Sobol ST of the exact error confirms {int(rows[MC_METHOD].n_confirmed)}")
        sub = "".join(f"<li>{_e(m)}: {_e(_verdict_sentence(row, ctx, model, m))}.</li>"
                      for m, row in _verdict_rows(ctx, model, others=True))
        items.append(f"<li><b>{_e(model)}</b>: of the {k} claimed vital sources, {_e(', '.join(head))} "
                     f"(verdict.csv).<ul>{sub}</ul></li>")
    zc = zero_columns(f["indices"])
    for model, srcs in zc.items():
        hit = [s for s in srcs if s in claimed]
        why = {s.name: s.closed_loop for s in ctx.mechanism.sources}
        reason = "; ".join(dict.fromkeys(why[s] for s in srcs if why.get(s)))
        txt = (f"In the {model} model, {_list(srcs)} have identically zero columns (G = VG = 0 in every direction, "
               f"indices.csv)" + (f": {reason}" if reason else ""))
        if hit:
            txt += (f". {_list(hit)} belong to the claimed vital set: here the {model} model disagrees with the "
                    f"paper — tightening them cannot change the accuracy of this machine.")
        st = _gsa_joint(ctx, model, "sobol", "ST")
        if st is not None and len(st):
            vals = st.set_index("source")["value"].reindex(srcs)
            txt += f" Their Sobol ST is {_list(_num(float(x), 3) for x in vals)} (gsa.csv)."
        items.append(f"<li>{_e(txt)}</li>")
    if "precision_design" in f:
        items += [f"<li>{_md(s)} (precision_design.csv)</li>" for s in design_statements(f["precision_design"])]
    d.add(f"<ul>{''.join(items)}</ul>")
    d.table(v, "verdict.csv", "Verdict of every (model, method) on the claimed vital set; n_vital = size of the "
                              "method's own vital set; rule = how it was chosen.")
    vs = f.get("vital_sets")
    if vs is not None and len(vs):
        d.table(vs, "vital_sets.csv", "Every method's own vital set, source by source: share of the method's total "
                "score, running share, membership (in / out / unresolved) and verdict.", digits=3,
                details=f"All {len(vs)} rows of vital_sets.csv")


def _sec_design(d: _Doc, ctx) -> None:
    f = ctx.frames
    d.h(2, SECTIONS[5], "s6")
    design = f["precision_design"]
    d.p(f"Tolerances of the claimed vital set ({_e(_list(_claimed(ctx)))}), or of all the other sources, divided by "
        f"{ctx.spec.reduce_factor:g}; error averaged over the representative points. Deterministic: ‖J δP‖ with "
        "every source at +t (the paper's computation). Monte-Carlo: mean exact error of sampled machines.")
    d.add("<ul>" + "".join(f"<li>{_md(s)} (precision_design.csv)</li>" for s in design_statements(design)) + "</ul>")
    if ctx.mechanism.name == "par2" and "chain-sum" in ctx.spec.models:
        same, diffs = _paper_setting(ctx)
        rows = []
        for key, label in (("baseline_mm", "baseline mean error [mm]"),
                           ("vital_reduced_pct", "vital reduced: improvement [%]"),
                           ("nonvital_reduced_pct", "non-vital reduced: improvement [%]")):
            row = {"quantity": label, "paper Fig. 14 (chain-sum)": PAPER_FIG14[key]}
            for model in ctx.spec.models:
                r = _design_row(design, model, "deterministic")
                if r:
                    row[f"this study: {model}, deterministic"] = r[key]
            rows.append(row)
        d.table(pd.DataFrame(rows), "precision_design.csv; paper values from its Fig. 14",
                "The paper's published verification against this study." + (
                    "" if same else f" This study is not the paper's setting ({'; '.join(diffs)}), so the paper's "
                                    "numbers are not expected."))
    d.figure("fig_precision_design")
    d.figure("fig_points_deterministic")
    d.figure("fig_points_monte-carlo")
    d.table(design, "precision_design.csv")
    pts = f.get("points")
    if pts is not None and len(pts):
        piv = pts.pivot_table(index="point", columns=["model", "evaluation", "scenario"], values="error_mm",
                              aggfunc="first", sort=False)
        piv.columns = [f"{m} · {e} · {s}" for m, e, s in piv.columns]
        d.table(piv.reset_index(), "points.csv (error_mm, pivoted)", "Error at every representative point [mm].",
                digits=4, details="Error at every representative point (click to show)")


def _stack_rows(ctx) -> pd.DataFrame | None:
    """Per model: the stacks over the workspace (max over poses), from tolerance_stack.csv."""
    st = ctx.frames.get("tolerance_stack")
    if st is None or not len(st):
        return None
    rows = []
    for model, sub in st.groupby("model", sort=False):
        row = {"model": model,
               "worst case ‖JδP‖ max [mm]": float(sub["worst_case_norm_mm"].max()),
               "RSS max [mm]": float(sub["rss_norm_mm"].max()),
               "+t on every source, max [mm]": float(sub["plus_t_norm_mm"].max()),
               "Monte-Carlo P95 max [mm]": float(sub["mc_p95_mm"].max()),
               "Monte-Carlo max [mm]": float(sub["mc_max_mm"].max()),
               "worst case computed as": sub["worst_case_norm_kind"].iloc[0]}
        if ctx.spec.spec_mm is not None:
            row["spec [mm]"] = float(ctx.spec.spec_mm)
        rows.append(row)
    return pd.DataFrame(rows)


def _stack_sentence(r, spec_mm) -> str:
    txt = (f"{r['model']}: over the workspace the worst-case stack reaches {_num(r['worst case ‖JδP‖ max [mm]'], 3)} mm, "
           f"the RSS stack {_num(r['RSS max [mm]'], 3)} mm and the paper's +t sum {_num(r['+t on every source, max [mm]'], 3)} mm")
    if np.isfinite(r["Monte-Carlo P95 max [mm]"]):
        txt += (f"; the exact Monte-Carlo P95 is {_num(r['Monte-Carlo P95 max [mm]'], 3)} mm (largest sampled error "
                f"{_num(r['Monte-Carlo max [mm]'], 3)} mm)")
    if spec_mm is not None:
        over = [n for n, k in (("worst case", "worst case ‖JδP‖ max [mm]"), ("RSS", "RSS max [mm]"),
                               ("Monte-Carlo P95", "Monte-Carlo P95 max [mm]")) if np.isfinite(r[k]) and r[k] > spec_mm]
        txt += (f"; above the {spec_mm:g} mm spec: {_list(over)}" if over else f"; all within the {spec_mm:g} mm spec")
    return txt + " (tolerance_stack.csv)."


def _sec_stack(d: _Doc, ctx) -> None:
    tab = _stack_rows(ctx)
    if tab is None:
        return
    d.h(3, "Tolerance stack: worst case, RSS and Monte-Carlo")
    d.p("Three readings of the same tolerances at every workspace pose: the worst case (the largest linearised error "
        "norm over the tolerance box, every source at the end that hurts), the root-sum-square stack "
        "√Σ(J t)² (the classic statistical stack), and the exact error of the Monte-Carlo machines (P95). The paper's "
        "deterministic +t sum is one corner of the tolerance box: where it falls between the RSS and the worst case "
        "depends on the signs chosen for the errors.")
    items = "".join(f"<li>{_e(_stack_sentence(r, ctx.spec.spec_mm))}</li>" for _, r in tab.iterrows())
    d.add(f"<ul>{items}</ul>")
    d.table(tab, "tolerance_stack.csv (max over the workspace poses)", "Tolerance stacks per model.", digits=3)
    d.figure("fig_tolerance_stack")
    d.table(ctx.frames["tolerance_stack"], "tolerance_stack.csv", "Every pose.", digits=4,
            details=f"All {len(ctx.frames['tolerance_stack'])} rows of tolerance_stack.csv")


def _sec_review(d: _Doc, ctx) -> None:
    f, spec = ctx.frames, ctx.spec
    d.h(2, SECTIONS[6], "s7")
    _sec_stack(d, ctx)
    rev, con = f.get("design_review"), f.get("contributors")
    if rev is None or not len(rev):
        if spec.spec_mm is None:
            d.p("No accuracy requirement: set <code>[design] spec_mm</code> for a statistical design review.")
        else:
            d.p(f"The requirement {spec.spec_mm:g} mm needs the workspace Monte-Carlo run (<code>[analysis] methods"
                "</code> with \"sobol\" or \"morris\"); this study has none.")
        return
    rot = (f" and orientation error norm ≤ {spec.spec_arcsec:g} arcsec" if spec.spec_arcsec else "")
    d.p(f"Requirement: position error norm ≤ {spec.spec_mm:g} mm{rot}. For every pose, the probability that a sampled "
        "machine meets "
        f"it (p_meet) and the P95 of its error; the worst pose — here and in every figure — has the {WORST_POSE_RULE}.")
    rows, items = [], []
    for model, sub in rev.groupby("model", sort=False):
        w = sub[sub["worst"].astype(bool)].iloc[0]
        frac = float(con[con["model"] == model]["p_meet_all_poses"].iloc[0]) if con is not None else np.nan
        bounds = (f"{float(w['yield_lo']):.3f} – {float(w['yield_hi']):.3f}" if "yield_lo" in w else "")
        rows.append({"model": model, "spec_mm": float(w["spec_mm"]), "worst pose": w["pose"],
                     "p_meet at worst pose": float(w["p_meet"]),
                     f"yield bounds ({100 * spec.conf_level:g} %, Clopper–Pearson)": bounds,
                     "P95 at worst pose [mm]": float(w["p95_mm"]),
                     "P95 range over poses [mm]": f"{_num(sub['p95_mm'].min())} – {_num(sub['p95_mm'].max())}",
                     "mean p_meet": float(sub["p_meet"].mean()),
                     "machines meeting spec at every pose": frac})
        txt = (f"{model}: {100 * frac:.1f} % of the sampled machines meet the requirement at every pose "
               f"(contributors.csv p_meet_all_poses); worst pose {w['pose']} with p_meet = {float(w['p_meet']):.3f} "
               f"and P95 = {float(w['p95_mm']):.3f} mm (design_review.csv){least_likely_clause(sub, w)}")
        if con is not None:
            cs = con[con["model"] == model]
            key = "sobol_ST_norm" if "sobol_ST_norm" in cs else "linear"
            top = cs.assign(_k=-cs[key].to_numpy(dtype=float)).sort_values(["_k", "source"]).head(3)
            if key == "sobol_ST_norm":
                drv = ", ".join(f"{r.source} (ST {_pm(r.sobol_ST_norm, r.sobol_ST_norm_conf, 2)})"
                                for r in top.itertuples())
            else:
                drv = ", ".join(f"{r.source} (linear {r.linear:.2f})" for r in top.itertuples())
            txt += f"; the failures there are driven by {drv} (contributors.csv)"
        items.append(f"<li>{_e(txt)}.</li>")
    d.add(f"<ul>{''.join(items)}</ul>")
    d.table(pd.DataFrame(rows), "design_review.csv, contributors.csv", "Design review per model.", digits=3)
    res_line = _resolution_sentence(rev, spec.conf_level)
    if res_line:
        d.p(_e(res_line))
    cap = f.get("capability")
    if cap is not None and len(cap):
        d.p("Capability of the signed error per position direction (capability.csv; docs/allocation.md): Cpk "
            "assumes a normal error, the percentile Cpk (ISO 22514-2) uses the sample's own 0.135 % and 99.865 % "
            "points. The error norm is one-sided and not normal, so it has no Cpk.")
        d.table(_capability_rows(cap), "capability.csv (smallest over the workspace poses)",
                "Smallest capability per model and direction.", digits=3)
    d.figure("fig_p95_map")
    if not ctx.workspace.is_map:
        d.p("The workspace is not a two-dimensional grid, so no P95 map is drawn; the per-pose values are in "
            "design_review.csv.")
    d.figure("fig_tornado")
    if con is not None:
        d.table(con, "contributors.csv", "Every source at the worst pose of each model.", digits=3,
                details="Contributors at the worst pose (click to show)")
    d.table(rev, "design_review.csv", "Every pose.", digits=4, details=f"All {len(rev)} rows of design_review.csv")


def _resolution_sentence(rev, conf: float) -> str:
    """What the design review's sample can resolve: the rule of three on its independent machines."""
    from kinsens.compare.capability import resolvable_defect_rate

    if "n_machines" not in rev or not len(rev):
        return ""
    n = int(rev["n_machines"].min())
    r = resolvable_defect_rate(n, conf)
    return (f"The yield bounds come from {n} independent machines per pose (n_machines): even with no machine "
            f"out of spec among them, the defect rate would only be known to be below {r:.2g} ({1e6 * r:.0f} ppm, "
            f"≈ 3/N, the rule of three, at {100 * conf:g} %), so a smaller defect rate cannot be resolved by this "
            "study.")


def _capability_rows(cap: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for (model, o), sub in cap.groupby(["model", "direction"], sort=False):
        i = sub["cpk"].astype(float).idxmin()
        rows.append({"model": model, "direction": o, "spec [mm]": f"±{float(sub['spec_mm'].iloc[0]):g}",
                     "spec kind": sub["spec_kind"].iloc[0], "smallest Cpk": float(sub["cpk"].min()),
                     "at pose": sub.loc[i, "pose"], "smallest percentile Cpk": float(sub["cpk_percentile"].min())})
    return pd.DataFrame(rows)


def _nanmax(values) -> float:
    """The largest non-NaN value; NaN (no warning) where every value is NaN (every machine of a pose failed)."""
    a = np.asarray(values, dtype=float)
    return float(np.nanmax(a)) if (~np.isnan(a)).any() else float("nan")


def _shared_top(ctx, model: str, output: str, top1: str) -> list[str]:
    """The sources whose Sobol ST (gsa.csv, the full design, output ``output``) lies within the bootstrap
    intervals of ``top1``'s, the top source of the convergence study: [] where top1 leads beyond them."""
    sub = _gsa_joint(ctx, model, "sobol", "ST", output)
    if sub is None:
        return []
    sub = sub.set_index("source")
    if top1 not in sub.index:
        return []
    return sorted(s for s in overlapping(sub["value"], sub["conf"], top1) if s != top1)


def _sec_convergence(d: _Doc, ctx) -> None:
    f = ctx.frames
    d.h(2, SECTIONS[7], "s8")
    conv = f.get("convergence")
    if conv is None or not len(conv):
        d.p("No convergence study (it needs the Sobol method and <code>[analysis] convergence = true</code>).")
        return
    from kinsens.compare.convergence import convergence_output, convergence_stability

    out = convergence_output(conv)
    k = len(_claimed(ctx)) or None
    k = min(k, conv["source"].nunique()) if k else None
    stab = convergence_stability(conv, out, "ST", k)
    d.p(f"Workspace-aggregated Sobol indices recomputed on the first N/16 … N/2 rows of the same Saltelli design "
        f"(output <code>{_e(out)}</code>"
        + (", the joint components output is not in convergence.csv" if out == "norm" else "") + ").")
    items = [f"<li><b>{_e(m)}</b>: no Sobol index is defined at any N (a pose where a machine failed to assemble "
             "has NaN indices; see the assembly failures above), so there is no ranking to converge.</li>"
             for m in dict.fromkeys(conv["model"]) if m not in set(stab.get("model", ()))]
    for r in stab.itertuples():
        final = r.N_order_stable == r.N_max
        shared = _shared_top(ctx, r.model, out, r.top1)
        top = (f"the top source ({_e(r.top1)}) from N = {r.N_top1_stable}" if not shared else
               f"the top place is shared within the bootstrap intervals by {_e(', '.join([r.top1, *shared[:-1]]))} "
               f"and {_e(shared[-1])} "
               "(gsa.csv), so which of them leads is not resolved")
        items.append(f"<li><b>{_e(r.model)}</b>: the top-{r.k} set ({_e(r.topk)}) is unchanged from N = "
                     f"{r.N_topk_stable} on, {top}; the full order "
                     + (f"still changes at the last step (N = {r.N_max}) — the small indices are not resolved"
                        if final else f"from N = {r.N_order_stable}") + " (convergence.csv).</li>")
    d.add(f"<ul>{''.join(items)}</ul>")
    d.figure("fig_convergence")
    d.table(stab, "convergence.csv (derived)", f"Smallest N from which the ranking by Sobol ST ({out}) no longer "
                                               "changes up to the largest N.")


def _files(folder: Path, manifest: dict | None) -> list[str]:
    names = set(manifest.get("files", [])) if manifest else set()
    names |= {p.name for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")}
    names |= {"report.html", "summary.md"}
    return sorted(names)


def _render_html(ctx, folder: Path, manifest: dict | None, defer: bool = False) -> tuple[str, _Doc]:
    spec, mech = ctx.spec, ctx.mechanism
    d = _Doc(folder, dict(ctx.figure_files), defer)
    d.add(f"<h1>kinsens report: {_e(spec.name)}</h1>")
    d.p(f"{_e(mech.describe())} · models {_e(', '.join(spec.models))} · study file <code>{_e(spec.path)}</code> · "
        f"seed {spec.seed}", "sub")
    answer = _decision(ctx)
    if answer:
        d.add('<div class="decision" id="decision"><h3>The answer</h3><p>' + " ".join(_e(x) for x in answer)
              + "</p></div>")
    if mech.default_geometry_inferred:
        d.add(f'<div class="note">⚠ {_e(ctx.mechanism.geometry_note)}</div>')
    heads = _headlines(ctx)
    if heads:
        d.add('<div class="glance"><h3>At a glance</h3><ul>' + "".join(f"<li>{_e(h)}</li>" for h in heads)
              + "</ul></div>")
    d.add("<nav><b>Contents</b><ol>" + "".join(f'<li><a href="#s{i + 1}">{_e(s.split(". ", 1)[1])}</a></li>'
                                             for i, s in enumerate(report_sections(ctx)))
          + '<li><a href="#glossary">Glossary</a></li></ol></nav>')
    _sec_study(d, ctx, manifest)
    _sec_indices(d, ctx)
    _sec_mc(d, ctx)
    _sec_ranking(d, ctx)
    _sec_verdict(d, ctx)
    _sec_design(d, ctx)
    _sec_review(d, ctx)
    _sec_convergence(d, ctx)
    _sec_calibration(d, ctx)
    _sec_allocation(d, ctx)
    _sec_claims(d, ctx)
    _sec_robustness(d, ctx)
    d.h(2, "Glossary", "glossary")
    d.add('<dl class="glossary">' + "".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in GLOSSARY.items())
          + "</dl>")
    files = _files(folder, manifest)
    d.add("<footer><b>Files in this folder</b> (every table above is one of these CSVs): "
          + ", ".join(f'<a href="{_e(n)}">{_e(n)}</a>' for n in files)
          + f"<br>Generated by kinsens from <code>{_e(spec.path)}</code> (sha256 {_e(spec.sha256[:16])}…).</footer>")
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>kinsens report: {_e(spec.name)}</title><style>{CSS}</style></head>"
            f"<body><main>\n{d.html()}\n</main></body></html>\n")
    return page, d


# --------------------------------------------------------------------------- #
# summary.md
# --------------------------------------------------------------------------- #
def summary_text(ctx, folder: Path | None = None, manifest: dict | None = None) -> str:
    """The plain-text (markdown) summary: verdict and headline numbers."""
    spec, mech, f = ctx.spec, ctx.mechanism, ctx.frames
    L = [f"# kinsens study: {spec.name}", ""]
    answer = _decision(ctx)
    if answer:
        L += ["## The answer", "", " ".join(answer), ""]
    wall = _wall_text(ctx)
    L.append(f"Study file {spec.path} (sha256 {spec.sha256[:12]}…), seed {spec.seed}"
             + (f", wall time of the run {wall}." if wall else "."))
    L.append(f"Mechanism {mech.describe()}; models {', '.join(spec.models)}; methods "
             f"{', '.join(spec.methods) or 'none (deterministic only)'}.")
    if mech.default_geometry_inferred:
        L.append(f"**Geometry not published.** {ctx.mechanism.geometry_note}")
    cfg = getattr(ctx, "mc_config", None)
    if spec.methods and cfg is not None:
        L.append(f"Monte-Carlo: N = {cfg.samples}" + (f" (reduced from {spec.samples})" if cfg.samples < spec.samples
                                                       else "") + f", {cfg.bootstrap} bootstrap resamples.")
    claimed = _claimed(ctx)
    L += ["", f"## Precision design (claimed vital set {_list(claimed)}, factor {spec.reduce_factor:g}; "
              "precision_design.csv)", "",
          "| model | evaluation | baseline [mm] | vital reduced | others reduced |", "|---|---|---|---|---|"]
    design = f["precision_design"]
    for (model, ev), _ in design.groupby(["model", "evaluation"], sort=False):
        r = _design_row(design, model, ev)
        L.append(f"| {model} | {ev} | {r['baseline_mm']:.3f} | {_better(r['vital_reduced_pct'])} | "
                 f"{_better(r['nonvital_reduced_pct'])} |")
    if mech.name == "par2" and "chain-sum" in spec.models:
        r = _design_row(design, "chain-sum", "deterministic")
        same, diffs = _paper_setting(ctx)
        L.append("")
        L.append(f"Paper Fig. 14 (chain-sum, deterministic): {PAPER_FIG14['baseline_mm']} mm, "
                 f"{PAPER_FIG14['vital_reduced_pct']} % / {PAPER_FIG14['nonvital_reduced_pct']} % lower; this study: "
                 f"{r['baseline_mm']:.3f} mm, {r['vital_reduced_pct']:.1f} % / {r['nonvital_reduced_pct']:.1f} %"
                 + ("." if same else f" (not the paper's setting: {'; '.join(diffs)})."))
    if "gsa" in f:
        L += ["", f"## Top sources by Sobol ST (joint output {_joint(mech)}; gsa.csv)", ""]
        for model in spec.models:
            top = _top_sobol(ctx, model, max(3, min(len(claimed), 4)))
            if top:
                L.append(f"- {model}: " + ", ".join(f"{s} {_pm(v, c)}" for s, v, c in top))
            else:
                L.append(f"- {model}: no Sobol index is defined (machines fail to assemble; errors.csv n_failed)")
    L += ["", f"## Verdict on the claimed vital set ({_list(claimed)}; verdict.csv)", ""]
    for model in spec.models:
        for m, row in _verdict_rows(ctx, model, others=True):
            L.append(f"- {model} · {m}: {_verdict_sentence(row, ctx, model, m)}")
    for model, srcs in (zero_columns(f["indices"]).items() if "indices" in f else []):
        hit = [s for s in srcs if s in claimed]
        L.append(f"- {model}: {_list(srcs)} have identically zero columns (indices.csv)"
                 + (f" — the claimed vital {_list(hit)} cannot move the end-effector in this model." if hit else "."))
    und = f.get("undefined")
    for r in (und.itertuples() if und is not None else []):
        L.append(f"- {r.model}: Se of the {r.source_group} sources on the {r.output_group} outputs is undefined at "
                 f"{int(r.undefined_poses)} of {int(r.poses)} poses ({r.reason}); G and VG are taken over the rest "
                 "(undefined.csv). Se normalises by a signed sum of columns, so this, like SI, G and VG, depends "
                 "on the sources' sign conventions.")
    tab = _stack_rows(ctx)
    if tab is not None:
        L += ["", "## Tolerance stack (tolerance_stack.csv)", ""]
        L += [f"- {_stack_sentence(r, spec.spec_mm)}" for _, r in tab.iterrows()]
    c = f.get("contributors")
    if c is not None and len(c):
        rev = f["design_review"]
        req = f"{spec.spec_mm:g} mm" + (f" and {spec.spec_arcsec:g} arcsec" if spec.spec_arcsec else "")
        L += ["", f"## Design review (spec {req}; design_review.csv, contributors.csv)", ""]
        for model, sub in c.groupby("model", sort=False):
            w = rev[(rev["model"] == model) & rev["worst"].astype(bool)].iloc[0]
            cp = (f", {100 * spec.conf_level:g} % Clopper–Pearson {float(w['yield_lo']):.3f} – "
                  f"{float(w['yield_hi']):.3f}" if "yield_lo" in w else "")
            L.append(f"- {model}: {100 * float(sub['p_meet_all_poses'].iloc[0]):.1f} % of machines meet the spec at "
                     f"every pose; worst pose {w['pose']} (p_meet {float(w['p_meet']):.3f}{cp}, P95 "
                     f"{float(w['p95_mm']):.3f} mm){least_likely_clause(rev[rev['model'] == model], w)}.")
        res_line = _resolution_sentence(rev, spec.conf_level)
        if res_line:
            L.append(f"- {res_line}")
    if _has_allocation(ctx):
        L += ["", f"## {ALLOCATION_TITLE} (allocation.csv, allocation_whatif.csv, allocation_iterations.csv)", ""]
        L += [f"- {x}" for x in _allocation_lines(ctx)]
    if _has_calibration(ctx):
        L += ["", (f"## {CALIBRATION_SECTION.split('. ', 1)[1]} (identifiability.csv, calibration.csv, "
                   "calibration_verdict.csv)"), ""]
        L += [f"- {x}" for x in _cal_summary_lines(ctx)]
    L += _summary_extra(ctx)
    files = _files(folder, manifest) if folder is not None else []
    if files:
        L += ["", "## Files", "", ", ".join(files)]
    return "\n".join(L) + "\n"


def write_report(ctx, folder: Path) -> str:
    """Write ``report.html`` and ``summary.md`` into ``folder``; return the summary (markdown).

    Parameters
    ----------
    ctx : StudyResult
        A finished study: ``ctx.frames`` and ``ctx.figure_files`` as written into
        ``folder`` (``<key>.csv`` and the figure files).
    folder : Path
        The study folder. ``manifest.json`` is read for the versions when
        present.
    """
    return render_report(ctx, folder).finish()


class PendingReport:
    """``report.html`` and ``summary.md`` rendered but not written: :meth:`finish` fills in the figures still
    being drawn (``render_report(..., figures_pending=True)``) and the run's wall time, and writes both."""

    def __init__(self, ctx, folder: Path, page: str, text: str):
        self.ctx, self.folder, self.page, self.text = ctx, folder, page, text

    def finish(self) -> str:
        """Write the two files (the figures must be written by now); return the summary (markdown)."""
        import time

        ctx = self.ctx
        page = _embed(self.page, self.folder, dict(ctx.figure_files).values())
        if getattr(ctx, "total_time_s", None) is None and getattr(ctx, "t0", 0.0):
            # the run's wall time, measured now that everything but writing these two files is done; the
            # pipeline writes the same number into manifest.json (total_time_s)
            ctx.total_time_s = round(time.perf_counter() - ctx.t0, 3)
        wall = _wall_text(ctx)
        page, text = page.replace(_WALL, wall), self.text.replace(_WALL, wall)
        (self.folder / "report.html").write_text(page, encoding="utf-8")
        (self.folder / "summary.md").write_text(text, encoding="utf-8")
        return text


def render_report(ctx, folder: Path, *, figures_pending: bool = False) -> PendingReport:
    """Render ``report.html`` and ``summary.md`` of ``ctx`` for ``folder`` (:class:`PendingReport`).

    With ``figures_pending``, every figure of ``ctx.figure_files`` is shown whether or not it is written yet
    (the pipeline renders the report while the figures are drawn; ``manifest.json``, which lists them, is
    written first). Without, as :func:`write_report`: the figures present in ``folder`` are shown.
    """
    folder = Path(folder)
    man_path = folder / "manifest.json"
    manifest = json.loads(man_path.read_text()) if man_path.is_file() else None
    if manifest is not None and manifest.get("total_time_s") is not None:  # a written run: quote its time
        ctx.total_time_s = manifest["total_time_s"]
    page, _ = _render_html(ctx, folder, manifest, defer=figures_pending)
    if not figures_pending:  # the figures present now, as they are
        page = _embed(page, folder, dict(ctx.figure_files).values())
    text = summary_text(ctx, folder, manifest)
    return PendingReport(ctx, folder, page, text)


# --------------------------------------------------------------------------- #
# calibration (issue 10): identifiability, before/after, verdict
# --------------------------------------------------------------------------- #
#: the optional section of a study with a [calibration] table (numbered after the fixed SECTIONS, so that the
#: numbers and anchors of those stay the same in every report)
CALIBRATION_SECTION = "9. Calibration"
CALIBRATION_FRAMES = ("identifiability", "calibration_singular_values", "calibration", "calibration_verdict")
FIGURE_TEXT.update({
    "fig_calibration_spectrum": "Singular values of the scaled identification Jacobian W J S (rows divided by the "
                                "measurement noise, columns multiplied by the tolerance standard deviation), per "
                                "model, log scale; dashed: the rank threshold; dotted: the rank. A singular value of "
                                "1: a one-sigma error along that direction moves the measurements by one noise sigma.",
    "fig_calibration_errors": "Error norm of the simulated machines before calibration (dark) and the residual "
                              "after calibrating the base set (light), per output group: mean, RMS, P95 and max "
                              "over the workspace poses and machines (log scale; orientation in arcsec).",
    "fig_calibration_sweep": "RMS residual after calibration versus the number of measurement poses, one line per "
                             "measurement noise level (log-log); dotted: the RMS error before calibration.",
    "fig_calibration_gsa": "Total Sobol index (ST) of the error norm per source before (dark) and after "
                           "calibration (light), with the bootstrap half-widths, per output group; the measurement "
                           "noise is one input (its index is 0 before calibration). What is left after "
                           "calibration is what a calibration cannot see (calibration_gsa.csv).",
})
GLOSSARY.update({
    "yield, Clopper–Pearson bounds": "Yield: the share of sampled machines that meet the spec. Its Clopper–Pearson "
                                     "interval is the exact binomial confidence interval of that share from the "
                                     "number of independent machines; with none failing out of N, the defect rate is "
                                     "only known to be below about 3/N (the rule of three).",
    "Cpk": "Process capability of one signed error direction against ±spec: min(spec − μ, spec + μ) / 3σ (≥ 1.33 is "
           "the usual requirement); the percentile form replaces μ and 3σ by the median and half the P0.135–P99.865 "
           "span, with no normality assumed. The error norm is one-sided, so capability is given per direction.",
    "tolerance allocation": "The cheapest set of tolerances (cost a + b/t per source) that meets the spec, optimised "
                            "on the linearised model and verified by Monte-Carlo through the exact kinematics.",
    "claim (fig6-…)": "A qualitative statement of the paper about its Figs. 6–9, checked on each model (claims.csv).",
})


GLOSSARY.update({
    "identifiable / base set": "A calibration can estimate a set of independent combinations of the sources (the "
                               "rank of the scaled identification Jacobian); the base set is one choice of that "
                               "many sources (QR with column pivoting). A source outside it is redundant (a "
                               "combination of base sources), invisible (the measurement does not see it) or, "
                               "inside it, base-confounded (a representative of a combination).",
    "negligible / calibrate / tolerance": "The calibration verdict on a source: negligible = it does not move the "
                                          "evaluated outputs; calibrate = a calibration of the base set removes at "
                                          "least 99 % of its effect (even when the source is not identifiable on "
                                          "its own); tolerance = the measurement cannot see (all of) its effect, "
                                          "only manufacturing controls it.",
})
CAL_WORDS = {"negligible": "negligible (it does not move these outputs)",
             "calibrate": "removed by a calibration",
             "tolerance": "only a tolerance controls them"}
NOT_IDENTIFIABLE = ("redundant", "base-confounded", "invisible")


def report_sections(ctx) -> tuple:
    """The section headings of this study's report: :data:`SECTIONS`, and the calibration section when the
    study has a ``[calibration]`` table (its frames exist)."""
    secs = SECTIONS + ((CALIBRATION_SECTION,) if _has_calibration(ctx) else ())
    return secs + tuple(f"{len(secs) + i + 1}. {t}" for i, t in enumerate(_optional_sections(ctx)))


def _has_calibration(ctx) -> bool:
    return all(k in ctx.frames and len(ctx.frames[k]) for k in CALIBRATION_FRAMES)


def _cal_measurement(ctx) -> dict:
    """What was measured (the study's [calibration] table and calibration_singular_values.csv)."""
    cal = getattr(ctx.spec, "calibration", None) or {}
    measure = str(cal.get("measure", "pose"))
    poses = cal.get("poses", "workspace")
    ws = ctx.workspace
    if poses == "workspace":
        n, how = ws.n_poses, "the workspace poses"
    elif ctx.mechanism.task_space:
        n, how = min(int(poses), ws.n_poses), "drawn from the workspace nodes with the study seed"
    else:
        n, how = int(poses), "drawn in joint space within the limits with the study seed"
    return {"measure": "position" if measure == "point" else measure, "n_poses": n, "how": how,
            "noise_mm": float(cal.get("noise_mm", np.nan)), "noise_arcsec": float(cal.get("noise_arcsec", np.nan))}


def _cal_measure_text(m: dict, mech=None) -> str:
    groups = {g.name: g for g in (getattr(mech, "output_groups", None) or ())}
    pos = ", ".join(groups["position"].outputs) if "position" in groups else "x, y, z"
    what = (f"the position outputs {pos} (mm)" if m["measure"] == "position"
            else f"the full pose: position {pos} (mm) and orientation")
    noise = f"noise σ = {_num(m['noise_mm'])} mm" + (f" and {_num(m['noise_arcsec'])} arcsec"
                                                      if m["measure"] == "pose" else "")
    return f"{m['measure']} measurement ({what}) at {m['n_poses']} poses ({m['how']}), {noise}"


def _cal_groups(models, frame, cols) -> list[list[str]]:
    """Models whose rows of ``frame`` agree on ``cols`` (numbers within 1e-9 relative), grouped."""
    out: list[list[str]] = []
    for m in models:
        a = frame[frame["model"] == m][cols].reset_index(drop=True)
        for grp in out:
            b = frame[frame["model"] == grp[0]][cols].reset_index(drop=True)
            if a.shape == b.shape and all(
                    (np.allclose(a[c].to_numpy(dtype=float), b[c].to_numpy(dtype=float), rtol=1e-9, atol=0.0,
                                 equal_nan=True) if pd.api.types.is_numeric_dtype(a[c])
                     else (a[c].fillna("").astype(str) == b[c].fillna("").astype(str)).all()) for c in cols):
                grp.append(m)
                break
        else:
            out.append([m])
    return out


def _cal_rank(ctx, model: str) -> dict:
    """Rank, counts and spectrum facts of one model (calibration_singular_values.csv, identifiability.csv)."""
    sv = ctx.frames["calibration_singular_values"]
    sv = sv[sv["model"] == model].sort_values("index")
    in_rank = sv["in_rank"].astype(str).str.lower().isin(("true", "1")).to_numpy()
    s = sv["singular_value"].to_numpy(dtype=float)
    r = int(in_rank.sum())
    idf = ctx.frames["identifiability"]
    idf = idf[idf["model"] == model]
    status = idf["status"].astype(str)
    return {"rank": r, "n_sources": len(idf), "n_active": int((status != "fixed").sum()),
            "n_fixed": int((status == "fixed").sum()),
            "sv_max": float(s[0]) if len(s) else np.nan, "sv_min": float(s[r - 1]) if r else np.nan,
            "gap": float(s[r - 1] / s[r]) if 0 < r < len(s) and s[r] > 0 else np.inf,
            "counts": {k: int((status == k).sum()) for k in ("base", "base-confounded", "redundant", "invisible")}}


def _cal_theory(ctx, measure: str):
    """The complete-model count of a serial arm (kinsens.calibration.theory_count), or None."""
    if not isinstance(getattr(ctx.mechanism, "joint_types", None), str):
        return None
    try:
        from kinsens.calibration import theory_count

        return int(theory_count(ctx.mechanism, measure))
    except (TypeError, ValueError):
        return None


def _cal_confounded(idf: pd.DataFrame) -> dict:
    """{source: what it is confounded with} for every source that is not identifiable on its own
    (identifiability.csv equivalent_to; a base-confounded source: the redundant sources whose combination
    uses it)."""
    eq = dict(zip(idf["source"], idf["equivalent_to"].fillna("").astype(str)))
    out = {}
    for src, status in zip(idf["source"], idf["status"].astype(str)):
        if status == "redundant":
            out[src] = f"= {eq[src]}" if eq[src] else "a combination of base sources"
        elif status == "invisible":
            out[src] = "not seen by the measurement"
        elif status == "base-confounded":
            users = [s for s, txt in eq.items() if re.search(rf"\*{re.escape(src)}(\s|$)", txt)]
            out[src] = (f"confounded with {_list(users)}; in the base set as their representative" if users
                        else "in the base set as the representative of a combination")
    return out


def _cal_vital(ctx) -> tuple[list[str], list[str]]:
    """(claimed, found): the claimed vital set and the sources the reference method of the exact model puts
    in its own vital set without being claimed (vital_sets.csv)."""
    from kinsens.compare.decision import exact_model, reference_method

    claimed = _claimed(ctx)
    found: list[str] = []
    v, vs = ctx.frames.get("verdict"), ctx.frames.get("vital_sets")
    if v is not None and vs is not None and len(v):
        model = exact_model(ctx.spec.models)
        method = reference_method(v, model)
        if method is not None:
            sub = vs[(vs["model"] == model) & (vs["method"] == method) & (vs["membership"].astype(str) == "in")]
            found = [s for s in sub["source"] if s not in claimed]
    return claimed, found


def _cal_before_after(ctx) -> pd.DataFrame:
    """Per model and output group: before / after (calibration.csv), with the reduction of the RMS and P95."""
    cal = ctx.frames["calibration"]
    rows = []
    for (model, g), sub in cal.groupby(["model", "group"], sort=False):
        b = sub[sub["stage"] == "before"].iloc[0]
        a = sub[sub["stage"] == "after"].iloc[0]
        rows.append({"model": model, "group": g, "unit": b["unit"],
                     "mean before": float(b["mean"]), "mean after": float(a["mean"]),
                     "P95 before": float(b["p95"]), "P95 after": float(a["p95"]),
                     "max before": float(b["max"]), "max after": float(a["max"]),
                     "RMS removed [%]": 100 * (1 - float(a["rms"]) / float(b["rms"])) if float(b["rms"]) > 0
                     else np.nan})
    return pd.DataFrame(rows)


def _cal_value(v: float, unit: str) -> str:
    txt = f"{_num(v, 3)} {unit}"
    if unit == "rad" and np.isfinite(v):
        from kinsens.mechanisms.base import ARCSEC_PER_RAD

        txt += f" ({_num(v * ARCSEC_PER_RAD, 3)} arcsec)"
    return txt


def _cal_before_after_sentence(r) -> str:
    u = r["unit"]
    return (f"{r['model']}, {r['group']}: mean {_cal_value(r['mean before'], u)} before → "
            f"{_cal_value(r['mean after'], u)} after calibration, P95 {_cal_value(r['P95 before'], u)} → "
            f"{_cal_value(r['P95 after'], u)}, max {_cal_value(r['max before'], u)} → "
            f"{_cal_value(r['max after'], u)}; the calibration removes {_num(r['RMS removed [%]'], 3)} % of the RMS "
            f"error (calibration.csv)")


def _cal_verdict_words(ctx, model: str, group: str, sources) -> str:
    """The negligible / calibrate / tolerance verdict of ``sources`` in plain words (calibration_verdict.csv)."""
    v = ctx.frames["calibration_verdict"]
    sub = v[(v["model"] == model) & (v["group"] == group)].set_index("source")
    parts = []
    for word in ("calibrate", "tolerance", "negligible"):
        names = [s for s in sources if s in sub.index and sub.loc[s, "verdict"] == word]
        if not names:
            continue
        if word == "negligible":
            parts.append(f"{CAL_WORDS[word]}: {_list(names)}")
        else:
            shares = ", ".join(f"{s} ({_num(100 * float(sub.loc[s, 'removed']), 3)} %)" for s in names)
            parts.append(f"{CAL_WORDS[word]}: {shares}")
    return "; ".join(parts) if parts else "none of them has a verdict"


def _cal_summary_lines(ctx) -> list[str]:
    """The calibration facts as plain sentences (report section and summary.md)."""
    from kinsens.compare.decision import exact_model

    m = _cal_measurement(ctx)
    models = list(dict.fromkeys(ctx.frames["identifiability"]["model"]))
    theory = _cal_theory(ctx, m["measure"])
    lines = [f"Measurement: {_cal_measure_text(m, ctx.mechanism)}."]
    idf = ctx.frames["identifiability"]
    for grp in _cal_groups(models, idf, ["source", "status", "equivalent_to"]):
        r = _cal_rank(ctx, grp[0])
        txt = (f"{' = '.join(grp)}: {r['rank']} of the {r['n_active']} error sources are identifiable "
               f"(rank of the scaled identification Jacobian"
               + (f"; {r['n_fixed']} more are fixed by a zero tolerance" if r["n_fixed"] else "")
               + f"; largest singular value {_num(r['sv_max'], 3)}, smallest in the rank {_num(r['sv_min'], 3)}, "
               f"gap across the threshold {_num(r['gap'], 3)}; calibration_singular_values.csv)")
        if theory is not None:
            jt = ctx.mechanism.joint_types
            txt += (f"; the theory of a complete model of this {jt.upper().count('R')}R"
                    + (f"{jt.upper().count('P')}P" if jt.upper().count("P") else "")
                    + f" arm gives {theory} (4R + 2P + {6 if m['measure'] == 'pose' else 3}"
                    + (", a point off the last joint axis" if m["measure"] == "position" else "") + "): "
                    + ("equal" if theory == r["rank"] else
                       f"{abs(theory - r['rank'])} {'fewer' if r['rank'] < theory else 'more'} here"
                       + (" — the serial-dh model has no base or tool sources and is not complete "
                          "(docs/calibration.md)" if ctx.mechanism.name == "serial-dh" else "")))
        c = r["counts"]
        txt += (f". Not identifiable on its own: {c['redundant'] + c['base-confounded'] + c['invisible']} "
                f"({c['redundant']} redundant, {c['base-confounded']} base-confounded, {c['invisible']} invisible; "
                f"identifiability.csv)")
        lines.append(txt + ".")
    claimed, found = _cal_vital(ctx)
    conf = _cal_confounded(idf[idf["model"] == exact_model(models)])
    vit = [s for s in claimed + found if s in conf]
    if vit:
        lines.append("Vital sources that are not identifiable on their own: "
                     + "; ".join(f"{s} ({conf[s]})" for s in vit) + " (identifiability.csv equivalent_to).")
    elif claimed or found:
        lines.append("Every claimed or found vital source is identifiable on its own (identifiability.csv).")
    for _, r in _cal_before_after(ctx).iterrows():
        lines.append(_cal_before_after_sentence(r) + ".")
    model = exact_model(models)
    groups = list(dict.fromkeys(ctx.frames["calibration_verdict"]["group"]))
    for g in groups:
        if claimed:
            lines.append(f"Of the claimed vital set ({_list(claimed)}), {g} outputs, {model} model — "
                         f"{_cal_verdict_words(ctx, model, g, claimed)} (calibration_verdict.csv).")
        if found:
            lines.append(f"Of the sources found vital but not claimed, {g} outputs — "
                         f"{_cal_verdict_words(ctx, model, g, found)} (calibration_verdict.csv).")
        v = ctx.frames["calibration_verdict"]
        ref = v[(v["model"] == model) & (v["group"] == g)].set_index("source")["verdict"]
        for other in models:
            if other == model:
                continue
            ov = v[(v["model"] == other) & (v["group"] == g)].set_index("source")["verdict"]
            diff = [f"{s} ({ov[s]} instead of {ref[s]})" for s in claimed + found
                    if s in ov.index and s in ref.index and ov[s] != ref[s]]
            if diff:
                lines.append(f"On the {other} model the {g} verdict differs for {_list(diff)} "
                             "(calibration_verdict.csv).")
    return lines + _cal_gsa_lines(ctx)


def _cal_gsa_lines(ctx, top: int = 3) -> list[str]:
    """What still matters on a calibrated machine (calibration_gsa.csv), per output group of the exact model:
    the noise's and the largest sources' ST after calibration, and the residual ST of the sources by verdict."""
    from kinsens.compare.decision import exact_model

    g_all = ctx.frames.get("calibration_gsa")
    if g_all is None or not len(g_all):
        return []
    model = exact_model(list(dict.fromkeys(g_all["model"])))
    v = ctx.frames["calibration_verdict"]
    lines = []
    for g in dict.fromkeys(g_all["group"]):
        st = g_all[(g_all["model"] == model) & (g_all["group"] == g) & (g_all["index"] == "ST")]
        after = st[st["stage"] == "after"].set_index("source")
        before = st[st["stage"] == "before"].set_index("source")
        if after["value"].isna().all():
            lines.append(f"{model}, {g}: the Sobol indices of the residual are undefined (a machine of the design "
                         "cannot assemble; calibration_gsa.csv).")
            continue
        srcs = after.drop(index="noise").sort_values("value", ascending=False).head(top)
        fmt = lambda s, r: f"{s} {_num(r['value'], 3)} ± {_num(r['conf'], 2)}"  # noqa: E731
        verdict = v[(v["model"] == model) & (v["group"] == g)].set_index("source")["verdict"]
        by = {w: [s for s in verdict.index if verdict[s] == w] for w in ("calibrate", "tolerance")}
        txt = (f"What still matters on a calibrated machine ({model}, {g} error norm; calibration_gsa.csv): "
               f"the measurement noise has ST {_num(after.loc['noise', 'value'], 3)} ± "
               f"{_num(after.loc['noise', 'conf'], 2)} of the residual, the largest sources "
               + ", ".join(fmt(s, r) for s, r in srcs.iterrows()))
        for w, word in (("calibrate", "calibrated"), ("tolerance", "tolerance-only")):
            if by[w]:
                txt += (f"; the {len(by[w])} {word} sources hold {_num(after.loc[by[w], 'value'].sum(), 3)} of the "
                        f"residual's summed ST (before calibration {_num(before.loc[by[w], 'value'].sum(), 3)})")
        lines.append(txt + ".")
    return lines


def _cal_vital_table(ctx) -> pd.DataFrame:
    """Every claimed or found vital source: its status and, per model and group, verdict and removed share."""
    claimed, found = _cal_vital(ctx)
    idf, v = ctx.frames["identifiability"], ctx.frames["calibration_verdict"]
    models = list(dict.fromkeys(idf["model"]))
    rows = []
    for s in claimed + found:
        row = {"source": s, "vital": "claimed" if s in claimed else "found"}
        for m in models:
            st = idf[(idf["model"] == m) & (idf["source"] == s)]
            row[f"{m}: status"] = st["status"].iloc[0] if len(st) else "–"
            for g in dict.fromkeys(v["group"]):
                x = v[(v["model"] == m) & (v["group"] == g) & (v["source"] == s)]
                if len(x):
                    rem = float(x["removed"].iloc[0])
                    row[f"{m} · {g}"] = (x["verdict"].iloc[0] + (f" ({100 * rem:.1f} %)" if np.isfinite(rem)
                                                                 else ""))
        rows.append(row)
    return pd.DataFrame(rows)


def _cal_answer(ctx) -> str:
    """One sentence on the calibration for the answer paragraph (plain text, CSVs cited)."""
    from kinsens.compare.decision import exact_model

    if not _has_calibration(ctx):
        return ""
    m = _cal_measurement(ctx)
    models = list(dict.fromkeys(ctx.frames["identifiability"]["model"]))
    model = exact_model(models)
    r = _cal_rank(ctx, model)
    ba = _cal_before_after(ctx)
    pos = ba[(ba["model"] == model)]
    pos = pos[pos["unit"] == "mm"] if (pos["unit"] == "mm").any() else pos
    txt = (f"A {m['measure']} calibration at {m['n_poses']} poses identifies {r['rank']} of the {r['n_active']} "
           f"sources (identifiability.csv)")
    if len(pos):
        p = pos.iloc[0]
        txt += (f" and lowers the P95 {p['group']} error from {_cal_value(p['P95 before'], p['unit'])} to "
                f"{_cal_value(p['P95 after'], p['unit'])} (calibration.csv)")
    claimed = _claimed(ctx)
    if claimed and len(pos):
        v = ctx.frames["calibration_verdict"]
        sub = v[(v["model"] == model) & (v["group"] == pos.iloc[0]["group"])].set_index("source")
        by = {w: [s for s in claimed if s in sub.index and sub.loc[s, "verdict"] == w]
              for w in ("calibrate", "tolerance", "negligible")}
        bits = []
        if by["calibrate"]:
            bits.append(f"it removes the effect of {_list(by['calibrate'])}")
        if by["tolerance"]:
            bits.append(f"only a tolerance controls {_list(by['tolerance'])}")
        if by["negligible"]:
            bits.append(f"{_list(by['negligible'])} do not move the {pos.iloc[0]['group']} at all")
        if bits:
            txt += f"; of the claimed vital set, {'; '.join(bits)} (calibration_verdict.csv)"
    return txt + "."


def _sec_calibration(d: _Doc, ctx) -> None:
    if not _has_calibration(ctx):
        return
    f = ctx.frames
    d.h(2, CALIBRATION_SECTION, "s9")
    lines = _cal_summary_lines(ctx)
    d.p(f"Which error sources can a calibration identify, what is left of the error after calibrating, and which "
        f"vital sources a calibration removes (docs/calibration.md). {_e(lines[0])} The identification Jacobian "
        "stacks the error Jacobians of the measured outputs at the measurement poses; its rows are divided by the "
        "measurement noise and its columns multiplied by the tolerance standard deviations, so it is "
        "dimensionless.")
    d.add("<ul>" + "".join(f"<li>{_e(x)}</li>" for x in lines[1:]) + "</ul>")
    d.h(3, "Identifiability")
    d.figure("fig_calibration_spectrum")
    idf = f["identifiability"]
    models = list(dict.fromkeys(idf["model"]))
    for grp in _cal_groups(models, idf, ["source", "status", "equivalent_to"]):
        sub = idf[idf["model"] == grp[0]]
        conf = _cal_confounded(sub)
        tab = sub[sub["source"].isin(list(conf))][["source", "status"]].assign(
            confounded_with=[conf[s] for s in sub["source"] if s in conf])
        if len(tab):
            d.table(tab.reset_index(drop=True), "identifiability.csv",
                    f"{' = '.join(grp)}: the {len(tab)} sources that are not identifiable on their own and what "
                    "they are confounded with (a redundant source moves every measurement as the given combination "
                    "of base sources does).",
                    details=f"The {len(tab)} non-identifiable sources ({' = '.join(grp)}; click to show)")
    d.table(idf, "identifiability.csv", "Every source: status, base-set rank, scale (tolerance σ).",
            details=f"All {len(idf)} rows of identifiability.csv")
    d.h(3, "Before and after calibration")
    machines = {k[1]: r.dp.shape[0] for k, r in ctx.results.items()
                if k[0] == "calibration" and hasattr(r, "dp")}
    if machines:
        d.p(f"{_num(max(machines.values()))} simulated machines (tolerances sampled from the study seed) are "
            "measured with noise, the base set is identified by least squares, and the residual error against the "
            "calibrated model is evaluated at the workspace poses.")
    d.table(_cal_before_after(ctx), "calibration.csv", "Error norm before and after calibration per model and "
            "output group (over the workspace poses and machines).", digits=3)
    d.figure("fig_calibration_errors")
    if "calibration_sweep" in f:
        d.figure("fig_calibration_sweep")
        d.table(f["calibration_sweep"], "calibration_sweep.csv", "Residual per number of poses and noise.",
                digits=3, details=f"All {len(f['calibration_sweep'])} rows of calibration_sweep.csv")
    if "calibration_gsa" in f and len(f["calibration_gsa"]):
        d.h(3, "What still matters on a calibrated machine")
        d.p("The Sobol indices of the error left after calibration: one design whose inputs are the error sources "
            "and the measurement noise (one group of inputs: the noise of every measured coordinate at every "
            "measurement pose), every machine calibrated from its own noisy measurements; the indices of the error "
            "norm at every workspace pose are aggregated over the workspace by variance weighting, as the "
            "pre-calibration indices (docs/calibration.md §4). A source the calibration removes keeps only its "
            "share of the linearisation floor; a source the measurement cannot see keeps its effect.")
        d.figure("fig_calibration_gsa")
        gs = f["calibration_gsa"]
        d.table(gs, "calibration_gsa.csv", "Sobol indices before and after calibration.", digits=3,
                details=f"All {len(gs)} rows of calibration_gsa.csv")
    d.h(3, "Calibration verdict")
    d.p("Every claimed or found vital source is <i>negligible</i> (it does not move the evaluated outputs), "
        "<i>calibrate</i> (a calibration of the base set removes at least 99 % of its effect on the evaluated "
        "outputs, even when it is not identifiable on its own) or <i>tolerance</i> (the measurement cannot see "
        "its effect: only manufacturing controls it); the share in brackets is the part of its effect the "
        "calibration removes (linear, noise-free; calibration_verdict.csv removed).")
    tab = _cal_vital_table(ctx)
    if len(tab):
        d.table(tab, "calibration_verdict.csv, identifiability.csv, vital_sets.csv",
                "Claimed and found vital sources (found: in the vital set of the reference method on the exact "
                "model).")
    v = f["calibration_verdict"]
    d.table(v, "calibration_verdict.csv", "Every source.", details=f"All {len(v)} rows of calibration_verdict.csv")


# --------------------------------------------------------------------------- #
# tolerance allocation ([allocation], docs/allocation.md)
# --------------------------------------------------------------------------- #
ALLOCATION_TITLE = "Tolerance allocation: the cheapest tolerances that meet the spec"
ALLOCATION_FRAMES = ("allocation", "allocation_whatif", "allocation_iterations")


def _has_allocation(ctx) -> bool:
    return all(k in ctx.frames and len(ctx.frames[k]) for k in ALLOCATION_FRAMES)


def _target_text(spec) -> str:
    al = spec.allocation or {}
    if al.get("target") == "yield":
        return f"at least {100 * al['yield']:g} % of the machines meet {spec.spec_mm:g} mm at every workspace pose"
    return f"the P95 of the error norm is at most {spec.spec_mm:g} mm at every workspace pose"


def _allocation_lines(ctx) -> list[str]:
    """Plain sentences: the answer, cost before/after, the verified yield with its bounds, what moved."""
    f, spec = ctx.frames, ctx.spec
    res = next((v for k, v in ctx.results.items() if k[0] == "allocation"), None)
    w = f["allocation_whatif"].set_index("scenario")
    a = f["allocation"]
    model = a["model"].iloc[0]
    conf = f"{100 * spec.conf_level:g} %"
    al, ini = w.loc["allocated"], w.loc["initial"]
    n = int(spec.allocation["mc_samples"]) if not ctx.quick else min(int(spec.allocation["mc_samples"]), 512)
    status = res.status if res is not None else ("met" if bool(al["met"]) else "not met")
    out = []
    if bool(al["met"]):
        out.append(f"Target: {_target_text(spec)} ({model} model, {n} machines through the exact kinematics). The "
                   f"cheapest tolerances found meet it ({status}): cost {float(al['cost']):.4g} against "
                   f"{float(ini['cost']):.4g} for the study's tolerances "
                   f"({100 * (float(al['cost']) / float(ini['cost']) - 1):+.1f} %); verified yield "
                   f"{100 * float(al['yield']):.2f} % at the pose where it is lowest ({conf} Clopper–Pearson "
                   f"{100 * float(al['yield_lo']):.2f} – {100 * float(al['yield_hi']):.2f} %), "
                   f"{100 * float(al['yield_all_poses']):.2f} % of the machines meet the spec at every pose, largest "
                   f"P95 {float(al['p95_max_mm']):.3f} mm (allocation_whatif.csv)."
                   + (f" It is met on the point estimate only: the lower Clopper–Pearson bound "
                      f"{100 * float(al['yield_lo']):.2f} % is below the {100 * spec.allocation['yield']:g} % target, "
                      f"so the target is not shown at {conf} confidence on these {n} machines (raise mc_samples, or "
                      "aim above the target)."
                      if spec.allocation.get("target") == "yield" and float(al["yield_lo"]) < spec.allocation["yield"]
                      else ""))
    else:
        out.append(f"Target: {_target_text(spec)} ({model} model). NOT MET: {status}; the best set tried reaches a "
                   f"yield of {100 * float(al['yield']):.2f} % ({conf} Clopper–Pearson "
                   f"{100 * float(al['yield_lo']):.2f} – {100 * float(al['yield_hi']):.2f} %) at cost "
                   f"{float(al['cost']):.4g} (allocation_iterations.csv). Loosen the spec, widen min_factor, or "
                   "raise max_iterations.")
    out.append(f"The study's tolerances: yield {100 * float(ini['yield']):.2f} % ({conf} Clopper–Pearson "
               f"{100 * float(ini['yield_lo']):.2f} – {100 * float(ini['yield_hi']):.2f} %), "
               + ("meeting" if bool(ini["met"]) else "missing") + " the target.")
    act = a[a["bound"] != "fixed"]
    act = act.assign(_f=act["factor"].astype(float).round(6))  # equal factors: by source name
    tight = act[act["factor"] < 1].sort_values(["_f", "source"])
    loose = act[act["factor"] > 1].sort_values(["_f", "source"], ascending=[False, True])
    if len(tight):
        out.append("Tighten " + ", ".join(f"{r.source} to {r.tolerance_after:.3g} {r.unit} (×{r.factor:.2f})"
                                          for r in tight.itertuples()) + " (allocation.csv).")
    if len(loose):
        out.append("Loosen " + ", ".join(f"{r.source} to {r.tolerance_after:.3g} {r.unit} (×{r.factor:.2f}"
                                         + (", at max_factor" if r.bound == "upper" else "") + ")"
                                         for r in loose.itertuples()) + ".")
    if "uniform" in w.index and bool(w.loc["uniform", "met"]):
        u = w.loc["uniform"]
        saving = 100 * (1 - float(al["cost"]) / float(u["cost"]))
        out.append(f"Scaling every tolerance by the same factor ({float(u['factor']):.3f}) meets the target at cost "
                   f"{float(u['cost']):.4g}; the allocation costs {saving:.1f} % less.")
    top = f["allocation_whatif"]
    top = top[(top["scenario"] == "top_k") & top["met"].astype(bool)]
    if len(top):
        r = top.iloc[0]
        out.append(f"What-if: dividing the top {int(r['k'])} contributors ({r['sources']}) by "
                   f"{1 / float(r['factor']):g} meets the target at cost {float(r['cost']):.4g} (yield "
                   f"{100 * float(r['yield']):.2f} %).")
    it = f["allocation_iterations"]
    out.append(f"{len(it)} iteration(s) of optimising on the linearised model and verifying on the exact one "
               "(allocation_iterations.csv).")
    return out


def _sec_allocation(d: _Doc, ctx) -> None:
    if not _has_allocation(ctx):
        return
    heading, anchor = _heading(ctx, ALLOCATION_TITLE)
    d.h(2, heading, anchor)
    lines = _allocation_lines(ctx)
    d.p(_e(lines[0]))
    d.add("<ul>" + "".join(f"<li>{_e(x)}</li>" for x in lines[1:]) + "</ul>")
    d.p("Cost model a + b/t per source (t in mm or deg). Optimised on the linearised model (a normal approximation "
        "of the error quantile at every pose, a convex problem solved by SciPy's SLSQP), then verified by "
        "Monte-Carlo through the exact kinematics on machines drawn once from the study seed, and the linear limit "
        "corrected by the observed shortfall until the verification holds (docs/allocation.md).")
    d.figure("fig_allocation")
    f = ctx.frames
    cols = ["source", "unit", "tolerance_before", "tolerance_after", "factor", "bound", "cost_share_before",
            "cost_share_after", "contribution_before", "contribution_after"]
    a = f["allocation"]
    d.table(a[cols], "allocation.csv", "Tolerances, cost shares and linearised contributions at the worst pose of "
            f"the allocation's machines ({a['worst_pose_before'].iloc[0]} before, {a['worst_pose_after'].iloc[0]} "
            "after), before and after.", digits=3)
    d.table(f["allocation_whatif"].drop(columns=["model"]), "allocation_whatif.csv",
            "Every scenario verified on the same machines of the exact model.", digits=4)
    d.table(f["allocation_iterations"].drop(columns=["model"]), "allocation_iterations.csv",
            "The iterations.", digits=4, details="Iterations (click to show)")
# the paper's claims (claims.csv) and the robustness over geometries (robustness*.csv)
# --------------------------------------------------------------------------- #
#: optional sections, numbered after the fixed SECTIONS (and calibration) in this order when their frames exist
CLAIMS_TITLE = "The paper's claims about its Figs. 6–9"
ROBUSTNESS_TITLE = "Is the conclusion robust?"
GLOSSARY.update({
    "Clopper–Pearson interval": "The exact binomial confidence interval of a share k/n: the range of true shares "
                                "under which seeing k or more (k or fewer) successes in n is not too unlikely. It "
                                "is wide for a few geometries, as it should be.",
})


def _optional_sections(ctx) -> tuple:
    """The titles of the optional sections this report has, in the order of the page."""
    have = ((ALLOCATION_TITLE, _has_allocation(ctx)), (CLAIMS_TITLE, len(ctx.frames.get("claims", ())) > 0),
            (ROBUSTNESS_TITLE, len(ctx.frames.get("robustness_summary", ())) > 0))
    return tuple(t for t, ok in have if ok)


def _heading(ctx, title: str) -> tuple[str, str]:
    """(numbered heading, anchor) of an optional section, from its place in :func:`report_sections`."""
    secs = report_sections(ctx)
    i = next(k for k, s in enumerate(secs) if s.split(". ", 1)[1] == title)
    return secs[i], f"s{i + 1}"


def _claim_lines(ctx) -> list[str]:
    c = ctx.frames["claims"]
    out = []
    for cid, sub in c.groupby("claim", sort=False):
        first = sub.iloc[0]
        verdicts = "; ".join(f"{r.model}: {r.holds} ({r.reason})" for r in sub.itertuples())
        out.append(f"{cid} ({first['figure']}) — {first['statement']} {verdicts}.")
    return out


def _robustness_intro(ctx) -> str:
    rows, ro = ctx.frames["robustness"], ctx.spec.robustness
    sampled = rows[rows["kind"] == "sampled"]
    ranges = ", ".join(f"{k} {lo:g}–{hi:g}" for k, (lo, hi) in ro["ranges"].items())
    n = min(ro["samples"], ctx.mc_config.samples) if ctx.mc_config else ro["samples"]
    why = ("The geometry of this study is inferred, not published, so each" if ctx.mechanism.geometry_inferred
           else "Each")
    s = (f"{why} headline conclusion is checked again at {len(sampled)} geometries drawn uniformly from the ranges {ranges} (study seed, "
         f"robustness slot); each is the whole study rerun on the rebuilt mechanism at N = {n} (Sobol only; "
         f"{max(16, n)} machines per precision-design scenario). "
         f"{int((sampled['status'] == 'ok').sum())} of them ran")
    failed = int((sampled["status"] == "failed").sum())
    s += f", {failed} could not be built or reach the workspace (robustness.csv, note)" if failed else ""
    tol = ro["fig14_tolerance"]
    if tol is not None:
        rep = rows[(rows["kind"] != "nominal") & (rows["status"] == "ok") & (rows["reproduces_fig14"] == "yes")]
        extra = rows[rows["kind"] == "fig14"]
        s += (f". {len(rep)} geometries reproduce the paper's Fig. 14 within ±{100 * tol:g} % of each number"
              + (f" ({int((extra['status'] == 'ok').sum())} of them found among {len(extra)} further draws, of which "
                 "only those reproducing Fig. 14 were run)" if len(extra) else ""))
    return s + ". The nominal row of robustness.csv is the study's own geometry at these reduced settings."


def _robustness_lines(ctx) -> list[str]:
    summ = ctx.frames["robustness_summary"]
    conf = f"{100 * ctx.spec.conf_level:g} %"
    out = []
    for cid, sub in summ.groupby("conclusion", sort=False):
        first = sub.iloc[0]
        parts = []
        for r in sub.itertuples():
            where = "sampled geometries" if r.set == "neighbourhood" else "geometries reproducing Fig. 14"
            if r.geometries:
                parts.append(f"holds at {r.holds} of {r.geometries} {where} ({100 * r.share:.0f} %, {conf} interval "
                             f"{100 * r.share_low:.0f}–{100 * r.share_high:.0f} %)")
            else:
                parts.append(f"does not apply at any of the {where}")
        out.append(f"{cid} — {first['statement']} At this study's own geometry and settings: {first['nominal']}; it "
                   + "; it ".join(parts) + ".")
    return out


def _sec_claims(d: _Doc, ctx) -> None:
    if CLAIMS_TITLE not in _optional_sections(ctx):
        return
    heading, anchor = _heading(ctx, CLAIMS_TITLE)
    d.h(2, heading, anchor)
    d.p("The paper reads its bar charts of G (Figs. 6, 7) and VG (Figs. 8, 9) over the workspace and states what they "
        "show. Each statement is restated here in our words, with an ID, and checked on the indices of every model "
        "(indices.csv): a cancellation to within 1e-6 of the larger value, a zero to within 1e-6 of the group's "
        "largest, a \"largest\" as every named source above every other source of its unit group.")
    d.add("<ul>" + "".join(f"<li>{_e(x)}</li>" for x in _claim_lines(ctx)) + "</ul>")
    c = ctx.frames["claims"]
    d.table(c[["claim", "figure", "model", "quantity", "holds", "measured"]], "claims.csv",
            "Every claim on every model; the reasons in numbers are in the list above and in claims.csv.")


def _sec_robustness(d: _Doc, ctx) -> None:
    if ROBUSTNESS_TITLE not in _optional_sections(ctx):
        return
    heading, anchor = _heading(ctx, ROBUSTNESS_TITLE)
    d.h(2, heading, anchor)
    d.p(_e(_robustness_intro(ctx)))
    d.add("<ul>" + "".join(f"<li>{_e(x)}</li>" for x in _robustness_lines(ctx)) + "</ul>")
    d.table(ctx.frames["robustness_summary"].drop(columns="statement"), "robustness_summary.csv",
            "How often each conclusion holds, per set of geometries (share with its Clopper–Pearson interval).",
            digits=3)
    rows = ctx.frames["robustness"]
    d.table(rows, "robustness.csv", "One row per geometry.", digits=4,
            details=f"All {len(rows)} rows of robustness.csv")


def _summary_extra(ctx) -> list[str]:
    """summary.md's lines of the optional claims and robustness sections."""
    L = []
    opt = _optional_sections(ctx)
    if CLAIMS_TITLE in opt:
        L += ["", f"## {CLAIMS_TITLE} (claims.csv)", ""] + [f"- {x}" for x in _claim_lines(ctx)]
    if ROBUSTNESS_TITLE in opt:
        L += ["", f"## {ROBUSTNESS_TITLE} (robustness.csv, robustness_summary.csv)", "", _robustness_intro(ctx), ""]
        L += [f"- {x}" for x in _robustness_lines(ctx)]
    return L

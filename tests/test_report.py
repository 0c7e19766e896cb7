"""report.html / summary.md (issue 4) and the ranking, design-review and convergence figures."""

import base64
import io
import re
import shutil
import subprocess

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from kinsens.pipeline import run_study
from kinsens.compare.convergence import convergence_stability
from kinsens.report import figures as plotting
from kinsens.report.html import GEOMETRY_NOTE, SECTIONS, _html_table, write_report
from kinsens.study.spec import load_study

ARM_STUDY = """
[study]
name = "arm"
seed = 7

[mechanism]
type = "serial-dh"
preset = "puma560"

[workspace]
samples = 6

[points]
samples = 4

[tolerances]
linear = 0.05
angular = 0.02

[analysis]
models = ["chain-sum", "closed-loop"]
methods = ["sobol"]
samples = 64
bootstrap = 10

[design]
vital = "auto"
reduce_factor = 10
spec_mm = 0.5
mc_samples = 64
"""

IMG = re.compile(r"<img\b[^>]*>")
SRC = re.compile(r'src="([^"]*)"')


def _study(tmp_path_factory, name, text, figures=True):
    d = tmp_path_factory.mktemp(name)
    p = d / f"{name}.toml"
    p.write_text(text)
    ctx = run_study(load_study(p), out=d / "out", quick=True, n_jobs=1, figures=figures)
    summary = write_report(ctx, ctx.out)
    return ctx, summary


@pytest.fixture(scope="module")
def mc(mc_cli):
    # `kinsens run --quick --n-jobs 1` of test_cli.MC_STUDY (conftest: shared with the CLI and progress tests)
    return mc_cli.ctx, write_report(mc_cli.ctx, mc_cli.out)


@pytest.fixture(scope="module")
def det(example_cli):
    # `kinsens run --quiet` of test_study.EXAMPLE, deterministic only (conftest: shared with the CLI tests)
    return example_cli.ctx, write_report(example_cli.ctx, example_cli.out)


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    # tables only (the figures are the slow part); the report must cope with missing figures too
    return _study(tmp_path_factory, "arm", ARM_STUDY, figures=False)


def _html(ctx):
    return (ctx.out / "report.html").read_text(encoding="utf-8")


def _images(page):
    """(alt, decoded RGBA array) of every embedded image."""
    out = []
    for tag in IMG.findall(page):
        src = SRC.search(tag).group(1)
        assert src.startswith("data:image/png;base64,"), tag[:80]
        alt = re.search(r'alt="([^"]*)"', tag).group(1)
        out.append((alt, mpimg.imread(io.BytesIO(base64.b64decode(src.split(",", 1)[1])), format="png")))
    return out


def _check_self_contained(page):
    assert page.startswith("<!DOCTYPE html>")
    for bad in ('src="http', "src='http", 'href="http', "href='http", "<link", "<script", "url(http", "@import"):
        assert bad not in page, bad


def test_mc_report_sections_figures_and_sources(mc):
    ctx, _ = mc
    page = _html(ctx)
    _check_self_contained(page)
    for heading in SECTIONS:
        assert f">{heading}</h2>" in page, heading
    assert GEOMETRY_NOTE in page
    # every figure of the study is embedded, as a PNG data URI
    imgs = _images(page)
    assert {alt for alt, _ in imgs} == set(ctx.figure_files)
    for key in ("fig_rank_chart", "fig_agreement", "fig_tornado", "fig_p95_map", "fig_convergence",
                "fig_tolerance_stack"):
        assert key in ctx.figure_files and (ctx.out / ctx.figure_files[key]).is_file(), key
    # every CSV named in a caption exists in the folder and is one of the study's frames
    cited = set()
    for cap in re.findall(r"<figcaption>(.*?)</figcaption>", page, flags=re.S):
        if "Source:" in cap:
            cited |= set(re.findall(r"[\w.-]+\.csv", cap.split("Source:", 1)[1]))
    assert {"indices.csv", "gsa.csv", "errors.csv", "ranking.csv", "agreement.csv", "verdict.csv",
            "precision_design.csv", "points.csv", "design_review.csv", "contributors.csv",
            "convergence.csv"} <= cited
    for name in cited:
        assert (ctx.out / name).is_file(), name
        assert name[:-4] in ctx.frames, name
    # the closed-loop disagreement is stated plainly
    assert "phi21, phi22 have identically zero columns" in page
    assert "Saltelli base sample N" in page


def test_embedded_images_decode(mc):
    ctx, _ = mc
    for alt, img in _images(_html(ctx)):
        assert img.shape[0] > 150 and img.shape[1] > 300, alt
        assert float(np.std(img[..., :3])) > 0.02, alt  # not blank


def test_summary_verdict_and_numbers_trace_to_csvs(mc):
    ctx, summary = mc
    assert (ctx.out / "summary.md").read_text(encoding="utf-8") == summary
    lines = summary.splitlines()
    assert 20 <= len(lines) <= 80  # concise: the answer, the tables, one line per claim of the paper
    assert "## Verdict" in summary and "G_norm: confirmed" in summary and "sobol_ST: confirmed" in summary
    # one vocabulary: the words of verdict.csv, never "adds" / "missed"
    assert " adds " not in summary and "missed" not in summary
    assert GEOMETRY_NOTE in summary
    design = pd.read_csv(ctx.out / "precision_design.csv")
    base = design[(design["model"] == "chain-sum") & (design["evaluation"] == "deterministic")
                  & (design["scenario"] == "baseline")]["mean_error_mm"].iloc[0]
    assert f"| chain-sum | deterministic | {base:.3f} |" in summary
    verdict = pd.read_csv(ctx.out / "verdict.csv").set_index(["model", "method"])
    row = verdict.loc[("closed-loop", "G_norm")]
    assert f"closed-loop · G_norm: confirmed {row['n_confirmed']} of {row['k']}" in summary
    # every Monte-Carlo method's verdict is listed, Morris too, not only the reference method's
    for (model, method), r in verdict.iterrows():
        if method in ("sobol_ST", "sobol_ST_norm", "morris", "efast_ST", "delta"):
            assert f"{model} · {method}: confirmed {r['n_confirmed']} of {r['k']}" in summary, (model, method)
    contrib = pd.read_csv(ctx.out / "contributors.csv")
    frac = contrib[contrib["model"] == "chain-sum"]["p_meet_all_poses"].iloc[0]
    assert f"{100 * frac:.1f} % of machines meet the spec" in summary
    assert "report.html" in summary and "ranking.csv" in summary


def test_deterministic_only_study_has_a_report(det):
    ctx, summary = det
    assert "gsa" not in ctx.frames
    page = _html(ctx)
    _check_self_contained(page)
    for heading in SECTIONS:
        assert f">{heading}</h2>" in page, heading
    assert "ran no Monte-Carlo methods" in page and "No accuracy requirement" in page
    assert "No convergence study" in page
    assert {alt for alt, _ in _images(page)} == set(ctx.figure_files)
    assert "fig_rank_chart" in ctx.figure_files and "fig_convergence" not in ctx.figure_files
    assert "## Verdict" in summary and "Sobol" not in summary


def test_joint_space_arm_has_a_report(arm):
    ctx, summary = arm
    assert ctx.workspace.grid_shape is None
    page = _html(ctx)
    _check_self_contained(page)
    for heading in SECTIONS:
        assert f">{heading}</h2>" in page, heading
    assert ctx.figure_files == {} and "<img" not in page
    assert "no P95 map is drawn" in page
    figs = plotting.report_figures(ctx)  # no rectangular grid: no P95 map, the rest is drawn
    assert set(figs) == {"fig_rank_chart", "fig_agreement", "fig_tornado", "fig_convergence", "fig_tolerance_stack"}
    assert "models give identical indices" in page
    assert GEOMETRY_NOTE not in page
    assert "## Design review" in summary


def test_tables_escape_text():
    html = _html_table(pd.DataFrame({"a": ["<b>x</b> & y"], "b": [1.23456789], "c": [np.nan]}))
    assert "&lt;b&gt;x&lt;/b&gt; &amp; y" in html and "<b>" not in html
    assert '<td class="n">1.235</td>' in html and '<td class="n">–</td>' in html


def test_convergence_stability_hand_made():
    rows = []
    for n, vals in ((16, (0.1, 0.5, 0.4)), (32, (0.5, 0.3, 0.2)), (64, (0.6, 0.3, 0.1))):
        rows += [("m", n, "norm", s, "ST", v) for s, v in zip("abc", vals)]
    conv = pd.DataFrame(rows, columns=["model", "N", "output", "source", "index", "value"])
    st = convergence_stability(conv, k=2).iloc[0]
    assert st["output"] == "norm" and st["top1"] == "a" and st["topk"] == "a, b"
    assert (st["N_top1_stable"], st["N_topk_stable"], st["N_order_stable"], st["N_max"]) == (32, 32, 32, 64)
    fig = plotting.convergence_plot(conv, k=2)
    assert fig.axes[0].get_xscale() == "log"


def test_tornado_without_sobol_and_p95_map_needs_grid(mc):
    ctx, _ = mc
    lin = ctx.frames["contributors"][["model", "pose", "source", "group", "linear", "p_meet_all_poses"]]
    assert len(plotting.tornado(lin).axes) == len(ctx.spec.models)
    from dataclasses import replace

    with pytest.raises(ValueError, match="two-dimensional workspace grid"):
        plotting.p95_map(ctx.frames["design_review"], replace(ctx.workspace, grid_shape=None))


def _browser():
    return shutil.which("chromium") or shutil.which("chromium-browser")


def test_report_renders_in_headless_chromium(mc, tmp_path):
    browser = _browser()
    if browser is None:
        pytest.skip("no browser installed")
    ctx, _ = mc
    shot = tmp_path / "shot.png"
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1280,4000", f"--screenshot={shot}",
           (ctx.out / "report.html").resolve().as_uri()]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert shot.is_file(), r.stderr[-2000:]
    img = mpimg.imread(shot)
    assert img.shape[0] >= 3000 and img.shape[1] >= 1200
    rgb = img[..., :3]
    assert float(rgb.std()) > 0.05  # not a blank page
    # rendered content (text, tables, the coloured note and headings) reaches well down the page
    rows = np.flatnonzero(np.abs(rgb - rgb[-1:, :, :]).sum(axis=(1, 2)) > 0)
    assert rows.size and rows.max() > 3000
    assert (rgb.std(axis=2) > 0.1).any(axis=1).sum() > 50  # coloured rows: the geometry note, headings, links


MEASURE = """<script>
window.addEventListener("load", () => {
  const box = e => { const r = e.getBoundingClientRect(); return {top: r.top, bottom: r.bottom, width: r.width}; };
  const out = {viewport: [window.innerWidth, window.innerHeight],
               decision: box(document.getElementById("decision")),
               first: document.querySelector("main").firstElementChild.tagName,
               images: [...document.images].map(i => ({alt: i.alt, natural: i.naturalWidth, ...box(i)}))};
  const pre = document.createElement("pre"); pre.id = "kinsens-measure"; pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>"""


def test_first_screen_holds_the_answer_and_figures_show_at_their_size(mc, tmp_path):
    """Laid out by headless Chromium at 1280 x 800: the answer paragraph lies wholly on the first screen, and
    every figure is displayed at its figure size (half its pixels), the scale the text-size test assumes."""
    import json

    browser = _browser()
    if browser is None:
        pytest.skip("no browser installed")
    ctx, _ = mc
    page = _html(ctx).replace("</body>", MEASURE + "</body>")  # a measuring copy; the report has no script
    probe = tmp_path / "probe.html"
    probe.write_text(page, encoding="utf-8")
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-sync",
           "--disable-background-networking", "--disable-component-update", f"--user-data-dir={tmp_path / 'p'}",
           "--window-size=1280,800", "--virtual-time-budget=10000", "--dump-dom", probe.resolve().as_uri()]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    m = re.search(r'<pre id="kinsens-measure">(.*?)</pre>', r.stdout, flags=re.S)
    assert m, r.stderr[-2000:]
    facts = json.loads(html_unescape(m.group(1)))
    assert facts["viewport"][1] <= 800
    d = facts["decision"]
    assert 0 <= d["top"] < d["bottom"] <= facts["viewport"][1], d
    assert len(facts["images"]) == len(ctx.figure_files)
    for im in facts["images"]:
        assert abs(im["width"] - im["natural"] / 2) <= 1.0, im  # displayed at the figure's own size


def html_unescape(text):
    import html

    return html.unescape(text)


def test_worst_pose_one_definition():
    from kinsens.compare.worst import worst_index

    assert worst_index([0.5, 0.9, 0.7]) == 1
    # ties on P95: lowest p_meet, then pose name
    assert worst_index([0.9, 0.9, 0.1], p_meet=[0.99, 0.95, 0.5]) == 1
    assert worst_index([0.9, 0.9], p_meet=[0.9, 0.9], labels=["b", "a"]) == 1
    assert worst_index([np.nan, 0.2, np.nan]) == 1
    with pytest.raises(ValueError, match="non-empty 1-D"):
        worst_index([])


def test_worst_pose_is_the_largest_p95_everywhere(mc):
    ctx, summary = mc
    rev = ctx.frames["design_review"]
    for model, sub in rev.groupby("model"):
        w = sub[sub["worst"].astype(bool)]
        assert len(w) == 1
        assert float(w["p95_mm"].iloc[0]) == pytest.approx(float(sub["p95_mm"].max()), rel=1e-12)
        con = ctx.frames["contributors"]
        assert set(con[con["model"] == model]["pose"]) == {w["pose"].iloc[0]}
        assert f"worst pose {w['pose'].iloc[0]}" in summary
    # the histogram's worst representative point: largest P95 of the Monte-Carlo design
    res = ctx.results[("design", "chain-sum", "monte-carlo")]
    fig = plotting.error_histograms([res], spec_mm=0.5)
    p = int(np.argmax(res.p95["baseline"]))
    assert "largest P95" in fig.axes[1].get_title() and res.labels[p] in fig.axes[1].get_title()
    assert any("spec 0.5 mm" in t.get_text() for t in fig.axes[1].get_legend().get_texts())
    del fig


def test_tornado_axis_is_true(mc):
    ctx, _ = mc
    con = ctx.frames["contributors"]
    fig = plotting.tornado(con)
    for a, (model, sub) in zip(fig.axes, con.groupby("model", sort=False)):
        assert "share of the error variance" != a.get_xlabel()
        assert "not additive" in a.get_xlabel()
        texts = [t.get_text() for t in a.get_legend().get_texts()]
        total = float(sub["sobol_ST_norm"].sum())
        assert any(f"sum {total:.2f}, not a share" in t for t in texts), texts
    del fig


def test_answer_first_in_report_and_summary(mc, det):
    ctx, summary = mc
    page = _html(ctx)
    i = page.index('<div class="decision"')
    assert i < page.index("<h2") and i < page.index("At a glance") and i < page.index('class="note"')
    para = re.search(r'<div class="decision".*?<p>(.*?)</p>', page, flags=re.DOTALL).group(1)
    assert "tighten the tolerances of" in para and "Monte-Carlo precision design" in para
    assert "depends on the signs" in para and "claimed vital set" in para
    lines = summary.splitlines()
    assert lines[2] == "## The answer" and lines[4].startswith("On the exact machine (closed-loop model)")
    # built from the frames: the held share is the one of vital_sets.csv
    vs = pd.read_csv(ctx.out / "vital_sets.csv")
    ref = vs[(vs["model"] == "closed-loop") & (vs["method"] == "sobol_ST") & vs["in_set"]]
    assert f"which hold {100 * ref['share'].sum():.0f} %" in lines[4]
    # the deterministic-only study answers too, without bootstrap claims
    _, dsum = det
    assert "## The answer" in dsum and "no Monte-Carlo method" in dsum


def test_tolerance_stack_in_report(mc):
    ctx, summary = mc
    st = ctx.frames["tolerance_stack"]
    assert set(st["model"]) == set(ctx.spec.models)
    assert len(st) == len(ctx.spec.models) * ctx.workspace.n_poses
    assert (st["rss_norm_mm"] <= st["worst_case_norm_mm"] + 1e-12).all()
    # the Monte-Carlo P95 of the stack is the one of errors.csv, pose by pose
    err = ctx.frames["errors"]
    m = st.merge(err, on=["model", "pose"])
    np.testing.assert_allclose(m["mc_p95_mm"], m["p95_mm"], rtol=1e-12)
    page = _html(ctx)
    assert "Tolerance stack: worst case, RSS and Monte-Carlo" in page and "tolerance_stack.csv" in page
    wc = float(st[st["model"] == "closed-loop"]["worst_case_norm_mm"].max())
    assert f"closed-loop: over the workspace the worst-case stack reaches {wc:.3g} mm" in summary


def test_one_wall_time_in_report_summary_and_manifest(mc):
    """report.html and summary.md quote the same wall time: the manifest's total_time_s (to 0.1 s)."""
    import json

    ctx, summary = mc
    total = json.loads((ctx.out / "manifest.json").read_text())["total_time_s"]
    assert total is not None and total >= json.loads((ctx.out / "manifest.json").read_text())["wall_time_s"]
    text = f"{total:.1f} s"
    assert f"wall time of the run {text}." in summary
    assert f"<td>wall time of the run</td><td>{text}</td>" in _html(ctx)
    assert len(re.findall(r"wall time", summary)) == 1 and "\x00" not in summary + _html(ctx)


def test_numbers_printed_to_their_resolution():
    from kinsens.report.html import _num, _pm

    assert _pm(0.3376, 0.036) == "0.338 ± 0.036"
    assert _pm(0.00307880413, 0.00012) == "0.00308 ± 0.00012"
    assert _pm(12.34, 2.5) == "12.3 ± 2.5"
    assert "± 0.000" not in _pm(0.0, 0.0) and _pm(0.0, 0.0) == "0"
    assert _num(-5.449e-33) == "0" and _num(0.0) == "0"
    assert _num(1.5e-6) == "1.500e-06"


def test_glossary_defines_the_vocabulary(mc):
    from kinsens.report.html import GLOSSARY

    page = _html(ctx := mc[0])
    assert 'id="glossary"' in page and 'href="#glossary"' in page
    terms = " ".join(GLOSSARY)
    for word in ("confirmed", "refuted", "unresolved", "added", "resolved", "tied", "worst pose", "Sobol S1 / ST",
                 "Gamboa", "Kendall", "Jaccard", "μ*", "unit group", "vital set", "RSS", "G_z"):
        assert word in terms, word
    assert "linearised model" in GLOSSARY["unit group"]  # 'linear sources' vs the linearised model
    assert ctx.out.joinpath("report.html").is_file()


COLUMN_PX = 1116  # the report's content column (CSS px): main is 1180 px wide with 32 px padding


def _displayed_scale(fig, column_px=COLUMN_PX):
    """Displayed size / figure size: the report shows a figure at its own size (1 in = 96 CSS px), shrunk to the
    column when wider."""
    width_css = fig.get_figwidth() * plotting.DISPLAY_DPI
    return min(1.0, column_px / width_css)


def _small_texts(fig, scale, min_pt=9.0):
    """Visible texts whose displayed size is below ``min_pt`` (CSS pt: 1/72 CSS inch)."""
    import matplotlib.text as mtext

    return [(t.get_text()[:30], t.get_fontsize()) for t in fig.findobj(mtext.Text)
            if t.get_visible() and t.get_text().strip() and t.get_fontsize() * scale < min_pt - 1e-9]


def _legend_hits(fig):
    """(legend, artist) pairs where a legend box covers plotted data: a vertex of a data line (3 or more
    vertices: reference lines such as axhline are not data), a scatter point, a bar (a Rectangle patch or a
    polygon of a PolyCollection), a filled polygon (a step histogram), or an image."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PathCollection, PolyCollection, QuadMesh
    from matplotlib.patches import Polygon, Rectangle

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    hits = []
    for ax in fig.axes:
        legends = [leg for leg in [ax.get_legend(), *fig.legends] if leg is not None and leg.get_visible()]
        for leg in legends:
            box = leg.get_window_extent(renderer).shrunk(0.98, 0.98)
            for line in ax.get_lines():
                xy = np.asarray(line.get_xydata(), dtype=float)
                if not line.get_visible() or len(xy) < 3:
                    continue
                d = line.get_transform().transform(xy[np.isfinite(xy).all(axis=1)])
                if d.size and ((d[:, 0] > box.x0) & (d[:, 0] < box.x1) & (d[:, 1] > box.y0) & (d[:, 1] < box.y1)).any():
                    hits.append((ax.get_title()[:30], "line", line.get_label()))
            for col in ax.collections:
                if isinstance(col, PathCollection) and len(col.get_offsets()):
                    d = col.get_offset_transform().transform(np.asarray(col.get_offsets(), dtype=float))
                    if ((d[:, 0] > box.x0) & (d[:, 0] < box.x1) & (d[:, 1] > box.y0) & (d[:, 1] < box.y1)).any():
                        hits.append((ax.get_title()[:30], "scatter", col.get_label()))
                if isinstance(col, PolyCollection) and col.get_visible():  # bars drawn as one collection
                    tr = col.get_transform()
                    if any(tr.transform_path(p).get_extents().overlaps(box) for p in col.get_paths()):
                        hits.append((ax.get_title()[:30], "bar", col.get_label()))
            for patch in ax.patches:
                if isinstance(patch, Rectangle) and patch.get_visible() and patch.get_height() != 0 \
                        and patch.get_width() != 0 and patch.get_fill():
                    if patch.get_window_extent(renderer).overlaps(box):
                        hits.append((ax.get_title()[:30], "bar", patch.get_label()))
                        break
                if isinstance(patch, Polygon) and patch.get_visible() and patch.get_fill():
                    d = patch.get_transform().transform(patch.get_xy())
                    if ((d[:, 0] > box.x0) & (d[:, 0] < box.x1) & (d[:, 1] > box.y0) & (d[:, 1] < box.y1)).any():
                        hits.append((ax.get_title()[:30], "filled", patch.get_label()))
            for im in ax.images + [c for c in ax.collections if isinstance(c, QuadMesh)]:  # images, cell maps
                if im.get_window_extent(renderer).overlaps(box):
                    hits.append((ax.get_title()[:30], "image", ""))
    return hits


def _all_axes(fig):
    """Every axes of ``fig``, inset axes (colorbars) included."""
    out, todo = [], list(fig.axes)
    while todo:
        a = todo.pop(0)
        out.append(a)
        todo += [c for c in getattr(a, "child_axes", []) if c not in out]
    return out


def _layout_problems(fig):
    """Measured on the drawn figure: visible texts cut off by the figure's edge, and overlaps between the
    decorations of different panels (tick labels, axis labels, titles, legends, inset colorbars), between a
    panel's own labels (axis label on its tick labels, title on the tick labels), and with the figure's texts and
    legends (suptitle, figure legend). Rotated tick labels of one axis may overlap each other (their boxes do)."""
    import matplotlib.text as mtext
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    r = canvas.get_renderer()
    W, H = fig.bbox.width, fig.bbox.height
    def shown(t):
        return t.get_visible() and t.get_text().strip()

    drawn, ticklabels = set(), set()
    boxes = []  # (owner, kind, bbox)
    for k, a in enumerate(_all_axes(fig)):
        for axis in (a.xaxis, a.yaxis):
            for tick in axis.majorTicks + axis.minorTicks:
                ticklabels.update((id(tick.label1), id(tick.label2)))
            for tick in axis._update_ticks():  # the ticks inside the view: the ones drawn
                drawn.update((id(tick.label1), id(tick.label2)))
        if not (a.get_visible() and a.axison):
            continue
        boxes.append((k, "area", a.get_window_extent(r)))
        if shown(a.title):
            boxes.append((k, "title", a.title.get_window_extent(r)))
        for axis, n in ((a.xaxis, "x"), (a.yaxis, "y")):
            if not axis.get_visible():
                continue
            if shown(axis.label):
                boxes.append((k, n + "label", axis.label.get_window_extent(r)))
            boxes += [(k, n + "tick", t.get_window_extent(r)) for tick in axis._update_ticks()
                      for t in (tick.label1, tick.label2) if shown(t)]
            if shown(axis.offsetText):
                boxes.append((k, n + "offset", axis.offsetText.get_window_extent(r)))
        if a.get_legend() is not None and a.get_legend().get_visible():
            boxes.append((k, "legend", a.get_legend().get_window_extent(r)))
    boxes += [(-1 - k, "figtext", t.get_window_extent(r)) for k, t in enumerate(fig.texts) if shown(t)]
    boxes += [(-100 - k, "figlegend", leg.get_window_extent(r)) for k, leg in enumerate(fig.legends)]
    problems = []
    for t in fig.findobj(mtext.Text):
        if not shown(t) or (id(t) in ticklabels and id(t) not in drawn):
            continue
        b = t.get_window_extent(r)
        if b.x0 < -1 or b.y0 < -1 or b.x1 > W + 1 or b.y1 > H + 1:
            problems.append(("cut off", t.get_text()[:30]))
    own = {frozenset(p) for p in (("xtick",), ("ytick",), ("xtick", "ytick"), ("area", "xtick"), ("area", "ytick"),
                                  ("area", "xlabel"), ("area", "ylabel"), ("area", "title"), ("area", "legend"),
                                  ("area", "xoffset"), ("area", "yoffset"))}
    for i, (o1, k1, b1) in enumerate(boxes):
        for o2, k2, b2 in boxes[i + 1:]:
            if min(b1.x1, b2.x1) - max(b1.x0, b2.x0) <= 0.5 or min(b1.y1, b2.y1) - max(b1.y0, b2.y0) <= 0.5:
                continue
            if (o1 == o2 and frozenset((k1, k2)) in own) or k1 == k2 == "area":
                continue
            problems.append(("overlap", (o1, k1), (o2, k2)))
    return problems


def test_layout_check_sees_clipped_and_overlapping_texts():
    """The layout check is not vacuous: a y label pushed into the neighbouring panel and a title cut off by the
    figure's edge are found."""
    fig, axes = plotting._subplots(1, 2, figsize=(4, 3))
    axes[1].set_ylabel("a long label " * 3)
    axes[1].yaxis.set_label_coords(-0.6, 0.5)
    axes[0].set_title("a title much too long for this narrow figure, cut off at both of its edges")
    probs = _layout_problems(fig)
    assert any(p[0] == "cut off" for p in probs) and any(p[0] == "overlap" for p in probs), probs


def test_no_figure_text_cut_off_or_overlapping(mc, det):
    """The computed layouts (no tight_layout pass) leave every text inside the figure and no decoration on
    another panel or on its own labels, for every figure kind."""
    for ctx in (mc[0], det[0]):
        with plotting.style():
            for name, build in plotting.figure_jobs(ctx).items():
                problems = _layout_problems(build())
                assert not problems, (name, problems[:5])


def test_no_figure_text_below_the_size_limit_and_no_legend_on_data(mc):
    """Measured from every figure of a study with every figure kind: each visible text is >= 9 pt at the size
    the report displays it, and no legend covers plotted data."""
    ctx, _ = mc
    jobs = plotting.figure_jobs(ctx)
    assert {"fig_sketch", "fig_morris", "fig_efast_delta", "fig_convergence"} <= set(jobs)
    with plotting.style():
        for name, build in jobs.items():
            fig = build()
            small = _small_texts(fig, _displayed_scale(fig))
            assert not small, (name, small[:5])
            hits = _legend_hits(fig)
            assert not hits, (name, hits[:5])
            del fig


def test_legend_check_sees_a_legend_on_data():
    """The legend check is not vacuous: a legend drawn over the middle of a line, of bars drawn as one
    collection (plotting._bars) or of a filled histogram is found."""
    fig, ax = plotting._subplots(figsize=(4, 3))
    x = np.linspace(0, 1, 50)
    ax.plot(x, np.full_like(x, 0.5), label="data")
    ax.legend(loc="center")
    assert _legend_hits(fig)
    fig, ax = plotting._subplots(figsize=(4, 3))
    plotting._bars(ax, np.arange(5), np.ones(5), 0.9, facecolor="C0", label="bars")
    ax.legend(loc="center")
    assert [h[1] for h in _legend_hits(fig)] == ["bar"]
    fig, ax = plotting._subplots(figsize=(4, 3))
    ax.hist(np.random.default_rng(0).normal(size=500), bins=20, histtype="stepfilled", label="hist")
    ax.legend(loc="center")
    assert [h[1] for h in _legend_hits(fig)] == ["filled"]
    from matplotlib.patches import Rectangle

    fig, ax = plotting._subplots(figsize=(4, 3))
    plotting._cells(ax, np.arange(12.0).reshape(3, 4))
    ax.legend([Rectangle((0, 0), 1, 1)], ["cells"], loc="center")
    assert [h[1] for h in _legend_hits(fig)] == ["image"]


def test_cells_draw_what_imshow_draws():
    """plotting._cells (a QuadMesh) shows a matrix as ax.imshow(interpolation="nearest") does: row 0 at the top,
    the same limits, the same colours in the PNG (bad cells in the colour map's bad colour)."""
    import io

    import matplotlib
    from PIL import Image

    v = np.ma.masked_invalid(np.where(np.eye(4, 5) > 0, np.nan, np.arange(20.0).reshape(4, 5)))
    cmap = matplotlib.colormaps.get_cmap("viridis").with_extremes(bad="#ff0000")
    pngs = []
    for draw in ("imshow", "cells"):
        fig, ax = plotting._subplots(figsize=(4, 3))
        if draw == "imshow":
            ax.imshow(v, cmap=cmap, aspect="auto", interpolation="nearest")
        else:
            plotting._cells(ax, v, cmap=cmap)
        ax.set_axis_off()
        fig.subplots_adjust(0, 0, 1, 1)
        pngs.append((ax.get_xlim(), ax.get_ylim()))
        buf = io.BytesIO()
        plotting.save_png(fig, buf)
        pngs[-1] += (np.asarray(Image.open(buf).convert("RGB"), dtype=int),)
    (xa, ya, a), (xb, yb, b) = pngs
    assert xa == xb and ya == yb
    inner = np.ones(a.shape[:2], bool)  # away from the cell edges (the two rasterise an edge pixel differently)
    h, w = a.shape[:2]
    for k in range(6):
        inner[:, max(0, round(k * w / 5) - 2):round(k * w / 5) + 2] = False
    for k in range(5):
        inner[max(0, round(k * h / 4) - 2):round(k * h / 4) + 2, :] = False
    assert np.abs(a - b)[inner].max() <= 3


def test_bars_draw_what_ax_bar_draws():
    """plotting._bars (one PolyCollection) puts the bars where ax.bar / ax.barh put them: same corners, no bar
    for NaN, the same data limits, the same error bars."""
    from matplotlib.collections import LineCollection, PolyCollection

    def corners(boxes):
        return sorted(tuple(np.sort(np.asarray(b), axis=0).ravel()) for b in boxes)

    def segments(ax):
        segs = [s for c in ax.collections if isinstance(c, LineCollection) and not isinstance(c, PolyCollection)
                for s in c.get_segments() if len(s) and np.isfinite(s).all()]
        return sorted(tuple(np.asarray(s).ravel()) for s in segs)

    h = np.array([1.0, -2.0, np.nan, 0.5])
    x = np.arange(4.0)
    for horizontal in (False, True):
        _, (a, b) = plotting._subplots(1, 2, figsize=(6, 3))
        (a.barh if horizontal else a.bar)(x, h, 0.4, **{"xerr" if horizontal else "yerr": np.full(4, 0.1)})
        col = plotting._bars(b, x, h, 0.4, err=np.full(4, 0.1), horizontal=horizontal)
        want = [p.get_bbox().get_points() for p in a.patches if np.isfinite(p.get_height() * p.get_width())]
        np.testing.assert_allclose(corners(p.get_extents().get_points() for p in col.get_paths()), corners(want))
        np.testing.assert_allclose(segments(b), segments(a))
        np.testing.assert_allclose(np.sort(b.dataLim.get_points(), axis=0), np.sort(a.dataLim.get_points(), axis=0))
        np.testing.assert_allclose(b.get_xlim() if horizontal else b.get_ylim(),
                                   a.get_xlim() if horizontal else a.get_ylim())


def test_one_tick_draws_what_matplotlib_draws(monkeypatch):
    """save_png draws every axis' ticks from one Tick (plotting._one_tick_each, plotting._set_ticks): the PNG is
    the one matplotlib's own Axis.draw gives, byte for byte, for fixed labels styled by set_ticks (rotated,
    right-aligned), grid lines, an x offset text, log-scale minor ticks, a colour bar, and ticks on both sides."""
    import io

    def build():
        fig, (a, b, c) = plotting._subplots(1, 3, figsize=(9, 3))
        plotting._set_ticks(a.xaxis, range(4), ["La1", "Lb1", "phi11", "D1"], rotation=45, ha="right", fontsize=9)
        a.plot(range(4), [1.0, 3.0, 2.0, 5.0])
        a.grid(axis="y", alpha=0.3)
        b.plot(1e6 + np.arange(5.0), np.arange(5.0))  # the x offset text sits below the labels
        b.tick_params(top=True, right=True, labeltop=True)
        c.loglog([1, 10, 1000], [2, 30, 400])
        c.grid(which="both", alpha=0.2)
        im = c.inset_axes([0.6, 0.1, 0.3, 0.3]).imshow(np.arange(6.0).reshape(2, 3))
        fig.colorbar(im, cax=c.inset_axes([1.05, 0.0, 0.06, 1.0]))
        plotting._fit(fig)
        buf = io.BytesIO()
        plotting.save_png(fig, buf)
        return fig, buf.getvalue()

    fig, lean = build()
    if plotting._one_tick_supported():  # matplotlib 3.11: no Tick per location
        assert all(len(ax.xaxis.__dict__.get("majorTicks", ())) <= 1 for ax in fig.axes)
    assert not any("draw" in a.__dict__ for ax in fig.axes for a in (ax.xaxis, ax.yaxis))  # the draw is restored
    with monkeypatch.context() as mp:
        mp.setattr(plotting, "_one_tick_each", lambda ax: [])
        mp.setattr(plotting, "_set_ticks", lambda axis, locs, labels=None, **kw: axis.set_ticks(locs, labels, **kw))
        fig, own = build()
    assert len(fig.axes[0].xaxis.majorTicks) == 4  # matplotlib's path made its Ticks
    assert lean == own

    # an axis whose Ticks exist already (a caller's axes, drawn once): every one is styled, and a label styled
    # after a save is drawn in the next one
    fig, ax = plotting._subplots(figsize=(3, 2))
    ax.plot(range(5))
    ax.get_xticklabels()  # makes the Ticks
    plotting._set_ticks(ax.xaxis, range(5), list("abcde"), rotation=60)
    assert [t.label1.get_rotation() for t in ax.xaxis.majorTicks[:5]] == [60.0] * 5
    plotting.save_png(fig, io.BytesIO())
    ax.get_xticklabels()[2].set_color("red")
    a, b = io.BytesIO(), io.BytesIO()
    plotting.save_png(fig, a)
    with monkeypatch.context() as mp:
        mp.setattr(plotting, "_one_tick_each", lambda ax: [])
        plotting.save_png(fig, b)
    assert a.getvalue() == b.getvalue()


def test_remembered_text_layouts_draw_what_matplotlib_draws():
    """The figures' renderer (plotting._renderer_class) reuses glyph layouts and text sizes across figures: two
    figures sharing texts (plain, rotated, multi-line, math, a legend) give the PNGs matplotlib's own renderer
    gives, byte for byte, the second drawn from what the first left in the caches."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    def png(own, k):
        fig, ax = plotting._subplots(figsize=(4, 3))
        if own:
            FigureCanvasAgg(fig)
        ax.plot([0, 1, 2], [k, 2, 1], label="phi11 [mm/rad]")
        ax.set_title(f"G_x, length sources\nmodel {k}")
        ax.set_xlabel(r"$\sigma_\mu$ [mm]")
        plotting._set_ticks(ax.xaxis, [0, 1, 2], ["La1", "Lb1", "phi11"], rotation=45, ha="right")
        ax.text(1, 1.5, "0.25", rotation=30)
        ax.legend()
        plotting._fit(fig)
        buf = io.BytesIO()
        plotting.save_png(fig, buf)
        assert isinstance(fig.canvas.get_renderer(), plotting._renderer_class()) is not own
        return buf.getvalue()

    import matplotlib
    from matplotlib.ft2font import FT2Font

    plotting._glyph_layout.cache_clear()
    cached = [png(False, k) for k in (1, 2)]
    if hasattr(FT2Font, "_layout"):  # matplotlib 3.11: the layouts are remembered
        assert plotting._glyph_layout.cache_info().hits > 0
    assert cached == [png(True, k) for k in (1, 2)]
    # the sizes are keyed by the font a family resolves to: another font for 'sans-serif' is measured again
    with matplotlib.rc_context({"font.sans-serif": ["DejaVu Sans Mono"]}):
        assert png(False, 1) == png(True, 1) != cached[0]


def _masked_wall(text: str) -> str:
    return re.sub(r"wall time of the run(</td><td>| )[0-9.]+ s", r"wall time of the run\1T s", text)


def test_figures_and_report_do_not_depend_on_n_jobs(mc, tmp_path):
    """Written with n_jobs = 2 (the figures drawn by this process and a forked worker, while the CSVs and the
    report are written), every figure, CSV and the report are the bytes of the n_jobs = 1 run (the report and
    the summary but for the wall time they quote)."""
    import copy
    import dataclasses

    from kinsens.pipeline import _figure_processes
    from kinsens.resources import cpu_count

    ctx, _ = mc
    two = copy.copy(ctx)
    two.mc_config = dataclasses.replace(ctx.mc_config, n_jobs=2)
    two.timings, two.figure_files = dict(ctx.timings), {}
    assert _figure_processes(two) == (min(2, cpu_count()) if plotting.fork_available() else 1)
    out = two.write(tmp_path / "two")
    assert two.figure_files == ctx.figure_files
    names = sorted(p.name for p in ctx.out.iterdir() if p.suffix in (".png", ".csv", ".gz"))
    assert names == sorted(p.name for p in out.iterdir() if p.suffix in (".png", ".csv", ".gz"))
    for name in names:
        assert (out / name).read_bytes() == (ctx.out / name).read_bytes(), name
    for name in ("report.html", "summary.md"):
        a, b = (ctx.out / name).read_text(encoding="utf-8"), (out / name).read_text(encoding="utf-8")
        assert "wall time of the run" in a and _masked_wall(a) == _masked_wall(b), name


def test_figure_workers_fail_loudly(mc, tmp_path, monkeypatch):
    """A figure that raises is named in the error, whichever process draws it; a worker that dies or stops
    reporting stops the rendering with an error (no hang), and no worker is left behind."""
    import multiprocessing
    import os
    import time

    if not plotting.fork_available():
        pytest.skip("figures are rendered in this process without fork")
    ctx, _ = mc
    jobs = plotting.figure_jobs(ctx)
    names = ["fig_sketch", "fig_G", "fig_precision_design"]  # fig_G, the dearest, is taken first
    parent = os.getpid()

    taken = tmp_path / "taken"

    def in_worker():
        """True in the forked worker, which says it took the figure (the parent waits for that)."""
        if os.getpid() == parent:
            return False
        taken.write_text("1")
        return True

    def wait_for_worker():
        t = time.perf_counter()
        while not taken.exists() and time.perf_counter() - t < 60:
            time.sleep(0.02)
        taken.unlink()

    def boom():
        raise ValueError("no data for this figure")

    def boom_in_worker():
        if in_worker():
            raise ValueError("no data for this figure")
        return jobs["fig_G"]()

    def die():
        if in_worker():
            os._exit(3)
        return jobs["fig_G"]()

    def hang():
        if in_worker():
            time.sleep(120)
        return jobs["fig_G"]()

    monkeypatch.setattr(plotting, "figure_jobs", lambda c: {**jobs, "fig_G": boom})
    with pytest.raises(plotting.FigureError, match=r"Figure 'fig_G' could not be rendered.*no data for this"):
        plotting.render_figures(ctx, names, tmp_path, n_jobs=2)
    monkeypatch.setattr(plotting, "figure_jobs", lambda c: {**jobs, "fig_G": boom_in_worker})
    with pytest.raises(plotting.FigureError, match=r"Figure 'fig_G' could not be rendered \(worker process\)"):
        plotting.render_figures(ctx, names, tmp_path, n_jobs=2, meanwhile=wait_for_worker)
    monkeypatch.setattr(plotting, "figure_jobs", lambda c: {**jobs, "fig_G": die})
    with pytest.raises(plotting.FigureError, match=r"worker process died \(exit code 3\)"):
        plotting.render_figures(ctx, names, tmp_path, n_jobs=2, meanwhile=wait_for_worker)
    monkeypatch.setattr(plotting, "figure_jobs", lambda c: {**jobs, "fig_G": hang})
    t0 = time.perf_counter()
    with pytest.raises(plotting.FigureError, match=r"No figure was rendered for 2 s"):
        plotting.render_figures(ctx, names, tmp_path, n_jobs=2, meanwhile=wait_for_worker, timeout_s=2)
    assert time.perf_counter() - t0 < 60
    assert not [p for p in multiprocessing.active_children() if p.name == plotting.WORKER_NAME]


def test_figures_are_2x_palette_pngs_shown_at_their_size(mc):
    """Every PNG is rendered at 2 x 96 dpi as a palette image, and the report shows it at half its pixels."""
    from PIL import Image

    ctx, _ = mc
    page = _html(ctx)
    for name in ctx.figure_files.values():
        with Image.open(ctx.out / name) as im:
            assert im.mode == "P", name
            w, h = im.size
        tag = next(t for t in IMG.findall(page) if f'alt="{name[:-4]}"' in t)
        assert f'width="{round(w / 2)}" height="{round(h / 2)}"' in tag, (name, tag[:120])


def _indices_frame(n_src: int, dirs) -> pd.DataFrame:
    rows = [("closed-loop", f"s{j}", "linear", d, 0.1 * (j + 1), 0.01) for d in dirs for j in range(n_src)]
    return pd.DataFrame(rows, columns=["model", "source", "group", "direction", "G", "VG"])


@pytest.mark.parametrize("n_src, dirs, grid", [
    (42, ["x", "y", "z", "rx", "ry", "rz"], (6, 1)),  # a hexapod: one direction per row, every label readable
    (8, ["x", "z"], (1, 2)),  # PAR2's linear sources: the directions side by side
    (12, ["x", "y", "z"], (1, 3)),  # a 6R arm's
])
def test_index_bars_give_every_source_label_its_room(n_src, dirs, grid):
    with plotting.style():
        fig = plotting.index_bars(_indices_frame(n_src, dirs), "G")
    shown = [ax for ax in fig.axes if ax.axison]
    assert len(shown) == len(dirs)
    rows = {round(ax.get_position().y0, 3) for ax in shown}
    cols = {round(ax.get_position().x0, 3) for ax in shown}
    assert (len(rows), len(cols)) == grid
    w_in = fig.get_figwidth() * shown[0].get_position().width
    assert w_in / n_src >= 0.14  # inches of axis per source label (9 pt text is ~0.13 in tall)
    assert [t.get_text() for t in shown[0].get_xticklabels()] == [f"s{j}" for j in range(n_src)]


def test_verdict_sentence_tells_claimed_from_unclaimed_unresolved_sources():
    """verdict.csv's unresolved column holds claimed and unclaimed sources: the sentence names them apart, and a
    'partial' with every claimed source confirmed says why (the set holds more)."""
    from types import SimpleNamespace

    from kinsens.report.html import _verdict_sentence

    ctx = SimpleNamespace(vital_mask=[True, True, False, False, False],
                          mechanism=SimpleNamespace(source_names=["a", "b", "c", "d", "e"]), frames={})
    row = SimpleNamespace(confirmed="a,b", refuted="", unresolved="c,d", added="e", n_confirmed=2, k=2,
                          rule="unit_group_top_k", status="partial")
    s = _verdict_sentence(row, ctx, "closed-loop", "G_norm")
    assert s == ("confirmed 2 of 2 claimed (a, b); unresolved (not claimed) c, d; added e — partial (the vital "
                 "set holds more than the claimed set)"), s
    row = SimpleNamespace(confirmed="a", refuted="", unresolved="b,c", added="", n_confirmed=1, k=2,
                          rule="unit_group_top_k", status="unresolved")
    assert _verdict_sentence(row, ctx, "closed-loop", "G_norm") == (
        "confirmed 1 of 2 claimed (a); unresolved b; unresolved (not claimed) c — unresolved")


def test_convergence_names_no_single_top_source_within_the_bootstrap_intervals():
    """The convergence summary's top source is named alone only where its interval (gsa.csv, the full design)
    clears every other source's (new-user review: mirror twins phi21 and phi22 differ by sampling noise)."""
    from types import SimpleNamespace

    from kinsens.report.html import _shared_top

    gsa = pd.DataFrame({"model": "chain-sum", "method": "sobol", "index": "ST", "output": "xz",
                        "aggregation": "gamboa", "poses": "workspace", "source": ["a", "b", "c"],
                        "value": [0.34, 0.336, 0.15], "conf": [0.01, 0.01, 0.01]})
    ctx = SimpleNamespace(frames={"gsa": gsa})
    assert _shared_top(ctx, "chain-sum", "xz", "a") == ["b"]
    gsa["value"] = [0.40, 0.336, 0.15]
    assert _shared_top(ctx, "chain-sum", "xz", "a") == []
    assert _shared_top(ctx, "chain-sum", "norm", "a") == []
    assert _shared_top(SimpleNamespace(frames={}), "m", "xz", "a") == []

"""The calibration section and figures of the report (issue 10): present for a study with a [calibration]
table, absent otherwise; the numbers in the text are those of the frames."""

import re

import numpy as np
import pandas as pd
import pytest

from kinsens.mechanisms.base import ARCSEC_PER_RAD
from kinsens.mechanisms.urdf import TOY_URDF
from kinsens.pipeline import run_study
from kinsens.report import figures as plotting
from kinsens.report.html import (
    CALIBRATION_SECTION,
    SECTIONS,
    _num,
    report_sections,
    write_report,
)
from kinsens.study.spec import load_study

TOY_STUDY = """
[study]
name = "toy_cal"
seed = 3

[mechanism]
type = "urdf"
file = "toy.urdf"
tip_link = "flange"
tool = [30.0, 20.0, 50.0, 0.0, 0.0, 0.0]

[workspace]
samples = 6

[points]
samples = 4

[tolerances]
linear = 0.05
angular = 0.01

[analysis]
models = ["chain-sum"]
methods = []

[design]
vital = "auto"
"""
CALIBRATION = """
[calibration]
measure = "pose"
poses = 20
noise_mm = 0.01
noise_arcsec = 5.0
sweep_poses = [10, 20]
sweep_noise = [1.0, 2.0]
"""
CAL_FIGURES = {"fig_calibration_spectrum", "fig_calibration_errors", "fig_calibration_sweep"}


def _run(tmp_path_factory, name, text):
    """Run the study without its figures, then render only the calibration figures and rewrite the report
    (the other figures are tested elsewhere and are the slow part)."""
    d = tmp_path_factory.mktemp(name)
    (d / "toy.urdf").write_text(TOY_URDF)
    (d / f"{name}.toml").write_text(text)
    ctx = run_study(load_study(d / f"{name}.toml"), out=d / "out", quick=True, n_jobs=1, figures=False)
    names = [n for n in plotting.figure_jobs(ctx) if n in CAL_FIGURES]
    plotting.render_figures(ctx, names, ctx.out)
    ctx.figure_files.update({n: f"{n}.png" for n in names})
    write_report(ctx, ctx.out)
    return ctx, (ctx.out / "report.html").read_text(encoding="utf-8"), (ctx.out / "summary.md").read_text()


@pytest.fixture(scope="module")
def cal(tmp_path_factory):
    return _run(tmp_path_factory, "cal", TOY_STUDY + CALIBRATION)


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    return _run(tmp_path_factory, "plain", TOY_STUDY)


def _text(page):
    """The page's text without tags, entities decoded."""
    import html

    return html.unescape(re.sub(r"<[^>]+>", " ", page))


def test_section_and_figures_appear_for_a_calibration_study(cal):
    ctx, page, summary = cal
    assert report_sections(ctx) == SECTIONS + (CALIBRATION_SECTION,)
    for heading in report_sections(ctx):
        assert f">{heading}</h2>" in page, heading
    assert 'id="s9"' in page and 'href="#s9"' in page
    assert CAL_FIGURES <= set(ctx.figure_files)
    for key in CAL_FIGURES:
        assert (ctx.out / ctx.figure_files[key]).is_file()
        assert f'alt="{key}"' in page, key
    # the section comes after the fixed ones, before the glossary
    assert page.index(f">{SECTIONS[-1]}</h2>") < page.index(f">{CALIBRATION_SECTION}</h2>") < page.index(
        'id="glossary"')
    assert "## Calibration (identifiability.csv, calibration.csv, calibration_verdict.csv)" in summary
    for csv in ("identifiability.csv", "calibration.csv", "calibration_verdict.csv", "calibration_sweep.csv"):
        assert csv in page


def test_section_and_figures_absent_otherwise(plain):
    ctx, page, summary = plain
    assert "calibration" not in ctx.frames
    assert report_sections(ctx) == SECTIONS
    assert CALIBRATION_SECTION not in page and 'id="s9"' not in page
    assert not CAL_FIGURES & set(ctx.figure_files)
    assert not CAL_FIGURES & set(plotting.figure_jobs(ctx))
    assert "## Calibration" not in summary and "calibration" not in summary.lower()


def test_measurement_and_counts_equal_the_frames(cal):
    ctx, page, summary = cal
    from kinsens.calibration import theory_count

    text = _text(page)
    assert "pose measurement" in text and "at 20 poses" in text and "noise σ = 0.01 mm and 5 arcsec" in text
    sv = ctx.frames["calibration_singular_values"]
    rank = int(sv["in_rank"].sum())
    idf = ctx.frames["identifiability"]
    active = int((idf["status"] != "fixed").sum())
    theory = theory_count(ctx.mechanism, "pose")
    assert rank == theory == 20  # the toy R R P R arm: 4R + 2P + 6
    for where in (text, summary):
        assert f"chain-sum: {rank} of the {active} error sources are identifiable" in where
        assert f"gives {theory} (4R + 2P + 6): equal" in where
    n_not = int(idf["status"].isin(["redundant", "base-confounded", "invisible"]).sum())
    assert f"Not identifiable on its own: {n_not} " in summary
    # every non-identifiable vital source is named with its combination of identifiability.csv
    eq = dict(zip(idf["source"], idf["equivalent_to"].fillna("")))
    claimed = [n for n, v in zip(ctx.mechanism.source_names, ctx.vital_mask) if v]
    redundant = [s for s in claimed if idf.set_index("source").loc[s, "status"] == "redundant"]
    assert redundant
    for s in redundant:
        assert f"{s} (= {eq[s]})" in summary


def test_before_after_numbers_equal_the_frame(cal):
    ctx, page, summary = cal
    c = ctx.frames["calibration"].set_index(["model", "group", "stage"])
    for group in ("position", "orientation"):
        b, a = c.loc[("chain-sum", group, "before")], c.loc[("chain-sum", group, "after")]
        line = next(x for x in summary.splitlines() if x.startswith(f"- chain-sum, {group}: mean"))
        nums = [float(x) for x in re.findall(r"(\d+\.?\d*(?:e[-+]\d+)?) (?:mm|rad)", line)]
        expect = [b["mean"], a["mean"], b["p95"], a["p95"], b["max"], a["max"]]
        np.testing.assert_allclose(nums, expect, rtol=6e-3)  # printed to 3 significant digits
        removed = float(re.search(r"removes ([\d.]+) % of the RMS", line).group(1))
        assert removed == pytest.approx(100 * (1 - a["rms"] / b["rms"]), abs=0.06)
        if group == "orientation":
            arcsec = [float(x) for x in re.findall(r"\(([\d.e+-]+) arcsec\)", line)]
            np.testing.assert_allclose(arcsec, np.array(expect) * ARCSEC_PER_RAD, rtol=6e-3)
    # the before/after table of the report is rendered from the same frame
    assert f"<td class=\"n\">{_num(float(c.loc[('chain-sum', 'position', 'after'), 'p95']), 3)}</td>" in page


def test_verdict_in_plain_words_for_every_vital_source(cal):
    ctx, page, summary = cal
    v = ctx.frames["calibration_verdict"]
    claimed = [n for n, x in zip(ctx.mechanism.source_names, ctx.vital_mask) if x]
    for group in ("position", "orientation"):
        line = next(x for x in summary.splitlines()
                    if x.startswith("- Of the claimed vital set") and f"{group} outputs" in x)
        sub = v[(v["model"] == "chain-sum") & (v["group"] == group)].set_index("source")
        body = line.split(" — ", 1)[1].rsplit(" (calibration_verdict.csv)", 1)[0]
        said, pct = {}, {}
        for part in body.split("; "):
            label, names = part.split(": ", 1)
            for item in names.split(", "):
                m = re.fullmatch(r"(\w+)(?: \(([\d.e+-]+) %\))?", item)
                said[m.group(1)] = label
                if m.group(2):
                    pct[m.group(1)] = float(m.group(2))
        words = {"calibrate": "removed by a calibration", "tolerance": "only a tolerance controls them",
                 "negligible": "negligible (it does not move these outputs)"}
        assert set(said) == set(claimed)
        for s in claimed:
            word = sub.loc[s, "verdict"]
            assert said[s] == words[word], (s, word, line)
            if word != "negligible":
                assert pct[s] == pytest.approx(100 * float(sub.loc[s, "removed"]), rel=6e-3, abs=1e-9)
            else:
                assert s not in pct
    # the answer paragraph carries one calibration sentence, in the report and the summary
    para = re.search(r'<div class="decision".*?<p>(.*?)</p>', page, flags=re.DOTALL).group(1)
    assert "A pose calibration at 20 poses identifies" in _text(para)
    assert "A pose calibration at 20 poses identifies" in summary.split("## ", 2)[1]
    # every claimed source is in the verdict table of the section
    tab = page.split(f">{CALIBRATION_SECTION}</h2>", 1)[1]
    for s in claimed:
        assert f"<td>{s}</td>" in tab


def test_calibration_figures_readable_and_true(cal):
    import matplotlib.text as mtext

    from .test_report import _layout_problems, _legend_hits

    ctx, _, _ = cal
    jobs = plotting.calibration_figure_jobs(ctx)
    assert set(jobs) == CAL_FIGURES
    for name, build in jobs.items():
        fig = build()
        assert fig.get_figwidth() <= plotting.MAX_WIDTH_IN + 1e-9, name
        small = [t.get_text()[:30] for t in fig.findobj(mtext.Text)
                 if t.get_visible() and t.get_text().strip() and t.get_fontsize() < plotting.FONT - 1e-9]
        assert not small, (name, small[:5])
        assert not _legend_hits(fig), name  # no legend covers plotted data
        assert not _layout_problems(fig), (name, _layout_problems(fig)[:5])  # nothing cut off or overlapping
        if name == "fig_calibration_spectrum":
            ax = fig.axes[0]
            assert ax.get_yscale() == "log"
            sv = ctx.frames["calibration_singular_values"]
            line = ax.get_lines()[0]
            np.testing.assert_allclose(line.get_ydata()[: int(sv["in_rank"].sum())],
                                       sv["singular_value"].to_numpy()[: int(sv["in_rank"].sum())], rtol=1e-12)
            thr = ctx.results[("calibration", "chain-sum")].identifiability.threshold
            assert any(np.allclose(ln.get_ydata(), thr) for ln in ax.get_lines()[1:])
        if name == "fig_calibration_errors":
            assert {a.get_yscale() for a in fig.axes} == {"log"} and len(fig.axes) == 2
        del fig


def test_figures_from_frames_only():
    spec = pd.DataFrame({"model": ["m"] * 4, "index": [1, 2, 3, 4], "singular_value": [10.0, 1.0, 1e-15, 0.0],
                         "relative": [1, 0.1, 1e-16, 0.0], "in_rank": [True, True, False, False]})
    fig = plotting.calibration_spectrum(spec)
    assert "rank 2 of 4" in fig.axes[0].get_legend().get_texts()[0].get_text()
    cal = pd.DataFrame({"model": ["m", "m"], "group": ["position"] * 2, "stage": ["before", "after"],
                        "unit": ["mm", "mm"], "mean": [1.0, 0.01], "rms": [1.1, 0.012], "p95": [2.0, 0.02],
                        "max": [3.0, 0.03]})
    assert len(plotting.calibration_errors(cal).axes) == 1


def test_par2_which_vital_errors_a_calibration_removes(tmp_path):
    from .test_study import EXAMPLE

    text = EXAMPLE.replace("grid = [15, 7]", "grid = [5, 3]") + """
[calibration]
measure = "position"
poses = 12
noise_mm = 0.01
"""
    (tmp_path / "par2.toml").write_text(text)
    ctx = run_study(load_study(tmp_path / "par2.toml"), out=tmp_path / "out", quick=True, n_jobs=1, figures=False)
    summary = (ctx.out / "summary.md").read_text()
    page = (ctx.out / "report.html").read_text(encoding="utf-8")
    assert f">{CALIBRATION_SECTION}</h2>" in page
    v = ctx.frames["calibration_verdict"].set_index(["model", "source"])["verdict"]
    # the frames say: on the physical machine phi21/phi22 do not move the platform, Lb1/Lb2 are calibrated
    assert [v[("closed-loop", s)] for s in ("Lb1", "Lb2", "phi21", "phi22")] == \
        ["calibrate", "calibrate", "negligible", "negligible"]
    line = next(x for x in summary.splitlines() if x.startswith("- Of the claimed vital set"))
    assert "closed-loop model — removed by a calibration: Lb1 (100 %), Lb2 (100 %)" in line
    assert "negligible (it does not move these outputs): phi21, phi22" in line
    assert ("On the chain-sum model the position verdict differs for phi21 (calibrate instead of negligible), "
            "phi22 (calibrate instead of negligible)") in summary
    assert "of the claimed vital set, it removes the effect of Lb1, Lb2; phi21, phi22 do not move" in summary
    assert "theory of a complete model" not in summary  # not a serial arm
    sv = ctx.frames["calibration_singular_values"]
    for model in ctx.spec.models:
        rank = int(sv[sv["model"] == model]["in_rank"].sum())
        assert f"{model}: {rank} of the 12 error sources are identifiable" in summary

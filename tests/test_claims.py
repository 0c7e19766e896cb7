"""claims.csv: the paper's qualitative claims about its Figs. 6-9, each checked on hand-built indices."""

import pandas as pd
import pytest

from kinsens.compare.claims import CLAIMS, REL_TOL, applies, check_claims

STEMS = {"linear": ("La", "Lb", "D", "d"), "angular": ("phi1", "phi2")}


def _indices(values: dict) -> pd.DataFrame:
    """indices.csv of one model from {(stem, direction): (G of chain 1, VG)}; chain 2 mirrors chain 1 in x."""
    rows = []
    for group, stems in STEMS.items():
        for stem in stems:
            for i, sign in (("1", 1.0), ("2", -1.0)):
                for d in ("x", "z"):
                    g, vg = values.get((stem, d), (0.0, 0.0))
                    rows.append(("m", f"{stem}{i}", group, d, sign * g if d == "x" else g, vg))
    return pd.DataFrame(rows, columns=["model", "source", "group", "direction", "G", "VG"])


#: every claim holds: the paper's picture (mirror-symmetric; La, Lb lead in z; D, d zero in z; ...)
PAPER = {("La", "x"): (0.38, 0.005), ("Lb", "x"): (-0.35, 0.004), ("D", "x"): (0.45, 0.02), ("d", "x"): (-0.45, 0.02),
         ("La", "z"): (0.21, 0.008), ("Lb", "z"): (0.28, 0.004),
         ("phi1", "x"): (47.0, 450.0), ("phi2", "x"): (-136.0, 1000.0), ("phi1", "z"): (-83.0, 130.0),
         ("phi2", "z"): (-170.0, 560.0)}
#: every claim fails: the exact machine's picture, with chain 2's x columns broken out of the mirror
BROKEN = {("La", "x"): (0.10, 0.049), ("Lb", "x"): (-0.65, 0.028), ("D", "x"): (0.42, 0.004),
          ("d", "x"): (-0.42, 0.004), ("La", "z"): (-0.15, 0.015), ("Lb", "z"): (0.13, 0.045),
          ("D", "z"): (-0.49, 0.026), ("d", "z"): (0.49, 0.026),
          ("phi1", "x"): (151.0, 1824.0), ("phi1", "z"): (-185.0, 363.0), ("phi2", "x"): (3.0, 1.0),
          ("phi2", "z"): (1.0, 1.0)}


def _holds(frame):
    return dict(zip(frame["claim"], frame["holds"]))


def test_every_claim_holds_on_the_papers_picture():
    ind = _indices(PAPER)
    assert applies(ind)
    out = check_claims(ind)
    assert list(out["claim"]) == [c.id for c in CLAIMS]
    assert set(out["holds"]) == {"yes"}, out[["claim", "holds", "reason"]]


def test_every_claim_fails_where_it_must():
    ind = _indices(BROKEN)
    ind.loc[(ind["direction"] == "x") & ind["source"].str.endswith("2"), "G"] *= 0.5  # no mirror in x
    assert set(_holds(check_claims(ind)).values()) == {"no"}


def test_partial_outcomes_and_the_reasons_name_the_numbers():
    vals = dict(PAPER)
    vals[("La", "z")] = (0.01, 0.008)  # La below d in z: Lb still leads
    vals[("d", "z")] = (0.05, 0.0)     # d has an influence in z, D has none
    ind = _indices(vals)
    ind.loc[(ind["source"] == "La2") & (ind["direction"] == "x"), "G"] *= 1 + 10 * REL_TOL  # one pair off
    out = check_claims(ind).set_index("claim")
    assert out.loc["fig6-z-la-lb-largest", "holds"] == "partially"
    assert "La1, La2 are not above d" in out.loc["fig6-z-la-lb-largest", "reason"]
    assert out.loc["fig6-z-offsets-zero", "holds"] == "partially"
    assert out.loc["fig6-z-offsets-zero", "reason"].startswith("2 of 4 are zero")
    assert out.loc["fig6-x-cancel", "holds"] == "partially" and "not La1/La2" in out.loc["fig6-x-cancel", "reason"]
    assert "La1 0.38 + La2 -0.38" in out.loc["fig6-x-cancel", "measured"]


def test_a_cancellation_within_rounding_holds_and_zero_columns_are_named():
    vals = dict(PAPER)
    vals[("phi2", "x")] = (0.0, 0.0)
    ind = _indices(vals)
    ind.loc[(ind["source"] == "La2") & (ind["direction"] == "x"), "G"] *= 1 + 1e-12  # rounding, not asymmetry
    out = check_claims(ind).set_index("claim")
    assert out.loc["fig6-x-cancel", "holds"] == "yes"
    assert out.loc["fig7-x-cancel", "holds"] == "yes"
    assert "phi21/phi22 cancel only because both columns are zero" in out.loc["fig7-x-cancel", "reason"]
    assert out.loc["fig9-x-phi2-largest", "holds"] == "no"


def test_claims_apply_to_par2_only():
    ind = _indices(PAPER)
    assert not applies(ind[~ind["source"].str.startswith("phi2")])
    assert not applies(ind.assign(source=ind["source"].str.replace("Lb", "L")))


@pytest.mark.parametrize("claim", CLAIMS, ids=lambda c: c.id)
def test_claim_ids_are_documented(claim):
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "outputs.md").read_text()
    assert f"`{claim.id}`" in doc


def test_quantity_names_the_unit_of_the_measured_values():
    q = dict(zip(check_claims(_indices(PAPER))["claim"], check_claims(_indices(PAPER))["quantity"]))
    assert q["fig6-x-cancel"] == "G_x of the linear sources [mm/mm]"
    assert q["fig7-x-cancel"] == "G_x of the angular sources [mm/rad]"
    assert q["fig8-x-offsets-largest"] == "VG_x of the linear sources [(mm/mm)²]"
    assert q["fig9-x-phi2-largest"] == "VG_x of the angular sources [(mm/rad)²]"

"""The paper's qualitative claims about its Figs. 6–9, checked on every model (``claims.csv``).

The paper reads four bar charts of its index over the PAR2 workspace — G of the
linear sources (Fig. 6), G of the angular sources (Fig. 7), VG of the linear
(Fig. 8) and of the angular sources (Fig. 9), per direction x and z — and states
what they show. :data:`CLAIMS` restates each statement in our words with an ID;
:func:`check_claims` checks it on indices.csv, per model, and says why in numbers.

Three kinds of check (``kind``):

* ``cancel`` — the two chains' mirror-image sources cancel: ``G(P1) + G(P2) = 0``
  for every pair, within :data:`REL_TOL` of the pair's larger ``|G|``;
* ``zero`` — the sources have no influence: ``|G| <= REL_TOL`` × the largest
  ``|G|`` of their unit group in that direction;
* ``largest`` — the sources hold the largest values of the quantity in their
  unit group: ``yes`` if every one of them is above every other source of the
  group, ``partially`` if the largest of the group is one of them but not all
  of them are above the rest, ``no`` otherwise.

A ``cancel`` or ``zero`` check that holds for some pairs (sources) but not all
is ``partially``. REL_TOL is 1e-6: the PAR2 workspace grid is mirror-symmetric,
so a cancellation by symmetry is exact to rounding (about 1e-15 relative), while
any real asymmetry of the machine or the workspace is far larger.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

__all__ = ["CLAIMS", "Claim", "REL_TOL", "applies", "check_claims"]

#: relative tolerance of "cancels" and "is zero" (see the module docstring)
REL_TOL = 1e-6


@dataclass(frozen=True)
class Claim:
    """One qualitative claim of the paper: ``sources`` are PAR2 source stems (``La`` = La1 and La2)."""

    id: str
    figure: str
    statement: str
    kind: str          # cancel | zero | largest
    quantity: str      # G | VG
    direction: str     # x | z
    group: str         # linear | angular
    sources: tuple


#: the claims, in the paper's order (docs/outputs.md, claims.csv, defines the columns)
CLAIMS = (
    Claim("fig6-x-cancel", "Fig. 6", "In x, the G of every linear source of chain 1 (D1, La1, Lb1, d1) cancels "
          "that of its mirror image in chain 2, by the symmetry of the machine about the z axis.",
          "cancel", "G", "x", "linear", ("D", "La", "Lb", "d")),
    Claim("fig6-z-la-lb-largest", "Fig. 6", "In z, La_i and Lb_i have the largest G of the linear sources: they "
          "are the linear errors that matter most on average.", "largest", "G", "z", "linear", ("La", "Lb")),
    Claim("fig6-z-offsets-zero", "Fig. 6", "In z, the offsets D_i and d_i have no influence (G = 0).",
          "zero", "G", "z", "linear", ("D", "d")),
    Claim("fig7-x-cancel", "Fig. 7", "In x, the G of the angular sources phi11, phi21 cancels that of their "
          "mirror images phi12, phi22.", "cancel", "G", "x", "angular", ("phi1", "phi2")),
    Claim("fig7-z-phi2-largest", "Fig. 7", "In z, the passive-joint angles phi21, phi22 have the largest G of the "
          "angular sources.", "largest", "G", "z", "angular", ("phi2",)),
    Claim("fig8-x-offsets-largest", "Fig. 8", "In x, the offsets D_i and d_i have the largest VG of the linear "
          "sources: their influence varies most over the workspace.", "largest", "VG", "x", "linear", ("D", "d")),
    Claim("fig9-x-phi2-largest", "Fig. 9", "In x, the passive-joint angles phi21, phi22 have the largest VG of the "
          "angular sources: their influence varies most over the workspace.",
          "largest", "VG", "x", "angular", ("phi2",)),
)

COLUMNS = ["claim", "figure", "statement", "model", "quantity", "measured", "holds", "reason"]


def _pair(stem: str) -> tuple[str, str]:
    """PAR2 source names of a stem: ``La`` -> (La1, La2); ``phi2`` -> (phi21, phi22)."""
    return f"{stem}1", f"{stem}2"


def applies(indices: pd.DataFrame) -> bool:
    """True when indices.csv has every PAR2 source the claims name (the claims are about PAR2)."""
    have = set(indices["source"])
    return all(set(_pair(s)) <= have for c in CLAIMS for s in c.sources)


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _check(claim: Claim, sub: pd.DataFrame) -> tuple[str, str, str]:
    """(measured, holds, reason) of one claim on one model's rows of indices.csv."""
    rows = sub[(sub["direction"] == claim.direction) & (sub["group"] == claim.group)]
    val = dict(zip(rows["source"], rows[claim.quantity].astype(float)))
    q = f"{claim.quantity}_{claim.direction}"
    names = [n for s in claim.sources for n in _pair(s)]
    if claim.kind == "cancel":
        parts, ok = [], []
        for s in claim.sources:
            a, b = (val[n] for n in _pair(s))
            scale = max(abs(a), abs(b))
            ok.append(abs(a + b) <= REL_TOL * scale if scale > 0 else True)
            parts.append(f"{_pair(s)[0]} {_fmt(a)} + {_pair(s)[1]} {_fmt(b)} = {_fmt(a + b)}"
                         + (" (both zero)" if scale == 0 else ""))
        measured = "; ".join(parts)
        n_ok = sum(ok)
        holds = "yes" if all(ok) else "partially" if n_ok else "no"
        bad = [f"{_pair(s)[0]}/{_pair(s)[1]}" for s, k in zip(claim.sources, ok) if not k]
        reason = (f"{n_ok} of {len(ok)} pairs cancel to within {REL_TOL:g} of the pair's larger |{q}|"
                  + (f"; not {', '.join(bad)}" if bad else ""))
        zero = [f"{_pair(s)[0]}/{_pair(s)[1]}" for s in claim.sources if max(abs(val[n]) for n in _pair(s)) == 0]
        if zero:
            reason += f"; {', '.join(zero)} cancel only because both columns are zero"
        return measured, holds, reason
    group_max = max(abs(v) for v in val.values())
    if claim.kind == "zero":
        ok = [abs(val[n]) <= REL_TOL * group_max for n in names]
        measured = "; ".join(f"{n} {_fmt(val[n])}" for n in names) + f" (largest |{q}| of the group {_fmt(group_max)})"
        holds = "yes" if all(ok) else "partially" if any(ok) else "no"
        reason = f"{sum(ok)} of {len(ok)} are zero to within {REL_TOL:g} of the group's largest |{q}|"
        return measured, holds, reason
    # largest: by |G| (signed G: its size), VG as it is
    score = {n: abs(v) for n, v in val.items()}
    others = {n: v for n, v in score.items() if n not in names}
    top_other = max(others, key=lambda n: (others[n], n)) if others else None
    top = max(score, key=lambda n: (score[n], n))
    above = [n for n in names if top_other is None or score[n] > others[top_other]]
    label = f"|{q}|" if claim.quantity == "G" else q
    measured = ("; ".join(f"{n} {_fmt(score[n])}" for n in names)
                + (f" | largest other: {top_other} {_fmt(others[top_other])}" if top_other else ""))
    if len(above) == len(names):
        holds, reason = "yes", f"every one of {', '.join(names)} has a larger {label} than any other {claim.group} source"
    elif score[top] > (others[top_other] if top_other else -np.inf) and top in names:
        holds = "partially"
        reason = (f"{', '.join(above)} lead, but {', '.join(n for n in names if n not in above)} "
                  f"{'is' if len(names) - len(above) == 1 else 'are'} not above {top_other} "
                  f"({_fmt(others[top_other])})")
    else:
        holds = "no"
        reason = f"{top_other} ({_fmt(others[top_other])}) has a larger {label} than every one of {', '.join(names)}"
    return measured, holds, reason


def _unit(claim: Claim) -> str:
    """Unit of the claim's values: G in mm per source unit (PAR2's outputs are positions), VG its square."""
    g = "mm/mm" if claim.group == "linear" else "mm/rad"
    return g if claim.quantity == "G" else f"({g})²"


def check_claims(indices: pd.DataFrame) -> pd.DataFrame:
    """claims.csv: every claim of :data:`CLAIMS` on every model of ``indices`` (indices.csv), in the paper's order."""
    rows = []
    for claim in CLAIMS:
        for model in dict.fromkeys(indices["model"]):
            measured, holds, reason = _check(claim, indices[indices["model"] == model])
            rows.append({"claim": claim.id, "figure": claim.figure, "statement": claim.statement, "model": model,
                         "quantity": f"{claim.quantity}_{claim.direction} of the {claim.group} sources "
                                     f"[{_unit(claim)}]",
                         "measured": measured, "holds": holds, "reason": reason})
    return pd.DataFrame(rows, columns=COLUMNS)

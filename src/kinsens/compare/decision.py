"""The answer first: the decision paragraph of the report and of ``summary.md``.

Every number is read from the study's frames (verdict.csv, vital_sets.csv,
precision_design.csv, design_review.csv, contributors.csv, indices.csv);
nothing here is specific to a mechanism. The paragraph answers, in order:

1. what dominates the error of the exact machine (the closed-loop model when
   the study has it) and so which tolerances to tighten;
2. what tightening buys, from the Monte-Carlo precision design (the exact
   error of sampled machines: the design to design with);
3. whether the claimed (the paper's) vital set survives on the exact machine;
4. that the deterministic "every source at +t" figure is sign-dependent;
5. how sure the verdict is (resolved or not, reduced run or not) and the
   design review against the spec.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from kinsens.compare.ranking import overlapping, rank_correlation, share_set

__all__ = ["AGREE_TAU", "EXACT_MODEL", "REFERENCE_METHODS", "decision_sentences", "exact_model", "group_sentences",
           "reference_method"]

#: the model of the physical machine (preferred for the decision when the study has it)
EXACT_MODEL = "closed-loop"
#: the paper's model
PAPER_MODEL = "chain-sum"
#: methods the decision rests on, best first (Monte-Carlo through the exact kinematics first)
REFERENCE_METHODS = ("sobol_ST", "efast_ST", "sobol_ST_norm", "linear", "morris", "delta", "G_norm")
#: the paper's own index, best first
PAPER_METHODS = ("G_z", "G_norm")

METHOD_WORDS = {
    "sobol_ST": "total Sobol index (ST) of the exact error",
    "efast_ST": "total eFAST index of the exact error",
    "sobol_ST_norm": "total Sobol index (ST) of the exact error norm",
    "linear": "linearised variance",
    "morris": "Morris μ* of the exact error norm",
    "delta": "delta index of the exact error norm",
    "G_norm": "paper's index ‖G‖",
    "G_z": "paper's index G_z",
}


#: what a method's total score is, for "they hold x % of ..." (Sobol ST and μ* are not shares: their sum is)
METHOD_TOTAL = {
    "sobol_ST": "summed total Sobol indices (ST) of the exact error",
    "efast_ST": "summed total eFAST indices of the exact error",
    "sobol_ST_norm": "summed total Sobol indices (ST) of the exact error norm",
    "linear": "linearised error variance",
    "morris": "summed Morris μ* of the exact error norm",
    "delta": "summed delta indices of the exact error norm",
}


def _names(cell) -> list[str]:
    if cell is None or (isinstance(cell, float) and np.isnan(cell)):
        return []
    return [s for s in str(cell).split(",") if s]


def _list(names) -> str:
    names = list(names)
    if not names:
        return "none"
    if len(names) == 1:
        return names[0]
    return ", ".join(names[:-1]) + " and " + names[-1]


def _short(names, n: int = 4) -> str:
    """At most ``n`` names, then 'and k more'."""
    names = list(names)
    if len(names) <= n + 1:
        return _list(names)
    return ", ".join(names[:n]) + f" and {len(names) - n} more"


def _pct_change(pct: float, what: str = "the mean error") -> str:
    return f"lowers {what} by {pct:.1f} %" if pct >= 0 else f"raises {what} by {-pct:.1f} %"


def exact_model(models) -> str:
    """The model the decision is about: the closed-loop (physical) model when present, else the last one."""
    models = list(models)
    return EXACT_MODEL if EXACT_MODEL in models else models[-1]


def reference_method(verdict: pd.DataFrame, model: str) -> str | None:
    """The best available method of :data:`REFERENCE_METHODS` for ``model`` in verdict.csv."""
    have = set(verdict.loc[verdict["model"] == model, "method"])
    return next((m for m in REFERENCE_METHODS if m in have), None)


def _row(frame: pd.DataFrame, model: str, method: str):
    sub = frame[(frame["model"] == model) & (frame["method"] == method)]
    return sub.iloc[0] if len(sub) else None


def _design(design: pd.DataFrame | None, model: str, evaluation: str) -> dict | None:
    if design is None:
        return None
    sub = design[(design["model"] == model) & (design["evaluation"] == evaluation)].set_index("scenario")
    if not {"baseline", "vital_reduced", "nonvital_reduced"} <= set(sub.index):
        return None
    return {"base": float(sub.loc["baseline", "mean_error_mm"]),
            "vital": float(sub.loc["vital_reduced", "improvement_pct"]),
            "others": float(sub.loc["nonvital_reduced", "improvement_pct"])}


def _zero_sources(indices: pd.DataFrame | None, model: str) -> list[str]:
    """Sources whose G and VG vanish in every direction on ``model`` (they cannot move the end-effector)."""
    if indices is None or not len(indices):
        return []
    scale = float(np.nanmax(np.abs(indices["G"].to_numpy(dtype=float)))) or 1.0
    sub = indices[indices["model"] == model]
    z = ((sub["G"].abs() <= 1e-12 * scale) & (sub["VG"].abs() <= 1e-24 * scale ** 2)).groupby(
        sub["source"], sort=False).all()
    return [s for s, v in z.items() if v]


#: Kendall tau-b thresholds of "agrees" / "agrees in part" between the paper's G and Sobol ST (docs/theory.md §1)
AGREE_TAU = (0.7, 0.3)


def _failure_sentence(errors: pd.DataFrame | None, model: str) -> str:
    """A sentence on the sampled machines of ``model`` that failed to assemble (errors.csv), or ""."""
    if errors is None or not len(errors) or "n_failed" not in errors:
        return ""
    e = errors[errors["model"] == model]
    nf, n = int(e["n_failed"].sum()), int(e["n_samples"].sum())
    if not nf:
        return ""
    hit = int((e["n_failed"] > 0).sum())
    where = "every one of its" if hit == len(e) else f"{hit} of its"
    return (f"On the {model} model {100 * nf / n:.3g} % of the sampled machine evaluations cannot assemble, at "
            f"{where} {len(e)} workspace poses (errors.csv n_failed): the tolerances carry those machines across a "
            "singularity or out of their assembly mode. The Monte-Carlo indices and error statistics of a pose with "
            "a failed machine are undefined (NaN) and left out of every aggregate"
            + (", so none is defined here" if hit == len(e) else "")
            + ", and the precision design's means count only the machines that assemble; smaller tolerances, or a "
            "workspace farther from the singularity, give a study that can answer.")


#: the exact error departing from the first-order prediction J dP by this share of its RMS (errors.csv
#: linearisation_rel) at some pose is said in the answer; the committed studies stay below 0.1 %
NONLINEAR_REL = 0.01


def _linearity_sentence(errors: pd.DataFrame | None, model: str) -> str:
    """A sentence where the exact error of ``model`` departs from J dP by NONLINEAR_REL of its RMS or more, or ""."""
    if errors is None or not len(errors) or "linearisation_rel" not in errors:
        return ""
    e = errors[errors["model"] == model]
    rel = e["linearisation_rel"].to_numpy(dtype=float)
    if not np.isfinite(rel).any() or np.nanmax(rel) < NONLINEAR_REL:
        return ""
    i = int(np.nanargmax(rel))
    n_over = int((rel >= NONLINEAR_REL).sum())
    return (f"On the {model} model the exact error departs from the first-order prediction J δP by up to "
            f"{100 * rel[i]:.3g} % of its RMS (at pose {e['pose'].iloc[i]}; {n_over} of {len(e)} poses at "
            f"{100 * NONLINEAR_REL:g} % or more; errors.csv linearisation_rel): the machine is near a singularity "
            "there, or its tolerances are large, so the first-order indices (the paper's G and VG, the linear "
            "shares) describe it only roughly, and the Monte-Carlo indices of the exact error are the ones to read.")


def _kendall(a: np.ndarray, b: np.ndarray) -> float:
    return rank_correlation(np.asarray(a, dtype=float), np.asarray(b, dtype=float))[0]


def tie_levels(values, conf) -> np.ndarray:
    """Values made equal where they cannot be told apart: sorted, a value joins the tie group of the one below it
    when their gap is within the larger of their half-widths ``conf``. Returns each value's group level (its
    rank), so that a rank correlation counts such sources as tied instead of reading noise as an order."""
    v = np.asarray(values, dtype=float)
    c = np.broadcast_to(np.asarray(conf, dtype=float), v.shape)
    order = np.argsort(v, kind="stable")
    level = np.empty(v.size)
    k = 0
    for i, j in enumerate(order):
        if i and v[j] - v[order[i - 1]] > max(c[j], c[order[i - 1]]):
            k += 1
        level[j] = k
    return level


def group_sentences(frames: dict, groups, model: str, *, share: float = 0.9, dominant: bool = True) -> list[str]:
    """Per output group of the exact model: what dominates it, and whether the paper's G agrees with Sobol.

    Parameters
    ----------
    frames : dict
        The study's frames (``gsa``, ``ranking``).
    groups : sequence of (name, joint, norm)
        The mechanism's output groups: group name (``position``, ``orientation``),
        its joint Sobol target (``xz``, ``xyz``, ``rot``) and its norm label
        (``norm``, ``rot_norm``; the paper's index of the group is ``G_<norm>``).
    model : str
        The model the sentences are about (the exact machine).
    share : float
        The vital-set share: the dominant sources are the fewest, by decreasing
        Sobol ST, holding this share of the group's summed ST.
    dominant : bool
        Name the dominant sources (False: the agreement only, for a machine with
        one output group whose dominant sources the answer already names).

    Returns one sentence per output group, empty without Sobol results. The
    agreement is Kendall's tau-b between ``|G_<norm>|`` and Sobol ST over the
    sources of one unit group (G of a length and G of an angle are not
    comparable), "agrees" from :data:`AGREE_TAU`'s first threshold, "agrees in
    part" from its second. Sources that cannot be told apart count as tied
    (:func:`tie_levels`: G within 1e-6 of its largest value, Sobol ST within
    the bootstrap half-widths), so that noise between tied sources is not read
    as an order.
    """
    gsa, ranking = frames.get("gsa"), frames.get("ranking")
    if gsa is None or ranking is None or not len(gsa):
        return []
    out = []
    for name, joint, norm in groups:
        sel = gsa[(gsa["model"] == model) & (gsa["method"] == "sobol") & (gsa["index"] == "ST")
                  & (gsa["aggregation"] == "gamboa") & (gsa["poses"] == "workspace")]
        target = joint if (sel["output"] == joint).any() else norm
        rows = sel[sel["output"] == target].set_index("source")
        st = rows["value"].astype(float)
        if not len(st) or not np.isfinite(st.to_numpy()).any():
            continue
        st = st.fillna(0.0).clip(lower=0.0)
        conf = rows["conf"].astype(float).fillna(0.0)
        order = st.sort_values(ascending=False, kind="stable")
        total = float(order.sum())
        if total <= 0:
            continue
        # the vital set's rule (vital_sets.csv): whole groups of tied scores, a prefix of `order`
        n_in = int(share_set(order.to_numpy(), share, list(order.index)).sum())
        top = order.head(n_in)
        what = "position" if name == "position" else "orientation"
        if not dominant:
            s = f"Against the Sobol ST of the exact {what} error on the {model} model"
        elif n_in > 5 or n_in > len(order) / 2:
            s = (f"On the {model} model no small set dominates the {what} error: {n_in} of {len(order)} sources "
                 f"hold {100 * float(top.sum()) / total:.0f} % of its summed Sobol ST (target {target}), the "
                 "largest " + _list(f"{k} ({100 * v / total:.0f} %)" for k, v in order.head(3).items()))
        else:
            s = (f"The {what} error on the {model} model is dominated by {_list(top.index)}, holding "
                 f"{100 * float(top.sum()) / total:.0f} % of its summed Sobol ST (target {target})")
        g = ranking[(ranking["model"] == model) & (ranking["method"] == f"G_{norm}")]
        bits = []
        for unit, sub in g.groupby("group", sort=False):
            sub = sub[sub["source"].isin(st.index) & np.isfinite(sub["score"].to_numpy(dtype=float))]
            if len(sub) < 3:  # too few sources with a defined G (Se undefined: undefined.csv)
                continue
            g_abs = sub["score"].abs().to_numpy(dtype=float)
            tau = _kendall(tie_levels(g_abs, 1e-6 * max(float(np.nanmax(g_abs)), 1e-300)),
                           tie_levels(st.loc[sub["source"]].to_numpy(), conf.loc[sub["source"]].to_numpy()))
            if not np.isfinite(tau):
                continue
            word = ("agrees" if tau >= AGREE_TAU[0] else "agrees in part" if tau >= AGREE_TAU[1]
                    else "does not agree")
            gs = sub.set_index("source")["score"].abs()
            g_top = list(gs.index[gs >= gs.max() * (1 - 1e-6)])
            ss, cs = st.loc[gs.index], conf.loc[gs.index]
            lead = ss.idxmax()
            s_top = overlapping(ss, cs, lead)  # intervals overlapping the largest
            both = [x for x in g_top if x in s_top]
            if both and lead in both:
                same = f"both put {_short(sorted(both))} first"
            elif both:  # G's first is not Sobol's largest, only within its intervals
                same = f"G puts {_short(sorted(both))} first, within the Sobol intervals of the largest, {lead}"
            else:
                same = f"G puts {_short(g_top)} first, Sobol {_short(s_top)}"
            bits.append(f"{word} over the {unit} sources (Kendall τ-b {tau:.2f}; {same})")
        if bits:
            s += ("," if not dominant else ";") + f" the paper's index G_{norm} " + "; it ".join(bits)
        elif not dominant:
            continue
        out.append(s + " (gsa.csv, ranking.csv).")
    return out


def _rules_differ(frames: dict, verdict: pd.DataFrame, model: str, ref: str, claimed, refuted) -> str:
    """Why the paper's index confirms claimed sources that the Monte-Carlo verdict refutes (two vital-set
    rules), naming those sources and their share of the reference score; '' where nothing needs explaining."""
    if str(ref).startswith(("G_", "VG_")):
        return ""
    by_g = set()
    for m in PAPER_METHODS:
        for mod in dict.fromkeys(verdict["model"]):
            r = _row(verdict, mod, m)
            if r is not None:
                by_g |= set(_names(r["confirmed"]))
    zero = set(_zero_sources(frames.get("indices"), model))
    both = [c for c in claimed if c in by_g and c in refuted and c not in zero]
    vs = frames.get("vital_sets")
    if not both or vs is None:
        return ""
    rows = vs[(vs["model"] == model) & (vs["method"] == ref)].set_index("source")
    shares = [float(rows.loc[c, "share"]) for c in both if c in rows.index]
    if len(shares) != len(both):
        return ""
    each = (f"{100 * shares[0]:.2g} % each" if np.allclose(shares, shares[0], rtol=0.05)
            else _list(f"{100 * v:.2g} %" for v in shares) + " respectively")
    return (f". The two verdicts use different rules: the paper's G ranks the sources within each unit group "
            f"(errors in mm and in rad share no scale), so {_list(both)} can lead their group; the "
            f"{METHOD_WORDS.get(ref, ref)} compares every source on one scale, its share of the error variance at "
            f"the study's tolerances, where {_list(both)} hold {each} (vital_sets.csv)")


def _target_differs(verdict: pd.DataFrame, model: str, ref: str, claimed) -> str:
    """A sentence where the Sobol ST of the error norm (the quantity a spec bounds) gives another verdict on the
    claimed sources than the reference method's joint components target, or ""."""
    alt = "sobol_ST_norm"
    if ref != "sobol_ST":
        return ""
    a, b = _row(verdict, model, ref), _row(verdict, model, alt)
    if a is None or b is None:
        return ""
    by = {w: (set(_names(a[w])) & set(claimed), set(_names(b[w])) & set(claimed))
          for w in ("confirmed", "refuted", "unresolved")}
    if all(x == y for x, y in by.values()):
        return ""
    bits = [f"{w} {_list(sorted(y))}" for w, (x, y) in by.items() if y]
    return (f"By the Sobol ST of the error norm instead (what a spec bounds; {alt}): {'; '.join(bits)} "
            "(verdict.csv).")


def decision_sentences(frames: dict, models, claimed, *, reduce_factor: float, spec_mm: float | None = None,
                       reduced_run: bool = False, samples: int | None = None,
                       mc_design_samples: int | None = None, spec_arcsec: float | None = None) -> list[str]:
    """Three to six plain sentences a precision engineer can act on (plain text, CSVs cited).

    Parameters
    ----------
    frames : dict
        The study's frames by CSV stem (``verdict``, ``vital_sets``,
        ``precision_design``, ``indices``, ``design_review``, ``contributors``).
    models : sequence of str
        The study's models.
    claimed : sequence of str
        The claimed vital set.
    reduce_factor : float
        The precision design's reduction factor.
    spec_mm : float, optional
        The accuracy requirement of the design review.
    reduced_run : bool
        True for a ``--quick`` / ``--samples`` run (intervals wider than the study's).
    samples, mc_design_samples : int, optional
        Saltelli base sample N and machines per precision-design scenario (for the text).
    """
    verdict, vs = frames.get("verdict"), frames.get("vital_sets")
    design, indices = frames.get("precision_design"), frames.get("indices")
    claimed = sorted(claimed, key=str)
    models = [m for m in models if verdict is not None and m in set(verdict["model"])]
    if verdict is None or not len(verdict) or not models:
        return []
    model = exact_model(models)
    where = f"the exact machine ({model} model)" if model == EXACT_MODEL else f"the {model} model"
    ref = reference_method(verdict, model)
    out = []
    zero = _zero_sources(indices, model)

    # 0. machines that cannot assemble: first, since they leave the Monte-Carlo figures of their poses undefined
    for said in (_failure_sentence(frames.get("errors"), model), _linearity_sentence(frames.get("errors"), model)):
        if said:
            out.append(said)

    # 1. what dominates, what to tighten
    vrow = _row(verdict, model, ref) if ref else None
    dominant: list[str] = []
    if vs is not None and vrow is not None:
        sub = vs[(vs["model"] == model) & (vs["method"] == ref)]
        inset = sub[sub["in_set"].astype(bool)]
        words = METHOD_TOTAL.get(ref, METHOD_WORDS.get(ref, ref))
        dominant = list(inset["source"])
        spread = len(inset) > len(sub) / 2 or len(inset) > 2 * max(len(claimed), 1)
        if len(inset) and vrow["rule"] == "share" and spread:
            held = 100 * float(inset["share"].sum())
            top = inset.head(3)
            s = (f"On {where} no small set of sources dominates the error: it takes {len(inset)} of {len(sub)} "
                 f"sources to hold {held:.0f} % of the {words}, the largest being "
                 + _list(f"{r.source} ({100 * r.share:.0f} %)" for r in top.itertuples())
                 + " (vital_sets.csv); tightening any one tolerance buys little: tighten them by decreasing share, "
                 "sources whose scores lie within one another's bootstrap intervals counting as equal")
        elif len(inset) and vrow["rule"] == "share":
            held = 100 * float(inset["share"].sum())
            s = (f"On {where} the error is dominated by {_list(inset['source'])}, which hold {held:.0f} % of the "
                 f"{words} (vital_sets.csv): tighten the tolerances of {_list(inset['source'])} first")
        elif len(inset):
            s = (f"On {where} the {words} ranks {_list(inset['source'])} first in their unit groups "
                 f"(vital_sets.csv): tighten those tolerances first")
        else:
            s = ""
        if s:
            if zero:
                s += (f" — {_list(zero)} cannot move the end-effector at all (zero columns in indices.csv), so "
                      "tightening them does nothing")
            out.append(s + ".")

    # 2. what it buys: the Monte-Carlo precision design
    mc = _design(design, model, "monte-carlo")
    if mc is not None:
        n = f" of {mc_design_samples} sampled machines per scenario" if mc_design_samples else ""
        base = f"the mean error of {mc['base']:.3g} mm"
        among = [x for x in dominant if x not in claimed]
        among = f" (among them {_short(among)})" if among else ""
        out.append(f"Design with the Monte-Carlo precision design (the exact error{n}): on the {model} model, "
                   f"dividing the tolerances of the claimed vital set ({_list(claimed)}) by {reduce_factor:g} "
                   f"{_pct_change(mc['vital'], base)}, dividing those of all the other sources{among} "
                   f"{_pct_change(mc['others'], 'it')} (precision_design.csv).")

    # 3. does the claimed vital set survive?
    if vrow is not None:
        conf, ref_, unres = _names(vrow["confirmed"]), _names(vrow["refuted"]), _names(vrow["unresolved"])
        fate = {"confirmed": "survives", "refuted": "does not survive", "partial": "survives only in part",
                "unresolved": "is not decided at this sample size"}.get(vrow["status"], vrow["status"])
        bits = []
        if conf:
            bits.append(f"confirmed: {_list(conf)}")
        if ref_:
            bits.append(f"refuted: {_list(ref_)}")
        claimed_unres = [c for c in unres if c in claimed]
        if claimed_unres:
            bits.append(f"unresolved: {_list(claimed_unres)}")
        added = _names(vrow["added"])
        if vrow["status"] == "partial" and len(conf) == len(claimed) and added:
            # every claimed source is in: the claim is short of the vital set, not wrong about its members
            fate = "survives"
            bits.append(f"but it is not the whole vital set, which also holds {_short(added)} (added)")
        s = (f"The claimed vital set ({_list(claimed)}) {fate} on {where}: by the {METHOD_WORDS.get(ref, ref)}, "
             f"{'; '.join(bits)} (verdict.csv)")
        paper = [(m, _row(verdict, PAPER_MODEL, m)) for m in PAPER_METHODS]
        paper = [(m, r) for m, r in paper if r is not None]
        if PAPER_MODEL in models and paper and model != PAPER_MODEL:
            (m0, r0), rest = paper[0], paper[1:]
            s += (f", whereas on the paper's {PAPER_MODEL} model the paper's index {m0} confirms "
                  f"{int(r0['n_confirmed'])} of {int(r0['k'])}"
                  + "".join(f" ({m}: {int(r['n_confirmed'])} of {int(r['k'])})" for m, r in rest))
        s += _rules_differ(frames, verdict, model, ref, claimed, ref_)
        out.append(s + ".")
        other = _target_differs(verdict, model, ref, claimed)
        if other:
            out.append(other)

    # 4. the deterministic figure is sign-dependent
    det = _design(design, model, "deterministic")
    if det is not None:
        out.append(f"The deterministic design (every source at +t, the paper's Fig. 14) says that reducing the "
                   f"claimed set {_pct_change(det['vital'])} on the {model} model, but a sum of signed "
                   "contributions depends on the signs chosen (opposite signs cancel): it is not a statement about "
                   "a tolerance.")

    # 5. how sure, and the spec
    if vrow is not None:
        n_unres = int(vrow["n_unresolved"])
        if str(ref).startswith(("G_", "VG_")):
            s = ("This study ran no Monte-Carlo method, so the verdict rests on the deterministic index alone and "
                 "the exact machine's error distribution is not checked")
            if n_unres:
                s += f"; ties leave {_list(_names(vrow['unresolved']))} unresolved"
        elif n_unres:
            s = (f"Not every membership is resolved: {_short(_names(vrow['unresolved']), 5)} could fall either side of "
                 "the vital-set boundary within the bootstrap intervals")
        else:
            s = "Every membership in this verdict is resolved by the bootstrap intervals"
        if reduced_run:
            s += (f" (a reduced run{f', N = {samples}' if samples else ''}: its wider intervals leave more "
                  "memberships unresolved instead of flipping them)")
        rev, con = frames.get("design_review"), frames.get("contributors")
        if spec_mm is not None and rev is not None and con is not None and len(rev[rev["model"] == model]):
            r = rev[rev["model"] == model]
            w = r[r["worst"].astype(bool)].iloc[0]
            frac = float(con.loc[con["model"] == model, "p_meet_all_poses"].iloc[0])
            req = f"{spec_mm:g} mm" + (f" and {spec_arcsec:g} arcsec" if spec_arcsec else "")
            p95 = float(w["p95_mm"])
            s += (f"; {100 * frac:.1f} % of the sampled machines meet the {req} spec at every pose, and "
                  f"the worst pose {w['pose']} has "
                  + (f"P95 = {p95:.3g} mm" if np.isfinite(p95) else "no defined P95 (machines fail there)")
                  + " (design_review.csv)")
            err = frames.get("errors")
            if spec_arcsec and err is not None and "rot_p95_arcsec" in err:
                e = err[err["model"] == model]
                if len(e) and np.isfinite(e["rot_p95_arcsec"].to_numpy(dtype=float)).any():
                    k = e["rot_p95_arcsec"].astype(float).idxmax()
                    rot = float(e.loc[k, "rot_p95_arcsec"])
                    s += (f"; the orientation error's P95 reaches {rot:.3g} arcsec at {e.loc[k, 'pose']} against "
                          f"the {spec_arcsec:g} arcsec spec (errors.csv)"
                          + (", so orientation, not position, is what fails the spec there" if rot > spec_arcsec
                             and float(w['p95_mm']) <= spec_mm else ""))
        out.append(s + ".")
    return out

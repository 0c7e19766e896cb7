"""When does a ranking stop changing as the sample size grows? (convergence.csv)"""

from __future__ import annotations

import numpy as np

__all__ = ["convergence_output", "convergence_stability"]


def convergence_stability(convergence, output=None, index="ST", k=None):
    """When does the ranking stop changing? One row per model.

    For the sub-sample sizes of convergence.csv, the smallest N from which
    (for every larger N as well) the top-``k`` set, the top source, and the
    full order of the sources equal those at the largest N. ``output`` is the
    joint components output when present, else ``"norm"`` (:func:`convergence_output`). Returns a DataFrame: model, output, index, N_max,
    top1, topk, k, N_top1_stable, N_topk_stable, N_order_stable.
    """
    import pandas as pd

    output = output or convergence_output(convergence)
    rows = []
    for m, sub in convergence[(convergence["output"] == output) & (convergence["index"] == index)].groupby(
            "model", sort=False):
        piv = sub.pivot_table(index="N", columns="source", values="value", aggfunc="first").sort_index()
        if piv.empty:  # no index defined at any N (every pose lost a machine): nothing converges, no row
            continue
        sizes = list(piv.index)
        kk = k if k is not None else min(3, piv.shape[1])
        orders = [tuple(piv.columns[np.lexsort((np.asarray(piv.columns, dtype=str),
                                                -np.nan_to_num(piv.loc[n].to_numpy(dtype=float), nan=-np.inf)))])
                  for n in sizes]

        def stable(f):
            last = f(orders[-1])
            first = len(sizes) - 1
            while first > 0 and f(orders[first - 1]) == last:
                first -= 1
            return int(sizes[first])

        rows.append({"model": m, "output": output, "index": index, "N_max": int(sizes[-1]),
                     "top1": orders[-1][0], "topk": ", ".join(orders[-1][:kk]), "k": kk,
                     "N_top1_stable": stable(lambda o: o[0]),
                     "N_topk_stable": stable(lambda o: frozenset(o[:kk])),
                     "N_order_stable": stable(lambda o: o)})
    return pd.DataFrame(rows)


def convergence_output(convergence) -> str:
    """The output whose convergence is shown: the joint components target when present, else the norm."""
    outs = list(dict.fromkeys(convergence["output"]))
    joint = [o for o in outs if len(o) > 1 and o != "norm"]
    return joint[0] if joint else ("norm" if "norm" in outs else outs[0])

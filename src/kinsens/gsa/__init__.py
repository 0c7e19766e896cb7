"""Global sensitivity estimators: multi-output Sobol (Saltelli 2010, Jansen) with
Gamboa et al. (2013) aggregation, the delta moment-independent index
(Plischke et al. 2013) and Morris screening (SALib's elementary effects).

The names are loaded on first use: a worker that needs only the Sobol and
Morris estimators does not import the delta estimator's scipy.stats.
"""

from kinsens._lazy import lazy_exports

_NAMES = {"DeltaEstimate": "kinsens.gsa.delta", "delta_indices": "kinsens.gsa.delta",
          "MorrisEstimate": "kinsens.gsa.morris", "morris_indices": "kinsens.gsa.morris",
          **{n: "kinsens.gsa.sobol" for n in ("aggregate_gamboa", "aggregate_gamboa_bootstrap", "draw_resample_index",
                                              "saltelli_indices")}}
__all__ = sorted(_NAMES)
__getattr__, __dir__ = lazy_exports(__name__, _NAMES)

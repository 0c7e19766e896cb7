"""Monte-Carlo tolerance validation through the exact kinematics (docs/theory.md, "Monte-Carlo").

``designs`` describes the samples by a recipe that every process draws once
(bit-identical), ``kernel`` evaluates a chunk of poses in a worker, ``driver`` streams the chunks through joblib, and
``result`` holds the per-pose indices and their workspace aggregation.

The names are loaded on first use, so a worker that unpickles the kernel's
task imports the kernel and its estimators only (not pandas).
"""

from kinsens._lazy import lazy_exports

_NAMES = {"POINT_METHODS": "kinsens.montecarlo.designs", "WORKSPACE_METHODS": "kinsens.montecarlo.designs",
          "MCConfig": "kinsens.montecarlo.designs", "sample_methods": "kinsens.montecarlo.designs",
          "run_monte_carlo": "kinsens.montecarlo.driver", "linear_contributions": "kinsens.montecarlo.kernel",
          "MCResult": "kinsens.montecarlo.result"}
__all__ = sorted(_NAMES)
__getattr__, __dir__ = lazy_exports(__name__, _NAMES)

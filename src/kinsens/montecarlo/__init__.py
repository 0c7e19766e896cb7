"""Monte-Carlo tolerance validation through the exact kinematics (docs/theory.md, "Monte-Carlo").

``designs`` describes the samples by a recipe that every process draws once
(bit-identical), ``kernel`` evaluates a chunk of poses in a worker, ``driver`` streams the chunks through joblib, and
``result`` holds the per-pose indices and their workspace aggregation.
"""

from kinsens.montecarlo.designs import (
           POINT_METHODS,
           WORKSPACE_METHODS,
           MCConfig,
           sample_methods,
)
from kinsens.montecarlo.driver import run_monte_carlo
from kinsens.montecarlo.kernel import linear_contributions
from kinsens.montecarlo.result import MCResult

__all__ = ["MCConfig", "MCResult", "POINT_METHODS", "WORKSPACE_METHODS", "linear_contributions", "run_monte_carlo",
           "sample_methods"]

"""kinsens: which geometric errors of a manipulator really matter.

The paper's Jacobian-based indices (SI, G, VG) cross-checked against Sobol,
Morris, eFAST and delta indices through the exact nonlinear kinematics.

Notebook and script use::

    import kinsens
    study = kinsens.load_study("studies/par2_paper.toml")   # or kinsens.Study(mechanism=..., ...)
    result = study.run(n_jobs=2)                              # computes; writes nothing
    result.frames["ranking"]                                  # every CSV of the report as a DataFrame
    result.figures()                                          # matplotlib Figures
    result.write("reports/par2_paper")                        # the CLI's report folder

The public names below are loaded on first use (PEP 562), so ``import kinsens``
stays light (no SALib, scipy.stats, pandas or matplotlib).
"""

__version__ = "0.2.0"

_LAZY = {
    "Study": "kinsens.pipeline",
    "StudyResult": "kinsens.pipeline",
    "load_study": "kinsens.pipeline",
    "StudyError": "kinsens._validation",
    "OutputError": "kinsens.output",
    "MECHANISMS": "kinsens.mechanisms",
    "register": "kinsens.mechanisms",
}

__all__ = ["__version__", *_LAZY]


from kinsens._lazy import lazy_exports  # noqa: E402

__getattr__, __dir__ = lazy_exports(__name__, _LAZY)

import matplotlib

matplotlib.use("Agg")

import contextlib  # noqa: E402
import io  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

from kinsens.mechanisms import PAR2  # noqa: E402
from kinsens.study.workspace import paper13  # noqa: E402

REF_X, REF_Z = (-175.0, 175.0), (485.0, 635.0)


@pytest.fixture
def par2():
    return PAR2()


@pytest.fixture
def ref_points():
    return paper13(REF_X, REF_Z)


# --------------------------------------------------------------------------- #
# runs shared by several test modules (each is the slow part of its tests)
# --------------------------------------------------------------------------- #
@dataclass
class CliRun:
    """One ``kinsens run`` (``kinsens.cli.main``, in this process): what it wrote, printed and computed."""

    study: Path  #: the study file
    out: Path  #: the output folder
    ctx: object  #: the StudyResult ``run_study`` returned
    stdout: str
    stderr: str


def cli_run(folder: Path, text: str, *args: str) -> CliRun:
    """``kinsens run STUDY --out OUT *args`` of the study ``text``, with its stdout and stderr and the result."""
    import kinsens.pipeline as pipeline
    from kinsens.cli import main

    study, out = folder / "s.toml", folder / "out"
    study.write_text(text)
    results, run_study = [], pipeline.run_study

    def keep(*a, **k):  # the CLI's own run_study, its result kept
        results.append(run_study(*a, **k))
        return results[-1]

    o, e = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        mp.setattr(pipeline, "run_study", keep)
        code = main(["run", str(study), "--out", str(out), *args])
    assert code == 0 and len(results) == 1, e.getvalue()
    return CliRun(study, out, results[0], o.getvalue(), e.getvalue())


@pytest.fixture(scope="session")
def mc_cli(tmp_path_factory):
    """``kinsens run`` of test_cli.MC_STUDY (every Monte-Carlo method, 4 x 3 poses) with ``--quick --n-jobs 1``,
    progress and figures on: the run the report, progress, CLI and API tests look at."""
    from .test_cli import MC_STUDY

    return cli_run(tmp_path_factory.mktemp("mc_cli"), MC_STUDY, "--quick", "--n-jobs", "1")


@pytest.fixture(scope="session")
def example_cli(tmp_path_factory):
    """``kinsens run --quiet`` of test_study.EXAMPLE (the flagship's deterministic part, 15 x 7 poses), figures
    on: the run the CLI, ``kinsens list`` and report tests look at."""
    from .test_study import EXAMPLE

    return cli_run(tmp_path_factory.mktemp("example_cli"), EXAMPLE, "--quiet")

"""Progress over every stage of a run (one line per stage on stderr), silent with --quiet."""

import re

from kinsens.cli import main

from .test_cli import MC_STUDY

STUDY = MC_STUDY.replace('methods = ["sobol", "morris", "efast"]', 'methods = ["sobol"]')
STAGES = ("prepare", "deterministic", "design", "monte_carlo", "compare", "figures", "report")


def _run(tmp_path, capsys, *extra):
    p = tmp_path / "s.toml"
    p.write_text(STUDY)
    out = tmp_path / f"out{len(extra)}"
    assert main(["run", str(p), "--out", str(out), "--quick", "--n-jobs", "1", *extra]) == 0
    return capsys.readouterr()


def test_every_stage_reports_on_stderr_and_quiet_is_silent(tmp_path, capsys, mc_cli):
    cap = mc_cli  # `kinsens run --quick --n-jobs 1` of MC_STUDY, figures on (conftest)
    lines = [ln for ln in cap.stderr.splitlines() if re.match(r"kinsens: \w+ done in \d+\.\d\d s", ln)]
    done = [ln.split()[1] for ln in lines]
    assert done == list(STAGES), cap.stderr  # every stage, once, in the order it runs
    assert re.search(r"figures done in .* \(\d+ figures\)", cap.stderr)
    assert "## The answer" in cap.stdout and "done in" not in cap.stdout  # progress never on stdout
    quiet = _run(tmp_path, capsys, "--quiet", "--no-figures")
    # no progress: only the one line naming the report (test_cli_list), nothing on stdout
    assert quiet.out == "" and len(quiet.err.splitlines()) == 1 and quiet.err.startswith("kinsens: wrote ")

"""`kinsens list` for every registered class, the report path at the end of a run."""

from kinsens.cli import main
from kinsens.mechanisms import MECHANISMS, PAR2


def test_list_shows_models_and_output_groups_for_every_mechanism(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for key, cls in MECHANISMS.items():
        assert f"{key}: " in out
    assert "gough-stewart" in out and "orientation (rad): rx, ry, rz" in out
    assert "models: closed-loop" in out and "models: chain-sum, closed-loop" in out


def test_list_survives_a_class_without_docstring(capsys, monkeypatch):
    class NoDoc(PAR2):
        name = "nodoc"

    NoDoc.__doc__ = None
    monkeypatch.setitem(MECHANISMS, "nodoc", NoDoc)
    assert main(["list"]) == 0
    assert "nodoc: NoDoc" in capsys.readouterr().out


def test_run_prints_the_report_path(example_cli):
    # `kinsens run --quiet` of test_study.EXAMPLE (conftest): the one line it prints names the report
    assert f"kinsens: wrote {example_cli.out / 'report.html'}" in example_cli.stderr


def test_list_names_the_geometry_keys_the_study_loader_accepts(capsys, tmp_path):
    """Every mechanism's [mechanism] keys are listed (new-user review: they had to be guessed from the examples);
    a key the list names loads, one it does not is refused with the same list."""
    from kinsens._validation import StudyError
    from kinsens.study.spec import build_mechanism, mechanism_keys

    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for key in MECHANISMS:
        assert f'  [mechanism] keys: type = "{key}", {", ".join(mechanism_keys(key))}' in out, key
    assert '[mechanism] keys: type = "delta", base_radius, platform_radius, arm, forearm' in out
    assert build_mechanism("delta", {"arm": 120.0}).geometry()["arm"] == 120.0
    try:
        build_mechanism("delta", {"arms": 120.0})
    except StudyError as exc:
        assert f"Allowed: {', '.join(mechanism_keys('delta'))}." in str(exc)
    else:
        raise AssertionError("an unknown key was accepted")


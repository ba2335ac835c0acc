"""The sidebar form: every bad field marked at once, Run disabled with the reason,
implausible boxes warned about, only the method's own controls shown.

The truth of the ranges is the case loader (``workbench.io.case``): the
form accepts and refuses what a case file would; the physical limits are
``workbench.core.parameters`` (albedo 0..1; the inertia ratios of
docs/design.md section 3: lambda = Ix/Iz > 0, |mu| <= 1 from the triangle
inequality of the moments).
"""

import copy

import pytest

from workbench.app.fit_tab import time_left_s
from workbench.app.validation import RANGES, check_number, check_settings
from workbench.core.errors import InputError
from workbench.core.parameters import PARAMETERS
from workbench.io.case import case_from_dict, case_to_dict, load_case
from workbench.io.samples import sample_case

#: A value just inside and one just outside each range (the loader's limits).
EDGES = {
    "de.population": (5, 4), "de.max_generations": (1, 0), "de.min_generations": (0, -1),
    "de.patience": (1, 0), "de.F": (2.0, 0.0), "de.crossover": (1.0, 1.01), "de.tol": (0.0, -1e-9),
    "de.restarts": (1, 0), "de.seed": (0, -1), "arc.step_s": (0.5, 0.0), "arc.max_gap_s": (1.0, 0.0),
    "arc.duration_s": (600.0, 0.0),
}


def _load_with(key, value):
    """The sample case with one setting replaced, through the case loader."""
    case = load_case(sample_case("aist-like"))
    doc = copy.deepcopy(case_to_dict(case))
    group, name = key.split(".")
    if group == "de":
        doc["de"][name] = value
    elif name == "max_gap_s":
        doc["telemetry"][name] = value
    else:
        doc["case"][name] = value
    return case_from_dict(doc, source="test", base_dir=case.base_dir)


@pytest.mark.parametrize("key", sorted(RANGES))
def test_form_ranges_accept_and_refuse_what_the_case_loader_does(key):
    good, bad = EDGES[key]
    assert check_number(key, key, good) is None
    _load_with(key, good)
    assert check_number(key, key, bad) is not None
    with pytest.raises(InputError):
        _load_with(key, bad)


def test_empty_and_non_numbers_are_errors_naming_the_label():
    p = check_number("de.F", "F (mutation)", None)
    assert p.text() == "F (mutation): empty: give a value" and p.level == "error"
    assert "not a number" in check_number("de.F", "F (mutation)", "x").message
    assert "whole number" in check_number("de.population", "Population", 40.5).message
    assert check_number("arc.duration_s", "Arc length, s", None) is None     # empty: the whole telemetry


@pytest.fixture(scope="module")
def app():
    from workbench.app.page import ReconApp
    return ReconApp()


def test_three_bad_fields_are_all_marked_at_once_and_run_is_disabled(app):
    app.w_population.value, app.w_F.value, app.w_cr.value = 0, -3.0, 7.0
    try:
        labels = [p.label for p in app.problems.errors]
        assert labels == ["Population", "F (mutation)", "Crossover CR"]
        for w in (app.w_population, app.w_F, app.w_cr):
            assert w.css_classes == ["wb-error"]
        assert app.w_max_gen.css_classes == []
        assert app.w_run.disabled and "3 settings to fix" in app.run_reason.object
        for label in labels:
            assert label in app.problems.form.object
        # nothing of the bad values reached the case
        assert app.session.case.de.population != 0
    finally:
        app.w_population.value, app.w_F.value, app.w_cr.value = 140, 0.5, 0.9
    assert app.problems.errors == [] and not app.problems.form.visible
    assert app.w_population.css_classes == [] and not app.w_run.disabled and app.run_reason.object == ""


def test_a_box_outside_the_physical_limits_is_warned_about_and_run_stays_enabled(app):
    df = app.w_params.value.copy()
    old = df.copy()
    df.loc[df.parameter == "A", ["lower", "upper"]] = [-5.0, 10.0]
    df.loc[df.parameter == "lambda", "lower"] = -3.0
    app.w_params.value = df
    try:
        warned = {p.label for p in check_settings({}, {}, df, PARAMETERS) if p.level == "warning"}
        assert warned == {"Parameters: A, lower", "Parameters: A, upper", "Parameters: lambda, lower"}
        assert app.problems.warnings.visible and "physically implausible" in app.problems.warnings.object
        assert app.params_card.marks.marks == {("A", "lower"): "warning", ("A", "upper"): "warning",
                                               ("lambda", "lower"): "warning"}
        assert not app.w_run.disabled
    finally:
        app.w_params.value = old
    assert not app.problems.warnings.visible and app.params_card.marks.marks == {}


def test_an_inverted_box_is_an_error_on_its_cell():
    case = load_case(sample_case("aist-like"))
    from workbench.app.fit_session import FitSession
    s = FitSession()
    s.load_bundled("aist-like")
    df = s.parameter_frame(case)
    df.loc[df.parameter == "wx", ["lower", "upper"]] = [1.0, -1.0]
    (p,) = check_settings({}, {}, df, PARAMETERS)
    assert (p.key, p.level) == ("parameters.wx.upper", "error") and "inverted" in p.message


def test_method_g_shows_no_method_s_control(app):
    app.case_card.w_case.value = "gnss-demo"
    try:
        assert app.session.method().name == "gnss"
        assert "A" not in list(app.w_params.value.parameter)      # the albedo is method S's
        for w in (app.w_albedo, app.w_profile, app.w_shadow, app.w_gap):
            assert not w.visible
        assert not app.panels_card._layout.visible
        assert "A²" not in app.w_tol.label
        assert app.w_torques.visible and app.w_duration.visible
    finally:
        app.case_card.w_case.value = "aist-like"
    assert app.w_albedo.visible and app.panels_card._layout.visible and app.w_tol.label == "Tolerance, A²"


def test_time_left_is_the_remaining_generations_at_the_pace_so_far():
    # 40 of 4 x 100 generations in 10 s: 360 left at 0.25 s each
    assert time_left_s(40, 400, 10.0) == pytest.approx(90.0, rel=1e-12)
    assert time_left_s(0, 400, 0.0) is None
    assert time_left_s(500, 400, 10.0) == 0.0

"""A saved method-S result shown again (workbench.methods.restore) is the fit that was saved.

The truth is the saved result JSON itself, the record of what its fit used:
a result saved with its shadow-edge samples gives back that block; one
saved without it (a result of the workbench before the shadow-edge
weighting) used every sample, so restored it has no edge and writes none;
a result whose sigmas came from the bootstrap says so again.
"""

import json

import numpy as np
import pytest

from workbench.core.errors import InputError
from workbench.io.case import load_case
from workbench.io.samples import sample_case
from workbench.methods import reconstruct
from workbench.methods.restore import restore_result


@pytest.fixture(scope="module")
def saved():
    """The sample case (its shadow has two edge samples) fitted by a 2-generation DE, and its JSON."""
    case = load_case(sample_case("aist-like"))
    case.de.population, case.de.max_generations, case.de.restarts, case.de.min_generations = 12, 2, 1, 0
    case.de.start = "de"
    return case, json.loads(json.dumps(reconstruct(case).to_json()))


def test_a_result_saved_with_its_shadow_edge_gives_it_back(saved):
    case, doc = saved
    assert len(doc["shadow_edge"]["t_s"]) == 2
    back = restore_result(case, None, doc)
    assert back.to_json()["shadow_edge"] == doc["shadow_edge"]
    assert back.problem.n_raw == doc["n_points"]


def test_a_result_saved_before_the_shadow_edge_writes_no_edge_it_never_used(saved):
    case, doc = saved
    old = {k: v for k, v in doc.items() if k != "shadow_edge"}
    back = restore_result(case, None, old)
    pr = back.problem
    assert pr.edge is None
    assert pr.n_raw == int(np.isfinite(pr.y_raw).sum())          # every sample, as that fit used
    again = back.to_json()
    assert again["shadow_edge"] is None
    # and saved again, it is shown again the same way
    assert restore_result(case, None, json.loads(json.dumps(again))).problem.edge is None


def test_a_result_with_bootstrap_sigmas_gives_back_its_sigmas_and_their_source(saved):
    # truth: the saved JSON. A result whose sigmas came from the bootstrap's refits
    # (sigma_check.bootstrap_draws) is shown again with those sigmas, that source, and
    # its flag; one saved before the key existed reported the linearised sigmas (0)
    case, doc = saved
    boot = json.loads(json.dumps(doc))
    boot["sigma_check"].update(bootstrap_draws=50, bootstrap_d2=1.0e6, bootstrap_p=0.0)
    for v in boot["parameters"].values():
        if "sigma" in v:
            v["sigma"] *= 3.0
    back = restore_result(case, None, boot)
    assert back.sigma_check["bootstrap_draws"] == 50 and not back.sigmas_described
    again = back.to_json()
    assert again["parameters"] == boot["parameters"] and again["sigma_check"] == boot["sigma_check"] | {
        "sigmas_described": False}
    old = json.loads(json.dumps(doc))
    del old["sigma_check"]["bootstrap_draws"]
    assert restore_result(case, None, old).sigma_check["bootstrap_draws"] == 0


def test_a_saved_solar_gnss_result_is_shown_again_as_it_was_saved():
    # truth: the saved JSON itself. The restored result, its model evaluated once at the
    # saved estimate with the saved weights, writes the same document again (the axis
    # series and the currents from the same estimate), and its problem's joint
    # chi-square there is the saved J.
    case = load_case(sample_case("joint-demo"))
    case.de.population, case.de.max_generations, case.de.restarts, case.de.min_generations = 12, 2, 1, 0
    case.de.start = "de"
    res = reconstruct(case)
    doc = json.loads(json.dumps(res.to_json()))
    back = restore_result(case, None, doc)
    again = json.loads(json.dumps(back.to_json()))
    assert again == doc
    np.testing.assert_allclose(back.model_raw, res.model_raw, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.axis_fit, res.axis_fit, rtol=0, atol=1e-12)
    J = float(back.problem.objective(back.x[None, :])[0])
    assert J == pytest.approx(doc["J"], rel=1e-9)


def test_a_saved_solar_gnss_result_without_its_parts_names_the_key():
    case = load_case(sample_case("joint-demo"))
    case.de.population, case.de.max_generations, case.de.restarts, case.de.min_generations = 12, 2, 1, 0
    case.de.start = "de"
    doc = json.loads(json.dumps(reconstruct(case).to_json()))
    doc.pop("parts")
    with pytest.raises(InputError, match=r"result\.parts"):
        restore_result(case, None, doc)

"""Multiple shooting across a gap in the data (``workbench.fit.shooting``), against
the simulator's motion, an independent integrator, brute-force draws and the
information form of two Gaussians."""

import math
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from workbench.core.frames import euler_from_quaternion, quaternion_from_euler
from workbench.fit import shooting
from workbench.fit.polish import polish
from workbench.fit.shooting import (
    AGREE_D2,
    offset_state,
    propagated_covariances,
    shoot,
    state_offset,
    states_backward,
    two_sided_states,
)
from workbench.fit.statistics import covariance
from workbench.io.case import load_case
from workbench.methods import solar
from workbench.methods.solar import BRIDGE_GAP_S, STATE, build_problem, lit_gap, shooting_residuals, wrap_difference
from workbench.simulation import simulate

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "aist-like" / "case.toml"


def short_problem(duration_s, seed=7):
    """The sample case cut to ``duration_s``, simulated with 0.01 A noise: (problem, simulation)."""
    case = load_case(SAMPLE).replace(duration_s=duration_s)
    sim = simulate(case, seed=seed, noise_sigma=0.01)
    return build_problem(case, sim.telemetry()), sim


def motion_args(problem, x):
    P = problem.pmap.full(x[None, :])
    case = problem.case
    return (float(P["lambda"][0]), float(P["mu"][0]), float(P["p"][0]), float(P["k_a"][0]),
            case.center_of_pressure_m, "magnetic" in case.torques, "aero" in case.torques)


def test_backward_integration_retraces_the_simulated_motion():
    # truth: the simulator's forward motion (the batched fixed-step DOP853 of numba);
    # scipy's adaptive DOP853 carried back from its state at 1200 s must land on it.
    # 1e-7 rad and 1e-9 rad/s: 5e-10 rad and 2e-12 rad/s measured, and a thousand
    # times below the shooting's mismatch scale (MISMATCH_SCALE)
    problem, sim = short_problem(1200.0)
    x = problem.pmap.vector(sim.truth)
    k = np.arange(0, len(sim.t_grid) - 1, 12)
    q, w = states_backward(problem.arc.env, sim.t_grid[-1], sim.q[-1], sim.omega_B[-1], sim.t_grid[k],
                           *motion_args(problem, x))
    d = state_offset(sim.q[k], sim.omega_B[k], q, w)
    assert np.max(np.linalg.norm(d[:, :3], axis=1)) < 1e-7
    assert np.max(np.linalg.norm(d[:, 3:], axis=1)) < 1e-9


def test_propagated_covariance_matches_the_spread_of_propagated_draws():
    # truth: brute force. 2000 parameter draws of a small covariance, each integrated
    # over 900 s; the sample covariance of their states at the nodes against the
    # linearised one. Sampling error of a variance from 2000 draws: 3.2 % (1 sigma);
    # the band 0.85-1.15 is ~4.7 sigma, and the linearisation error is far smaller at
    # these sizes (0.1 mrad in the angles, 2 urad/s in the rates, 1e-3 in the inertia
    # ratios)
    problem, sim = short_problem(900.0)
    pmap = problem.pmap
    x = pmap.vector(sim.truth)
    sig = np.array([{"wx": 2e-6, "wy": 2e-6, "wz": 2e-6, "psi": 1e-4, "alpha": 1e-4, "phi": 1e-4,
                     "lambda": 1e-3, "mu": 1e-3}.get(n, 0.0) for n in pmap.free])
    cov = np.diag(sig ** 2)
    nodes = np.rint(np.array([300.0, 600.0, 900.0]) / problem.case.step_s).astype(int)
    q, w = problem.histories(x[None, :])
    moved = np.flatnonzero(sig > 0)
    dx = np.where(sig > 0, 1e-3 * sig, 1.0)
    qm, wm = problem.histories(x + np.diag(dx))
    C = propagated_covariances(q[0, nodes], w[0, nodes], qm[:, nodes], wm[:, nodes], dx, cov)
    rng = np.random.default_rng(11)
    draws = x + rng.normal(size=(2000, len(x))) * sig
    qd, wd = problem.histories(draws)
    d = state_offset(q[0, nodes][None], w[0, nodes][None], qd[:, nodes], wd[:, nodes])
    spread = np.einsum("smi,smj->mij", d - d.mean(0), d - d.mean(0)) / (len(draws) - 1)
    ratio = np.diagonal(spread, axis1=1, axis2=2) / np.diagonal(C, axis1=1, axis2=2)
    assert len(moved) == 8
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio


def test_two_sided_states_are_the_product_of_the_two_gaussians():
    # truth: the information form of the product of two Gaussians,
    # (C_f^-1 + C_b^-1)^-1 (C_f^-1 x_f + C_b^-1 x_b), in the offsets about the forward
    # state (D. C. Fraser and J. E. Potter 1969); where the two disagree beyond
    # AGREE_D2, the side with the smaller attitude covariance
    rng = np.random.default_rng(5)
    m = 4
    q_f = quaternion_from_euler(*rng.uniform(0, 3, (3, m)))
    w_f = rng.normal(0, 0.01, (m, 3))

    def spd(scale):
        a = rng.normal(size=(m, 6, 6)) * scale
        return a @ np.transpose(a, (0, 2, 1)) + 1e-3 * np.eye(6) * scale ** 2

    cov_f, cov_b = spd(1e-2), spd(2e-2)
    d_true = np.einsum("mij,mj->mi", np.linalg.cholesky(cov_f + cov_b), rng.normal(size=(m, 6)))
    d_true[2] *= 1e3        # this node's two sides disagree
    q_b, w_b = offset_state(q_f, w_f, d_true)
    q, w, source = two_sided_states(q_f, w_f, cov_f, q_b, w_b, cov_b)
    d = state_offset(q_f, w_f, q_b, w_b)
    inf_f, inf_b = np.linalg.inv(cov_f), np.linalg.inv(cov_b)
    mean = np.linalg.solve(inf_f + inf_b, np.einsum("mij,mj->mi", inf_b, d)[..., None])[..., 0]
    got = state_offset(q_f, w_f, q, w)
    d2 = np.einsum("mi,mi->m", d, np.linalg.solve(cov_f + cov_b, d[..., None])[..., 0])
    for k in range(m):
        if d2[k] < AGREE_D2:
            assert source[k] == "m"
            np.testing.assert_allclose(got[k], mean[k], atol=1e-12)
    smaller = "f" if np.trace(cov_f[2, :3, :3]) <= np.trace(cov_b[2, :3, :3]) else "b"
    assert source[2] == smaller
    np.testing.assert_allclose(got[2], 0.0 if smaller == "f" else d[2], atol=1e-12)


def shooting_setup(duration_s, node_s):
    """A stretch of the sample case cut for :func:`shoot`: a namespace of the problem,
    the simulation, the truth's vector ``x``, the indices ``ci`` of the motion's
    constants and ``wi`` of the rates, the nodes (times, grid indices) and the data."""
    problem, sim = short_problem(duration_s)
    pmap = problem.pmap
    x = pmap.vector(sim.truth)
    constants = [n for n in pmap.free if n not in STATE]
    t_nodes = np.arange(0.0, duration_s + 1.0, node_s)
    residuals, row_node = shooting_residuals(problem, x, constants, t_nodes)
    return SimpleNamespace(problem=problem, sim=sim, pmap=pmap, x=x, ci=[pmap.free.index(n) for n in constants],
                           wi=[pmap.free.index(n) for n in ("wx", "wy", "wz")], t_nodes=t_nodes,
                           k=np.rint(t_nodes / problem.case.step_s).astype(int), residuals=residuals,
                           row_node=row_node)


def test_multiple_shooting_joins_scattered_nodes_into_the_simulated_motion():
    # truth: the simulator's motion. A 1200 s stretch of the sample case, 7 nodes,
    # each node state thrown off the truth's by 5 deg and 0.05 deg/s, the constants by
    # 2 % of their boxes: the shooting joins the segments (mismatch below one
    # MISMATCH_SCALE) into a motion whose chi-square is no more than the truth's, in
    # the truth's valley: polished, it ends within 0.01 sigma at the minimum single
    # shooting reaches from the truth (scipy least_squares on the initial state). The
    # penalty's last weights stall some chi-square units above that minimum (the
    # problem grows ill-conditioned); method S polishes the shooting's result too
    st = shooting_setup(1200.0, 200.0)
    problem, sim, pmap, x, ci, wi, t_nodes, k = st.problem, st.sim, st.pmap, st.x, st.ci, st.wi, st.t_nodes, st.k
    rng = np.random.default_rng(3)
    q0, w0 = offset_state(sim.q[k], sim.omega_B[k],
                          np.hstack([rng.normal(0, math.radians(5.0) / math.sqrt(3), (len(k), 3)),
                                     rng.normal(0, math.radians(0.05) / math.sqrt(3), (len(k), 3))]))
    box = pmap.upper[ci] - pmap.lower[ci]
    c0 = np.clip(x[ci] + 0.02 * box * rng.choice([-1, 1], len(ci)), pmap.lower[ci], pmap.upper[ci])

    def dynamics(c):
        v = np.array(x)
        v[ci] = c
        return motion_args(problem, v)

    c, q, w, mismatch = shoot(st.residuals, st.row_node, c0, (pmap.lower[ci], pmap.upper[ci]), 1e-2 * box, dynamics,
                              problem.arc.env, t_nodes, q0, w0, (pmap.lower[wi], pmap.upper[wi]))
    assert mismatch < 1.0
    xs = np.array(x)
    xs[ci] = c
    psi, alpha, phi = euler_from_quaternion(q[0])
    xs[[pmap.free.index(n) for n in STATE]] = [*w[0], psi, alpha, phi]
    # the reference: single shooting polished from the truth, in the truth's valley
    ref, jac, res = polish(problem, x, on="raw", max_nfev=100)
    sig = np.sqrt(np.diag(covariance(jac, res, pmap.n_free)[0]))
    end = polish(problem, xs, on="raw", max_nfev=100)[0]
    chi2 = [float(r @ r) / 0.01 ** 2 for r in problem.raw_residuals(np.vstack([xs, end, ref, x]))]
    assert chi2[0] <= chi2[3]
    assert abs(chi2[1] - chi2[2]) < 1e-6 * chi2[2]
    assert np.all(np.abs(wrap_difference(pmap, end - ref)) < 0.01 * sig)


def test_the_gap_bridged_is_the_eclipse_of_the_simulated_currents():
    # truth: the simulator's noise-free currents, zero in the Earth's shadow (no Sun,
    # no albedo): the gap's ends are lit samples, every sample between them is dark,
    # and it is longer than BRIDGE_GAP_S; a 1200 s arc before the eclipse has none
    problem, sim = short_problem(4080.0)
    t0, t1 = lit_gap(problem)
    lit = np.any(sim.currents_true > 0.0, axis=1)
    inside = (sim.t_s > t0) & (sim.t_s < t1)
    assert lit[np.isclose(sim.t_s, t0)].all() and lit[np.isclose(sim.t_s, t1)].all()
    assert inside.any() and not lit[inside].any()
    assert t1 - t0 > BRIDGE_GAP_S
    assert lit_gap(short_problem(1200.0)[0]) is None


@pytest.mark.slow
def test_the_eclipse_bridge_of_the_sample_case_ends_at_the_truths_minimum(monkeypatch):
    # truth: the simulator's motion and the minimum single shooting reaches from it
    # (polished on the raw samples). The whole stage on the sample case: each side of
    # its 25-minute eclipse fitted alone, the two carried across and combined, the
    # shooting (nodes 240 s apart, fewer weights and evaluations than the default, to
    # keep it short: this motion is regular). Its minimum is at the noise floor and, polished,
    # ends within 1e-3 of each sigma at that minimum
    monkeypatch.setattr(solar, "BRIDGE_NODE_S", 240.0)
    monkeypatch.setattr(shooting, "HOLD_WEIGHTS", (1e-2, 1.0))
    monkeypatch.setattr(shooting, "JOIN_WEIGHTS", (1e-2, 1.0, 1e2, 1e4, 1e6))
    monkeypatch.setattr(shooting, "JOIN_NFEV", 15)
    problem, sim = short_problem(4080.0)
    pmap = problem.pmap
    found = solar.bridged_minimum(problem, threading.Event())
    assert found is not None and found.at_floor
    assert found.source == "multiple shooting across the gap 1380-2880 s"
    ref, jac, res = polish(problem, pmap.vector(sim.truth), on="raw", max_nfev=100)
    sig = np.sqrt(np.diag(covariance(jac, res, pmap.n_free)[0]))
    end = polish(problem, found.x, on="raw", max_nfev=100)[0]
    assert np.all(np.abs(wrap_difference(pmap, end - ref)) < 1e-3 * sig)


def test_a_set_cancel_ends_the_shooting_at_its_start():
    # truth: the start itself. With the cancel set, no least-squares pass runs: the
    # node states and constants come back as given, the mismatch infinite
    st = shooting_setup(600.0, 300.0)
    pmap, x, ci, wi, k = st.pmap, st.x, st.ci, st.wi, st.k
    cancel = threading.Event()
    cancel.set()
    c, q, w, mismatch = shoot(st.residuals, st.row_node, x[ci], (pmap.lower[ci], pmap.upper[ci]), np.ones(len(ci)),
                              lambda c: motion_args(st.problem, x), st.problem.arc.env, st.t_nodes, st.sim.q[k],
                              st.sim.omega_B[k], (pmap.lower[wi], pmap.upper[wi]), cancel)
    assert mismatch == math.inf
    np.testing.assert_array_equal(c, x[ci])
    np.testing.assert_array_equal(q, st.sim.q[k])
    np.testing.assert_array_equal(w, st.sim.omega_B[k])


def test_a_windowed_fit_is_not_bridged():
    # the stretches would have to be cut out of the window too: the stage declines at once
    case = load_case(SAMPLE).replace(window_s=(0.0, 4080.0))
    problem = build_problem(case, simulate(case, seed=7, noise_sigma=0.01).telemetry())
    assert lit_gap(problem) is not None
    assert solar.bridged_minimum(problem, threading.Event()) is None

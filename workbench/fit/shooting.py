"""Multiple shooting: one motion through the data on both sides of a long gap.

A fast tumbler carried across a long eclipse by single shooting (its
initial state integrated through) is so sensitive to that state that the
valleys of J after the eclipse are narrower than the errors of any start,
while the data before and after the gap, each alone, fix their own stretch
of the motion well. Multiple shooting makes the states at nodes along the
arc unknowns too: each segment from a node is integrated to the next one,
and the mismatch there is a residual, its weight raised until the segments
join into one motion (H. G. Bock, in K. H. Ebert, P. Deuflhard and W. Jaeger
(eds.), Modelling of Chemical Reaction Systems, Springer, 1981, pp. 102-125;
E. Baake, M. Baake, H. G. Bock and K. M. Briggs, Phys. Rev. A 45, 5524,
1992). Each row of data depends on one node's state only, so the Jacobian
is sparse.

States are unit quaternions (scalar first) and body rates; an offset
between two states is the rotation vector of ``q_ref^-1 q`` (body axes,
rad) and the rate difference (rad/s).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from workbench.core.dynamics import Environment, EnvironmentInterpolant, integrate_batch, rhs
from workbench.core.frames import quaternion_conjugate, quaternion_multiply

#: Scales of a node mismatch: attitude (rad), rate (rad/s). At weight 1 a
#: mismatch of one scale costs as much as one noise sigma of the data.
MISMATCH_SCALE = (1e-4, 1e-6)
#: Typical corrections of a node state (rad, rad/s): the least-squares ``x_scale``
NODE_SCALE = (1e-3, 1e-5)
#: Mismatch weights of the first pass, the motion's constants held
HOLD_WEIGHTS = (1e-2, 1e-1, 1.0)
#: Mismatch weights of the second pass, the constants free; at 1e6 the
#: segments join to about 1e-10 rad (``docs/validation.md``, recovery truth 78)
JOIN_WEIGHTS = (1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6)
#: Least-squares evaluations per weight
JOIN_NFEV = 40
#: The two sides' states at a node are combined when their offset ``d`` has
#: ``d^T (C_f + C_b)^-1 d`` below this: chi-square with 6 dof at 0.999
AGREE_D2 = 22.5


def rotation_vector(q):
    """Rotation vectors (..., 3), rad, of unit quaternions (..., 4), angle in [0, pi]
    (scipy ``Rotation``)."""
    q = np.asarray(q, dtype=float)
    r = Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_rotvec()
    return r.reshape(*q.shape[:-1], 3)


def quaternion_from_rotation_vector(r):
    """Unit quaternions (..., 4) of rotation vectors (..., 3), rad (scipy ``Rotation``)."""
    r = np.asarray(r, dtype=float)
    q = Rotation.from_rotvec(r.reshape(-1, 3)).as_quat(scalar_first=True)
    return q.reshape(*r.shape[:-1], 4)


def state_offset(q_ref, omega_ref, q, omega_B):
    """The offset (..., 6) of states ``(q, omega_B)`` from ``(q_ref, omega_ref)``."""
    turn = rotation_vector(quaternion_multiply(quaternion_conjugate(q_ref), q))
    return np.concatenate([turn, np.asarray(omega_B, float) - omega_ref], axis=-1)


def offset_state(q_ref, omega_ref, d):
    """The states ``(q, omega_B)`` at offsets ``d`` (..., 6) from ``(q_ref, omega_ref)``."""
    d = np.asarray(d, dtype=float)
    return quaternion_multiply(q_ref, quaternion_from_rotation_vector(d[..., :3])), omega_ref + d[..., 3:]


def states_backward(env, t_from, q, omega_B, t_nodes, lam, mu, p, k_a, d_B=(0.0, 0.0, 0.0), magnetic=True,
                    aero=False):
    """One motion integrated backward in time from ``t_from`` to the earlier ``t_nodes``.

    scipy ``solve_ivp`` (DOP853, rtol 1e-10) of :func:`workbench.core.dynamics.rhs`,
    which integrates either way; the batched fast path steps forward only.

    Returns
    -------
    q : ndarray (n, 4)
        Unit quaternions at ``t_nodes``.
    omega_B : ndarray (n, 3)
    """
    t_nodes = np.asarray(t_nodes, dtype=float)
    order = np.argsort(-t_nodes)
    sol = solve_ivp(rhs, (float(t_from), float(t_nodes.min())), np.concatenate([omega_B, q]), method="DOP853",
                    rtol=1e-10, atol=1e-12, t_eval=t_nodes[order],
                    args=(lam, mu, p, k_a, EnvironmentInterpolant(env), np.asarray(d_B, float), magnetic, aero))
    if sol.status != 0:
        raise RuntimeError(f"backward integration failed: {sol.message}")
    y = np.empty((len(t_nodes), 7))
    y[order] = sol.y.T
    return y[:, 3:] / np.linalg.norm(y[:, 3:], axis=1, keepdims=True), y[:, :3]


def propagated_covariances(q, omega_B, q_moved, omega_moved, dx, cov):
    """Covariances (M, 6, 6) of states from those of the parameters they were carried from.

    ``C_k = Phi_k C Phi_k^T``, the sensitivity ``Phi_k`` (6, n) by forward
    differences: the states ``(q_moved, omega_moved)`` (n, M, ...) of the
    parameters moved one at a time by ``dx`` (n,), against the states
    ``(q, omega_B)`` (M, ...) of the unmoved ones.
    """
    d = state_offset(q[None], omega_B[None], q_moved, omega_moved) / np.asarray(dx, float)[:, None, None]
    phi = np.transpose(d, (1, 2, 0))
    return phi @ cov @ np.transpose(phi, (0, 2, 1))


def two_sided_states(q_f, omega_f, cov_f, q_b, omega_b, cov_b, agree_d2=AGREE_D2):
    """States at nodes across a gap from a motion carried forward and one carried backward.

    The two-filter rule of smoothing (D. C. Fraser and J. E. Potter, IEEE
    Trans. Autom. Control 14, 387, 1969): where the two predictions agree
    (``d^T (C_f + C_b)^-1 d`` below ``agree_d2``), their weighted mean
    ``x_f + C_f (C_f + C_b)^-1 d``; elsewhere, the side with the smaller
    attitude uncertainty (the linearisation of the other has failed).

    Returns
    -------
    q, omega_B : ndarray (M, 4), (M, 3)
    source : str
        Per node: "m" the mean, "f" forward, "b" backward.
    """
    d = state_offset(q_f, omega_f, q_b, omega_b)
    total = cov_f + cov_b
    solved = np.linalg.solve(total, d[..., None])[..., 0]
    d2 = np.einsum("mi,mi->m", d, solved)
    gain = np.einsum("mij,mj->mi", cov_f, solved)
    q, omega = offset_state(q_f, omega_f, gain)
    forward = np.trace(cov_f[:, :3, :3], axis1=1, axis2=2) <= np.trace(cov_b[:, :3, :3], axis1=1, axis2=2)
    source = np.where(d2 < agree_d2, "m", np.where(forward, "f", "b"))
    q = np.where((source == "f")[:, None], q_f, np.where((source == "b")[:, None], q_b, q))
    omega = np.where((source == "f")[:, None], omega_f, np.where((source == "b")[:, None], omega_b, omega))
    return q, omega, "".join(source)


def segment_environments(env, t_nodes):
    """The environment of each segment between consecutive nodes (grid points of ``env``)."""
    h = float(env.t[1] - env.t[0])
    k = np.rint((np.asarray(t_nodes, dtype=float) - env.t[0]) / h).astype(int)
    if np.any(np.abs(env.t[0] + k * h - t_nodes) > 1e-6) or np.any(np.diff(k) < 1):
        raise ValueError("the nodes must be increasing points of the environment's grid")
    return k, [Environment(*(np.asarray(f)[a:b + 1] for f in env)) for a, b in zip(k[:-1], k[1:], strict=True)]


def shoot(residuals: Callable, row_node, c, c_bounds, c_scale, dynamics: Callable, env, t_nodes, q_nodes,
          omega_nodes, first_rate_bounds, cancel=None):
    """Multiple shooting of one motion along the arc.

    Parameters
    ----------
    residuals : callable
        ``residuals(q, omega_B, c) -> r``: the whitened residuals of the data
        from the attitude and rate histories (n, 4), (n, 3) on the grid of
        ``env`` and the constants ``c``.
    row_node : ndarray (m,) or (m, j) of int
        The node(s) whose segments each residual depends on (the sparse
        Jacobian's pattern).
    c : ndarray (n_c,)
        The motion's constants (inertia, torque and sensor coefficients).
    c_bounds : tuple of ndarray
        Their bounds.
    c_scale : ndarray (n_c,)
        Their typical changes.
    dynamics : callable
        ``dynamics(c) -> (lam, mu, p, k_a, d_B, magnetic, aero)``: the
        arguments of :func:`workbench.core.dynamics.integrate_batch`.
    env : workbench.core.dynamics.Environment
        The arc's; its first and last grid points are the first and last nodes.
    t_nodes : ndarray (M,)
        Node times, grid points, s.
    q_nodes, omega_nodes : ndarray (M, 4), (M, 3)
        The start's node states.
    first_rate_bounds : tuple of ndarray (3,)
        Bounds of the rates at the first node (the case's box at t0).
    cancel : threading.Event, optional
        Set, it ends the shooting at the next evaluation: the start is
        returned, its mismatch ``inf``.

    Returns
    -------
    c : ndarray (n_c,)
    q, omega_B : ndarray (M, 4), (M, 3)
        The node states.
    mismatch : float
        The largest node mismatch left, in units of :data:`MISMATCH_SCALE`.

    Notes
    -----
    Two passes: the node corrections alone, the constants held, through
    :data:`HOLD_WEIGHTS`; then all, through :data:`JOIN_WEIGHTS`.
    """
    c = np.clip(np.asarray(c, dtype=float), c_bounds[0], c_bounds[1])
    n_c, m_nodes = len(c), len(t_nodes)
    k_nodes, envs = segment_environments(env, t_nodes)
    if k_nodes[0] != 0 or k_nodes[-1] != len(env.t) - 1:
        raise ValueError("the first and last nodes must be the grid's ends")
    q0, w0 = np.asarray(q_nodes, dtype=float), np.asarray(omega_nodes, dtype=float)
    scale = np.repeat(MISMATCH_SCALE, 3)

    def evaluate(cc, dz):
        if cancel is not None and cancel.is_set():
            raise _Cancelled    # out of least_squares at once, not at the end of its pass
        qn, wn = offset_state(q0, w0, dz.reshape(m_nodes, 6))
        lam, mu, p, k_a, d_B, magnetic, aero = dynamics(cc)
        q_grid, w_grid = np.empty((len(env.t), 4)), np.empty((len(env.t), 3))
        gaps = []
        for k, e in enumerate(envs):
            qk, wk = integrate_batch(e, wn[k][None], qn[k][None], lam, mu, p, k_a, d_B=d_B, magnetic=magnetic,
                                     aero=aero)
            q_grid[k_nodes[k]:k_nodes[k + 1]], w_grid[k_nodes[k]:k_nodes[k + 1]] = qk[0, :-1], wk[0, :-1]
            gaps.append(state_offset(qn[k + 1], wn[k + 1], qk[0, -1], wk[0, -1]) / scale)
        q_grid[-1], w_grid[-1] = qn[-1], wn[-1]
        return residuals(q_grid, w_grid, cc), np.concatenate(gaps)

    n_r, n_g = len(np.asarray(row_node)), 6 * (m_nodes - 1)
    sparsity = lil_matrix((n_r + n_g, n_c + 6 * m_nodes), dtype=int)
    sparsity[:, :n_c] = 1
    for i, nodes in enumerate(np.asarray(row_node, dtype=int).reshape(n_r, -1)):
        for k in nodes:
            sparsity[i, n_c + 6 * k:n_c + 6 * k + 6] = 1
    for k in range(m_nodes - 1):
        sparsity[n_r + 6 * k:n_r + 6 * k + 6, n_c + 6 * k:n_c + 6 * k + 12] = 1
    sparsity = sparsity.tocsr()
    lo = np.full(6 * m_nodes, -np.inf)
    hi = np.full(6 * m_nodes, np.inf)
    lo[3:6], hi[3:6] = np.asarray(first_rate_bounds[0]) - w0[0], np.asarray(first_rate_bounds[1]) - w0[0]
    dz = np.clip(np.zeros(6 * m_nodes), lo, hi)
    dz_scale = np.tile(np.repeat(NODE_SCALE, 3), m_nodes)

    def solve(fun, z, jac_sparsity, bounds, x_scale):
        sol = least_squares(fun, z, jac_sparsity=jac_sparsity, bounds=bounds, x_scale=x_scale, method="trf",
                            max_nfev=JOIN_NFEV, xtol=1e-15, ftol=1e-15, gtol=1e-15)
        return sol.x

    z = np.concatenate([c, dz])
    z_bounds = (np.concatenate([c_bounds[0], lo]), np.concatenate([c_bounds[1], hi]))
    try:
        for w in HOLD_WEIGHTS:
            z[n_c:] = solve(lambda v, w=w: np.concatenate(_weighted(evaluate(c, v), w)), z[n_c:],
                            sparsity[:, n_c:], (lo, hi), dz_scale)
        for w in JOIN_WEIGHTS:
            z = solve(lambda v, w=w: np.concatenate(_weighted(evaluate(v[:n_c], v[n_c:]), w)), z, sparsity,
                      z_bounds, np.concatenate([c_scale, dz_scale]))
        mismatch = float(np.max(np.abs(evaluate(z[:n_c], z[n_c:])[1])))
    except _Cancelled:
        return c, q0, w0, math.inf
    return z[:n_c], *offset_state(q0, w0, z[n_c:].reshape(m_nodes, 6)), mismatch


class _Cancelled(Exception):
    pass


def _weighted(parts, w):
    r, gaps = parts
    return r, w * gaps

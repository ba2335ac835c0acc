"""Frames, quaternions and the psi-alpha-phi Euler sequence.

Conventions (``docs/design.md``, section 2):

* quaternions are scalar first, ``q = (q0, q1, q2, q3)``, Hamilton product;
* ``q`` is the attitude of the body frame B relative to the orbital frame O
  and :func:`attitude_matrix` gives ``A(q)`` with ``v_B = A(q) v_O`` (the
  transpose of the usual active rotation matrix of ``q``);
* the orbital frame has ``X_o`` along the radius vector, ``Z_o`` along the
  orbit normal ``r x v`` and ``Y_o = Z_o x X_o``;
* Euler angles: ``q = qY(psi) * qZ(alpha) * qY(phi)``.

Every function works on arrays: the quaternion axis is the last one, so a
``(..., 4)`` input gives a ``(..., 4)``, ``(..., 3, 3)`` or ``(...)`` output.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

TWO_PI = 2.0 * np.pi


def quaternion_multiply(p: ArrayLike, q: ArrayLike) -> NDArray[np.float64]:
    """Hamilton product ``p * q`` of scalar-first quaternions.

    Parameters
    ----------
    p, q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    p0, p1, p2, p3 = np.moveaxis(p, -1, 0)
    q0, q1, q2, q3 = np.moveaxis(q, -1, 0)
    return np.stack([
        p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
        p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
        p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
        p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0,
    ], axis=-1)


def quaternion_conjugate(q: ArrayLike) -> NDArray[np.float64]:
    """Conjugate (the inverse of a unit quaternion)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quaternion_normalize(q: ArrayLike) -> NDArray[np.float64]:
    """Scale quaternions to unit norm and make ``q0 >= 0`` (one of q, -q)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def quaternion_about_axis(axis: ArrayLike, angle: ArrayLike) -> NDArray[np.float64]:
    """Quaternion of a rotation by ``angle`` (rad) about a unit ``axis``.

    Parameters
    ----------
    axis : array_like, shape (..., 3)
    angle : array_like, shape (...)
    """
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def attitude_matrix(q: ArrayLike) -> NDArray[np.float64]:
    """The matrix ``A(q)`` that maps orbital to body components.

    Exactly the matrix printed in ``docs/design.md``, section 2 (the transpose of the
    active rotation matrix of ``q``), so ``v_B = A(q) @ v_O``. ``q`` need not
    be normalised; it is normalised first.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q0, q1, q2, q3 = np.moveaxis(q, -1, 0)
    a = np.empty(q.shape[:-1] + (3, 3))
    a[..., 0, 0] = 1 - 2 * (q2 * q2 + q3 * q3)
    a[..., 0, 1] = 2 * (q1 * q2 + q3 * q0)
    a[..., 0, 2] = 2 * (q1 * q3 - q2 * q0)
    a[..., 1, 0] = 2 * (q1 * q2 - q3 * q0)
    a[..., 1, 1] = 1 - 2 * (q1 * q1 + q3 * q3)
    a[..., 1, 2] = 2 * (q2 * q3 + q1 * q0)
    a[..., 2, 0] = 2 * (q1 * q3 + q2 * q0)
    a[..., 2, 1] = 2 * (q2 * q3 - q1 * q0)
    a[..., 2, 2] = 1 - 2 * (q1 * q1 + q2 * q2)
    return a


def quaternion_from_matrix(a: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`attitude_matrix` (Shepperd's method, robust).

    Parameters
    ----------
    a : array_like, shape (..., 3, 3)
        Orthonormal matrices ``A`` with ``v_B = A v_O``.

    Returns
    -------
    ndarray, shape (..., 4)
        Unit quaternions with ``q0 >= 0``.

    Notes
    -----
    S. W. Shepperd, "Quaternion from rotation matrix", J. Guidance and
    Control 1 (3), 1978: pick the largest of the four squared components to
    divide by, so no branch loses precision.
    """
    # A is the transpose of the active matrix R; work with R.
    r = np.swapaxes(np.asarray(a, dtype=float), -1, -2)
    tr = r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    cand = np.stack([tr, r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty(r.shape[:-2] + (4,))
    # Each branch from the four quadratic identities of the quaternion.
    s = np.sqrt(np.maximum(1.0 + 2.0 * cand[..., 0] - tr, 0.0)) * 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        b0 = np.stack([0.25 * s, (r[..., 2, 1] - r[..., 1, 2]) / s,
                       (r[..., 0, 2] - r[..., 2, 0]) / s,
                       (r[..., 1, 0] - r[..., 0, 1]) / s], axis=-1)
        s1 = np.sqrt(np.maximum(1.0 + 2.0 * r[..., 0, 0] - tr, 0.0)) * 2.0
        b1 = np.stack([(r[..., 2, 1] - r[..., 1, 2]) / s1, 0.25 * s1,
                       (r[..., 0, 1] + r[..., 1, 0]) / s1,
                       (r[..., 0, 2] + r[..., 2, 0]) / s1], axis=-1)
        s2 = np.sqrt(np.maximum(1.0 + 2.0 * r[..., 1, 1] - tr, 0.0)) * 2.0
        b2 = np.stack([(r[..., 0, 2] - r[..., 2, 0]) / s2,
                       (r[..., 0, 1] + r[..., 1, 0]) / s2, 0.25 * s2,
                       (r[..., 1, 2] + r[..., 2, 1]) / s2], axis=-1)
        s3 = np.sqrt(np.maximum(1.0 + 2.0 * r[..., 2, 2] - tr, 0.0)) * 2.0
        b3 = np.stack([(r[..., 1, 0] - r[..., 0, 1]) / s3,
                       (r[..., 0, 2] + r[..., 2, 0]) / s3,
                       (r[..., 1, 2] + r[..., 2, 1]) / s3, 0.25 * s3], axis=-1)
    k = k[..., None]
    q = np.where(k == 0, b0, np.where(k == 1, b1, np.where(k == 2, b2, b3)))
    return quaternion_normalize(q)


def quaternion_from_euler(psi: ArrayLike, alpha: ArrayLike, phi: ArrayLike) -> NDArray[np.float64]:
    """Quaternion of the psi-alpha-phi sequence, ``qY(psi) qZ(alpha) qY(phi)``.

    Parameters
    ----------
    psi, alpha, phi : array_like
        Precession about ``Y_o``, angle of attack about the new Z axis and
        proper rotation about the new Y axis, rad (``docs/design.md``, section 2).

    Returns
    -------
    ndarray, shape (..., 4)

    Notes
    -----
    Multiplying out the three elementary quaternions gives, with
    ``c = cos(alpha/2)``, ``s = sin(alpha/2)``::

        q0 = c cos((psi+phi)/2)   q2 = c sin((psi+phi)/2)
        q1 = s sin((psi-phi)/2)   q3 = s cos((psi-phi)/2)
    """
    psi, alpha, phi = np.broadcast_arrays(*(np.asarray(x, dtype=float)
                                            for x in (psi, alpha, phi)))
    c, s = np.cos(0.5 * alpha), np.sin(0.5 * alpha)
    sig, dif = 0.5 * (psi + phi), 0.5 * (psi - phi)
    return np.stack([c * np.cos(sig), s * np.sin(dif),
                     c * np.sin(sig), s * np.cos(dif)], axis=-1)


def euler_from_quaternion(q: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The psi-alpha-phi angles of a quaternion, robust at alpha = 0 and pi.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    psi, alpha, phi : ndarray
        ``psi`` and ``phi`` in [0, 2 pi), ``alpha`` in [0, pi]. In the
        singular cases only ``psi + phi`` (alpha = 0) or ``psi - phi``
        (alpha = pi) is defined; ``phi`` is then set to 0.

    Notes
    -----
    Inverts the closed form in :func:`quaternion_from_euler`: ``(q0, q2)``
    has the polar angle ``(psi+phi)/2`` and ``(q3, q1)`` the polar angle
    ``(psi-phi)/2``, so both half-sums come from ``atan2`` without any
    division and stay accurate next to the singularities.
    """
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q0, q1, q2, q3 = np.moveaxis(q, -1, 0)
    c = np.hypot(q0, q2)
    s = np.hypot(q1, q3)
    alpha = 2.0 * np.arctan2(s, c)
    sig = np.arctan2(q2, q0)
    dif = np.arctan2(q1, q3)
    eps = 1e-12
    # alpha = 0: only psi + phi exists; alpha = pi: only psi - phi.
    dif = np.where(s < eps, sig, dif)
    sig = np.where(c < eps, dif, sig)
    psi = np.mod(sig + dif, TWO_PI)
    phi = np.mod(sig - dif, TWO_PI)
    # mod can return 2 pi for tiny negative inputs
    psi = np.where(psi >= TWO_PI, 0.0, psi)
    phi = np.where(phi >= TWO_PI, 0.0, phi)
    return psi, alpha, phi


def quaternion_distance(q1: ArrayLike, q2: ArrayLike) -> NDArray[np.float64]:
    """Angle (rad, in [0, pi]) of the rotation between two attitudes.

    Robust form ``2 atan2(|q1* q2|_vec, |q1 . q2|)``, which keeps precision
    at small angles where ``2 acos`` does not.
    """
    d = quaternion_multiply(quaternion_conjugate(q1), q2)
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1),
                            np.abs(d[..., 0]))


def wrap_angle(a: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a, TWO_PI)


def orbital_frame(r_eci: ArrayLike, v_eci: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rotation from ECI to the orbital frame, and the orbital rate.

    Parameters
    ----------
    r_eci, v_eci : array_like, shape (..., 3)
        Position (m) and velocity (m/s).

    Returns
    -------
    A_OI : ndarray, shape (..., 3, 3)
        Rows are ``X_o, Y_o, Z_o`` in ECI, so ``v_O = A_OI @ v_eci``.
    w_orb : ndarray, shape (...)
        ``|r x v| / r^2``, rad/s.
    """
    r = np.asarray(r_eci, dtype=float)
    v = np.asarray(v_eci, dtype=float)
    h = np.cross(r, v)
    rn = np.linalg.norm(r, axis=-1, keepdims=True)
    hn = np.linalg.norm(h, axis=-1, keepdims=True)
    x = r / rn
    z = h / hn
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-2), hn[..., 0] / rn[..., 0] ** 2


def rotate(matrix: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:

    """Apply ``(..., 3, 3)`` matrices to ``(..., 3)`` vectors."""
    return np.einsum("...ij,...j->...i", matrix, v)


def inertial_attitude(q_BO: ArrayLike, A_OI: ArrayLike) -> NDArray[np.float64]:
    """The attitude of the body relative to the inertial frame, from its attitude
    relative to the orbital frame.

    Parameters
    ----------
    q_BO : array_like, shape (..., 4)
        Body relative to the orbital frame O (``A(q_BO) = A_BO``).
    A_OI : array_like, shape (..., 3, 3)
        Inertial to orbital components (:func:`orbital_frame`).

    Returns
    -------
    q_BI : ndarray, shape (..., 4)
        Body relative to the inertial frame, the same convention:
        ``A(q_BI) = A_BI = A_BO @ A_OI``, scalar first, ``q0 >= 0``.

    Notes
    -----
    The chain of direction-cosine matrices ``v_B = A_BO (A_OI v_I)``
    [MC14, ch. 2], the quaternion back from the product by Shepperd's method.
    """
    A_BI = np.matmul(attitude_matrix(q_BO), np.asarray(A_OI, dtype=float))
    return quaternion_from_matrix(A_BI)


def inertial_body_rate(omega_BO_B: ArrayLike, q_BO: ArrayLike, omega_OI_O: ArrayLike) -> NDArray[np.float64]:
    """Body rate relative to the inertial frame, body axes.

    ``omega_BI_B = omega_BO_B + A_BO omega_OI_O``: angular velocities of
    chained frames add, each turned into body axes [MC14, ch. 3].

    Parameters
    ----------
    omega_BO_B : array_like, shape (..., 3)
        Rate of the body relative to O, body axes (rad/s).
    q_BO : array_like, shape (..., 4)
    omega_OI_O : array_like, shape (..., 3)
        Rate of O relative to the inertial frame, O axes; ``(0, 0, w_orb)``
        in the dynamics model (``docs/design.md``, section 3).
    """
    return np.asarray(omega_BO_B, dtype=float) + rotate(attitude_matrix(q_BO), np.asarray(omega_OI_O, dtype=float))


def orbital_body_rate(omega_BI_B: ArrayLike, q_BO: ArrayLike, omega_OI_O: ArrayLike) -> NDArray[np.float64]:
    """Body rate relative to the orbital frame, body axes: the inverse of
    :func:`inertial_body_rate`, ``omega_BO_B = omega_BI_B - A_BO omega_OI_O``."""
    return np.asarray(omega_BI_B, dtype=float) - rotate(attitude_matrix(q_BO), np.asarray(omega_OI_O, dtype=float))


def quaternion_continuous(q: ArrayLike) -> NDArray[np.float64]:
    """A time series of quaternions with the sign of each chosen so consecutive ones
    are on the same side (``q[i] . q[i-1] >= 0``).

    ``q`` and ``-q`` are the same attitude [MC14, ch. 2]; a series that jumps
    between them (as :func:`quaternion_from_matrix`'s ``q0 >= 0`` does when
    the rotation angle passes pi) cannot be interpolated component-wise.

    Parameters
    ----------
    q : array_like, shape (n, 4)

    Returns
    -------
    ndarray, shape (n, 4)
        The first quaternion as given, each next one possibly negated.
    """
    q = np.array(q, dtype=float)
    if len(q) < 2:
        return q
    flip = np.einsum("ij,ij->i", q[1:], q[:-1]) < 0.0
    sign = np.concatenate([[1.0], np.cumprod(np.where(flip, -1.0, 1.0))])
    return q * sign[:, None]

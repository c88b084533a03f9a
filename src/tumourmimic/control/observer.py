r"""Discrete disturbance observer of one cylinder: position, velocity, lumped force F_U.

Model (paper eq. 4 with the lumped disturbance as a constant-in-the-sample state):

.. math::

    \dot x = v, \qquad m \dot v = \Delta F - F_U, \qquad \dot F_U = 0,

driven by the piston force computed from the MEASURED pressures,
:math:`\Delta F = A_A p_A - A_B p_B - p_0 (A_A - A_B)`, held over the sample ``T``.
The exact zero-order-hold discretisation of :math:`\xi = (x, v, F_U)`:

.. math::

    \xi_{k+1} = \Phi \xi_k + \Gamma \Delta F_k, \quad
    \Phi = \begin{pmatrix} 1 & T & -T^2/(2m) \\ 0 & 1 & -T/m \\ 0 & 0 & 1 \end{pmatrix}, \quad
    \Gamma = \begin{pmatrix} T^2/(2m) \\ T/m \\ 0 \end{pmatrix}, \quad y_k = x_k.

Current-estimator form (the measurement of sample ``k`` corrects the estimate of sample
``k``, no extra sample of delay):

.. math::

    \bar\xi_k = \Phi \hat\xi_{k-1} + \Gamma \Delta F_{k-1}, \qquad
    \hat\xi_k = \bar\xi_k + L (y_k - \bar x_k),

with estimation error :math:`e_k = (I - L C)\Phi e_{k-1}`. ``L`` places the three
eigenvalues of :math:`(I - LC)\Phi` at :math:`z = e^{-\omega_o T}`,
:math:`\omega_o = 2\pi f_o` (Ackermann's formula for the pair :math:`(\Phi, C\Phi)`).
A constant load is then estimated without offset (``F_U`` is an integrating state).
The compiled step is :func:`observer_update` ``(est, j, y, force_prev, T, 1/m, L_x, L_v,
L_f)``, updating ``est[j:j+3]`` in place.
"""

from __future__ import annotations

import math

import numpy as np

from tumourmimic.control._kernels import observer_update

__all__ = ["discrete_model", "error_dynamics", "observer_gain", "observer_update"]


def discrete_model(mass_kg: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``Phi`` (3, 3) and ``Gamma`` (3,) of the module docstring."""
    t = dt_s
    phi = np.array([[1.0, t, -t * t / (2.0 * mass_kg)],
                    [0.0, 1.0, -t / mass_kg],
                    [0.0, 0.0, 1.0]])
    gamma = np.array([t * t / (2.0 * mass_kg), t / mass_kg, 0.0])
    return phi, gamma


def observer_gain(mass_kg: float, dt_s: float, bandwidth_hz: float) -> np.ndarray:
    """Gain ``L`` (3,) of the current estimator with a triple pole at ``exp(-2 pi f T)``.

    Ackermann's formula for the observer of the pair ``(Phi, C Phi)``:

    .. math::

        L = \\alpha(\\Phi)\\, \\mathcal{O}^{-1} (0, 0, 1)^T, \\quad
        \\mathcal{O} = \\begin{pmatrix} C\\Phi \\\\ C\\Phi^2 \\\\ C\\Phi^3 \\end{pmatrix}, \\quad
        \\alpha(z) = (z - z_o)^3.

    Parameters
    ----------
    mass_kg : float, kg, nominal reduced mass
    dt_s : float, s, observer sample time
    bandwidth_hz : float, Hz

    Returns
    -------
    ndarray, shape (3,), gains for x (1), v (1/s), F_U (N/m)
    """
    phi, _ = discrete_model(mass_kg, dt_s)
    z_o = math.exp(-2.0 * math.pi * bandwidth_hz * dt_s)
    c = np.array([[1.0, 0.0, 0.0]])
    cphi = c @ phi
    obs = np.vstack([cphi, cphi @ phi, cphi @ phi @ phi])
    eye = np.eye(3)
    alpha = (phi - z_o * eye) @ (phi - z_o * eye) @ (phi - z_o * eye)
    return (alpha @ np.linalg.solve(obs, np.array([0.0, 0.0, 1.0]))).ravel()


def error_dynamics(mass_kg: float, dt_s: float, gain: np.ndarray) -> np.ndarray:
    """``(I - L C) Phi``, the estimation-error transition matrix (for checks)."""
    phi, _ = discrete_model(mass_kg, dt_s)
    c = np.array([[1.0, 0.0, 0.0]])
    return (np.eye(3) - np.outer(gain, c)) @ phi

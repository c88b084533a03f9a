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

Cell Kalman filter (encoder cylinders 1 and 2, ``cascaded.encoder_observer = "cell"``)
-------------------------------------------------------------------------------------

An incremental encoder reports the angle rounded to whole counts,
:math:`\theta_m = q_\theta \,\mathrm{round}(\theta / q_\theta)`,
:math:`q_\theta = 2\pi / N_{counts}` (the nominal resolution), so a reading says
exactly that the true angle lies in the cell :math:`[\theta_m - q_\theta/2,
\theta_m + q_\theta/2]`, i.e. the cylinder position in :math:`[x_{lo}, x_{hi}]`, the
slider-crank ``T1^-1`` of the two cell edges (a quantum :math:`q` = 14.7 um at the
default rig's home pose). The linear observer reads the staircase as the cell centre
with an error up to :math:`\pm q/2` that is strongly correlated from sample to sample;
the cell filter uses what the reading actually says. It is a Kalman filter of the same
model, :math:`\bar\xi_k = \Phi\hat\xi_{k-1} + \Gamma \Delta F_{k-1}`,
:math:`\bar P_k = \Phi P_{k-1} \Phi^T + \mathrm{diag}(0, q_v, q_F)`, with
:math:`q_v = (T \sigma_{\Delta F} / m)^2` (force noise from the nominal pressure noise,
:math:`\sigma_{\Delta F} = \sigma_p \sqrt{A_A^2 + A_B^2}`) and
:math:`q_F = s_U^2 T` (``F_U`` a random walk of intensity :math:`s_U`,
``cell_force_noise_n_sqrt_s``, which sets how fast stick-slip is followed). Its
measurements (:math:`H = (1, 0, 0)`, update :math:`K = \bar P H^T / (H \bar P H^T + R)`):

- **count change** (:math:`\theta_{m,k} \ne \theta_{m,k-1}`, edge timing): the true
  position crossed :math:`x_e`, the edge of the new cell on the side of the old reading,
  at a moment uniform in the last sample. The measurement
  :math:`z_k = \mathrm{clip}_{[x_{lo}, x_{hi}]}(x_e + \sigma |\bar v| T / 2)`
  (:math:`\sigma = \pm 1` into the new cell, :math:`|\bar v|` only if it points that
  way) has the variance :math:`R = r_0^2 + (\bar v T)^2 / 12` (:math:`r_0`,
  ``cell_edge_noise_um``): at breathing speeds about 1 um instead of the
  :math:`q / \sqrt{12}` = 4.2 um of the cell centre;
- **no count change**: the reading is the same measurement as at the last sample, not a
  new one (the quantisation error of successive samples is fully correlated), so it
  corrects nothing: between two count changes the estimate runs on the model. Reading it
  as a fresh measurement of the cell centre every sample (variance :math:`q^2/12`) is
  what the linear observer does in effect; bounding :math:`P_{xx}` by the cell's
  variance that way was tried and made every estimate worse (the repeated centre
  updates pull the estimate away from the edge it has just crossed). Only when
  :math:`\bar P_{xx}` grows beyond :math:`(\beta q)^2` (a long standstill;
  :math:`\beta` = ``cell_bound_cells``) the cell centre corrects with
  :math:`R = \bar P_{xx} b / (\bar P_{xx} - b)`, :math:`b = (\beta q)^2`, which brings
  :math:`P_{xx}` back to :math:`b` and keeps the covariance finite;
- **set membership** (both cases): an estimate outside the cell is projected onto it,
  :math:`\delta = \mathrm{clip}(\hat x) - \hat x`, and velocity and disturbance move
  with it by their regression on the position, :math:`\hat v \mathrel{+}= P_{vx} /
  P_{xx}\, \delta`, :math:`\hat F_U \mathrel{+}= P_{fx} / P_{xx}\, \delta` (the
  conditional mean given the position); the estimate never leaves the cell.

A constant load is still estimated without offset (``F_U`` is a state that every
correction updates through :math:`P_{fx}`). The compiled step is
:func:`~tumourmimic.control._kernels.cell_kalman_update`; :func:`cell_kalman_reference` is
a plain-Python (numpy matrix) transcription of the same equations for checks, and
:func:`cell_filter_noise` computes the packed noise parameters.
"""

from __future__ import annotations

import math

import numpy as np

from tumourmimic.control._kernels import observer_update
from tumourmimic.rig.params import Geometry

__all__ = ["cell_filter_noise", "cell_kalman_reference", "cell_quantum_m", "discrete_model",
           "error_dynamics", "observer_gain", "observer_update"]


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



def cell_quantum_m(geometry: Geometry, cylinder: int, quantum_rad: float) -> float:
    """Encoder quantum in cylinder position at the home pose, m.

    ``q = x_C(theta_0 + q_theta / 2) - x_C(theta_0 - q_theta / 2)`` through the
    slider-crank ``x_C = sqrt(a^2 + r^2 - 2 a r cos(theta + gamma0))`` of ``cylinder``
    (0 or 1) at ``theta_0 = 0``; about ``a r sin(gamma0) / s q_theta``.
    """
    a = geometry.base_distance_m[cylinder]
    r = geometry.lever_arm_m[cylinder]
    g0 = geometry.crank_angle_home_rad[cylinder]

    def s(theta: float) -> float:
        return math.sqrt(a * a + r * r - 2.0 * a * r * math.cos(theta + g0))

    return abs(s(0.5 * quantum_rad) - s(-0.5 * quantum_rad))


def cell_filter_noise(mass_kg: float, dt_s: float, area_a_m2: float, area_b_m2: float,
                      pressure_noise_pa: float, force_noise_n_sqrt_s: float,
                      edge_noise_m: float, quantum_m: float, bound_cells: float
                      ) -> tuple[float, float, float, float, float, float]:
    """Packed noise parameters of the cell Kalman filter (module docstring).

    Returns
    -------
    q_v : (m/s)^2, ``(T sigma_p sqrt(A_A^2 + A_B^2) / m)^2``, per sample
    q_F : N^2, ``s_U^2 T``, per sample
    r_0^2 : m^2, variance floor of the edge measurement
    sigma_q^2 : m^2, ``q^2 / 12``, the initial ``P_xx``
    P_FF0 : N^2, initial variance of ``F_U``: ``(s_U^2 * 0.1 s)``, what the random walk
        reaches in 0.1 s
    beta^2 : 1, the bound ``P_xx <= (beta q)^2``
    """
    sigma_force = pressure_noise_pa * math.hypot(area_a_m2, area_b_m2)
    q_v = (dt_s * sigma_force / mass_kg) ** 2
    q_f = force_noise_n_sqrt_s**2 * dt_s
    return (q_v, q_f, edge_noise_m**2, quantum_m**2 / 12.0, force_noise_n_sqrt_s**2 * 0.1,
            bound_cells**2)


def cell_kalman_reference(est: np.ndarray, cov: np.ndarray, cell: tuple[float, float],
                          edge: float | None, force_prev: float, mass_kg: float, dt_s: float,
                          q_v: float, q_f: float, r0_sq: float, bound_sq: float
                          ) -> tuple[np.ndarray, np.ndarray]:
    """One step of the cell Kalman filter with numpy matrices (the module docstring).

    Parameters
    ----------
    est : (3,), previous estimate ``(x m, v m/s, F_U N)``
    cov : (3, 3), its covariance
    cell : ``(x_lo, x_hi)``, m, the measured cell in cylinder position
    edge : m, the crossed edge ``x_e`` at a count change, None without one
    force_prev : N, measured piston force of the previous sample
    mass_kg, dt_s : nominal mass, sample time
    q_v, q_f, r0_sq, bound_sq : parameters of :func:`cell_filter_noise` (``bound_sq`` is
        ``beta^2``)

    Returns
    -------
    (estimate (3,), covariance (3, 3))
    """
    phi, gamma = discrete_model(mass_kg, dt_s)
    xi = phi @ np.asarray(est, dtype=float) + gamma * force_prev
    p = phi @ np.asarray(cov, dtype=float) @ phi.T + np.diag([0.0, q_v, q_f])
    lo, hi = cell
    h = np.array([1.0, 0.0, 0.0])

    def correct(z: float, r: float) -> None:
        nonlocal xi, p
        k_gain = p @ h / (h @ p @ h + r)
        xi = xi + k_gain * (z - xi[0])
        p = p - np.outer(k_gain, h @ p)

    if edge is not None:
        into = 1.0 if 0.5 * (lo + hi) > edge else -1.0
        step = max(0.0, into * xi[1]) * dt_s
        correct(min(hi, max(lo, edge + into * 0.5 * step)), r0_sq + step * step / 12.0)
    else:
        var = bound_sq * (hi - lo) ** 2
        if p[0, 0] > var * 1.000001:
            correct(0.5 * (lo + hi), p[0, 0] * var / (p[0, 0] - var))
    d = min(hi, max(lo, xi[0])) - xi[0]
    if d != 0.0:
        xi = xi + p[:, 0] / p[0, 0] * d
        xi[0] = min(hi, max(lo, xi[0]))
    return xi, p

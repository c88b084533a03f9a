r"""Discrete disturbance observer of one cylinder: position, velocity, lumped force F_U.

Model (``docs/MODEL.md`` eq. (4) with the lumped disturbance as a constant-in-the-sample state):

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
  variance that way makes every estimate worse (the repeated centre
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

LuGre friction observer (``cascaded.friction_observer = "lugre"``)
------------------------------------------------------------------

Near standstill the lumped ``F_U`` is not constant in the sample: the seal's bristles
act as a spring (:math:`\sigma_0` = 1e5 N/m, 1.5 N per 14.7 um encoder cell), so the
friction moves with the position at the pre-sliding frequency
:math:`\sqrt{\sigma_0/m}/2\pi` ~ 100 Hz, and the Stribeck drop makes it fall as the piston
breaks away. The LuGre observer carries the NOMINAL LuGre model of the rig file (the
twin's true values differ) with a bristle state :math:`\hat z` driven by :math:`\hat v`:

.. math::

    \dot x = v, \qquad m \dot v = \Delta F - F_{fric}(v, z) - F_U, \qquad
    \dot z = v - a(v) z, \qquad \dot F_U = 0,

    a(v) = \sigma_0 |v| / g(v), \quad g(v) = F_C + (F_S - F_C) e^{-(v/v_s)^2}, \quad
    F_{fric} = \sigma_0 z + \sigma_1 \dot z + \sigma_2 v,

so :math:`F_U` carries only the residual (load, model error) and the position law
compensates :math:`\hat F_{fric} + \hat F_U`. The model may carry a fraction
:math:`\kappa` of every nominal force (``friction_model_scale``: :math:`\sigma_0,
\sigma_1, \sigma_2, F_C, F_S` times :math:`\kappa`; :math:`a` and so :math:`z` are
unchanged, the friction scales), ``F_U`` the rest; ``friction_cylinders`` selects the
cylinders. With :math:`a` frozen over the sample the model is linear over it; :math:`a`
is taken at the mean velocity of the sample, in two passes (first at
:math:`\hat v_{k-1}`, then at :math:`(\hat v_{k-1} + \bar v_k)/2`; the single pass at
:math:`\hat v_{k-1}` made the friction estimate twice as wrong at breakaway in the
test against a Radau-integrated plant):

.. math::

    \frac{d}{dt}\begin{pmatrix} v \\ z \end{pmatrix} = M \begin{pmatrix} v \\ z
    \end{pmatrix} + \begin{pmatrix} u \\ 0 \end{pmatrix}, \quad
    M = \begin{pmatrix} -c & -k \\ 1 & -a \end{pmatrix}, \quad
    c = \frac{\sigma_1 + \sigma_2}{m}, \; k = \frac{\sigma_0 - \sigma_1 a}{m}, \;
    u = \frac{\Delta F_{k-1} - \hat F_U}{m}.

The bristle equation is stiff at the sample time (:math:`a T` up to ~0.7 at 20 mm/s, the
pre-sliding damping :math:`c T` = 1.3), so the prediction is the EXACT solution of this
linear system, not an explicit step: :math:`E = e^{MT} = d_0 I + d_1 M` in closed form
(Cayley-Hamilton, :math:`\mu = \mathrm{tr} M / 2`, :math:`q^2 = \mu^2 - \det M`,
:math:`d_1 = e^{\mu T} \sinh(qT)/q`, :math:`d_0 = e^{\mu T}\cosh(qT) - \mu d_1`, cos/sin
for :math:`q^2 < 0`), :math:`G = \int_0^T e^{Ms} ds = M^{-1}(E - I)`,
:math:`H = \int_0^T\int_0^s e^{Mr} dr\, ds = M^{-1}(G - T I)`
(:math:`\det M = (\sigma_0 + \sigma_2 a)/m > 0` always):

.. math::

    (\bar v, \bar z)_k = E (\hat v, \hat z)_{k-1} + G_{:,0}\, u, \qquad
    \bar x_k = \hat x_{k-1} + G_{0,:} (\hat v, \hat z)_{k-1} + H_{00}\, u .

The correction is that of the lumped observer, :math:`(\hat x, \hat v, \hat F_U)_k =
(\bar x, \bar v, \hat F_U)_{k-1} + L (y_k - \bar x_k)`, with :math:`\hat z_k = \bar z_k`
(the bristle follows the corrected velocity through the model; at standstill
:math:`\sigma_0 z` and a constant :math:`F_U` are not separately observable from the
position, so :math:`z` is not corrected and :math:`F_U` takes up any offset of
:math:`\sigma_0 \hat z`; in sliding :math:`\hat z` converges to :math:`g/\sigma_0` at rate
:math:`a`). The gains ``L`` (``friction_observer_gains``): "presliding" places the triple
pole :math:`e^{-\omega_o T}` (Ackermann) for the pre-sliding linearisation
(:math:`a = 0`) in the coordinates :math:`(x, v, s = \sigma_0 z + F_U)`,

.. math::

    \dot x = v, \quad m \dot v = \Delta F - s - (\sigma_1 + \sigma_2) v, \quad
    \dot s = \sigma_0 v, \qquad \Phi_p = e^{A_p T} \;\text{(exact)},

where friction matters most; "mass" keeps the gains of the lumped observer (its
poles then move: the slowest to ~0.71 at 145 Hz). Both keep the error dynamics stable for
every bristle rate of the nominal model (checked for speeds 0-40 mm/s in the tests). A
constant load is still estimated without offset: in sliding :math:`\hat z` is unbiased
and ``F_U`` integrates the innovation. Optionally (``friction_prediction_ms`` =
:math:`\tau`) the position law gets the friction predicted :math:`\tau` ahead, the
velocity moving on with the reference acceleration
(:func:`~tumourmimic.control._kernels.lugre_predict`). The compiled step is
:func:`~tumourmimic.control._kernels.lugre_observer_update`;
:func:`lugre_observer_reference` is a plain-Python transcription with
``scipy.linalg.expm`` of the 3-state ``(x, v, z)`` system for checks, and
:func:`lugre_observer_gain` the presliding gains.

"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from tumourmimic.control._kernels import observer_update
from tumourmimic.rig.params import Geometry
from tumourmimic.rig.slider_crank import crank_constants, crank_length

__all__ = ["cell_filter_noise", "cell_kalman_reference", "cell_quantum_m", "discrete_model",
           "error_dynamics", "lugre_error_dynamics", "lugre_observer_gain",
           "lugre_observer_reference", "observer_gain", "observer_update"]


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
    a, r, g0, _, _ = crank_constants(geometry, cylinder)

    def s(theta: float) -> float:
        return float(crank_length(a, r, math.cos(theta + g0)))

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


def _ackermann(phi: np.ndarray, z_o: float) -> np.ndarray:
    # Gain L of the current estimator (I - L C) Phi with all eigenvalues at z_o, C = e_0.
    n = phi.shape[0]
    c = np.zeros((1, n))
    c[0, 0] = 1.0
    rows = [c @ phi]
    for _ in range(n - 1):
        rows.append(rows[-1] @ phi)
    obs = np.vstack(rows)
    alpha = np.linalg.matrix_power(phi - z_o * np.eye(n), n)
    e_n = np.zeros(n)
    e_n[-1] = 1.0
    return (alpha @ np.linalg.solve(obs, e_n)).ravel()


def presliding_model(mass_kg: float, dt_s: float, sigma0_n_m: float, sigma1_n_s_m: float,
                     sigma2_n_s_m: float) -> np.ndarray:
    """``Phi_p = expm(A_p T)`` (3, 3) of the pre-sliding model in ``(x, v, s)``.

    ``A_p = [[0, 1, 0], [0, -(sigma_1 + sigma_2)/m, -1/m], [0, sigma_0, 0]]``
    (module docstring, LuGre friction observer).
    """
    a_p = np.array([[0.0, 1.0, 0.0],
                    [0.0, -(sigma1_n_s_m + sigma2_n_s_m) / mass_kg, -1.0 / mass_kg],
                    [0.0, sigma0_n_m, 0.0]])
    return expm(a_p * dt_s)


def lugre_observer_gain(mass_kg: float, dt_s: float, bandwidth_hz: float, sigma0_n_m: float,
                        sigma1_n_s_m: float, sigma2_n_s_m: float) -> np.ndarray:
    """Gains ``(L_x 1, L_v 1/s, L_F N/m)`` of the LuGre observer, "presliding" design.

    Triple pole at ``exp(-2 pi f T)`` of ``(I - L C) Phi_p`` (:func:`presliding_model`),
    Ackermann's formula as in :func:`observer_gain`; the ``s`` gain is applied to ``F_U``.
    """
    phi = presliding_model(mass_kg, dt_s, sigma0_n_m, sigma1_n_s_m, sigma2_n_s_m)
    return _ackermann(phi, math.exp(-2.0 * math.pi * bandwidth_hz * dt_s))


def _lugre_rate(v: float, sigma0: float, f_c: float, f_s: float, v_s: float) -> float:
    return sigma0 * abs(v) / (f_c + (f_s - f_c) * math.exp(-(v / v_s) ** 2))


def lugre_error_dynamics(mass_kg: float, dt_s: float, gain: np.ndarray, v_m_s: float,
                         sigma0: float, sigma1: float, sigma2: float, f_c: float, f_s: float,
                         v_s: float) -> np.ndarray:
    """Error transition (4, 4) of ``(x, v, z, F_U)`` of the LuGre observer at speed ``v``.

    ``(I - L C) expm(A T)`` with the bristle rate ``a(v)`` frozen and ``L = (L_x, L_v, 0,
    L_F)`` (``z`` is not corrected); for stability checks.
    """
    m = mass_kg
    a = _lugre_rate(v_m_s, sigma0, f_c, f_s, v_s)
    a_c = np.zeros((4, 4))
    a_c[0, 1] = 1.0
    a_c[1, 1] = -(sigma1 + sigma2) / m
    a_c[1, 2] = -(sigma0 - sigma1 * a) / m
    a_c[1, 3] = -1.0 / m
    a_c[2, 1] = 1.0
    a_c[2, 2] = -a
    big_l = np.array([gain[0], gain[1], 0.0, gain[2]])
    c = np.array([1.0, 0.0, 0.0, 0.0])
    return (np.eye(4) - np.outer(big_l, c)) @ expm(a_c * dt_s)


def lugre_observer_reference(est: np.ndarray, z: float, y: float, force_prev: float,
                             mass_kg: float, dt_s: float, gain: np.ndarray, sigma0: float,
                             sigma1: float, sigma2: float, f_c: float, f_s: float, v_s: float
                             ) -> tuple[np.ndarray, float, float]:
    """One LuGre observer step with ``scipy.linalg.expm`` (module docstring), for checks.

    The prediction is the exact zero-order-hold solution of the augmented linear system of
    ``(x, v, z, 1)`` (the constant input as a fourth state) with the bristle rate frozen,
    in two passes: at the previous velocity estimate, then at the mean of it and the
    predicted velocity.

    Parameters
    ----------
    est : (3,), previous ``(x m, v m/s, F_U N)``
    z : m, previous bristle deflection
    y : m, measured position
    force_prev : N, measured force of the previous sample
    gain : (3,), ``(L_x, L_v, L_F)``

    Returns
    -------
    (estimate (3,), z m, friction estimate N)
    """
    x, v, f_u = (float(e) for e in est)
    m = mass_kg

    def predict(a: float) -> np.ndarray:
        a_c = np.zeros((4, 4))
        a_c[0, 1] = 1.0
        a_c[1, 1] = -(sigma1 + sigma2) / m
        a_c[1, 2] = -(sigma0 - sigma1 * a) / m
        a_c[1, 3] = (force_prev - f_u) / m
        a_c[2, 1] = 1.0
        a_c[2, 2] = -a
        return expm(a_c * dt_s) @ np.array([x, v, z, 1.0])

    xi = predict(_lugre_rate(v, sigma0, f_c, f_s, v_s))
    xi = predict(_lugre_rate(0.5 * (v + xi[1]), sigma0, f_c, f_s, v_s))
    innov = y - xi[0]
    out = np.array([xi[0] + gain[0] * innov, xi[1] + gain[1] * innov, f_u + gain[2] * innov])
    z_new = float(xi[2])
    a_new = _lugre_rate(out[1], sigma0, f_c, f_s, v_s)
    fric = sigma0 * z_new + sigma1 * (out[1] - a_new * z_new) + sigma2 * out[1]
    return out, z_new, fric

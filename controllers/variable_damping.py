"""Adaptive variable-damping impedance control (seed 002: Gong et al., Mathematics 2023, 11, 4961).

The law, in the shared sign convention (``x`` into the environment, ``f >= 0`` compressive;
seed 002 is z-up, so its ``e`` and ``Delta z`` are our ``-e``; mapping in D0)::

    e_f(k)    = f(k) - fd(k)                                         (force error, eq. 35)
    e_f'(k)   = (e_f(k) - e_f(k-1)) / lam                           (eq. 35, see D3)
    sigma(k)  = 1 / (alpha |e_f(k)| + beta |e_f'(k)| + U')           (eqs. 35-36, see D2)
    rho(k)    = rho(k-1) + sigma(k-1) e_f(k-1) / b                   (eq. 8)
    m e'' + b e' = -(e_f(k) + b rho(k))   held over one period       (eqs. 10, 17-19; D0, D1)
    x_cmd     = x_r + e                                              (eq. 10; x_r = x at reset)

with ``lam = dt_s`` (seed 002: "lambda is the sampling time"), ``k = 0`` (section 4.2:
m = 1, b = 200, k = 0), and the impedance filter discretised by exact zero-order hold as in
``controllers.impedance``.

Decisions (each seed ambiguity, decided once here):

D0. The sign of the adaptive term. Eq. 10 gives the displacement as ``Delta z = (e_f + b Omega)
    / (m s^2 + b s)``, i.e. ``m Dz'' + b Dz' = e_f + b Omega`` in the paper's z-up frame; with
    ``Dz = -e`` that is ``m e'' + b e' = -(e_f + b rho)`` here (Omega -> rho, D1). Eq. 9 as
    printed, ``e_f = m e~'' + b e~' + b Omega``, moves ``b Omega`` to the other side with the
    other sign (``m e~'' + b e~' = e_f - b Omega``), and eq. 11 copies it. The two cannot both
    hold; the stability analysis decides. With the contact ``e_f = -k_e Dz - fd`` (eq. 5's
    ``m e'' + b e' + k_e e = -fd``) and eq. 8's ``b rho = sigma * sum of past e_f``, eq. 10 gives
    ``(m s^2 + b s + k_e + sigma k_e sum_j e^(-j lam s)) Dz = ...``, which is eq. 18's
    characteristic equation (the sigma k_e terms positive; eq. 19's constant term
    ``sigma k_e > 0``, Routh's first condition, from which eq. 20 follows). Eq. 9's sign gives
    ``... + k_e - sigma k_e sum ...``: eq. 19's constant term becomes ``-sigma k_e < 0`` and the
    loop is unstable for every sigma > 0 (the integral of the force error would push the
    tool the wrong way). So the code follows eqs. 10 and 17-19: the adaptive term is a discrete
    integral of the force error with the proportional term's sign.
D1. Omega. Eq. 8's ``Omega = b rho / (e' + eps)`` has units of damping, so eq. 9's
    ``b (e' + Omega)`` is dimensionally a variable damping ``(b + Omega) e'``, i.e.
    ``b e' + b rho e' / (e' + eps)``. Taken literally, ``e' / (e' + eps)`` switches the
    integral action off whenever the offset stops moving (e' -> 0, exactly when a flat-surface
    force error must be integrated away) and is singular at ``e' = -eps``. The stability
    analysis the bound comes from (eqs. 11-19) uses the term ``b rho(t - lam) + sigma e_f(t - lam)
    = b rho(t)`` with no such factor. We implement the analysis form (``b rho`` enters the
    filter as a force) and report ``Omega = b rho / (e' + eps sign(e'))`` and
    ``b_adapted = b + Omega`` as signals only; ``eps`` follows the sign of ``e'`` so the report
    never divides by ~0 (``|Omega| <= b |rho| / eps``). In a steady ramp ``rho -> -e'``, so
    ``b_adapted -> b eps / (|e'| + eps)``: the damping drops and the same force supports the
    surface motion, which is the "variable damping" the paper plots in its Fig. 7.
D2. The sigma boundary. Eq. 36's ``U = (lam b + m) / (lam b)`` gives ``sigma = 1 / U =
    lam b / (lam b + m)`` exactly at zero force error, which is the boundary of eq. 20
    (``0 < sigma < lam b / (lam b + m)``). We use ``U' = U (1 + sigma_margin)`` so sigma stays
    strictly inside. Eq. 20 is a continuous-time approximation (eq. 19) that ignores the inner
    position loop: with an ideal axis the discrete loop's boundary for a fixed sigma is 0.275
    (eq. 20: 0.286 at lam = 2 ms, m = 1, b = 200; measured at k_e = 1e4 N/m), but on the default
    rig's axis (30 Hz, zeta 0.9, 2 ms delay) it is 0.125 at k_e = 1e4 N/m (0.165 at 5e3, 0.079
    at 2e4; the k = 0 impedance itself is unstable beyond k_e ~ 3.3e4). So the printed U
    (margin 0) leaves the settled loop in a +-0.8 N limit cycle on a flat 1e4 N/m surface,
    held only by the alpha/beta terms. A margin of 3 gives ``sigma_max = 1 / (4 U) = 0.071``:
    inside the measured boundary for k_e up to ~2e4 N/m (tests/test_variable_damping.py shows
    both); the default 12 (``sigma_max = 0.022``) is ~4x inside it, for the reasons below. ``enforce_eq20_bound=False`` admits margin 0 and fixed sigmas outside eq. 20,
    for stability studies only.

    The default measured on seed 002's own rig (deploy/rigs/seed002.toml: k_e = 1.44-1.62e4 N/m
    along an R = 100 mm arc at 1 mm/s, 30 Hz axis; max and RMS of ``|f_true - fd|`` over the
    bench window, ~0.9 s to ~39.5 s into the traverse, ``hil bench`` with one
    ``[controllers.*]`` variant per margin; the same figure at fd = 1, 5, 10 and 20 N to within
    2 mN wherever the loop converged, so one row per margin, the range over fd where it varies):

    ============  =========  ==========================  =========================
    sigma_margin  sigma_max  0.05 N noise: max / RMS, N  no noise: max / RMS, N
    ============  =========  ==========================  =========================
    0 (eq. 36)    0.286      1.46-1.50 / 0.90 (a)        1.43 / 0.93 (a)
    1.5           0.114      0.46-0.47 / 0.175 (a)       0.535 / 0.290 (a)
    3             0.071      0.157-0.158 / 0.037         0.0018-0.0022 / 0.0003-0.0004
    6             0.041      0.112 / 0.026               0.0014-0.0015 / 0.0003
    12 (default)  0.022      0.092-0.093 / 0.0225        0.0013-0.0015 / 0.0003
    24            0.011      0.084 / 0.021               0.0015-0.0016 / 0.0004
    48            0.0057     0.081 / 0.020               0.0042-0.0045 / 0.0008
    96            0.0029     0.080 / 0.020               0.016-0.018 / 0.0019-0.0020
    conventional  -          0.109-0.110 / 0.030         0.039-0.040 / 0.022
    ============  =========  ==========================  =========================

    (a) a limit cycle (no convergence); at fd = 1 N its swing exceeds the force and the contact
    is lost during the ramp (a safety fault, no window). Two effects pull the margin apart: near
    eq. 20's boundary the loop integrates sensor noise into the true force (the noisy column
    falls as the margin grows), and far from it the integral action is too slow for the
    surface's changing slope (the noise-free column rises past 12: 3x at 48, 12x at 96). The
    default 12 is the noise-free optimum of the sweep, and with the rig's 0.05 N of noise it
    beats the conventional law's max and RMS at every fd (0.092 against 0.110 N, 0.0225 against
    0.030 N); past it, each doubling gains 9, 4, 1 % under noise while slope tracking degrades.
    The earlier default 3 (sigma_max 0.071, ~1.3x inside the fixed-sigma boundary near 0.09 at
    these stiffnesses: 0.125 at 1e4 N/m, 0.079 at 2e4 N/m, above) converged at every fd but lost
    to the conventional law under noise (0.157 against 0.110 N). A different plant (a stiffer
    surface, a slower axis, a noisier sensor) moves both effects: measure it on that rig's bench.
D3. ``e_f'``. Seed 002 prints ``e_f' = (f - fd) / lam``, which would make the beta term a
    copy of the alpha term scaled by 1/lam; we read it as the difference quotient
    ``(e_f(t) - e_f(t - lam)) / lam`` (zero on the first step after reset). Measurement noise
    enters it amplified by ``sqrt(2) / lam``: 0.2 N rms at lam = 2 ms is ~140 N/s rms, so
    ``beta |e_f'|`` (~7) cuts sigma by about a third on average and makes it jitter sample to
    sample; the law drifts toward the conventional impedance but still passes more noise to
    the force than it (measured on a flat 1e4 N/m surface with 0.2 N of noise: 0.064 vs 0.055 N
    rms with the default margin 12, 0.076 vs 0.057 N with margin 3).
D4. alpha, beta, eps are not given in the paper (measured on the default rig with the earlier
    margin 3, U' = 14; with the default 12, U' = 45.5 and the knee below is at ~9 N). alpha =
    5 1/N halves sigma at ``|e_f| = U' / alpha`` ~ 2.8 N: the integral
    winds up less while the tool approaches and hits the surface (error ~ fd), which cut the
    contact peak from ~20 N (alpha 0.5) to 14.4 N for fd = 10 N, while the <= 0.1 N errors of
    steady tracking leave sigma within 4 % of its maximum. beta = 0.05 s/N halves sigma at
    ~280 N/s, the force rates of contact impact (k_e x approach speed ~ 500 N/s); sensor noise
    of 0.05 N rms (~35 N/s rms rate) lowers it ~12 %. eps = 1e-4 m/s (a tenth of the 1 mm/s
    feed) only bounds the reported Omega.
D5. rho's increment uses sigma and e_f of the previous sample together (eq. 11 writes
    ``sigma (f - fd)(t - lam)``), so the newest sample reaches the filter only through the
    proportional path, as in eq. 8.
"""
from __future__ import annotations

import math

from controllers.base import Command, Controller, Observation, check_range
from controllers.impedance import ImpedanceFilter


def sigma_bound(dt_s: float, m: float, b: float) -> float:
    """Eq. 20's upper bound on the adaptive law, ``lam b / (lam b + m)`` with ``lam = dt_s``.

    Args:
        dt_s: sampling time lambda, s.
        m: target inertia, kg.
        b: target damping, N s/m.

    Returns:
        The bound (dimensionless); also ``1 / U`` of eq. 36.
    """
    return dt_s * b / (dt_s * b + m)


class VariableDampingController(Controller):
    """Seed 002's adaptive variable-damping impedance control (eqs. 8-10, 35-36; see module docstring).

    Signals: ``sigma`` (adaptive law), ``rho_mps`` (eq. 8's rho, a velocity),
    ``omega_Ns_per_m`` (eq. 8's Omega, report only), ``b_adapted_Ns_per_m`` (``b + Omega``),
    ``e_f_N`` (``f - fd``).
    """

    name = "variable_damping"
    command_kind = "position"
    signal_names = ("sigma", "rho_mps", "omega_Ns_per_m", "b_adapted_Ns_per_m", "e_f_N")

    def __init__(self, dt_s: float, *, m: float = 1.0, b: float = 200.0, alpha: float = 5.0,
                 beta: float = 0.05, epsilon: float = 1e-4, sigma_margin: float = 12.0,
                 sigma_fixed: float | None = None, enforce_eq20_bound: bool = True) -> None:
        """Build the controller (state is set by ``reset``).

        Args:
            dt_s: control period = the paper's sampling time lambda, s.
            m: target inertia, kg, > 0.
            b: initial/target damping, N s/m, > 0.
            alpha: weight of ``|e_f|`` in eq. 35, 1/N, >= 0.
            beta: weight of ``|e_f'|`` in eq. 35, s/N, >= 0.
            epsilon: eq. 8's epsilon, m/s, > 0 (only in the reported Omega; D1).
            sigma_margin: ``U' = U (1 + sigma_margin)``, >= 0; > 0 unless
                ``enforce_eq20_bound`` is False. Default 12 (sigma_max = 0.022): measured on
                deploy/rigs/seed002.toml at fd = 1-20 N, the noise-free optimum (0.0013-0.0015 N
                max error) and below the conventional law with 0.05 N of noise (0.092 against
                0.110 N); 3 lost to it under noise (0.157 N), 1.5 and 0 limit-cycle. Table in D2.
            sigma_fixed: hold sigma at this value instead of eq. 35 (stability studies;
                0 gives the conventional k = 0 impedance), >= 0 and < eq. 20's bound unless
                ``enforce_eq20_bound`` is False (then < 1).
            enforce_eq20_bound: reject configurations whose sigma can reach or exceed
                eq. 20's bound.

        Raises:
            ValueError: a parameter is out of range, or the configuration lets sigma reach
                eq. 20's bound while it is enforced.
        """
        super().__init__(dt_s)
        self.filter = ImpedanceFilter(self.dt_s, m, b, 0.0)
        self.m, self.b = self.filter.m, self.filter.b
        self.alpha = check_range("alpha", alpha, 0.0, math.inf, hi_open=True)
        self.beta = check_range("beta", beta, 0.0, math.inf, hi_open=True)
        self.epsilon = check_range("epsilon", epsilon, 0.0, math.inf, lo_open=True, hi_open=True)
        if not isinstance(enforce_eq20_bound, bool):
            raise ValueError(f"parameter enforce_eq20_bound = {enforce_eq20_bound!r}: expected True or False")
        self.enforce_eq20_bound = enforce_eq20_bound
        #: eq. 20's bound lam b / (lam b + m) = 1 / U (eq. 36)
        self.sigma_bound = sigma_bound(self.dt_s, self.m, self.b)
        self.u_printed = 1.0 / self.sigma_bound
        strict = enforce_eq20_bound
        self.sigma_margin = check_range(
            "sigma_margin", sigma_margin, 0.0, math.inf, lo_open=strict, hi_open=True,
            why="0 puts sigma on eq. 20's boundary at zero force error" if strict else "")
        #: U' of D2: eq. 36's U times (1 + sigma_margin)
        self.u = self.u_printed * (1.0 + self.sigma_margin)
        if sigma_fixed is None:
            self.sigma_fixed: float | None = None
        else:
            if strict:
                hi, why = self.sigma_bound, "eq. 20: lam b / (lam b + m)"
            else:
                hi, why = 1.0, "eq. 19 needs 1 - sigma > 0"
            self.sigma_fixed = check_range("sigma_fixed", sigma_fixed, 0.0, hi, hi_open=True, why=why)
        self._x_r = 0.0
        self._reset_state()

    def _reset_state(self) -> None:
        self.filter.reset()
        self._rho = 0.0
        self._first = True
        self._sigma = self.sigma_max
        self._e_f = 0.0
        self._omega = 0.0

    @property
    def sigma_max(self) -> float:
        """Largest sigma this configuration can produce (at zero force error and rate)."""
        return self.sigma_fixed if self.sigma_fixed is not None else 1.0 / self.u

    def reset(self, obs: Observation) -> None:
        """Zero the filter and the adaptive state; the reference is ``obs.x_m``."""
        self._reset_state()
        self._x_r = obs.x_m

    def adaptive_law(self, e_f_N: float, e_f_dot_N_per_s: float) -> float:
        """Eq. 35 with D2's ``U'`` (or ``sigma_fixed``).

        Args:
            e_f_N: force error f - fd, N.
            e_f_dot_N_per_s: its rate, N/s.

        Returns:
            sigma.
        """
        if self.sigma_fixed is not None:
            return self.sigma_fixed
        return 1.0 / (self.alpha * abs(e_f_N) + self.beta * abs(e_f_dot_N_per_s) + self.u)

    def step(self, obs: Observation) -> Command:
        """One period of eqs. 8-10 and 35 (module docstring)."""
        e_f = obs.f_N - obs.fd_N
        if self._first:
            e_f_dot = 0.0
            self._first = False
        else:
            # self._sigma and self._e_f still hold the previous sample's values (D5)
            e_f_dot = (e_f - self._e_f) / self.dt_s
            self._rho += self._sigma * self._e_f / self.b
        self._sigma = self.adaptive_law(e_f, e_f_dot)
        self._e_f = e_f
        e = self.filter.step(-(e_f + self.b * self._rho))
        e_dot = self.filter.e_dot_mps
        self._omega = self.b * self._rho / (e_dot + math.copysign(self.epsilon, e_dot))
        return Command(x_cmd_m=self._x_r + e)

    def signals(self) -> tuple[float, ...]:
        """``(sigma, rho_mps, omega_Ns_per_m, b_adapted_Ns_per_m, e_f_N)``."""
        return (self._sigma, self._rho, self._omega, self.b + self._omega, self._e_f)


# ------------------------------------------------------------------------------------------------
# Seed 002's adaptive variable damping with the soft touch-down its text asks for (issue 19, item 3).
#
# Seed 002, end of Sec. 3: "It is hoped that when the manipulator is in contact with the
# environment, the adaptive law sigma will be reduced to avoid any oscillation and large force
# overshoot. When the system is stable, the adaptive law sigma is increased to make the impedance
# control have good tracking performance." The paper does this through eq. 35 (sigma falls with
# ``|e_f|`` and ``|e_f'|``), with alpha and beta it does not give. This controller is
# ``controllers.variable_damping`` unchanged, with eq. 35's sigma multiplied by a factor that rises
# linearly from 0 at the start (``reset``) to 1 after ``sigma_rise_s``::
#
#     sigma(k) = min(1, (t - t_reset) / sigma_rise_s) / (alpha |e_f| + beta |e_f'| + U')
#
# Decisions taken here:
#
# * Why a time ramp and not eq. 35's alpha: with positions read in mm (deploy/rigs/seed002-mm.toml:
#   m = 1000 kg, b = 2e5 N s/m) the loop with eq. 20's sigma is eq. 19's cubic
#   ``lam m s^3 + lam b s^2 + k_e lam (1 - sigma) s + sigma k_e``, whose slow pair has a damping
#   ratio ``k_e lam (1 - sigma) / (2 sqrt(lam b sigma k_e))`` = 0.04 at the default sigma_max
#   0.022 and k_e = 1.54e4 N/m (1.3 in the SI reading's m = 1, b = 200: real poles). A step of fd
#   rings at ~0.15 Hz, and at 1 N the first swing leaves the sheet (measured: 88 % overshoot, then
#   contact lost, with the tool starting on the sheet). Eq. 35's alpha cannot prevent it: the
#   swing's own error is what would lower sigma, and alpha = U' / 1 N (sigma halved at a 1 N
#   error) still overshoots 84 % at 1 N and 57 % at 20 N (measured). The text's two stages, reduced
#   at contact and increased "when the system is stable", are a schedule in time; the simplest
#   one is a ramp.
# * The ramp starts at ``reset`` (the run's start, or a restart after a lift), not at a detected
#   contact: a controller does not know the contact threshold, and the rig that uses this starts
#   the tool on the sheet.
# * ``sigma_rise_s`` has no figure in the paper: the rig sets it to the settle it gives before the
#   feed (the paper's "reached a stable state" before moving), so sigma reaches eq. 35's value as
#   the feed starts, the same for every fd. With sigma 0 at first the law starts as the
#   conventional k = 0 impedance and tracks as the paper's from then on.


#: the longest sigma ramp accepted, s
MAX_RISE_S = 1.0e4


class VariableDampingTouchdownController(VariableDampingController):
    """``controllers.variable_damping`` with eq. 35's sigma ramped in over ``sigma_rise_s`` (module docstring)."""

    name = "variable_damping_touchdown"

    def __init__(self, dt_s: float, *, sigma_rise_s: float = 60.0, m: float = 1.0, b: float = 200.0,
                 alpha: float = 5.0, beta: float = 0.05, epsilon: float = 1e-4, sigma_margin: float = 12.0) -> None:
        """Build the controller.

        Args:
            dt_s: control period, s.
            sigma_rise_s: time from ``reset`` over which sigma rises from 0 to eq. 35's value, s, > 0.
            m: target inertia, kg (``controllers.variable_damping``, as the rest).
            b: initial/target damping, N s/m.
            alpha: eq. 35's weight of ``|e_f|``, 1/N.
            beta: eq. 35's weight of ``|e_f'|``, s/N.
            epsilon: eq. 8's epsilon, m/s.
            sigma_margin: ``U' = U (1 + sigma_margin)``.

        Raises:
            ValueError: a parameter out of range, naming it.
        """
        super().__init__(dt_s, m=m, b=b, alpha=alpha, beta=beta, epsilon=epsilon, sigma_margin=sigma_margin)
        self.sigma_rise_s = check_range("sigma_rise_s", sigma_rise_s, 0.0, MAX_RISE_S, lo_open=True)
        self._t0_s = 0.0
        self._scale = 0.0

    def reset(self, obs: Observation) -> None:
        """As the base law's; the sigma ramp starts now."""
        super().reset(obs)
        self._t0_s = obs.t_s
        self._scale = 0.0
        self._sigma = 0.0

    def adaptive_law(self, e_f_N: float, e_f_dot_N_per_s: float) -> float:
        """Eq. 35's sigma (the base law's) times the ramp's factor."""
        return self._scale * super().adaptive_law(e_f_N, e_f_dot_N_per_s)

    def step(self, obs: Observation) -> Command:
        """The base law's step with this period's ramp factor."""
        self._scale = min(1.0, max(0.0, (obs.t_s - self._t0_s) / self.sigma_rise_s))
        return super().step(obs)

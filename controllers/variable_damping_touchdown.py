"""Seed 002's adaptive variable damping with the soft touch-down its text asks for (issue 19, item 3).

Seed 002, end of Sec. 3: "It is hoped that when the manipulator is in contact with the
environment, the adaptive law sigma will be reduced to avoid any oscillation and large force
overshoot. When the system is stable, the adaptive law sigma is increased to make the impedance
control have good tracking performance." The paper does this through eq. 35 (sigma falls with
``|e_f|`` and ``|e_f'|``), with alpha and beta it does not give. This controller is
``controllers.variable_damping`` unchanged, with eq. 35's sigma multiplied by a factor that rises
linearly from 0 at the start (``reset``) to 1 after ``sigma_rise_s``::

    sigma(k) = min(1, (t - t_reset) / sigma_rise_s) / (alpha |e_f| + beta |e_f'| + U')

Decisions taken here:

* Why a time ramp and not eq. 35's alpha: with positions read in mm (deploy/rigs/seed002-mm.toml:
  m = 1000 kg, b = 2e5 N s/m) the loop with eq. 20's sigma is eq. 19's cubic
  ``lam m s^3 + lam b s^2 + k_e lam (1 - sigma) s + sigma k_e``, whose slow pair has a damping
  ratio ``k_e lam (1 - sigma) / (2 sqrt(lam b sigma k_e))`` = 0.04 at the default sigma_max
  0.022 and k_e = 1.54e4 N/m (1.3 in the SI reading's m = 1, b = 200: real poles). A step of fd
  rings at ~0.15 Hz, and at 1 N the first swing leaves the sheet (measured: 88 % overshoot, then
  contact lost, with the tool starting on the sheet). Eq. 35's alpha cannot prevent it: the
  swing's own error is what would lower sigma, and alpha = U' / 1 N (sigma halved at a 1 N
  error) still overshoots 84 % at 1 N and 57 % at 20 N (measured). The text's two stages, reduced
  at contact and increased "when the system is stable", are a schedule in time; the simplest
  one is a ramp.
* The ramp starts at ``reset`` (the run's start, or a restart after a lift), not at a detected
  contact: a controller does not know the contact threshold, and the rig that uses this starts
  the tool on the sheet.
* ``sigma_rise_s`` has no figure in the paper: the rig sets it to the settle it gives before the
  feed (the paper's "reached a stable state" before moving), so sigma reaches eq. 35's value as
  the feed starts, the same for every fd. With sigma 0 at first the law starts as the
  conventional k = 0 impedance and tracks as the paper's from then on.
"""
from __future__ import annotations

from controllers.base import Command, Observation, check_range
from controllers.variable_damping import VariableDampingController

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

"""A piezo stage carrying a compliant MEMS force probe, touching a sticky micro-surface (seed 003).

The double mass-spring-damper of seed 003 (Fig. 1, eqs. 1-3) on one axis, ``x`` positive into
the environment and forces compressive positive (docs/architecture.md, "Conventions"):

* **stage** ``x_s``: the piezo positioner under its amplifier's closed position loop, modelled as
  a second-order low-pass from the commanded setpoint to the position (bandwidth
  ``stage_bandwidth_hz``, damping ``stage_damping_ratio``) behind a slew limit of
  ``stage_max_speed_mps`` (the paper's 1 mm/s) and a clamp to the travel range (200 µm). The
  amplifier's integral action rejects the probe's reaction force (a few mN against a stage of
  order 1e5 N/m), so the stage does not feel it: zero steady-state position error.
* **probe** ``x``: the sensing probe's moving mass ``m_m`` on the sensor flexure (``k_m``,
  ``d_m``) hung from the stage, eq. 2: ``m_m ẍ = k_m (x_s - x) + d_m (ẋ_s - ẋ) - f_e``.
* **environment**: a massless spring-damper ``f_e = k_e (x - x_e) + d_e ẋ`` (eq. 1 with
  ``m_e = 0``) that the tip touches at ``x >= x_e``. Once touched the tip sticks: ``f_e`` may go
  negative (tension) and the contact breaks only when the pull exceeds ``pull_off_N``; after that
  the surface is back at ``x_e`` and untouched until the tip reaches it again. No snap-in force
  on approach.
* **sensors**: the stage's capacitive position sensor (``x_s`` plus uniform noise of amplitude
  ``position_noise_m``) and the MEMS force sensor, which measures the flexure deflection
  ``k_m (x_s - x)`` (so it also shows the probe's inertial and damping forces), plus uniform
  noise of amplitude ``force_noise_N``, quantised to the paper's 0.4 µN resolution. The
  paper's "±5 µN" equals its dead zone; the default is 4 µN (see ``FORCE_NOISE_N``). With
  ``force_lowpass_hz`` the sensor's output passes a first-order low-pass before the noise and
  the quantisation (the sensor's signal conditioning filters the flexure's signal; the noise and
  the step are the acquisition's, after it). The paper names no filter: off by default.

Values the paper gives: environment stiffnesses 72.5 / 469 / 976 N/m and location 12.5 µm,
noise ±5 µN (default 4 µN, above), resolution 0.4 µN, stage speed 1 mm/s, travel 200 µm, pull-off 116 µN (Fig. 5).
Values it does not give, chosen here: probe stiffness 2000 N/m with a 2 mg moving mass (a 5 kHz
sensor resonance, damping ratio 0.05), stage loop 300 Hz with damping ratio 0.7, environment
damping 2e-3 N·s/m, position noise ±1 nm.

Integration is semi-implicit Euler at ``dt_s / substeps`` (default 10 µs, about 0.4 rad per
sub-step at the stiffest contact resonance); every random draw comes from
``numpy.random.default_rng(seed)``.

Decisions taken here:

* ``step``'s sub-step loop runs compiled on the numba backend (``sim_devices.plants.compiled``:
  ``python_piezo_steps``, the same operations in the same order, off by default) and in Python
  otherwise; both give the same floats (``tests/test_plant_backend.py``). The slew limit is
  written as the two comparisons ``min``/``max`` make instead of two builtin calls (the same
  float, signed zeros and NaN included), which was a third of the Python step; ``-dmax`` and
  ``-pull_off`` are negated once per step (an exact operation: the same floats compared).
"""
from __future__ import annotations

import math

import numpy as np

from sim_devices.plants.compiled import piezo_steps

#: seed 003, Sec. V-VI
SURFACE_M = 12.5e-6
ENV_STIFFNESS_N_PER_M = 72.5
#: the paper's noise amplitude; equal to its 5 µN dead zone, see FORCE_NOISE_N
FORCE_NOISE_PAPER_N = 5e-6
FORCE_RESOLUTION_N = 0.4e-6
STAGE_MAX_SPEED_MPS = 1e-3
STAGE_TRAVEL_M = 200e-6
PULL_OFF_N = 116e-6
#: chosen here (not in the paper)
#: default noise amplitude, just under the dead zone: at the paper's ±5 µN, quantisation (a 5 µN
#: draw rounds to 5.2 µN) and the probe's sub-µN inertial force cross the 5 µN dead zone within
#: milliseconds of free motion (measured), which the paper's experiments evidently did not see
FORCE_NOISE_N = 4e-6
PROBE_STIFFNESS_N_PER_M = 2000.0
PROBE_MASS_KG = 2e-6
PROBE_DAMPING_RATIO = 0.05
STAGE_BANDWIDTH_HZ = 300.0
STAGE_DAMPING_RATIO = 0.7
ENV_DAMPING_NS_PER_M = 2e-3
POSITION_NOISE_M = 1e-9
#: noise draws are taken from the generator in blocks of this many (cheap scalar access). Small,
#: because a real-time world draws a block inside one 100 µs step: 4096 took 83-196 µs on the
#: 2-vCPU VM (a late sample every 0.2 s at 10 kHz, issue 18), 256 takes 7-14 µs, with the same
#: cost per draw; the values do not depend on the block (the generator fills them in order)
_NOISE_BLOCK = 256


def _check(name: str, value: float, lo: float, hi: float, *, lo_open: bool = False) -> float:
    """Return ``value`` as float or raise ``ValueError`` naming it and the allowed range."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name} = {value!r}: expected a number") from None
    if not (math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi):
        left = "(" if lo_open else "["
        raise ValueError(f"parameter {name} = {value!r}: expected a value in {left}{lo:g}, {hi:g}]")
    return v


class PiezoProbePlant:
    """Piezo stage + MEMS force probe + adhesive compliant surface, stepped once per control period.

    Use: ``x_m, f_N = plant.measure()``, compute a stage setpoint, ``plant.step(x_cmd_m)``.
    Attributes prefixed ``true_`` are the simulated truth for test assertions.
    """

    def __init__(
        self,
        *,
        dt_s: float = 1e-4,
        substeps: int = 10,
        surface_m: float = SURFACE_M,
        env_stiffness_N_per_m: float = ENV_STIFFNESS_N_PER_M,
        env_damping_Ns_per_m: float = ENV_DAMPING_NS_PER_M,
        pull_off_N: float = PULL_OFF_N,
        probe_stiffness_N_per_m: float = PROBE_STIFFNESS_N_PER_M,
        probe_mass_kg: float = PROBE_MASS_KG,
        probe_damping_ratio: float = PROBE_DAMPING_RATIO,
        stage_bandwidth_hz: float = STAGE_BANDWIDTH_HZ,
        stage_damping_ratio: float = STAGE_DAMPING_RATIO,
        stage_max_speed_mps: float = STAGE_MAX_SPEED_MPS,
        stage_travel_m: float = STAGE_TRAVEL_M,
        force_noise_N: float = FORCE_NOISE_N,
        force_resolution_N: float = FORCE_RESOLUTION_N,
        position_noise_m: float = POSITION_NOISE_M,
        x0_m: float = 0.0,
        seed: int = 0,
        force_lowpass_hz: float | None = None,
    ) -> None:
        """Build the plant at rest with the stage at ``x0_m`` and the probe undeflected.

        Args:
            dt_s: control period, s (one ``step`` call).
            substeps: integration sub-steps per period.
            surface_m: environment location ``x_e`` (tip position at first touch), m.
            env_stiffness_N_per_m: environment stiffness ``k_e``, N/m.
            env_damping_Ns_per_m: environment damping ``d_e``, N·s/m.
            pull_off_N: tension at which an established contact breaks, N (0: no adhesion).
            probe_stiffness_N_per_m: sensor flexure stiffness ``k_m``, N/m.
            probe_mass_kg: probe moving mass ``m_m``, kg.
            probe_damping_ratio: flexure damping ratio (sets ``d_m``).
            stage_bandwidth_hz: natural frequency of the stage's closed position loop, Hz.
            stage_damping_ratio: damping ratio of the stage's closed position loop.
            stage_max_speed_mps: slew limit of the stage setpoint, m/s.
            stage_travel_m: travel range; setpoints are clamped to [0, travel], m.
            force_noise_N: amplitude of the uniform force-sensor noise, N.
            force_resolution_N: force-sensor quantisation step, N (0: none).
            position_noise_m: amplitude of the uniform position-sensor noise, m.
            x0_m: initial stage position, m.
            seed: seed of the noise generator.
            force_lowpass_hz: cutoff of the force sensor's first-order low-pass, Hz (None: none);
                at most the Nyquist frequency ``1 / (2 dt_s)``; it is applied once per period.

        Raises:
            ValueError: a parameter outside its range (the message names it and the range).
        """
        self.dt_s = _check("dt_s", dt_s, 0.0, 1.0, lo_open=True)
        if not isinstance(substeps, int) or isinstance(substeps, bool) or not 1 <= substeps <= 10_000:
            raise ValueError(f"parameter substeps = {substeps!r}: expected an int in [1, 10000]")
        self._n_sub = substeps
        self._h = self.dt_s / substeps
        self.true_surface_m = _check("surface_m", surface_m, -1.0, 1.0)
        self.true_env_stiffness_N_per_m = _check("env_stiffness_N_per_m", env_stiffness_N_per_m, 0.0, 1e7, lo_open=True)
        self._d_e = _check("env_damping_Ns_per_m", env_damping_Ns_per_m, 0.0, 1e3)
        self.pull_off_N = _check("pull_off_N", pull_off_N, 0.0, 1.0)
        self.probe_stiffness_N_per_m = _check("probe_stiffness_N_per_m", probe_stiffness_N_per_m, 0.0, 1e8, lo_open=True)
        self._m_m = _check("probe_mass_kg", probe_mass_kg, 0.0, 1.0, lo_open=True)
        zeta_m = _check("probe_damping_ratio", probe_damping_ratio, 0.0, 10.0)
        self._d_m = 2.0 * zeta_m * math.sqrt(self.probe_stiffness_N_per_m * self._m_m)
        w_s = 2.0 * math.pi * _check("stage_bandwidth_hz", stage_bandwidth_hz, 0.0, 1e5, lo_open=True)
        self._w2_s = w_s * w_s
        self._c_s = 2.0 * _check("stage_damping_ratio", stage_damping_ratio, 0.0, 10.0, lo_open=True) * w_s
        self._v_max = _check("stage_max_speed_mps", stage_max_speed_mps, 0.0, 10.0, lo_open=True)
        self._travel = _check("stage_travel_m", stage_travel_m, 0.0, 1.0, lo_open=True)
        self._f_noise = _check("force_noise_N", force_noise_N, 0.0, 1.0)
        self._f_q = _check("force_resolution_N", force_resolution_N, 0.0, 1.0)
        self._x_noise = _check("position_noise_m", position_noise_m, 0.0, 1e-3)
        x0 = _check("x0_m", x0_m, 0.0, self._travel)
        self.force_lowpass_hz = (None if force_lowpass_hz is None else
                                 _check("force_lowpass_hz", force_lowpass_hz, 0.0, 0.5 / self.dt_s, lo_open=True))
        self._lp_a = (0.0 if self.force_lowpass_hz is None else
                      1.0 - math.exp(-2.0 * math.pi * self.force_lowpass_hz * self.dt_s))
        self._f_lp = 0.0  # the filter's output: the probe starts undeflected
        # The plant's own bound: semi-implicit Euler diverges past 2 rad per sub-step.
        w_max = math.sqrt((self.probe_stiffness_N_per_m + self.true_env_stiffness_N_per_m) / self._m_m)
        if w_max * self._h >= 1.0:
            raise ValueError(
                f"parameter substeps = {substeps}: sub-step {self._h:g} s is too long for the contact "
                f"resonance {w_max:g} rad/s; expected dt_s/substeps < {1.0 / w_max:g} s"
            )
        self._rng = np.random.default_rng(seed)
        self._noise: list[float] = []
        self._i_noise = 0
        self.t_s = 0.0
        self._sp = x0  # slew-limited amplifier setpoint
        self.true_stage_m = x0
        self._v_s = 0.0
        self.true_tip_m = x0
        self._v_p = 0.0
        self.true_in_contact = False
        self.true_env_force_N = 0.0
        #: the environment force (tension, negative) at each contact break so far, N
        self.true_pull_off_events_N: list[float] = []
        # the compiled step's parameters, state and contact breaks of one period (compiled.PIEZO_PARAMS)
        self._kernel_io = (np.zeros(12), np.zeros(7), np.zeros(substeps))

    def _draw(self) -> float:
        """Next uniform draw in [-1, 1) from the seeded generator."""
        if self._i_noise >= len(self._noise):
            self._noise = self._rng.uniform(-1.0, 1.0, _NOISE_BLOCK).tolist()
            self._i_noise = 0
        u = self._noise[self._i_noise]
        self._i_noise += 1
        return u

    def measure(self) -> tuple[float, float]:
        """Sample the sensors now.

        Returns:
            (stage position m, probe force N compressive positive), both with sensor noise.
        """
        x_m = self.true_stage_m + self._x_noise * self._draw()
        f_defl = (self.probe_stiffness_N_per_m * (self.true_stage_m - self.true_tip_m) if self.force_lowpass_hz is None
                  else self._f_lp)
        f_N = f_defl + self._f_noise * self._draw()
        if self._f_q > 0.0:
            f_N = round(f_N / self._f_q) * self._f_q
        return x_m, f_N

    def step(self, x_cmd_m: float) -> None:
        """Hold the stage setpoint ``x_cmd_m`` (m) for one period and advance the physics.

        Raises:
            ValueError: ``x_cmd_m`` is not a finite number.
        """
        target = float(x_cmd_m)
        if not math.isfinite(target):
            raise ValueError(f"x_cmd_m = {x_cmd_m!r}: expected a finite stage setpoint in m")
        target = min(max(target, 0.0), self._travel)
        h = self._h
        dmax = self._v_max * h
        k_m, d_m, m_m = self.probe_stiffness_N_per_m, self._d_m, self._m_m
        k_e, d_e, x_e = self.true_env_stiffness_N_per_m, self._d_e, self.true_surface_m
        sp, xs, vs, xp, vp = self._sp, self.true_stage_m, self._v_s, self.true_tip_m, self._v_p
        w2_s, c_s, pull_off = self._w2_s, self._c_s, self.pull_off_N
        contact = self.true_in_contact
        f_e = 0.0
        kernel = piezo_steps()
        if kernel is not None:  # the same loop compiled (sim_devices.plants.compiled)
            par, state, events = self._kernel_io
            # all of them each period: a scenario or a test may move the public ones between steps
            par[:] = (target, h, dmax, k_m, d_m, m_m, k_e, d_e, x_e, w2_s, c_s, pull_off)
            state[:] = (sp, xs, vs, xp, vp, 1.0 if contact else 0.0, 0.0)
            n_events = kernel(self._n_sub, par, state, events)
            sp, xs, vs, xp, vp, in_contact, f_e = state.tolist()
            contact = in_contact != 0.0
            self.true_pull_off_events_N.extend(events[:n_events].tolist())
        else:
            ndmax, npull = -dmax, -pull_off  # negated once, not every sub-step (negation is exact)
            for _ in range(self._n_sub):
                # min(max(d, -dmax), dmax) as the comparisons the builtins make (the second
                # argument only when strictly past the first): the same float, without two calls
                d = target - sp
                if ndmax > d:  # noqa: PLR1730 - the comparisons, not the builtins (above)
                    d = ndmax
                if dmax < d:  # noqa: PLR1730
                    d = dmax
                sp += d
                if not contact and xp >= x_e:
                    contact = True
                if contact:
                    f_e = k_e * (xp - x_e) + d_e * vp
                    if f_e <= npull:
                        self.true_pull_off_events_N.append(f_e)
                        contact = False
                        f_e = 0.0
                else:
                    f_e = 0.0
                # All accelerations from the state at the start of the sub-step: updating the stage
                # first would make the tip lead it by v*h and fake a deflection force of k_m*v*h.
                a_s = w2_s * (sp - xs) - c_s * vs
                a_p = (k_m * (xs - xp) + d_m * (vs - vp) - f_e) / m_m
                vs += h * a_s
                vp += h * a_p
                xs += h * vs
                xp += h * vp
        self._sp, self.true_stage_m, self._v_s, self.true_tip_m, self._v_p = sp, xs, vs, xp, vp
        self.true_in_contact = contact
        self.true_env_force_N = f_e
        if self.force_lowpass_hz is not None:
            self._f_lp += self._lp_a * (k_m * (xs - xp) - self._f_lp)
        self.t_s += self.dt_s

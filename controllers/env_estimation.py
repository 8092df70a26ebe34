"""Impedance force tracking with on-line estimation of the environment's location and stiffness.

Seed 003 ("Force Tracking Impedance Control with Unknown Environment at the Microscale").
"""
from __future__ import annotations

import math
from typing import ClassVar

from controllers.base import Command, Controller, Observation, check_range

#: seed 003, Sec. III: force-noise amplitude ±5 µN, so the dead zone is 5 µN
DEAD_ZONE_N = 5e-6
#: seed 003, Sec. VI-C (Fig. 4): initial guesses x̂_e^0 = 30 µm, k̂_e^0 = 100 N/m
X_E0_M = 30e-6
K_E0_N_PER_M = 100.0
#: ``stiffness_estimate`` choices: the paper's experiment, and eqs. 12-18's assumption
STIFFNESS_ESTIMATES = ("first_step", "continuous")
#: ``position_loop`` choices: the deflection feed-forward, and Fig. 2's integral inner loop
POSITION_LOOPS = ("feedforward", "integral")


class EnvEstimationController(Controller):
    """Position-based impedance control whose reference x_r comes from estimated x_e and k_e.

    Equations of seed 003 and where they live in ``step``:

    * target impedance, eq. 5: ``M_d ẍ_d + D_d ẋ_d + K_d (x_d - x_r) = f_r - f_e`` integrated
      for the desired position ``x_d`` (semi-implicit: damping and stiffness implicit, so the
      filter is stable for any period).
    * contact detection, Sec. III: the first sample whose force exceeds the dead zone
      (``f > dead_zone_N``) locates the environment at the *previous* sample's position,
      ``x̂_e = x[k-1]``; ``x̂_e`` is then fixed (Sec. VI-C: "fixed in the rest of the
      experiment") until ``reset``. Before that, ``x̂_e = x_e0_m``.
    * stiffness, eq. 10: ``k̂_e = f_e / (x - x̂_e)`` while ``x - x̂_e > min_gap_m`` and
      ``f_e > k_update_min_N`` (default: the dead zone, the paper's "once a contact force is
      detected"); otherwise the last value is held (initially ``k_e0_N_per_m``).
    * reference, eq. 11: ``x_r = x̂_e + f_r / k̂_e``; with an updating ``k̂_e`` this is
      ``x̂_e + (f_r / f_e)(x - x̂_e)``, the form the zero-error proof (eqs. 12-18) uses.
    * inner position loop (PCL, Fig. 2): the paper only asks that the end effector ``x`` track
      ``x_d``. Here the command is the *stage* setpoint (the piezo amplifier closes the stage
      position loop, as the paper's "x_s is the command of the system"); with a finite
      ``probe_stiffness_N_per_m`` (``k_m`` of eq. 2) the controller uses the end-effector
      position ``x = x_meas - f/k_m`` and commands ``x_s = x_d + f/k_m`` so the tip, not the
      stage, reaches ``x_d`` in steady state (``ε = 0`` in eq. 6). That is
      ``position_loop = "feedforward"`` (the default). ``position_loop = "integral"`` is Fig. 2's
      PCL as a loop: the stage command integrates the tip's position error,
      ``x_s[k+1] = x_s[k] + dt K_I (x_d - x)``, ``K_I = position_loop_ki_per_s``, which also drives
      ``ε`` to zero in steady state but acts through the probe's compliance: in contact the tip
      moves ``k_m / (k_m + k_e)`` of the stage's motion, so the inner loop's bandwidth
      ``K_I k_m / (k_m + k_e)`` falls as the structure stiffens while the outer force loop's
      ``(K_d + k_e) / D_d`` rises, and with fixed gains response time and overshoot can grow with
      ``k_e`` (Table I's trend). The feed-forward cancels that gain drop.

    Ambiguities and the decisions taken:

    * Signs: the paper's x already points into the environment and ``f_e > 0`` pushes on it,
      matching the runtime's convention; ``e_f = f_r - f_e`` as in eq. 4. ``f_r`` is
      ``obs.fd_N``; ``obs.xd_m`` is ignored (``x_r`` comes from the estimates).
    * ``x`` in eqs. 10-11: the paper measures the stage (capacitive sensor) and calls ``x`` the
      end effector. Default ``probe_stiffness_N_per_m = inf`` uses ``obs.x_m`` as is, so the
      probe's compliance is lumped into the estimate (``k̂_e`` converges to the series stiffness
      ``k_e k_m / (k_e + k_m)``; force tracking is unaffected). A finite value estimates the
      surface itself.
    * Eq. 5 contains ``ẍ_r`` and ``ẋ_r``; they are dropped (``x_r`` enters as the target
      spring's rest point). ``x_r`` jumps at contact detection (from ``x_e0 + f_r/k_e0`` to
      ``x̂_e``) and carries force noise through ``k̂_e``; differentiating it would throw the
      setpoint backwards at contact and pass that noise straight to the stage. The steady state
      (eqs. 6, 9, 12-18) does not depend on this choice.
    * ``M_d, D_d, K_d`` are not given. Defaults 2e-3 kg, 3.5 N·s/m, 20 N/m. The damping decides
      whether a contact survives a release to ``f_r = 0``: the loop is linear in contact, so a step
      down undershoots by as much as a step up overshoots, and a step from 1 mN to 0 breaks a
      contact whose pull-off is 116 µN (Fig. 5) once the overshoot passes 11.6 %. On the impedance
      alone the force loop is ``M_d s² + D_d s + (K_d + k_e)``; ``D_d = 3.5`` makes it damped
      (ζ = 1.24) at 1000 N/m, the stiff end of the paper's structures, and with the stage's own
      300 Hz loop it measures 0 / 0.1 / 3.8 % overshoot on 72.5 / 469 / 976 N/m (the piezo plant
      of sim_devices.plants.piezo). The old default ``D_d = 1`` (ζ = 0.35 at 1000 N/m) overshot
      0 / 39 / 89 % and broke the contact at ``f_r = 0`` on 469 and 976 N/m: the cause was this
      gain, not the plant (whose adhesion holds 116 µN). The price is a slower soft contact: the
      first step's response time on 72.5 N/m grows from 26 to 111 ms (the loop's time constant
      ``D_d / (K_d + k_e)``). The paper's Table I trend (overshoot rising with stiffness, 20 / 25 /
      65 %) is not a target.
    * Stiffness estimate, ``stiffness_estimate`` (Sec. VI-C against eqs. 12-18): the proof assumes
      ``k̂_e`` keeps updating (``"continuous"``); the experiment estimates it during the first
      reference step and "will then be used in the rest of the experiment" (``"first_step"``, the
      default): ``k̂_e`` follows eq. 10 from location on and is frozen at the first change of
      ``f_r`` after the first positive reference. The first step is meant to be a step, as in the
      paper: a ramped first reference freezes at the ramp's second sample. Measured on the
      microscale rig (deploy/rigs/seed003.toml, ``python -m hil.benchmark.micro``), both meet the
      2 µN steady-state target on all three structures, hold the contact at ``f_r = 0`` and break
      it with the negative reference; the continuous estimate tracks the later steps a little
      closer (0.05 against 0.87 µN on 72.5 N/m, both well under the probe's ±4 µN noise), but at
      ``f_r = 0`` eq. 10 keeps updating on forces of a few µN where eq. 19's relative error is
      large, and ``k̂_e`` ends the run at 390 N/m on the 72.5 N/m structure, 289 on 469 and 1059 on
      976 (frozen: 72.9, 470.1 and 981.1). An estimator 5x off is the worse estimator by the paper's own
      measure (Sec. VI-B, stiffness within 5-11 %), and a stale ``k̂_e`` weakens a negative
      reference's pull (eq. 9 residual; on the bare plant a -1.2 x pull-off reference then stalls
      at -114 µN, tests/test_env_estimation.py). Hence the default.
    * The dead zone: detection uses compressive force only (an approach cannot produce
      tension); the ``contact`` signal is ``|f| > dead_zone_N`` (adhesive tension counts).
    * ``min_gap_m`` and the clamp ``[k_e_min, k_e_max]`` are additions: eq. 10 divides by a gap
      that is nanometres (and noise) just after contact.
    * Freezing ``k̂_e`` (the proof assumes it keeps updating; Fig. 4 "will then be used in the
      rest of the experiment" suggests the experiments froze it): ``k_freeze_at_s`` is the run
      time from which ``k̂_e`` is held; ``inf`` never freezes, ``0`` keeps ``k_e0`` for the whole
      run. A frozen, wrong ``k̂_e`` leaves the residual of eq. 9.
    * Pull-off (Sec. VI-C): nothing special in the law; a negative ``f_r`` puts ``x_r`` behind
      ``x̂_e`` and the tracking loop pulls. The stiffness is not updated in tension. Because the
      loop *tracks* a tension smaller than the pull-off force, ``|f_r|`` must exceed the (unknown)
      pull-off force for the contact to break; the paper does not say how large it chose it.
      Going to ``f_r = 0`` first, eq. 10 keeps updating on forces of a few µN where eq. 19's
      error is large, and the stale ``k̂_e`` then shrinks the pull (eq. 9 residual); a larger
      ``k_update_min_N`` keeps the estimate from the last firm contact.
    * Stability (not derived in the paper; ``k_e`` is unknown here, so nothing to validate at
      construction): the force loop crosses over near ``k_seen / D_d`` rad/s, where ``k_seen``
      is ``k_e`` with the probe model and the series ``k_e k_m / (k_e + k_m)`` without; it must
      stay well under the stage loop's bandwidth. Measured on the 300 Hz plant: stable at
      976 N/m with ``D_d = 1`` (89 % overshoot), limit cycle at 1100 N/m; 3000 N/m is stable
      again with ``D_d = 3``. Raise ``d_d_Ns_per_m`` with the expected stiffness.
    * The dead zone must exceed the force noise's *peak* plus the probe's inertial force: at
      the paper's literal ±5 µN noise against its 5 µN dead zone, the 0.4 µN quantisation alone
      crosses it (measured: a false contact within 1-3 ms of free motion on the plant).
    * A run that starts in contact (``f > dead_zone_N`` at ``reset``) locates the environment
      at the current position (there is no earlier sample).
    * Period: the paper samples at 10 kHz (Sec. VI), ``default_dt_s = 1e-4``.
    * The inner loop (``position_loop``) is the controller's, not the plant's: Fig. 2 draws the PCL
      inside the controller, between eq. 5's ``x_d`` and the stage command ``x_s``, and the
      amplifier's own stage loop is already the plant's (``sim_devices.plants.piezo``). The paper
      gives the PCL no type or gain: integral because an integrator is the simplest law with
      ``ε -> 0`` at steady state (eq. 6 asks for it) on a position-controlled stage; the gain is
      tuned once on the softest structure (72.5 N/m) and kept for all three, as the paper keeps
      its gains (docs/results.md, seed 003, shows the sweep and the choice). The integrator starts
      at the measured stage position at ``reset``; it is not clamped to the stage's travel (the
      safety supervisor's workspace limits are below the travel on the shipped rigs).
    * A force-sensor low-pass is the plant's (``force_lowpass_hz`` of the microscale world), not
      this controller's: a sensor's filter delays the force for every controller on the rig, the
      baseline too, and the paper names none.
    """

    name: ClassVar[str] = "env_estimation"
    command_kind: ClassVar[str] = "position"
    signal_names: ClassVar[tuple[str, ...]] = (
        "x_hat_e_m",
        "k_hat_e_N_per_m",
        "x_r_m",
        "contact",
        "located",
        "k_frozen",
        "x_ee_m",
        "x_d_m",
        "x_d_dot_mps",
        "e_f_N",
    )
    default_dt_s: ClassVar[float] = 1e-4

    def __init__(
        self,
        dt_s: float = 1e-4,
        *,
        m_d_kg: float = 2e-3,
        d_d_Ns_per_m: float = 3.5,
        k_d_N_per_m: float = 20.0,
        x_e0_m: float = X_E0_M,
        k_e0_N_per_m: float = K_E0_N_PER_M,
        dead_zone_N: float = DEAD_ZONE_N,
        min_gap_m: float = 20e-9,
        k_e_min_N_per_m: float = 1.0,
        k_e_max_N_per_m: float = 1e5,
        k_update_min_N: float = DEAD_ZONE_N,
        k_freeze_at_s: float = math.inf,
        probe_stiffness_N_per_m: float = math.inf,
        stiffness_estimate: str = "first_step",
        position_loop: str = "feedforward",
        position_loop_ki_per_s: float = 50.0,
    ) -> None:
        """Validate and store the parameters.

        Args:
            dt_s: control period, s.
            m_d_kg: target mass ``M_d``, kg.
            d_d_Ns_per_m: target damping ``D_d``, N·s/m.
            k_d_N_per_m: target stiffness ``K_d``, N/m.
            x_e0_m: initial location guess ``x̂_e^0``, m; chosen beyond the surface so that
                contact happens with ``f_r = 0`` (Sec. VI-C).
            k_e0_N_per_m: initial stiffness guess ``k̂_e^0``, N/m.
            dead_zone_N: contact-detection threshold, N (at least the force-noise amplitude).
            min_gap_m: smallest ``x - x̂_e`` for which eq. 10 is applied, m.
            k_e_min_N_per_m: lower clamp of ``k̂_e``, N/m.
            k_e_max_N_per_m: upper clamp of ``k̂_e``, N/m.
            k_update_min_N: smallest compressive force at which eq. 10 is applied, N (at least
                ``dead_zone_N``; eq. 19: the relative error of ``k̂_e`` grows as the force falls).
            k_freeze_at_s: run time from which ``k̂_e`` is held, s (``inf``: never).
            probe_stiffness_N_per_m: probe stiffness ``k_m`` for the end-effector position and
                the deflection feed-forward, N/m (``inf``: the measured position is ``x``).
            stiffness_estimate: ``"first_step"`` (the paper's procedure: frozen at the first change
                of ``f_r`` after the first positive reference) or ``"continuous"`` (eq. 10 for the
                whole run, down to ``k_update_min_N``); ``k_freeze_at_s`` freezes either earlier.
            position_loop: ``"feedforward"`` (stage command ``x_d + f / k_m``) or ``"integral"``
                (Fig. 2's inner loop: the stage command integrates ``x_d - x``).
            position_loop_ki_per_s: integral gain ``K_I`` of the inner loop, 1/s (with
                ``"integral"``; ``K_I dt`` must stay below 1: the sampled integrator's stability on a
                stiff stage).

        Raises:
            ValueError: a parameter outside its range; the message names it and the range.
        """
        super().__init__(dt_s)
        self.m_d_kg = check_range("m_d_kg", m_d_kg, 0.0, 1e3, lo_open=True)
        self.d_d_Ns_per_m = check_range("d_d_Ns_per_m", d_d_Ns_per_m, 0.0, 1e6, lo_open=True)
        self.k_d_N_per_m = check_range("k_d_N_per_m", k_d_N_per_m, 0.0, 1e8)
        self.x_e0_m = check_range("x_e0_m", x_e0_m, -1.0, 1.0)
        self.dead_zone_N = check_range("dead_zone_N", dead_zone_N, 0.0, 10.0, lo_open=True)
        self.min_gap_m = check_range("min_gap_m", min_gap_m, 0.0, 1e-3)
        self.k_e_min_N_per_m = check_range("k_e_min_N_per_m", k_e_min_N_per_m, 0.0, 1e9, lo_open=True)
        self.k_e_max_N_per_m = check_range(
            "k_e_max_N_per_m", k_e_max_N_per_m, self.k_e_min_N_per_m, 1e9, lo_open=True,
            why="must exceed k_e_min_N_per_m",
        )
        self.k_e0_N_per_m = check_range(
            "k_e0_N_per_m", k_e0_N_per_m, self.k_e_min_N_per_m, self.k_e_max_N_per_m,
            why="the initial guess must lie within the clamp [k_e_min_N_per_m, k_e_max_N_per_m]",
        )
        self.k_update_min_N = check_range(
            "k_update_min_N", k_update_min_N, self.dead_zone_N, 10.0, why="must be at least dead_zone_N"
        )
        self.k_freeze_at_s = check_range("k_freeze_at_s", k_freeze_at_s, 0.0, math.inf)
        self.probe_stiffness_N_per_m = check_range(
            "probe_stiffness_N_per_m", probe_stiffness_N_per_m, 0.0, math.inf, lo_open=True
        )
        if stiffness_estimate not in STIFFNESS_ESTIMATES:
            raise ValueError(f"parameter stiffness_estimate = {stiffness_estimate!r}: expected one of "
                             f"{', '.join(map(repr, STIFFNESS_ESTIMATES))}")
        self.stiffness_estimate = stiffness_estimate
        if position_loop not in POSITION_LOOPS:
            raise ValueError(f"parameter position_loop = {position_loop!r}: expected one of "
                             f"{', '.join(map(repr, POSITION_LOOPS))}")
        self.position_loop = position_loop
        self._integral_loop = position_loop == "integral"
        # the sampled integrator's bound matters only when the loop is used: a slow rig (the serial
        # path's 20 ms) keeps the feed-forward with the default gain
        self.position_loop_ki_per_s = check_range(
            "position_loop_ki_per_s", position_loop_ki_per_s, 0.0,
            1.0 / self.dt_s if self._integral_loop else math.inf, lo_open=True, hi_open=True,
            why="K_I * dt_s < 1 with position_loop = 'integral': the sampled integrator overshoots its own "
                "target above it",
        )
        self._ki_dt = self.position_loop_ki_per_s * self.dt_s
        self._x_s = 0.0
        self._inv_k_m = 0.0 if math.isinf(self.probe_stiffness_N_per_m) else 1.0 / self.probe_stiffness_N_per_m
        dt = self.dt_s
        # Implicit (backward-Euler) velocity update of eq. 5, pre-factored for a cheap step.
        self._dt_over_m = dt / self.m_d_kg
        self._inv_den = 1.0 / (1.0 + dt * self.d_d_Ns_per_m / self.m_d_kg + dt * dt * self.k_d_N_per_m / self.m_d_kg)
        self._x_hat_e = self.x_e0_m
        self._k_hat_e = self.k_e0_N_per_m
        self._x_r = self.x_e0_m
        self._x_d = 0.0
        self._v_d = 0.0
        self._x_prev = 0.0
        self._e_f = 0.0
        self._located = False
        self._contact = False
        self._frozen = self.k_freeze_at_s <= 0.0
        self._first_fr = math.nan  # the first positive reference, once located (first_step)

    def reset(self, obs: Observation) -> None:
        """Forget the estimates and start with ``x_d`` at the current end-effector position."""
        f = obs.f_N
        x = obs.x_m - f * self._inv_k_m
        self._x_hat_e = self.x_e0_m
        self._k_hat_e = self.k_e0_N_per_m
        self._located = f > self.dead_zone_N
        if self._located:
            self._x_hat_e = x
        self._contact = abs(f) > self.dead_zone_N
        self._frozen = obs.t_s >= self.k_freeze_at_s
        self._first_fr = math.nan
        self._x_r = self._x_hat_e + obs.fd_N / self._k_hat_e
        self._x_d = x
        self._v_d = 0.0
        self._x_prev = x
        self._e_f = obs.fd_N - f
        self._x_s = obs.x_m

    def step(self, obs: Observation) -> Command:
        """One period: detect contact, update the estimates, eq. 11, eq. 5, stage setpoint."""
        f = obs.f_N
        f_r = obs.fd_N
        dz = self.dead_zone_N
        inv_k_m = self._inv_k_m
        x = obs.x_m - f * inv_k_m
        self._contact = f > dz or f < -dz
        if not self._frozen:
            if obs.t_s >= self.k_freeze_at_s:
                self._frozen = True
            elif self._located and self.stiffness_estimate == "first_step":
                first = self._first_fr
                if first != first:  # NaN: the first positive reference has not come yet
                    if f_r > 0.0:
                        self._first_fr = f_r
                elif f_r != first:
                    self._frozen = True
        x_hat_e = self._x_hat_e
        if not self._located:
            if f > dz:
                self._located = True
                x_hat_e = self._x_hat_e = self._x_prev
        elif f > self.k_update_min_N and not self._frozen:
            gap = x - x_hat_e
            if gap > self.min_gap_m:
                k = f / gap
                if k < self.k_e_min_N_per_m:
                    k = self.k_e_min_N_per_m
                elif k > self.k_e_max_N_per_m:
                    k = self.k_e_max_N_per_m
                self._k_hat_e = k
        x_r = x_hat_e + f_r / self._k_hat_e
        e_f = f_r - f
        x_d = self._x_d
        v = (self._v_d + self._dt_over_m * (e_f - self.k_d_N_per_m * (x_d - x_r))) * self._inv_den
        x_d += self.dt_s * v
        self._v_d = v
        self._x_d = x_d
        self._x_r = x_r
        self._e_f = e_f
        self._x_prev = x
        if self._integral_loop:
            # Fig. 2's PCL: the error of this period moves the stage command of the next
            self._x_s += self._ki_dt * (x_d - x)
            return Command(x_cmd_m=self._x_s)
        return Command(x_cmd_m=x_d + f * inv_k_m)

    def signals(self) -> tuple[float, ...]:
        """Current values of ``signal_names`` (flags as 0.0/1.0)."""
        return (
            self._x_hat_e,
            self._k_hat_e,
            self._x_r,
            1.0 if self._contact else 0.0,
            1.0 if self._located else 0.0,
            1.0 if self._frozen else 0.0,
            self._x_prev,
            self._x_d,
            self._v_d,
            self._e_f,
        )

"""A DC motor driving a carriage through a gear and a belt pulley: seed 000's torque-driven axis.

One model of the mechanics, stepped by the CANopen drive's twin (``sim_devices.twins.cia402``:
the rig's x-y table) and by ``sim_devices.plants.torque`` (the controller tests), so both see
the same motor. The drive's side (which torque it applies: position loop, torque mode, quick stop,
limit) is the caller's; this module takes the motor torque and the external force on the
carriage and integrates.

* **Rigid** (``backlash_m = None``, the default and the rig's): one body, the motor inertia plus
  the load mass reflected through gear and pulley, ``J = J_m + m (r/N)^2``; the external force
  reflected as ``F r / N``.
* **Belt with backlash** (``backlash_m >= 0``): two bodies, the motor (rotor inertia) and the
  carriage (load mass), coupled by the timing belt, a spring-damper along the axis that carries
  no force inside its dead zone (the backlash gap, centred at the start). The encoder measures
  the motor side, so the backlash is inside the loop as on the paper's rig.

Friction is at the motor: viscous, and Coulomb, by default with stiction (a motor at rest stays
at rest while the net torque is within the Coulomb torque; friction stops a motor, it never
reverses it), or smoothed as ``T_c tanh(omega / omega_c)`` (``coulomb_smoothing_rad_per_s``).
Integration is semi-implicit Euler over the step the caller gives (the caller sub-steps).

Decisions taken here:

* The rigid case keeps the twin's arithmetic term for term (the rig's recorded bytes depend on
  it): ``net = tau + F r / N - b omega`` and the stiction tests on exactly that ``net``.
* The smoothed Coulomb law is kept for the controller tests' axis (``sim_devices.plants.torque``):
  the paper's closed-loop figures were measured with it, and with stiction its 10 N of Coulomb
  friction holds a motor pushed by the 5 N wood set-point still (the baseline never reaches the
  sheet). The rig's drive twin uses stiction. Which law a plant takes is a parameter, not a second model.
* ``stop_at_standstill`` (a braking drive: CiA 402 quick stop) ends the motion when the velocity
  would cross zero; the caller says when it brakes.
* Torque ripple and actuator lag (``set_drive_imperfections``, for a caller that built the axis
  without them, as the drive twin does) act on the torque the drive applies, lag first: the
  current loop's first-order lag ``torque_lag_s``, then the commutation ripple
  ``tau (1 + r sin(n theta))``, multiplicative because a brushed motor's ripple scales with its
  current; the ripple's phase is 0 at theta = 0. Both off (the default) leaves the arithmetic of
  ``step`` untouched.
"""
from __future__ import annotations

import math


def _positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} = {value!r}: expected a finite number > 0")
    return float(value)


def _non_negative(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} = {value!r}: expected a finite number >= 0")
    return float(value)


class DcMotorAxis:
    """A geared DC motor and belt pulley moving a carriage along one axis.

    Args:
        motor_inertia_kgm2: Rotor (and gearbox) inertia at the motor, kg·m².
        load_mass_kg: Carriage mass moved by the belt, kg.
        viscous_Nms_per_rad: Viscous friction at the motor, N·m·s/rad.
        coulomb_Nm: Coulomb friction at the motor, N·m.
        gear_ratio: Motor turns per pulley turn (> 0).
        pulley_radius_m: Belt pulley radius, m (axis travel per pulley radian).
        start_position_m: Axis position at the start (motor and carriage), m.
        backlash_m: Total backlash gap of the belt, m; None: a rigid belt (one body).
        belt_stiffness_N_per_m: Belt stiffness once the slack is taken up, N/m (with a backlash).
        belt_damping_Nspm: Belt damping while engaged, N·s/m (with a backlash).
        coulomb_smoothing_rad_per_s: None: Coulomb friction with stiction; a motor speed omega_c > 0:
            the smooth ``coulomb_Nm tanh(omega / omega_c)`` instead, rad/s.

    Raises:
        ValueError: A parameter out of range, naming it.
    """

    def __init__(
        self,
        *,
        motor_inertia_kgm2: float,
        load_mass_kg: float,
        viscous_Nms_per_rad: float,
        coulomb_Nm: float,
        gear_ratio: float,
        pulley_radius_m: float,
        start_position_m: float = 0.0,
        backlash_m: float | None = None,
        belt_stiffness_N_per_m: float = 2.0e5,
        belt_damping_Nspm: float = 300.0,
        coulomb_smoothing_rad_per_s: float | None = None,
    ) -> None:
        self.motor_inertia_kgm2 = _positive("motor_inertia_kgm2", motor_inertia_kgm2)
        self.load_mass_kg = _non_negative("load_mass_kg", load_mass_kg)
        self.viscous = _non_negative("viscous_Nms_per_rad", viscous_Nms_per_rad)
        self.coulomb = _non_negative("coulomb_Nm", coulomb_Nm)
        self.gear_ratio = _positive("gear_ratio", gear_ratio)
        self.pulley_radius_m = _positive("pulley_radius_m", pulley_radius_m)
        if not math.isfinite(start_position_m):
            raise ValueError(f"start_position_m = {start_position_m!r}: expected a finite position in m")
        self.backlash_m = None if backlash_m is None else _non_negative("backlash_m", backlash_m)
        if self.backlash_m is not None:
            _positive("load_mass_kg", load_mass_kg)  # a carriage of its own needs a mass
            self.belt_stiffness_N_per_m = _positive("belt_stiffness_N_per_m", belt_stiffness_N_per_m)
            self.belt_damping_Nspm = _non_negative("belt_damping_Nspm", belt_damping_Nspm)
        self.coulomb_smoothing_rad_per_s = (None if coulomb_smoothing_rad_per_s is None else
                                            _positive("coulomb_smoothing_rad_per_s", coulomb_smoothing_rad_per_s))
        #: the inertia the motor drives with a rigid belt (the load reflected), kg·m²
        self.inertia_kgm2 = motor_inertia_kgm2 + load_mass_kg * (pulley_radius_m / gear_ratio) ** 2
        self._m_per_rad = self.pulley_radius_m / self.gear_ratio
        self.theta_rad = start_position_m * gear_ratio / pulley_radius_m  # motor angle
        self.omega_rad_per_s = 0.0
        self._x_load_m = float(start_position_m)
        self._v_load_mps = 0.0
        self.torque_ripple_fraction = 0.0
        self.ripple_cycles_per_rev = 0.0
        self.torque_lag_s = 0.0
        self._tau_applied_Nm = 0.0
        self._imperfect = False

    def set_drive_imperfections(self, *, torque_ripple_fraction: float = 0.0, ripple_cycles_per_rev: float = 0.0,
                                torque_lag_s: float = 0.0) -> None:
        """Add torque ripple and a lag between the drive's torque demand and the motor's torque.

        Args:
            torque_ripple_fraction: Peak ripple ``r`` as a fraction of the torque, in [0, 1).
            ripple_cycles_per_rev: Ripple periods per motor revolution ``n`` (> 0 when ``r > 0``).
            torque_lag_s: Time constant of the first-order lag of the applied torque, s (0: none).

        Raises:
            ValueError: A value out of range, naming it.
        """
        r = _non_negative("torque_ripple_fraction", torque_ripple_fraction)
        if r >= 1.0:
            raise ValueError(f"torque_ripple_fraction = {torque_ripple_fraction!r}: expected a fraction in [0, 1)")
        n = _non_negative("ripple_cycles_per_rev", ripple_cycles_per_rev)
        if r > 0.0 and n == 0.0:
            raise ValueError(f"ripple_cycles_per_rev = {ripple_cycles_per_rev!r}: expected a number > 0 with a "
                             f"torque_ripple_fraction of {r:g}")
        self.torque_ripple_fraction, self.ripple_cycles_per_rev = r, n
        self.torque_lag_s = _non_negative("torque_lag_s", torque_lag_s)
        self._imperfect = r > 0.0 or self.torque_lag_s > 0.0

    def set_transmission(self, *, backlash_m: float | None = None, belt_stiffness_N_per_m: float = 2.0e5,
                         belt_damping_Nspm: float = 300.0, coulomb_smoothing_rad_per_s: float | None = None) -> None:
        """Replace the transmission and friction laws of an axis at rest (the constructor's keys of the same names).

        For a caller that built the axis rigid and with stiction (the drive twin); the carriage
        starts where the motor side is, at rest.

        Raises:
            ValueError: A value out of range, or the axis is moving.
        """
        if self.omega_rad_per_s != 0.0:
            raise ValueError("set_transmission: expected the axis at rest")
        if backlash_m is not None:
            _non_negative("backlash_m", backlash_m)
            _positive("load_mass_kg", self.load_mass_kg)
            self.belt_stiffness_N_per_m = _positive("belt_stiffness_N_per_m", belt_stiffness_N_per_m)
            self.belt_damping_Nspm = _non_negative("belt_damping_Nspm", belt_damping_Nspm)
        self.backlash_m = None if backlash_m is None else float(backlash_m)
        self.coulomb_smoothing_rad_per_s = (None if coulomb_smoothing_rad_per_s is None else
                                            _positive("coulomb_smoothing_rad_per_s", coulomb_smoothing_rad_per_s))
        self._x_load_m, self._v_load_mps = self.position_m, 0.0

    # ----- the axis as the sensors see it -----

    @property
    def position_m(self) -> float:
        """The motor side's position along the axis (what the encoder measures), m."""
        return self.theta_rad * self.pulley_radius_m / self.gear_ratio

    @property
    def velocity_m_per_s(self) -> float:
        """The motor side's velocity along the axis, m/s."""
        return self.omega_rad_per_s * self.pulley_radius_m / self.gear_ratio

    @property
    def load_position_m(self) -> float:
        """The carriage's position, m (the motor side's with a rigid belt)."""
        return self.position_m if self.backlash_m is None else self._x_load_m

    @property
    def load_velocity_m_per_s(self) -> float:
        """The carriage's velocity, m/s."""
        return self.velocity_m_per_s if self.backlash_m is None else self._v_load_mps

    def belt_force_N(self) -> float:
        """The force the belt passes from the motor side to the carriage, N (0 inside the gap or rigid)."""
        if self.backlash_m is None:
            return 0.0
        d = self.position_m - self._x_load_m
        half_gap = 0.5 * self.backlash_m
        if d > half_gap:
            return self.belt_stiffness_N_per_m * (d - half_gap) + self.belt_damping_Nspm * (
                self.velocity_m_per_s - self._v_load_mps)
        if d < -half_gap:
            return self.belt_stiffness_N_per_m * (d + half_gap) + self.belt_damping_Nspm * (
                self.velocity_m_per_s - self._v_load_mps)
        return 0.0

    # ----- integration -----

    def step(self, torque_Nm: float, external_force_N: float, dt_s: float, *, stop_at_standstill: bool = False) -> None:
        """Hold the motor torque and the external force for ``dt_s`` (one semi-implicit Euler step).

        Args:
            torque_Nm: The torque the drive applies at the motor, N·m.
            external_force_N: Force on the carriage along +x, N (a surface pushing back is negative).
            dt_s: The step, s.
            stop_at_standstill: The drive brakes: the motion ends where the velocity would cross zero.
        """
        if self._imperfect:
            torque_Nm = self._imperfect_torque(torque_Nm, dt_s)
        if self.backlash_m is None:
            net = torque_Nm + external_force_N * self.pulley_radius_m / self.gear_ratio - self.viscous * self.omega_rad_per_s
            self._motor(net, self.inertia_kgm2, dt_s, stop_at_standstill)
            return
        fb = self.belt_force_N()
        net = torque_Nm - fb * self._m_per_rad - self.viscous * self.omega_rad_per_s
        self._v_load_mps += (fb + external_force_N) / self.load_mass_kg * dt_s
        self._motor(net, self.motor_inertia_kgm2, dt_s, stop_at_standstill)
        self._x_load_m += self._v_load_mps * dt_s

    def _imperfect_torque(self, demand_Nm: float, dt_s: float) -> float:
        if self.torque_lag_s > 0.0:
            self._tau_applied_Nm += (demand_Nm - self._tau_applied_Nm) * (1.0 - math.exp(-dt_s / self.torque_lag_s))
            demand_Nm = self._tau_applied_Nm
        if self.torque_ripple_fraction > 0.0:
            demand_Nm *= 1.0 + self.torque_ripple_fraction * math.sin(self.ripple_cycles_per_rev * self.theta_rad)
        return demand_Nm

    def _motor(self, net: float, inertia: float, dt: float, stop_at_standstill: bool) -> None:
        omega = self.omega_rad_per_s
        if self.coulomb_smoothing_rad_per_s is not None:
            new = omega + (net - self.coulomb * math.tanh(omega / self.coulomb_smoothing_rad_per_s)) / inertia * dt
            if stop_at_standstill and omega != 0.0 and new * omega <= 0:
                new = 0.0
            self.omega_rad_per_s = new
            self.theta_rad += new * dt
            return
        if omega == 0.0 and abs(net) <= self.coulomb:
            return  # stiction holds the motor
        friction = math.copysign(self.coulomb, omega if omega != 0.0 else net)
        new = omega + (net - friction) / inertia * dt
        if omega != 0.0 and new * omega < 0 and abs(net) <= self.coulomb:
            new = 0.0  # friction stops the motor; it does not reverse it
        if stop_at_standstill and omega != 0.0 and new * omega <= 0:
            new = 0.0  # the brake ends at standstill
        self.omega_rad_per_s = new
        self.theta_rad += new * dt

"""What the CANopen twin's drive does with its motor between SYNCs: the CSP position loop, the CST
torque, the quick-stop brake and the torque clamp, over ``sim_devices.plants.dc_motor.DcMotorAxis``.

Decisions taken here (the twin's, not the standard's):

* Plant: ``sim_devices.plants.dc_motor.DcMotorAxis`` with a rigid belt: motor inertia plus the
  load mass reflected through gear and pulley (J = J_m + m (r/N)^2), viscous and Coulomb friction
  at the motor (stiction when the net torque stays within the Coulomb torque), an external force
  along the axis reflected as F r / N. CSP: the drive's position loop is a PID (critically
  damped PD at ``position_loop_hz`` plus a slow integrator with anti-windup, so Coulomb friction
  leaves no deadband); CST: the target torque; QUICK STOP ACTIVE brakes at max torque to standstill; otherwise no torque.
  Substeps of ``substep_s``, semi-implicit Euler.
* Torque limit: the motor torque is clamped to 0x6072 (per mille of rated) and statusword bit 11
  says so while it clamps.
* ``hold``: the twin takes one substep function per world step (each of its substeps used to look
  up the state, mode, targets and limit, which cannot change between two bus services; now once).
  The arithmetic and its order are ``step``'s, so the floats are the same.
"""
from __future__ import annotations

import math
from collections.abc import Callable

from sim_devices.plants.dc_motor import DcMotorAxis
from sim_devices.twins.cia402_machine import Cia402Device


class DriveControl:
    """The torque the drive applies to its motor, and the motor's encoder as the drive counts it."""

    def __init__(self, motor: DcMotorAxis, *, position_loop_hz: float, encoder_counts_per_rev: int,
                 rated_torque_Nm: float) -> None:
        """Args:
            motor: The motor, gear and belt the drive moves.
            position_loop_hz: Bandwidth of the CSP position loop, Hz.
            encoder_counts_per_rev: Motor encoder counts per motor revolution.
            rated_torque_Nm: Motor rated torque, N·m (1000 per mille).
        """
        self.motor = motor
        self.encoder_counts_per_rev = encoder_counts_per_rev
        self.rated_torque_Nm = rated_torque_Nm
        wn = 2 * math.pi * position_loop_hz
        self._kp, self._kd = motor.inertia_kgm2 * wn * wn, 2 * motor.inertia_kgm2 * wn
        self._ki = self._kp * wn / 5  # the integrator takes the Coulomb deadband out, slowly
        self._integral = 0.0  # ∫ position error dt, rad·s
        self.torque_Nm = 0.0  # applied motor torque, N·m
        self.limited = False

    def actual_counts(self) -> int:
        """Position actual (0x6064), counts."""
        counts = round(self.motor.theta_rad / (2 * math.pi) * self.encoder_counts_per_rev)
        return max(-(2**31), min(2**31 - 1, counts))

    def step(self, dt: float, force_N: float, dev: Cia402Device, *, csp: bool, cst: bool, target_counts: int,
             target_permille: int, limit_Nm: float) -> None:
        """Apply the drive's torque for ``dt`` s with ``force_N`` on the carriage.

        Args:
            dt: Substep, s.
            force_N: External force along the axis, N.
            dev: The drive's CiA 402 machine (it says whether the drive follows or quick-stops; it
                is told when the torque clamps).
            csp: The mode of operation is CSP.
            cst: The mode of operation is CST.
            target_counts: Target position (0x607A), counts.
            target_permille: Target torque (0x6071), per mille of rated.
            limit_Nm: The torque limit (0x6072), N·m.
        """
        self.hold(dev, csp=csp, cst=cst, target_counts=target_counts, target_permille=target_permille,
                  limit_Nm=limit_Nm)(dt, force_N)

    def hold(self, dev: Cia402Device, *, csp: bool, cst: bool, target_counts: int, target_permille: int,
             limit_Nm: float) -> Callable[[float, float], None]:
        """The substep ``(dt s, force_N N) -> None`` of ``step`` under targets, mode, state and limit held.

        The twin calls it for every substep between two bus services, where none of these can
        change: what ``step`` would look up per substep (the state's properties, the target angle,
        the integrator's bounds) is taken once; the arithmetic is ``step``'s, in its order.

        Args:
            dev: The drive's CiA 402 machine (its state is read now; it is told when the torque clamps).
            csp: The mode of operation is CSP.
            cst: The mode of operation is CST.
            target_counts: Target position (0x607A), counts.
            target_permille: Target torque (0x6071), per mille of rated.
            limit_Nm: The torque limit (0x6072), N·m.

        Returns:
            The substep function.
        """
        motor, limit = self.motor, limit_Nm
        follows, quick, power_on = dev.follows, dev.quick_stopping, dev.power_on
        position_loop, torque_mode = follows and csp, follows and cst
        theta_t = target_counts * 2 * math.pi / self.encoder_counts_per_rev if position_loop else 0.0
        kp, ki, kd = self._kp, self._ki, self._kd
        windup = ki > 0 and limit > 0
        i_lo, i_hi = (-limit / ki, limit / ki) if windup else (0.0, 0.0)
        demand_cst = target_permille / 1000.0 * self.rated_torque_Nm if torque_mode else 0.0
        motor_step = motor.step

        def substep(dt: float, force_N: float) -> None:
            demand = 0.0
            if position_loop:
                error = theta_t - motor.theta_rad
                if windup:  # anti-windup: the integral alone never exceeds the torque limit
                    self._integral = max(i_lo, min(i_hi, self._integral + error * dt))
                demand = kp * error + ki * self._integral - kd * motor.omega_rad_per_s
            else:
                self._integral = 0.0
            if torque_mode:
                demand = demand_cst
            elif quick and motor.omega_rad_per_s != 0.0:
                demand = -math.copysign(limit, motor.omega_rad_per_s)
            torque = max(-limit, min(limit, demand))
            self.limited = limited = power_on and abs(demand) > limit
            dev.internal_limit = limited
            self.torque_Nm = torque
            motor_step(torque, force_N, dt, stop_at_standstill=quick)

        return substep

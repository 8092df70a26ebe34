"""The axes of a rig at run time: what the loop reads from and writes to its devices.

``ForceAxis`` reads the sensor and the position state of the force axis and turns the loop's
command into values for its command interface: a position (m) as it is, a force (N along the
axis) through the transmission into a motor torque (N·m). ``MotionAxis`` follows its path.

Decisions taken here:

* **The safe stop of a torque axis is a position hold in the runtime** (a PD loop here, at the
  loop's rate), not a switch of the drive to CSP: switching CiA 402 modes in operation is drive-
  specific (some need the power stage off, some blend), and the hold must work on any torque
  drive the same way. ``hold_force`` computes ``kp e + ki ∫e dt - kd v`` (``e = x_target - x``)
  from the measured position and speed (``velocity`` when the device reports it, else the
  difference of positions); the supervisor then limits it as any force command. The integral
  overcomes Coulomb friction, which a PD hold would leave as a dead band (a belt-driven table
  with ~10 N of friction stalls a 15 kN/m hold 0.6 mm short); it is clamped to the largest
  force command (anti-windup) and starts from zero each time the runtime takes the axis over.
  The gains are in the rig file (``hold_kp_N_per_m``, ``hold_kd_Ns_per_m``,
  ``hold_ki_N_per_m_s``): they depend on the axis's mass and friction.
* A motion axis's path starts where the axis stands at the first tick; it holds there before its
  start time and at its end after it, and holds its last command once the run stops or faults.
* ``ForceAxis.values`` fills one dict per axis, made once, instead of a new dict every tick (issue 18:
  the lean 10 kHz tick). It has exactly one key, overwritten on every call, so a tick's command never
  carries a value of an earlier tick; a device must not keep the dict past its ``write`` (none of
  this project's drivers does: they convert the value and send it at once).
"""
from __future__ import annotations

import math

from hil.config.model import ForceAxisConfig, MotionAxisConfig

NAN = math.nan


class ForceAxis:
    """The force axis's binding to its devices."""

    def __init__(self, cfg: ForceAxisConfig, period_s: float) -> None:
        self.cfg = cfg
        self.sensor = cfg.sensor.device
        self.position_device = cfg.position.device
        self.device = cfg.command.device
        self.interface = cfg.command.interface
        self.torque = cfg.command.interface == "torque"
        self.kind = cfg.command_kind
        self._k = cfg.transmission_Nm_per_N or 0.0
        self._kp = cfg.hold_kp_N_per_m or 0.0
        self._kd = cfg.hold_kd_Ns_per_m or 0.0
        self._ki = cfg.hold_ki_N_per_m_s or 0.0
        self._integral = 0.0  # ∫ e dt of the hold, m·s
        self.max_force_N = math.inf  # the integral's clamp (the supervisor's largest force command)
        self._period = period_s
        self._x_prev = NAN
        self.v = NAN
        self._command_key = "torque" if self.torque else self.interface
        self._command = {self._command_key: NAN}  # refilled by ``values`` every tick

    def measure(self, x_m: float, v_m_per_s: float) -> None:
        """This tick's position and speed (speed from positions where the device gives none)."""
        if v_m_per_s == v_m_per_s:
            self.v = v_m_per_s
        elif x_m == x_m and self._x_prev == self._x_prev:
            self.v = (x_m - self._x_prev) / self._period
        else:
            self.v = NAN
        self._x_prev = x_m

    def hold_force(self, x_target_m: float, x_m: float) -> float:
        """The runtime's position hold of a torque axis: N along the axis toward ``x_target_m``."""
        if x_target_m != x_target_m or x_m != x_m:
            return 0.0  # nothing to hold to, or no position: no force rather than a guess
        v = self.v if self.v == self.v else 0.0
        e = x_target_m - x_m
        if self._ki > 0.0:
            lim = self.max_force_N / self._ki
            self._integral = max(-lim, min(lim, self._integral + e * self._period))
        return self._kp * e + self._ki * self._integral - self._kd * v

    def release_hold(self) -> None:
        """The controller has the axis again: the next hold starts its integral from zero."""
        self._integral = 0.0

    def values(self, u: float) -> dict[str, float]:
        """The command interface's values for a position (m) or a force (N along the axis).

        The same dict every call, holding only this call's value (see "Decisions taken here")."""
        self._command[self._command_key] = u * self._k if self.torque else u
        return self._command


class MotionAxis:
    """A device interface following the task's path."""

    def __init__(self, cfg: MotionAxisConfig) -> None:
        self.cfg = cfg
        self.name = cfg.name
        self.device = cfg.command.device
        self.start_m = NAN
        self.cmd_m = NAN
        self.x_m = NAN

    def target_m(self, task_t_s: float) -> float:
        """Where the path is at task time ``task_t_s`` (NaN before the start point is known)."""
        return self.start_m + self.cfg.path.offset_m(task_t_s)

"""The safety supervisor: every command passes through it, and it judges what is measured.

It never blocks and never raises in the tick. It limits what it may limit (workspace, then
speed) and reports what must stop the run as a reason string for the loop to act on: force out
of bounds in any mode, a measured position outside the workspace, a drive that no longer
follows, a loop that stalled.

Decisions taken here:

* The speed limit is the last word on a command: the workspace clamp picks the target, and the
  step toward it is then cut to ``max_speed_m_per_s``. A limit that another limit can override is
  not a limit (an axis outside the workspace used to be snapped inside in one tick).
* An axis that starts outside its workspace is refused (a fault before any motion) rather than
  brought in: the workspace is where the rig file says motion is safe, and the way back from
  outside it is for a person to choose (jog), not the runtime.
* Measured positions are checked against the workspace widened by ``position_tolerance_m``
  (a following axis lags its command, and a contact can push it back a little).
* ``measured_fault``, run every tick, compares against limits taken from the config once and builds
  a reason only when one is broken (issue 18, the lean 10 kHz tick): the same checks, in the same
  order and with the same NaN handling (a NaN force, position or gap trips), as the single checks.
"""
from __future__ import annotations

from hil.config.model import SafetyConfig


class Supervisor:
    """Workspace and speed limits on position commands; force, position and stall checks on
    measurements."""

    def __init__(self, cfg: SafetyConfig, period_s: float) -> None:
        self.cfg = cfg
        self.max_step_m = cfg.max_speed_m_per_s * period_s
        self.max_force_step_N = cfg.max_force_rate_N_per_s * period_s
        self.clamped_ticks = 0
        self._x_lo = cfg.x_min_m - cfg.position_tolerance_m
        self._x_hi = cfg.x_max_m + cfg.position_tolerance_m
        self._x_min, self._x_max = cfg.x_min_m, cfg.x_max_m
        self._max_force_N = cfg.max_force_N
        self._max_stall_s = cfg.max_stall_s

    def limit(self, x_cmd_m: float, x_prev_cmd_m: float) -> float:
        """The allowed command: toward ``x_cmd_m`` clamped to [x_min_m, x_max_m], moving at most
        ``max_speed_m_per_s`` from the last command."""
        x = x_cmd_m
        if x != x:  # NaN from a controller must never reach the drive
            x = x_prev_cmd_m
        if x > self._x_max:
            x = self._x_max
        elif x < self._x_min:
            x = self._x_min
        step, max_step = x - x_prev_cmd_m, self.max_step_m
        if step > max_step:
            x = x_prev_cmd_m + max_step
        elif step < -max_step:
            x = x_prev_cmd_m - max_step
        if x != x_cmd_m:
            self.clamped_ticks += 1
        return x

    def force_fault(self, f_N: float) -> str | None:
        """A reason to stop when the measured force leaves its limit, else None."""
        # both signs: with a wrong devices.ft.sign a growing real force reads as a growing pull
        if abs(f_N) > self.cfg.max_force_N or f_N != f_N:
            return f"contact force {f_N:.4g} N beyond ±safety.max_force_N = {self.cfg.max_force_N:g} N"
        return None

    def position_fault(self, x_m: float) -> str | None:
        """A reason to stop when the measured position lies outside the workspace, else None."""
        if self._x_lo <= x_m <= self._x_hi:
            return None
        return (f"measured position {x_m:.6g} m outside the workspace [safety.x_min_m, safety.x_max_m] = "
                f"[{self.cfg.x_min_m:g}, {self.cfg.x_max_m:g}] m (tolerance {self.cfg.position_tolerance_m:g} m)")

    def start_position_fault(self, x_m: float) -> str | None:
        """A reason to refuse the start when the axis is outside its workspace, else None.

        Strict, unlike the running check: a start beyond the workspace but within
        ``position_tolerance_m`` would have the clamp drive the axis in, and an axis outside its
        workspace is never moved (the hostile rig of tests/test_safety_holes.py). Only
        ``start_tolerance_m`` (default 0) is allowed: a stage resting at the end of its travel,
        where the workspace ends too, reads a few nm beyond it in its sensor's noise (seed 003's
        piezo at 0 µm, a 6 nm ADC step).
        """
        tol = self.cfg.start_tolerance_m
        if self.cfg.x_min_m - tol <= x_m <= self.cfg.x_max_m + tol:
            return None
        return (f"the axis starts at {x_m:.6g} m, outside the workspace [safety.x_min_m, safety.x_max_m] = "
                f"[{self.cfg.x_min_m:g}, {self.cfg.x_max_m:g}] m: jog it inside before starting (the runtime does not "
                f"move an axis that is outside its workspace)")

    def stall_fault(self, gap_s: float, missed: int) -> str | None:
        """A reason to stop when two ticks were ``gap_s`` apart, longer than ``max_stall_s``."""
        if gap_s <= self.cfg.max_stall_s:
            return None
        return (f"the control loop stalled: {gap_s * 1e3:.1f} ms between two ticks ({missed} deadlines missed), more "
                f"than safety.max_stall_s = {self.cfg.max_stall_s * 1e3:g} ms")

    def miss_rate_fault(self, missed: int, deadlines: int) -> str | None:
        """A reason to stop when more than ``max_miss_rate`` of the deadlines of a window were missed."""
        if deadlines <= 0 or missed <= self.cfg.max_miss_rate * deadlines:
            return None
        return (f"the control loop missed {missed} of {deadlines} deadlines in the last second "
                f"({missed / deadlines:.1%}), more than safety.max_miss_rate = {self.cfg.max_miss_rate:.0%}")

    # -- a force-commanded (torque) axis -------------------------------------------------------------
    def limit_force(self, f_cmd_N: float, f_prev_N: float) -> float:
        """The allowed actuator force: toward ``f_cmd_N`` clamped to ±``max_force_cmd_N`` (or
        ±``max_force_N`` when unset), changing at most ``max_force_rate_N_per_s`` from the last.

        The rate limit is the last word, as the speed limit is for positions.
        """
        lim = self.cfg.max_force_cmd_N or self.cfg.max_force_N
        f = f_cmd_N
        if f != f:  # NaN from a controller must never reach the drive
            f = f_prev_N if f_prev_N == f_prev_N else 0.0
        f = min(lim, max(-lim, f))
        prev = f_prev_N if f_prev_N == f_prev_N else 0.0
        step = self.max_force_step_N
        if f - prev > step:
            f = prev + step
        elif prev - f > step:
            f = prev - step
        if f != f_cmd_N:
            self.clamped_ticks += 1
        return f

    def speed_fault(self, v_m_per_s: float) -> str | None:
        """A reason to stop when the measured speed exceeds ``max_speed_m_per_s`` (a torque axis:
        the supervisor cannot clamp a position it does not command, so it trips)."""
        if v_m_per_s != v_m_per_s or abs(v_m_per_s) <= self.cfg.max_speed_m_per_s:
            return None
        return (f"measured speed {v_m_per_s:.4f} m/s beyond ±safety.max_speed_m_per_s = "
                f"{self.cfg.max_speed_m_per_s:g} m/s")

    def held_fault(self, f_N: float, sensor_ok: bool, x_m: float, x_valid: bool) -> str | None:
        """While a fault is held: the force (if the sensor lives) or the measured position past its
        limit, the first found; a held fault must not hold into a new danger."""
        return (self.force_fault(f_N) if sensor_ok else None) or (self.position_fault(x_m) if x_valid else None)

    def measured_fault(self, f_N: float, sensor_ok: bool, x_m: float, x_valid: bool, v_m_per_s: float | None,
                       gap_s: float, lost: int) -> str | None:
        """The first limit the measurements break, in this order: the force (if the sensor lives),
        the measured position (if valid), the speed (``v_m_per_s``, a torque axis only, else None),
        the stall of the loop itself (the last gap between ticks and the deadlines it lost)."""
        if sensor_ok and not abs(f_N) <= self._max_force_N:  # NaN fails the comparison: it trips
            return self.force_fault(f_N)
        if x_valid and not self._x_lo <= x_m <= self._x_hi:
            return self.position_fault(x_m)
        if v_m_per_s is not None and (reason := self.speed_fault(v_m_per_s)) is not None:
            return reason
        if not gap_s <= self._max_stall_s:
            return self.stall_fault(gap_s, lost)
        return None

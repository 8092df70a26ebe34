"""Effects that are functions of time alone: a surface that drifts or oscillates, a sensor bias that appears.

Issue 19 (finding 6): harder variants of the seeds need a structure that moves under the tool
(seed 003's surface drifting with the stage's thermal drift, or vibrating) and a force sensor
whose offset steps after the tare (a temperature change, a cable pulled): the tare has already
been taken, so the bias reads as contact force to every controller. Both are pure functions of
the world's time, used by the worlds (``sim_devices.worlds.*``), which add them where the plant
or the sensor twin takes them.

Decisions taken here (issue 19 is silent on the forms; all assumed):

* A surface's motion is ``drift * tau + amplitude * (sin(2 pi f tau + phase) - sin(phase))`` with
  ``tau = max(0, t - start_s)``: zero at and before ``start_s`` (the surface is where the rig
  says when the motion starts, so the approach and the tare are the paper's), continuous there
  (the sine is counted from its value at the start, as the writing board's waves are).
  Positive is along ``+x``, away from the tool.
* A sensor bias is a step of ``step_N`` at ``at_s``, reached linearly over ``ramp_s`` (0: a true
  step). It is along the force axis, positive reading as compression: the world adds it to the
  force it hands the sensor twin, so the twin's own conversion (kgf, counts, volts) carries it
  as it carries the contact force, for every sensor kind.
"""
from __future__ import annotations

import math

from sim_devices.plants.surfaces import check_number


class SurfaceMotion:
    """A surface's displacement along the force axis over time: a drift plus a sine, from ``start_s``."""

    def __init__(self, *, drift_m_per_s: float = 0.0, amplitude_m: float = 0.0, frequency_hz: float = 0.0,
                 phase_rad: float = 0.0, start_s: float = 0.0) -> None:
        """Build the motion.

        Args:
            drift_m_per_s: constant rate along ``+x`` (away from the tool), m/s.
            amplitude_m: the sine's amplitude, m, >= 0.
            frequency_hz: the sine's frequency, Hz, >= 0 (> 0 when ``amplitude_m`` > 0).
            phase_rad: the sine's phase at ``start_s``, rad.
            start_s: world time the motion starts at, s, >= 0.

        Raises:
            ValueError: a parameter out of range, naming it, its value and the range.
        """
        self.drift_m_per_s = check_number("drift_m_per_s", drift_m_per_s, -1.0, 1.0)
        self.amplitude_m = check_number("amplitude_m", amplitude_m, 0.0, 1.0)
        self.frequency_hz = check_number("frequency_hz", frequency_hz, 0.0, 1.0e4)
        if self.amplitude_m > 0.0 and self.frequency_hz == 0.0:
            raise ValueError(f"frequency_hz = {frequency_hz!r}: expected a frequency > 0 Hz with amplitude_m > 0")
        self.phase_rad = check_number("phase_rad", phase_rad, -2.0 * math.pi, 2.0 * math.pi)
        self.start_s = check_number("start_s", start_s, 0.0, 1.0e6)
        self._w = 2.0 * math.pi * self.frequency_hz
        self._a0 = self.amplitude_m * math.sin(self.phase_rad)

    def x_m(self, t_s: float) -> float:
        """Displacement at world time ``t_s``, m."""
        tau = t_s - self.start_s
        if tau <= 0.0:
            return 0.0
        return self.drift_m_per_s * tau + self.amplitude_m * math.sin(self._w * tau + self.phase_rad) - self._a0

    def v_mps(self, t_s: float) -> float:
        """Velocity at world time ``t_s``, m/s."""
        tau = t_s - self.start_s
        if tau <= 0.0:
            return 0.0
        return self.drift_m_per_s + self.amplitude_m * self._w * math.cos(self._w * tau + self.phase_rad)


class BiasStep:
    """A force sensor's offset stepping by ``step_N`` at ``at_s``, over ``ramp_s``."""

    def __init__(self, *, at_s: float, step_N: float, ramp_s: float = 0.0) -> None:
        """Build the step.

        Args:
            at_s: world time the bias starts, s, >= 0 (after the tare, for it to matter).
            step_N: the bias reached, N, along the force axis (positive reads as compression).
            ramp_s: time to reach it linearly, s, >= 0 (0: a step).

        Raises:
            ValueError: a parameter out of range, naming it, its value and the range.
        """
        self.at_s = check_number("at_s", at_s, 0.0, 1.0e6)
        self.step_N = check_number("step_N", step_N, -1.0e3, 1.0e3)
        self.ramp_s = check_number("ramp_s", ramp_s, 0.0, 1.0e4)

    def offset_N(self, t_s: float) -> float:
        """The bias at world time ``t_s``, N."""
        tau = t_s - self.at_s
        if tau < 0.0:
            return 0.0
        if self.ramp_s > 0.0 and tau < self.ramp_s:
            return self.step_N * tau / self.ramp_s
        return self.step_N

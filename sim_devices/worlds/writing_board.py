"""Seed 001's writing rig as a world (``plant = "writing_board"``): a pen on a tilted, uneven board, three CSP axes, a wrist F/T sensor.

The plant is ``sim_devices.plants.board.WritingBoardPlant`` (the three axes, the board, the
contact and the tool's weight); this world binds it to three CSP drives over EtherCAT
(``sim_devices.twins.ethercat.slave``) and an F/T sensor (the rig: a KWR75):

* the **force drive** (``binding.drive``) moves the pen along ``x``, normal to the board's nominal
  plane, ``+x`` into it; the **motion drives** ``u`` and ``v`` (``board_devices``) move it in that
  plane along the character's strokes, commanded by the runtime along their paths. Each drive's
  inner position loop is one of the plant's ``PositionAxis`` (the scenario's ``axis`` table);
* the **sensor** reads the plant's reading (contact minus the tool's weight along the axis) plus
  the world's seeded noise (``WorldBase._sense``): the raw wrench the method's eqs. 2-3 take.

One world step is 1 ms (the KWR75's frame period and the slaves' SYNC0): the plant's three axes
are integrated to the step and its contact evaluated there, each slave's cycle latches its
position actual and hands its newest demand to its axis, the faults fire, and the sensor takes
one sample.

Decisions taken here (the world):

* Integration: with ``delay_s`` a whole number of steps one exact step per world step is exact
  (the default); otherwise the axes take 0.1 ms sub-steps
  (``sim_devices.worlds.base.axis_substep_s``), so a delay lands on the nearest 0.1 ms. One step
  instead of ten takes ~70 us off every 1 ms step of three axes (measured: 3.4 us a step()).
* The board's height is counted from the pen's start: ``x_board(0, 0) = x_pen(0) + start_gap_m``,
  the waves taken relative to their value at the start point.
* The motion drives' positions are the twins' ``position_actual_m`` before the encoder's count
  quantization (0.1 µm at 1e7 counts/m: 5 µm along x at 3 degrees is far below it).

Keys, with each default's source (the defaults are seed 001's board as ``deploy/rigs/seed001.toml`` assumes it; the seed's
text gives no figure of the set-up, so every one is assumed):

* ``start_gap_m`` (1 mm): the board lies this far along ``+x`` from the pen tip at the start point;
* the board, as a height along ``x`` under the tool at the *measured* in-plane position ``(u, v)``:
  ``tilt_u_rad``, ``tilt_v_rad`` (the plane's slope along each in-plane axis: the surface moves
  ``tan(tilt)`` m along ``+x`` per m of travel, positive = falling away from the tool) and
  ``waves``, a list of ``{ amplitude_m, wavelength_m, direction_rad, phase_rad }`` sinusoids (the
  board's warp, the paper's thickness), each ``a sin(k (u cos d + v sin d) + phase)``, counted
  from its value at the start point so ``start_gap_m`` is exact there; ``steps``, a list of
  ``{ at_m, height_m, direction_rad, width_m }`` height steps (issue 19: a sheet's edge, a seam),
  each raising the board ``height_m`` toward the pen beyond the edge ``u cos d + v sin d = at_m``
  over ``width_m`` (``sim_devices.plants.board.BoardSurface``; none by default);
* the contact: ``stiffness_N_per_m``, ``damping_Ns_per_m`` (spring-damper, compressive only,
  ``sim_devices.plants.physics.Environment``'s law);
* the sensor: ``tool_mass_kg`` and ``axis_tilt_rad`` (the angle between ``+x`` and the downward
  vertical: the reading carries ``-m g cos(axis_tilt)``, seed 001 eqs. 1-2, the weight pulling the
  tool away from the sensor), ``noise_std_N`` (white, every wrench component, the world's
  ``_sense``), ``ft_offset_N`` (the sensor's bias along the axis, 0: see below);
* ``axis = { bandwidth_hz, damping_ratio, delay_s }``: the inner position loop of every drive of
  the rig (``sim_devices.plants.physics.PositionAxis``, as the default rig's ``axis`` table).

Devices (the binding): an F/T sensor with a twin (the rig: a KWR75); the force axis on an
``ethercat`` CSP drive; two more ``ethercat`` CSP drives, the motion axes in the board's plane.
``u`` is the binding's ``feed`` (the rig's first motion axis in the file), ``v`` the one other drive.

Decisions taken here (the scenario):

* ``ft_offset_N`` defaults to 0: the rig runs without a tare (the method takes the raw wrench), and
  seed 001's eqs. 1-3 model no sensor bias: a bias would read as contact force to both
  controllers. Assumed calibrated away by the lab (the F/T sensor zeroed once with the tool off).
* The contact is along ``x`` only: with the board tilted by ``t`` the normal force's ``x`` part is
  ``cos^2 t`` of the one-axis law's (0.3 % at 3 degrees); tilts are limited to ``MAX_TILT_RAD``
  (20 degrees, 12 %) where that stops being a detail. The pen's friction on the paper acts in the
  board's plane, which the sensor's ``x`` does not read and the stiff position loops do not feel.
* ``u`` and ``v`` by the binding's order: ``hil.config.binding.binding`` names only the first motion axis
  (``feed``); the other drive is ``v``. A rig listing ``[axes.v]`` before ``[axes.u]`` swaps the
  roles of ``tilt_u_rad`` and ``tilt_v_rad`` (the board is the same, seen from the other axis).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sim_devices.faults import FaultSpec, check_devices
from sim_devices.plants.board import BoardSurface, WritingBoardPlant
from sim_devices.plants.physics import PositionAxis
from sim_devices.worlds.base import WorldBase, axis_substep_s
from sim_devices.worlds.parts import Binding, axis_table, check_twins_and_sensor, make_bias, number

#: largest board tilt about either in-plane axis, rad (20 degrees: see the module docstring)
MAX_TILT_RAD = 0.35
#: most unevenness sinusoids in ``waves``
MAX_WAVES = 16
#: most height steps in ``steps``
MAX_STEPS = 16

# -- seed 001's board as the rig assumes it (deploy/rigs/seed001.toml repeats each with its reason) --
#: the pen starts 1 mm above the board at the first stroke's start, m
START_GAP_M = 1.0e-3
#: slope of the board along u (3 degrees) and along v (-2 degrees), rad
TILT_U_RAD = 0.0524
TILT_V_RAD = -0.0349
#: warp along u and v, and the paper's thickness variation: (amplitude m, wavelength m, direction rad, phase rad)
WAVES: tuple[tuple[float, float, float, float], ...] = (
    (3.0e-4, 0.2, 0.0, 0.0),
    (2.0e-4, 0.15, math.pi / 2, 1.0),
    (2.0e-5, 0.02, 0.5, 0.0),
)
#: a blunt pencil tip on paperboard over a table, N/m
STIFFNESS_N_PER_M = 3.0e4
#: the paperboard's losses, N s/m
DAMPING_NS_PER_M = 20.0
#: the pen and its holder below the wrist sensor, kg
TOOL_MASS_KG = 0.2
#: the pen points straight down (x along the downward vertical), rad
AXIS_TILT_RAD = 0.0
#: sqrt of the paper's R = 0.5 N^2 (Sec. 5), N
NOISE_STD_N = math.sqrt(0.5)


@dataclass(frozen=True)
class BoardScenario:
    """A validated ``writing_board`` scenario (SI units)."""

    seed: int = 1
    start_gap_m: float = START_GAP_M
    tilt_u_rad: float = TILT_U_RAD
    tilt_v_rad: float = TILT_V_RAD
    waves: tuple[tuple[float, float, float, float], ...] = WAVES
    #: height steps ``(at_m, height_m, direction_rad, width_m)``; none on the paper's board
    steps: tuple[tuple[float, float, float, float], ...] = ()
    stiffness_N_per_m: float = STIFFNESS_N_PER_M
    damping_Ns_per_m: float = DAMPING_NS_PER_M
    tool_mass_kg: float = TOOL_MASS_KG
    axis_tilt_rad: float = AXIS_TILT_RAD
    noise_std_N: float = NOISE_STD_N
    ft_offset_N: float = 0.0
    axis_bandwidth_hz: float = 30.0
    axis_damping_ratio: float = 0.9
    axis_delay_s: float = 0.002
    #: a sensor bias appearing after the tare (``sim_devices.worlds.parts.sensor_bias_table``), None for none
    sensor_bias: Mapping[str, float] | None = None
    injections: tuple[FaultSpec, ...] = ()
    plant: str = "writing_board"
    binding: Any = None


#: key -> (lo, hi) of every number of the table
LIMITS: dict[str, tuple[float, float]] = {
    "start_gap_m": (0.0, 0.1),
    "tilt_u_rad": (-MAX_TILT_RAD, MAX_TILT_RAD),
    "tilt_v_rad": (-MAX_TILT_RAD, MAX_TILT_RAD),
    "stiffness_N_per_m": (1.0, 1.0e9),
    "damping_Ns_per_m": (0.0, 1.0e6),
    "tool_mass_kg": (0.0, 100.0),
    "axis_tilt_rad": (-math.pi, math.pi),
    "noise_std_N": (0.0, 100.0),
    "ft_offset_N": (-1000.0, 1000.0),
}
#: ``waves`` entry key -> (lo, hi, default or None when required)
WAVE_KEYS: dict[str, tuple[float, float, float | None]] = {
    "amplitude_m": (0.0, 0.01, None),
    "wavelength_m": (1.0e-4, 100.0, None),
    "direction_rad": (-2.0 * math.pi, 2.0 * math.pi, 0.0),
    "phase_rad": (-2.0 * math.pi, 2.0 * math.pi, 0.0),
}


#: ``steps`` entry key -> (lo, hi, default or None when required)
STEP_KEYS: dict[str, tuple[float, float, float | None]] = {
    "at_m": (-10.0, 10.0, None),
    "height_m": (-0.01, 0.01, None),
    "direction_rad": (-2.0 * math.pi, 2.0 * math.pi, 0.0),
    "width_m": (0.0, 0.1, 0.0),
}


def _entries(key: str, raw: Any, keys: Mapping[str, tuple[float, float, float | None]],
             most: int) -> tuple[tuple[float, ...], ...]:
    """A list of tables of ``keys`` (``steps``), each as a tuple in ``keys``' order."""
    form = "{ " + ", ".join(keys) + " }"
    if not isinstance(raw, list) or len(raw) > most:
        raise ValueError(f"{key} = {raw!r}: expected a list of {form} tables, at most {most}")
    out = []
    for i, w in enumerate(raw):
        if not isinstance(w, Mapping):
            raise ValueError(f"{key}.{i} = {w!r}: expected a table {form}")
        for k in w:
            if k not in keys:
                raise ValueError(f"{key}.{i}.{k} = {w[k]!r}: expected one of {', '.join(keys)} (unknown key)")
        vals = []
        for k, (lo, hi, default) in keys.items():
            if k not in w and default is None:
                raise ValueError(f"{key}.{i}.{k} = None: expected a number in [{lo:g}, {hi:g}] (required)")
            vals.append(number(f"{key}.{i}.{k}", w.get(k, default), lo, hi))
        out.append(tuple(vals))
    return tuple(out)


def _waves(raw: Any) -> tuple[tuple[float, float, float, float], ...]:
    form = "a list of { amplitude_m, wavelength_m, direction_rad, phase_rad } tables"
    if not isinstance(raw, list) or len(raw) > MAX_WAVES:
        raise ValueError(f"waves = {raw!r}: expected {form}, at most {MAX_WAVES}")
    out = []
    for i, w in enumerate(raw):
        if not isinstance(w, Mapping):
            raise ValueError(f"waves.{i} = {w!r}: expected a table {{ amplitude_m, wavelength_m, direction_rad, phase_rad }}")
        for k in w:
            if k not in WAVE_KEYS:
                raise ValueError(f"waves.{i}.{k} = {w[k]!r}: expected one of {', '.join(WAVE_KEYS)} (unknown key)")
        vals = []
        for k, (lo, hi, default) in WAVE_KEYS.items():
            if k not in w and default is None:
                raise ValueError(f"waves.{i}.{k} = None: expected a number in [{lo:g}, {hi:g}] (required)")
            vals.append(number(f"waves.{i}.{k}", w.get(k, default), lo, hi))
        out.append((vals[0], vals[1], vals[2], vals[3]))
    return tuple(out)


def check_board(d: Mapping[str, Any], kw: dict[str, Any]) -> dict[str, Any]:
    """Validate the plant's own keys of a ``writing_board`` table into ``kw`` (``seed`` and
    ``faults`` are the caller's). Raises ValueError ``key = value: expected ...``."""
    for k, v in d.items():
        if k == "waves":
            kw["waves"] = _waves(v)
        elif k == "steps":
            kw["steps"] = _entries("steps", v, STEP_KEYS, MAX_STEPS)
        elif k == "axis":
            for ak, av in axis_table("axis", v).items():
                kw[f"axis_{ak}"] = av
        elif k in LIMITS:
            kw[k] = number(k, v, *LIMITS[k])
        else:
            raise ValueError(f"{k} = {v!r}: expected one of plant, seed, faults, sensor_bias, waves, steps, axis, {', '.join(LIMITS)} "
                             f"(unknown key for plant 'writing_board')")
    return kw


def board_devices(b: Any) -> tuple[str, str]:
    """The ``(u, v)`` drives of a checked binding: the devices of the motion axes named ``u`` and ``v``.

    By name, not by order: ``tilt_u_rad`` and the waves' directions are along ``u``, and a rig file
    that lists ``[axes.v]`` first must not swap the board's tilts.
    """
    motion = dict(getattr(b, "motion", {}) or {})
    if set(motion) != {"u", "v"}:
        raise ValueError(f"plant = 'writing_board': expected two motion axes named u and v ([axes.u], [axes.v]: the "
                         f"board's in-plane directions) besides the force axis, found {sorted(motion) or 'none'}")
    return motion["u"], motion["v"]


def check_board_binding(b: Any) -> None:
    """The devices of a ``writing_board`` rig: an F/T sensor with a twin, the force axis and two
    motion axes each on an ``ethercat`` CSP drive, nothing else. Raises ValueError naming the device."""
    kinds = check_twins_and_sensor("writing_board", b)
    u, v = board_devices(b)
    for role, name in (("the force axis", b.drive), ("motion axis u", u), ("motion axis v", v)):
        if kinds[name] != "ethercat":
            raise ValueError(f"plant = 'writing_board': expected {role} on an ethercat CSP drive (device {name} is a "
                             f"{kinds[name]})")
    extra = [n for n in kinds if n not in (b.sensor, b.drive, u, v)]
    if extra:
        raise ValueError(f"plant = 'writing_board': expected no device besides the sensor, the force drive and the "
                         f"u, v drives (device {extra[0]} has no part in this plant)")


class BoardWorld(WorldBase):
    """The pen's three CSP axes, the board and the wrist sensor of seed 001 (module docstring)."""

    def __init__(self, scenario: BoardScenario, *, realtime: bool = False) -> None:
        """Build the plant and the twins of the rig's devices.

        Args:
            scenario: a checked scenario with its binding (``check_scenario(..., binding=...)``).
            realtime: make the twins' real-time endpoints (this is the world process).
        """
        super().__init__(scenario, realtime=realtime)
        sc = scenario
        b = self.binding
        self.u_name, self.v_name = board_devices(b)
        self.axes = {name: PositionAxis(bandwidth_hz=sc.axis_bandwidth_hz, damping_ratio=sc.axis_damping_ratio,
                                        delay_s=sc.axis_delay_s, x0_m=0.0)
                     for name in (b.drive, self.u_name, self.v_name)}
        x_axis = self.axes[b.drive]
        board = BoardSurface(x_axis.x_m + sc.start_gap_m, sc.tilt_u_rad, sc.tilt_v_rad, sc.waves, sc.steps)
        self.plant = WritingBoardPlant(x_axis, self.axes[self.u_name], self.axes[self.v_name], board,
                                       stiffness_N_per_m=sc.stiffness_N_per_m, damping_Ns_per_m=sc.damping_Ns_per_m,
                                       tool_mass_kg=sc.tool_mass_kg, axis_tilt_rad=sc.axis_tilt_rad,
                                       substep_s=axis_substep_s(sc.axis_delay_s))
        self._make_twins(self._sensor_offset(sc.ft_offset_N))
        self.slaves = {name: self.twins[name].twin for name in self.axes}
        self._bias = make_bias(sc.sensor_bias)
        for name, axis in self.axes.items():
            self.slaves[name].position_actual_m = axis.x_m

    @property
    def f_true_N(self) -> float:
        return self.plant.f_N

    def _step(self, tk: float) -> None:
        # the contact depends on the axes' states only, which the slaves' cycles and the faults do
        # not touch: evaluating it before them gives the same force as after
        self.plant.advance(tk)
        for name, axis in self.axes.items():
            self._csp_sync(axis, self.slaves[name], tk)
        self.faults.step(tk, self.twins)
        r = self.plant.reading_N
        self._sense(tk, r if self._bias is None else r + self._bias.offset_N(tk))
        self.t_s = tk

    def state(self) -> dict[str, Any]:
        """For tests: the plant's truth now."""
        p = self.plant
        return {"x_m": p.x_axis.x_m, "u_m": p.u_axis.x_m, "v_m": p.v_axis.x_m,
                "surface_x_m": p.surface_x_m, "f_N": p.f_N, "reading_N": p.reading_N}


def check(d: dict[str, Any], kw: dict[str, Any], injections: tuple[FaultSpec, ...],
          binding: Binding | None) -> BoardScenario:
    """The ``writing_board`` scenario of a table (without ``plant``, ``seed`` and ``faults``: ``kw``
    holds the seed, ``injections`` the faults), checked against ``binding`` when given.

    Raises:
        ValueError: ``key = value: expected ...``.
    """
    kw = check_board(d, kw)
    if binding is not None:
        check_board_binding(binding)
        check_devices(injections, binding.kinds)
    return BoardScenario(injections=injections, binding=binding, **kw)


def build(scenario: BoardScenario, *, realtime: bool = False) -> BoardWorld:
    """The world of a checked ``writing_board`` scenario."""
    return BoardWorld(scenario, realtime=realtime)

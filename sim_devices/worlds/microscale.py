"""Seed 003's microscale rig as a world (``plant = "microscale"``): a piezo stage, a MEMS force probe, a sticky surface, 10 kHz.

The plant is ``sim_devices.plants.piezo.PiezoProbePlant`` (stage under its amplifier's position
loop, compliant probe, surface with adhesion); this world wires it to the rig's devices through
their twins, as the paper's bench is wired (seed 003, Sec. V, Fig. 3):

* the **DAQ** (``daqmx`` twin, the dSPACE 1104 of the paper): its analog output drives the
  amplifier's modulation input; its analog inputs sample the amplifier's position monitor and the
  FT-S270's force output. Volts are the driver's scales (``devices.<daq>.ao_m_per_V`` and the
  ``ai_*`` scales): a twin cannot know a calibration other than the one the rig states, so the
  scales in the rig file are taken as the electronics' truth;
* the **amplifier** (``piezojena`` twin, when the rig has one): the stage follows its target, the
  serial set value plus the modulation input; the world writes the stage's position back into it
  (what ``rk`` / ``mess`` report). Without a ``piezojena`` device the amplifier is one the runtime
  cannot talk to, closed loop with its modulation input on (``MOD_FULL_SCALE_V`` over the travel,
  the twin's own assumption);
* when the force axis commands the amplifier over serial (the slow path), the DAQ's analog output
  is not wired to the modulation input: the DAQ only samples.

One world step is one sample clock of the DAQ (``step_s``, 100 µs): physics over the step, then the
position monitor and the probe are sampled at its end, then the board's sample clock ticks.

Keys, each with its default's source (the plant's module, ``sim_devices.plants.piezo``, holds the figures and
their sources; this table only names them):

* ``seed``; ``step_s`` (the world's step, 1e-4 s: the paper's 10 kHz, Sec. VI) and ``substeps``
  (integration sub-steps per world step, 10);
* the surface: ``surface_m`` (12.5 µm, Sec. VI-C), ``stiffness_N_per_m`` (72.5 / 469 / 976 N/m,
  Table I), ``damping_Ns_per_m``, ``pull_off_N`` (116 µN, Fig. 5);
* the probe: ``probe_stiffness_N_per_m``, ``probe_mass_kg``, ``probe_damping_ratio`` (not in the
  paper: assumed in ``sim_devices.plants.piezo``); ``force_noise_N``, ``force_resolution_N`` (0.4 µN, Sec. V),
  ``probe_offset_N`` (the probe's zero offset, removed by the tare); ``force_lowpass_hz`` (the
  force sensor's first-order low-pass; absent: none, the paper names no filter);
* the stage: ``stage_bandwidth_hz``, ``stage_damping_ratio``, ``stage_max_speed_m_per_s`` (1 mm/s),
  ``stage_travel_m`` (200 µm, Sec. V), ``stage_start_m``, ``position_noise_m``;
* ``surface_motion = { drift_m_per_s, amplitude_m, frequency_hz, phase_rad, start_s }`` (each
  optional): the structure's position moving with world time (a thermal drift of the stage's
  base, a vibration), ``sim_devices.plants.time_effects.SurfaceMotion``; absent, it stands still;
* ``faults`` and ``sensor_bias`` (a step in the probe's offset after the tare), as every plant.

Decisions taken here (the moving surface, issue 19; the per-step cost, issue 18):

* In real time the world process holds the board's clock edge (``hold_edges``): a step stages its
  samples and ``clock_edge()`` publishes them, ahead of the step's edge, and the board shows them
  from the edge (``clock_edges``), so the sample the loop waits for comes on the board's clock and
  not after the step's Python (``sim_devices.worlds.process``, ``_run_edge_paced``). Lockstep
  does not hold them: there a step publishes as it always did.
* The board's channels are looked up once, at construction (``channel_index``), and each step
  writes and reads them by index (``set_ai_at``, ``ao_at``): the same values, no name parsed or
  cached-looked-up 30 000 times a simulated second.

* The motion moves the plant's ``true_surface_m`` before each world step, so a step sees the
  surface where it is at the step's start (100 µs: a 1 µm/s drift moves it 0.1 nm a step).
* The contact damper keeps the plant's law ``d_e * v_tip`` (not the velocity relative to the
  moving surface): ``sim_devices.plants.piezo`` is not this module's, and with the rig's damping
  the difference is ``d_e * v_surface``, below the probe's resolution for drifts of µm/s.

Devices (the binding): the force sensor is a ``daqmx`` device (the probe's analog output on one
of its inputs); the force axis commands either that ``daqmx`` device (its analog output drives the
amplifier's modulation input: the paper's dSPACE path) or a ``piezojena`` amplifier over its
serial line (set-up and slow moves). At most one ``piezojena`` device: the stage's amplifier. A
daqmx-commanded rig without one has an amplifier the runtime cannot talk to (front-panel set-up),
modelled with the same modulation input the twin has.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import sim_devices.plants.piezo as pp
from sim_devices.faults import FaultSpec, check_devices
from sim_devices.plants.piezo import PiezoProbePlant
from sim_devices.plants.time_effects import SurfaceMotion
from sim_devices.twins.base import TWIN_KINDS
from sim_devices.worlds.base import WorldBase
from sim_devices.worlds.parts import Binding, make_bias, number, surface_motion_table


@dataclass(frozen=True)
class MicroScenario:
    """A validated ``microscale`` scenario (SI units)."""

    seed: int = 1
    step_s: float = 1e-4
    substeps: int = 10
    surface_m: float = pp.SURFACE_M
    stiffness_N_per_m: float = pp.ENV_STIFFNESS_N_PER_M
    damping_Ns_per_m: float = pp.ENV_DAMPING_NS_PER_M
    pull_off_N: float = pp.PULL_OFF_N
    probe_stiffness_N_per_m: float = pp.PROBE_STIFFNESS_N_PER_M
    probe_mass_kg: float = pp.PROBE_MASS_KG
    probe_damping_ratio: float = pp.PROBE_DAMPING_RATIO
    force_noise_N: float = pp.FORCE_NOISE_N
    force_resolution_N: float = pp.FORCE_RESOLUTION_N
    probe_offset_N: float = 0.0
    stage_bandwidth_hz: float = pp.STAGE_BANDWIDTH_HZ
    stage_damping_ratio: float = pp.STAGE_DAMPING_RATIO
    stage_max_speed_m_per_s: float = pp.STAGE_MAX_SPEED_MPS
    stage_travel_m: float = pp.STAGE_TRAVEL_M
    stage_start_m: float = 0.0
    position_noise_m: float = pp.POSITION_NOISE_M
    force_lowpass_hz: float | None = None
    #: the structure's motion (``sim_devices.worlds.parts.surface_motion_table``), None for none
    surface_motion: Mapping[str, float] | None = None
    #: a sensor bias appearing after the tare (``sim_devices.worlds.parts.sensor_bias_table``), None for none
    sensor_bias: Mapping[str, float] | None = None
    injections: tuple[FaultSpec, ...] = ()
    plant: str = "microscale"
    binding: Any = None

    def plant_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of ``PiezoProbePlant`` for this scenario."""
        return dict(dt_s=self.step_s, substeps=self.substeps, surface_m=self.surface_m,
                    env_stiffness_N_per_m=self.stiffness_N_per_m, env_damping_Ns_per_m=self.damping_Ns_per_m,
                    pull_off_N=self.pull_off_N, probe_stiffness_N_per_m=self.probe_stiffness_N_per_m,
                    probe_mass_kg=self.probe_mass_kg, probe_damping_ratio=self.probe_damping_ratio,
                    stage_bandwidth_hz=self.stage_bandwidth_hz, stage_damping_ratio=self.stage_damping_ratio,
                    stage_max_speed_mps=self.stage_max_speed_m_per_s, stage_travel_m=self.stage_travel_m,
                    force_noise_N=self.force_noise_N, force_resolution_N=self.force_resolution_N,
                    position_noise_m=self.position_noise_m, x0_m=self.stage_start_m, seed=self.seed,
                    force_lowpass_hz=self.force_lowpass_hz)


#: key -> (lo, hi) of every number of the table
LIMITS: dict[str, tuple[float, float]] = {
    "step_s": (1e-6, 1e-2),
    "surface_m": (0.0, 1e-3),
    "stiffness_N_per_m": (1e-3, 1e7),
    "damping_Ns_per_m": (0.0, 1e3),
    "pull_off_N": (0.0, 1.0),
    "probe_stiffness_N_per_m": (1e-3, 1e8),
    "probe_mass_kg": (1e-12, 1.0),
    "probe_damping_ratio": (0.0, 10.0),
    "force_noise_N": (0.0, 1.0),
    "force_resolution_N": (0.0, 1.0),
    "probe_offset_N": (-1.0, 1.0),
    "stage_bandwidth_hz": (1e-3, 1e5),
    "stage_damping_ratio": (1e-3, 10.0),
    "stage_max_speed_m_per_s": (1e-9, 10.0),
    "stage_travel_m": (1e-9, 1.0),
    "stage_start_m": (0.0, 1.0),
    "position_noise_m": (0.0, 1e-3),
    "force_lowpass_hz": (1e-3, 1e6),  # the plant's check adds the Nyquist bound of step_s
}


def check_micro(d: Mapping[str, Any], kw: dict[str, Any]) -> dict[str, Any]:
    """Validate the plant's own keys of a ``microscale`` table into ``kw`` (seed, faults done by
    the caller). Raises ValueError ``key = value: expected ...``."""
    for k, v in d.items():
        if k == "substeps":
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 1000:
                raise ValueError(f"substeps = {v!r}: expected an integer in [1, 1000]")
            kw[k] = v
        elif k == "surface_motion":
            kw[k] = surface_motion_table(v)
        elif k in LIMITS:
            kw[k] = number(k, v, *LIMITS[k])
        else:
            raise ValueError(f"{k} = {v!r}: expected one of plant, seed, faults, sensor_bias, substeps, surface_motion, "
                             f"{', '.join(LIMITS)} "
                             f"(unknown key for plant 'microscale')")
    sc = MicroScenario(**kw)
    if sc.stage_start_m > sc.stage_travel_m:
        raise ValueError(f"stage_start_m = {sc.stage_start_m!r}: expected a value within the stage's travel "
                         f"[0, {sc.stage_travel_m:g}] m")
    try:  # the plant's own checks (its integration bound among them), named by the table's keys
        pp.PiezoProbePlant(**sc.plant_kwargs())
    except ValueError as err:
        msg = str(err).replace("parameter ", "", 1)
        raise ValueError(msg) from None
    return kw


def check_micro_binding(b: Any, kinds: Mapping[str, str]) -> None:
    """The devices of a ``microscale`` rig: a daqmx sensor, a daqmx or piezojena drive, at most one
    piezojena amplifier, nothing else. Raises ValueError naming the device."""
    if kinds[b.sensor] != "daqmx":
        raise ValueError(f"plant = 'microscale': expected the force axis's sensor on a daqmx device (the probe's "
                         f"analog output; device {b.sensor} is a {kinds[b.sensor]})")
    if kinds[b.drive] not in ("daqmx", "piezojena"):
        raise ValueError(f"plant = 'microscale': expected the force axis commanding a daqmx analog output or a "
                         f"piezojena amplifier (device {b.drive} is a {kinds[b.drive]})")
    if b.feed is not None:
        raise ValueError(f"plant = 'microscale': expected no motion axis (the stage's other axis is not a device of "
                         f"this rig; found {b.feed})")
    amps = [n for n, k in kinds.items() if k == "piezojena"]
    if len(amps) > 1:
        raise ValueError(f"plant = 'microscale': expected at most one piezojena amplifier (found {', '.join(amps)})")
    for n, k in kinds.items():
        if k not in ("daqmx", "piezojena"):
            raise ValueError(f"plant = 'microscale': expected only daqmx and piezojena devices (device {n} is a {k})")
    daqs = [n for n, k in kinds.items() if k == "daqmx"]
    if len(daqs) > 1:
        raise ValueError(f"plant = 'microscale': expected one daqmx device (found {', '.join(daqs)})")


#: the amplifier's modulation input: 0..MOD_FULL_SCALE_V adds 0..travel in closed loop (assumed:
#: piezosystem jena's 0-10 V MOD input; nipiezojenapy drives an NV40/3CLE with 0-10 V)
MOD_FULL_SCALE_V = 10.0


class MicroWorld(WorldBase):
    """The stage + probe + surface of seed 003 behind a DAQ and (optionally) a serial amplifier."""

    def __init__(self, scenario: MicroScenario, *, realtime: bool = False) -> None:
        super().__init__(scenario, realtime=realtime)
        sc = scenario
        self.step_s = sc.step_s
        self.plant = PiezoProbePlant(**sc.plant_kwargs())
        b = self.binding
        kinds = b.kinds
        self.daq_name = b.sensor
        self.amp_name = next((n for n, k in kinds.items() if k == "piezojena"), None)
        self.mod_wired = kinds[b.drive] == "daqmx"
        self._make_twins((0.0,) * 6)
        self._bias = make_bias(sc.sensor_bias)
        self._motion = None if sc.surface_motion is None else SurfaceMotion(**sc.surface_motion)
        daq_settings = b.devices[self.daq_name][1]
        self._s = daq_settings
        self.board = self.twins[self.daq_name].twin.board
        self._edges_held = False  # hold_edges(): the world process publishes at the clock edge
        self._edge_due = False  # a held step's samples are staged, not yet published
        board = self.board
        s = daq_settings
        # the board's channels and the scales, looked up once (the per-step calls take indices)
        self._ao_k = board.channel_index(s.ao_channel, "ao")
        self._pos_ai = (board.channel_index(s.ai_position_channel, "ai"), s.ai_position_offset_m, s.ai_position_m_per_V)
        self._force_ai = (board.channel_index(s.ai_force_channel, "ai"), s.ai_force_offset_N, s.ai_force_N_per_V)
        self._probe_offset_N = sc.probe_offset_N
        self.amp = self.twins[self.amp_name].twin if self.amp_name is not None else None
        if self.amp is not None:
            self.amp.position_m = self.plant.true_stage_m
        self._publish_samples()

    @property
    def f_true_N(self) -> float:
        return self.plant.true_env_force_N

    def _target_m(self) -> float:
        """Where the amplifier drives the stage now, m."""
        mod_V = self.board.ao_at(self._ao_k) if self.mod_wired else 0.0
        if self.amp is not None:
            self.amp.modulation_V = mod_V
            return float(self.amp.target_m)
        return mod_V * self.scenario.stage_travel_m / MOD_FULL_SCALE_V

    def _publish_samples(self, t_s: float = 0.0) -> None:
        """Sample the position monitor and the probe onto the DAQ's inputs at world time ``t_s``."""
        board = self.board
        x_m, f_N = self.plant.measure()
        k, offset, scale = self._pos_ai
        board.set_ai_at(k, (x_m - offset) / scale)
        f_N += self._probe_offset_N
        if self._bias is not None:
            f_N += self._bias.offset_N(t_s)
        k, offset, scale = self._force_ai
        board.set_ai_at(k, (f_N - offset) / scale)

    def _step(self, tk: float) -> None:
        self.faults.step(tk, self.twins)
        if self._motion is not None:
            self.plant.true_surface_m = self.scenario.surface_m + self._motion.x_m(tk - self.step_s)
        self.plant.step(self._target_m())
        if self.amp is not None:
            self.amp.position_m = self.plant.true_stage_m
            self.amp.advance_to(tk)
        self._publish_samples(tk)
        if self._edges_held:
            self._edge_due = True
        else:
            self.board.tick()
        self.t_s = tk

    # -- the board's clock edge held (real time: sim_devices.worlds.process) ----------------------
    edge_paced = True

    def hold_edges(self) -> None:
        """From now on a step stages its samples and ``clock_edge()`` publishes them (real time only)."""
        self._edges_held = True

    def step_next(self) -> None:
        """The next device step now, its samples staged for the next ``clock_edge()``."""
        k = self._k + 1
        self._k = k
        self._step(k * self.step_s)

    def clock_edges(self, edge0_ns: int, period_ns: int) -> None:
        """The board shows sample n from ``edge0_ns + n * period_ns`` (``perf_counter_ns``) on, and
        a step's sample may be published before (``SimDaq.clock_edges``)."""
        self.board.clock_edges(edge0_ns, period_ns)

    def clock_edge(self) -> None:
        """The board's sample clock: the staged samples of the last step become the newest sample."""
        if self._edge_due:
            self._edge_due = False
            self.board.tick()

    def commands_written(self) -> int | None:
        """How many output writes the runtime has made, when the stage follows them (the DAQ's
        output drives the amplifier's modulation input), else None (nothing to wait for)."""
        return self.board.writes() if self.mod_wired else None

    def state(self) -> dict[str, Any]:
        """For tests: the plant's truth now."""
        p = self.plant
        return {"stage_m": p.true_stage_m, "tip_m": p.true_tip_m, "f_N": p.true_env_force_N,
                "in_contact": p.true_in_contact, "pull_offs_N": list(p.true_pull_off_events_N)}


def check(d: dict[str, Any], kw: dict[str, Any], injections: tuple[FaultSpec, ...],
          binding: Binding | None) -> MicroScenario:
    """The ``microscale`` scenario of a table (without ``plant``, ``seed`` and ``faults``: ``kw``
    holds the seed, ``injections`` the faults), checked against ``binding`` when given.

    Raises:
        ValueError: ``key = value: expected ...``.
    """
    kw = check_micro(d, kw)
    if binding is not None:
        kinds = binding.kinds
        for name, kind in kinds.items():
            if kind not in TWIN_KINDS:
                raise ValueError(f"plant = 'microscale': expected devices with simulated twins; device {name} is a {kind}")
        check_micro_binding(binding, kinds)
        check_devices(injections, kinds)
    return MicroScenario(injections=injections, binding=binding, **kw)


def build(scenario: MicroScenario, *, realtime: bool = False) -> MicroWorld:
    """The world of a checked ``microscale`` scenario."""
    return MicroWorld(scenario, realtime=realtime)

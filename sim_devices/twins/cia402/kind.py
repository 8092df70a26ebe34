"""A CiA 402 DC motor drive's twin on CANopen in a world: one in-process CAN channel per world
for all its drives, and in real time one SLCAN adapter on a pty; its parameters and faults.

Decisions taken here:

* The CAN twins of one world share one bus, as the lab's drives share ``can0``: one in-process
  channel named uniquely per world (channels are process-global, and two runs in one
  process must not hear each other), and in real time one SLCAN adapter on it, so both drivers
  open the same pty and share one bus and one SYNC producer (``drivers.transport``).
* The twin's physical parameters (motor, gear, encoder) come from the scenario's
  ``twins.<device>`` table; the driver's settings must agree with the twin where both state the
  same thing (counts per metre, rated torque): a mismatch is a scenario error, since the driver
  would otherwise convert every value wrongly.
* The channel is ``drivers.cia402.channels.InProcessBus`` (``can://inproc/...``), not python-can's
  ``virtual``: the same hearing of frames, without a deep copy of every frame per receiver (71
  copies a lockstep tick on seed 000). In real time too, between the twins and the SLCAN adapter
  (one process, single-threaded there as well).
"""
from __future__ import annotations

import inspect
import math
import os
import uuid
from collections.abc import Mapping
from typing import Any

from sim_devices.twins.base import Cia402DriveKind, TwinHandle

#: the CAN bit rate the SLCAN adapter reports and the runtime opens, bit/s
CAN_BITRATE = 1_000_000
#: keys of a cia402 twin's ``twins.<device>`` table (``Cia402CanTwin`` arguments), with ranges
TWIN_KEYS: dict[str, tuple[float, float]] = {
    "rated_torque_Nm": (1e-6, 1e4), "motor_inertia_kgm2": (1e-9, 10.0), "load_mass_kg": (0.0, 1e4),
    "viscous_Nms_per_rad": (0.0, 100.0), "coulomb_Nm": (0.0, 100.0), "gear_ratio": (1e-3, 1e4),
    "pulley_radius_m": (1e-4, 10.0), "encoder_counts_per_rev": (1.0, 1e9), "position_loop_hz": (0.1, 1e4),
    "start_position_m": (-10.0, 10.0), "substep_s": (1e-5, 1e-3), "sync_timeout_s": (1e-3, 10.0),
}


def _defaults() -> dict[str, Any]:
    from sim_devices.twins.cia402.twin import Cia402CanTwin

    return {p.name: p.default for p in inspect.signature(Cia402CanTwin.__init__).parameters.values()}


def counts_per_m(params: Mapping[str, Any]) -> float:
    """Position actual counts per metre of a twin with these parameters (defaults where absent)."""
    d = {**_defaults(), **params}
    return d["encoder_counts_per_rev"] * d["gear_ratio"] / (2 * math.pi * d["pulley_radius_m"])


def moving_mass_kg(params: Mapping[str, Any]) -> float:
    """The moving mass of the twin's carriage along its axis (rotor inertia reflected through gear
    and pulley, plus the load), kg."""
    d = {**_defaults(), **params}
    return d["motor_inertia_kgm2"] * (d["gear_ratio"] / d["pulley_radius_m"]) ** 2 + d["load_mass_kg"]


class Cia402Kind(Cia402DriveKind):
    """A CiA 402 drive with a DC motor, gear and pulley behind a canopen ``LocalNode``."""

    kind = "cia402"
    faults = {
        **Cia402DriveKind.faults,
        "fault": ("code", 0x2310, "the drive faults with error code ARG and sends its EMCY (default 0x2310)"),
        "heartbeat_lost": ("none", None, "the drive stops sending its heartbeat"),
    }

    def check_params(self, params: Mapping[str, Any], settings: Any, where: str) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in params.items():
            if k not in TWIN_KEYS:
                raise ValueError(f"{where}.{k} = {v!r}: expected one of {', '.join(TWIN_KEYS)} (unknown key)")
            lo, hi = TWIN_KEYS[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(f"{where}.{k} = {v!r}: expected a number in [{lo:g}, {hi:g}]")
            out[k] = int(v) if k == "encoder_counts_per_rev" else float(v)
        full = {**_defaults(), **out}
        cpm = counts_per_m(out)
        if abs(settings.counts_per_m - cpm) > 1e-6 * cpm:
            raise ValueError(f"{where}.encoder_counts_per_rev = {full['encoder_counts_per_rev']!r}: expected a twin whose "
                             f"counts per metre ({cpm:.6g} = counts/rev x gear / (2 pi pulley radius)) equal the driver's "
                             f"counts_per_m = {settings.counts_per_m:.6g}")
        if abs(settings.rated_torque_Nm - full["rated_torque_Nm"]) > 1e-9 * full["rated_torque_Nm"]:
            raise ValueError(f"{where}.rated_torque_Nm = {full['rated_torque_Nm']!r}: expected the driver's "
                             f"rated_torque_Nm = {settings.rated_torque_Nm!r} (torques are sent in per mille of it)")
        return out

    def make(self, name: str, settings: Any, params: dict[str, Any], *, realtime: bool, seed: int,
             offset_N_Nm: tuple[float, ...], shared: dict[str, Any]) -> TwinHandle:
        from drivers.cia402.channels import INTERFACE, InProcessBus
        from sim_devices.twins.cia402.twin import Cia402CanTwin

        if "can_channel" not in shared:
            shared["can_channel"] = f"hil-{os.getpid()}-{uuid.uuid4().hex[:12]}"
        channel = shared["can_channel"]
        bus = InProcessBus(channel=channel, receive_own_messages=False)
        tw = Cia402CanTwin(bus, node_id=settings.node_id, **params)
        h = TwinHandle(name, self.kind, tw, f"can://{INTERFACE}/{channel}?node={settings.node_id}", closers=[tw.close],
                       kinder=self)
        if realtime:
            if "slcan" not in shared:  # one adapter for the bus, serviced by the first twin's handle
                from sim_devices.transports.slcan_adapter import SlcanAdapter

                adapter = SlcanAdapter(InProcessBus(channel=channel, receive_own_messages=False),
                                       bitrate=CAN_BITRATE)
                shared["slcan"] = adapter
                h.service = adapter.service
                h.closers.insert(0, adapter.close)
            h.endpoint = f"can://slcan{shared['slcan'].port_path}?node={settings.node_id}&bitrate={CAN_BITRATE}"
        return h

    def alone_settings(self, settings_cls: type) -> Any:
        d = _defaults()
        return settings_cls(counts_per_m=counts_per_m({}), rated_torque_Nm=d["rated_torque_Nm"],
                            max_torque_Nm=d["rated_torque_Nm"])

    def step_alone(self, twin: Any, t_s: float) -> None:
        twin.advance_to(t_s, 0.0)

    def fire_own(self, twin: Any, fault: str, arg: int | None) -> None:
        if fault == "heartbeat_lost":
            twin.sim_stop_heartbeat(True)
        else:
            super().fire_own(twin, fault, arg)

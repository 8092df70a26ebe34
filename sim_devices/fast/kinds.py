"""The fast twins by device kind: what a world makes instead of its wire twins under ``--twins fast``.

``make_fast_twin`` has ``sim_devices.twins.base.make_twin``'s signature and returns the same
``TwinHandle``, so a world (``sim_devices.worlds.base.WorldBase``) steps a fast twin exactly as it
steps the wire one: a sensor through its kind's ``sense``, a drive through the names its world
uses (a CSP drive's ``position_actual_m``, ``cycle``, ``position_demand_m``). The handle's
endpoint is the model itself: the runtime's fast device (``hil.runtime.fast_devices``) reads and
writes it directly.

Decisions taken here:

* A fast twin fires no faults (``fire`` raises): the faults are the wire's (lost frames, a
  disconnected slave, line noise); the runtime refuses ``--twins fast`` with faults before a world
  is built, so this is only reached by a caller that skipped that check.
* The wire twins' own parameters (``twins.<device>``: an EtherCAT drive's ``pdo_mapping``) are
  checked by the plant as always and then not used: a fast twin has no process image to map.
* Kinds without a fast model yet (``jr3``, ``cia402``) are refused, naming the kinds there are:
  their wire twins carry dynamics of their own (the CiA 402 twin's DC motor and its current loop,
  the JR3's 8 kHz filter cascade), which a fast model must reproduce before it stands in for them.
  So are settings a fast model does not cover (``fast_refusals``: an amplifier in open loop).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from sim_devices.twins.base import TwinHandle, TwinKind


class _FastKind(TwinKind):
    """What the fast kinds share: no twin parameters beyond the wire twin's, no faults."""

    def fire(self, twin: Any, fault: str, arg: int | None) -> None:
        raise NotImplementedError(f"a fast {self.kind} twin fires no faults ({fault!r}): run with --twins wire")

    def refusal(self, settings: Any) -> str | None:
        """Why a device with these driver settings has no fast twin, or None (they all have one by default)."""
        return None


class Kwr75FastKind(_FastKind):
    """A KWR75 sampled by the world (``sim_devices.fast.ft.FastKwr75``)."""

    kind = "kwr75"
    sensor = True

    def make(self, name: str, settings: Any, params: dict[str, Any], *, realtime: bool, seed: int,
             offset_N_Nm: tuple[float, ...], shared: dict[str, Any]) -> TwinHandle:
        from sim_devices.fast.ft import FastKwr75

        model = FastKwr75(offset_N_Nm, getattr(settings, "model", "B"))
        return TwinHandle(name, self.kind, model, model, kinder=self)

    def sense(self, twin: Any, t_s: float, wrench: Sequence[float], *, publish: bool) -> None:
        twin.sense(wrench)


class CspFastKind(_FastKind):
    """A CSP drive the world's axis follows (``sim_devices.fast.csp.FastCspDrive``)."""

    kind = "ethercat"

    def make(self, name: str, settings: Any, params: dict[str, Any], *, realtime: bool, seed: int,
             offset_N_Nm: tuple[float, ...], shared: dict[str, Any]) -> TwinHandle:
        from sim_devices.fast.csp import FastCspDrive

        model = FastCspDrive(settings.counts_per_m)
        return TwinHandle(name, self.kind, model, model, kinder=self)


class DaqmxFastKind(_FastKind):
    """An NI DAQ whose board the world writes (``sim_devices.fast.daq.FastDaq``)."""

    kind = "daqmx"
    sensor = True

    def make(self, name: str, settings: Any, params: dict[str, Any], *, realtime: bool, seed: int,
             offset_N_Nm: tuple[float, ...], shared: dict[str, Any]) -> TwinHandle:
        from sim_devices.fast.daq import FastDaq

        model = FastDaq(settings)
        return TwinHandle(name, self.kind, model, model, kinder=self)

    def sense(self, twin: Any, t_s: float, wrench: Sequence[float], *, publish: bool) -> None:
        s = twin.settings  # as the wire kind: the wrench's force x on the probe's input
        twin.board.set_ai(s.ai_force_channel, (float(wrench[0]) - s.ai_force_offset_N) / s.ai_force_N_per_V)


class PiezoJenaFastKind(_FastKind):
    """A piezo amplifier channel the world's stage follows (``sim_devices.fast.piezo.FastPiezoAmp``)."""

    kind = "piezojena"

    def make(self, name: str, settings: Any, params: dict[str, Any], *, realtime: bool, seed: int,
             offset_N_Nm: tuple[float, ...], shared: dict[str, Any]) -> TwinHandle:
        from sim_devices.fast.piezo import FastPiezoAmp

        model = FastPiezoAmp(settings)
        return TwinHandle(name, self.kind, model, model, kinder=self)

    def refusal(self, settings: Any) -> str | None:
        from sim_devices.fast.piezo import supported

        return supported(settings)


#: kind -> its fast twin's kind
FAST_KINDS: dict[str, type[_FastKind]] = {"kwr75": Kwr75FastKind, "ethercat": CspFastKind, "daqmx": DaqmxFastKind,
                                          "piezojena": PiezoJenaFastKind}


def fast_refusals(devices: Mapping[str, tuple[str, Any]]) -> list[str]:
    """Why each device of ``devices`` (name -> (kind, driver settings)) has no fast twin, one text each."""
    out = []
    for n, (k, settings) in devices.items():
        if k not in FAST_KINDS:
            out.append(f"{n} ({k}): no fast twin for this kind")
        elif (why := FAST_KINDS[k]().refusal(settings)) is not None:
            out.append(f"{n} ({k}): {why}")
    return out


def make_fast_twin(name: str, kind: str, settings: Any, params: Mapping[str, Any], *, realtime: bool, seed: int,
                   offset_N_Nm: tuple[float, ...] = (0.0,) * 6, shared: dict[str, Any] | None = None) -> TwinHandle:
    """The fast twin of one device (``sim_devices.twins.base.make_twin``'s arguments).

    Raises:
        ValueError: a real-time world (fast twins are lockstep only), or a kind without a fast twin.
    """
    if realtime:
        raise ValueError("twins = 'fast': expected a lockstep run (a real-time run exercises the wire twins)")
    if kind not in FAST_KINDS:
        raise ValueError(f"devices.{name}.kind = {kind!r}: expected a kind with a fast twin "
                         f"({', '.join(FAST_KINDS)}) for --twins fast; run this rig with --twins wire")
    return FAST_KINDS[kind]().make(name, settings, dict(params), realtime=False, seed=seed,
                                   offset_N_Nm=offset_N_Nm, shared={} if shared is None else shared)

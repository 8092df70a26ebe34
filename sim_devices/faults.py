"""Faults the simulated world can fire at its twins: the catalogue, the ``DEVICE:FAULT[=ARG]@S``
syntax and the schedule that fires them.

Every entry of the catalogue (each twin kind's ``faults``) drives one ``sim_`` control of a twin, so a rehearsed fault reaches
the runtime the way the real one would: through the wire protocol. Times are simulated-world
time in seconds (as the scenario's ``faults`` table), which starts when the world does.

Decisions taken here:

* ARG is an integer (decimal or ``0x`` hex): an EMCY/0x603F code for ``axis:fault``, a count of
  frames for ``ft:drop``, ``ft:corrupt`` and ``ft:garbage``. Faults without an argument refuse one,
  so a typo such as ``axis:quick_stop=1`` is an error, not a silently ignored value.
* A schedule fires each entry once, at the first device step whose time is at or after its time.
* ``FaultSchedule.step`` calls ``each_step`` only on the twins whose kind overrides
  ``TwinKind.each_step`` (the base one does nothing), found once per twins mapping and again when
  its size changes: the other calls did nothing, twice per world step (issue 18, lockstep speed).
  A world fills its twins once, before its first step, and never swaps one for another.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from collections.abc import Mapping
from typing import Any

def catalogue() -> dict[tuple[str, str], tuple[str, int | None, str]]:
    """(device kind, fault) -> (argument: "none" | "count" | "code", default argument, what it does),
    from every twin kind's ``faults`` (``sim_devices.twins.base``). A fault spec names a device of the
    rig; the device's kind decides which faults it has."""
    if not _CATALOGUE:
        from sim_devices.twins.base import kind_class, twin_kinds

        for kind in twin_kinds():
            for fault, entry in kind_class(kind).faults.items():
                _CATALOGUE[(kind, fault)] = entry
    return _CATALOGUE


_CATALOGUE: dict[tuple[str, str], tuple[str, int | None, str]] = {}


def _arg_kinds() -> dict[str, tuple[str, int | None]]:
    """fault -> its argument's kind and default (the same for every kind that has the fault)."""
    return {fault: entry[:2] for (_kind, fault), entry in catalogue().items()}


def faults_for(devices: dict[str, str]) -> list[tuple[str, str]]:
    """``(device, fault)`` for every fault the devices (name -> kind) of a rig have, in order."""
    return [(name, fault) for name, kind in devices.items() for (k, fault) in catalogue() if k == kind]


def check_devices(specs: tuple["FaultSpec", ...], devices: dict[str, str]) -> None:
    """Every spec names a device of the rig (name -> kind) whose kind has that fault.

    Raises:
        ValueError: naming the spec and what the rig has.
    """
    for spec in specs:
        kind = devices.get(spec.device)
        if kind is None:
            raise ValueError(f"fault {spec.text!r}: no device {spec.device!r} in this rig; expected one of "
                             f"{', '.join(devices)}")
        if (kind, spec.fault) not in catalogue():
            have = ", ".join(f for k, f in catalogue() if k == kind)
            raise ValueError(f"fault {spec.text!r}: a {kind} has no fault {spec.fault!r}; expected one of {have}")


_SPEC_RE = re.compile(r"^(?P<device>[A-Za-z0-9_-]+):(?P<fault>[a-z_]+)(?:=(?P<arg>[^@]*))?@(?P<t>[^@]+)$")
SPEC_FORM = "DEVICE:FAULT[=ARG]@SECONDS, e.g. axis:quick_stop@2.5 or axis:fault=0x2310@3 (DEVICE: a device of the rig)"


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """One fault to fire at world time ``t_s``."""

    t_s: float
    device: str
    fault: str
    arg: int | None = None

    @property
    def text(self) -> str:
        """The spec as ``hil run --fault`` takes it."""
        arg = "" if self.arg is None else f"={self.arg:#x}" if self.fault == "fault" else f"={self.arg}"
        return f"{self.device}:{self.fault}{arg}@{self.t_s:g}"


def catalogue_lines(devices: dict[str, str] | None = None) -> list[str]:
    """``DEVICE:FAULT[=ARG]  what it does``, one line per fault of the rig's devices (name ->
    kind), or per kind when no rig is given (for ``hil faults``)."""
    out = []
    pairs = faults_for(devices) if devices is not None else list(catalogue())
    kinds = devices or {k: k for k, _f in catalogue()}
    for device, fault in pairs:
        kind, _default, what = catalogue()[(kinds[device], fault)]
        name = f"{device}:{fault}" + ("" if kind == "none" else "=ARG")
        out.append(f"{name:<26} {what}")
    return out


def catalogue_entries(devices: dict[str, str]) -> list[dict[str, object]]:
    """The rig's faults (device name -> kind) as JSON-able objects: ``device``, ``fault``,
    ``takes_arg`` and ``what`` (``hil faults --json``)."""
    out: list[dict[str, object]] = []
    for device, fault in faults_for(devices):
        kind, _default, what = catalogue()[(devices[device], fault)]
        out.append({"device": device, "fault": fault, "takes_arg": kind != "none", "what": what})
    return out


def _int(text: str) -> int:
    return int(text, 0)


def parse_fault(text: str) -> FaultSpec:
    """Parse ``DEVICE:FAULT[=ARG]@SECONDS``.

    Raises:
        ValueError: naming what is wrong, the expected form, and the known faults.
    """
    if not isinstance(text, str):
        raise ValueError(f"fault {text!r}: expected a string {SPEC_FORM}")
    m = _SPEC_RE.match(text.strip())
    if m is None:
        raise ValueError(f"fault {text!r}: expected {SPEC_FORM}")
    try:
        t = float(m["t"])
    except ValueError:
        raise ValueError(f"fault {text!r}: time {m['t']!r} is not a number of seconds; expected {SPEC_FORM}") from None
    return make_fault(m["device"], m["fault"], m["arg"], t, where=f"fault {text!r}")


def make_fault(device: str, fault: str, arg: Any, t_s: float, *, where: str) -> FaultSpec:
    """Check one fault against the catalogue; ``arg`` is None, an int or its text.

    Raises:
        ValueError: an unknown fault (the known ones listed), a bad argument or time.
    """
    entry = _arg_kinds().get(fault)
    if entry is None:
        known = ", ".join(sorted(_arg_kinds()))
        raise ValueError(f"{where}: no fault {device}:{fault}; expected one of the faults {known} (which a device has "
                         f"depends on its kind: hil faults RIG lists them)")
    if not (math.isfinite(t_s) and 0.0 <= t_s <= 1.0e6):
        raise ValueError(f"{where}: time {t_s!r}: expected seconds of world time in [0, 1e6]")
    kind, default = entry
    if kind == "none":
        if arg not in (None, ""):
            raise ValueError(f"{where}: {device}:{fault} takes no argument (got {arg!r})")
        return FaultSpec(float(t_s), device, fault, None)
    value: int | None
    if arg is None or arg == "":
        value = default
    elif isinstance(arg, bool):
        value = None
    elif isinstance(arg, int):
        value = arg
    else:
        try:
            value = _int(str(arg))
        except ValueError:
            value = None
    lo, hi = (1, 0xFFFF) if kind == "code" else (1, 10_000_000)
    if value is None or not lo <= value <= hi:
        what = "a CiA 402 error code in [0x0001, 0xFFFF]" if kind == "code" else f"a count in [{lo}, {hi}]"
        raise ValueError(f"{where}: argument {arg!r} of {device}:{fault}: expected {what}")
    return FaultSpec(float(t_s), device, fault, value)


class FaultSchedule:
    """Fires scheduled faults at the world's twins as world time passes.

    Args:
        specs: the faults, in any order.
    """

    def __init__(self, specs: tuple[FaultSpec, ...]) -> None:
        self._pending = sorted(specs, key=lambda s: s.t_s)
        self.fired: list[tuple[float, FaultSpec]] = []
        self._for: Mapping[str, Any] | None = None  # the twins mapping _each was found for, at its size _n
        self._n = 0
        self._each: tuple[tuple[Any, Any], ...] = ()  # (kinder.each_step, twin) that do something

    def step(self, t_s: float, twins: Mapping[str, Any]) -> None:
        """Fire every fault due at or before ``t_s``; called once per device step, before the twins
        run their own step.

        Args:
            t_s: world time, s.
            twins: device name -> its ``sim_devices.twins.base.TwinHandle``.
        """
        while self._pending and self._pending[0].t_s <= t_s + 1e-12:
            spec = self._pending.pop(0)
            h = twins[spec.device]
            h.kinder.fire(h.twin, spec.fault, spec.arg)
            self.fired.append((t_s, spec))
        if twins is not self._for or len(twins) != self._n:
            self._each, self._for, self._n = _stepping(twins), twins, len(twins)
        for each_step, twin in self._each:
            each_step(twin)


def _stepping(twins: Mapping[str, Any]) -> tuple[tuple[Any, Any], ...]:
    """(bound ``each_step``, twin) of the twins whose kind overrides ``TwinKind.each_step``, in order."""
    from sim_devices.twins.base import TwinKind

    noop = TwinKind.each_step
    return tuple((h.kinder.each_step, h.twin) for h in twins.values() if type(h.kinder).each_step is not noop)

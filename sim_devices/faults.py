"""Faults the simulated world can fire at its twins: the catalogue, the ``DEVICE:FAULT[=ARG]@S``
syntax and the schedule that fires them.

Every entry of ``CATALOGUE`` drives one ``sim_`` control of a twin, so a rehearsed fault reaches
the runtime the way the real one would: through the wire protocol. Times are simulated-world
time in seconds (as the scenario's ``faults`` table), which starts when the world does.

Decisions taken here:

* ARG is an integer (decimal or ``0x`` hex): an EMCY/0x603F code for ``axis:fault``, a count of
  frames for ``ft:drop``, ``ft:corrupt`` and ``ft:garbage``. Faults without an argument refuse one,
  so a typo such as ``axis:quick_stop=1`` is an error, not a silently ignored value.
* A schedule fires each entry once, at the first device step whose time is at or after its time.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Protocol

#: (device, fault) -> (argument: "none" | "count" | "code", default argument, what it does)
CATALOGUE: dict[tuple[str, str], tuple[str, int | None, str]] = {
    ("ft", "silent"): ("none", None, "the F/T sensor stops sending frames for good"),
    ("ft", "drop"): ("count", 100, "the F/T sensor loses ARG frames (default 100, one per ms)"),
    ("ft", "corrupt"): ("count", 1, "the next ARG F/T frames carry NaN in Fx (default 1)"),
    ("ft", "garbage"): ("count", 64, "ARG bytes of line noise are written into the F/T stream (default 64)"),
    ("axis", "fault"): ("code", 0x2310, "the drive faults with CiA 402 error code ARG (default 0x2310, over-current)"),
    ("axis", "quick_stop"): ("none", None, "the drive's quick-stop input trips (OPERATION ENABLED -> QUICK STOP ACTIVE)"),
    ("axis", "enable_dropped"): ("none", None, "the drive's enable (STO) drops: SWITCH ON DISABLED, no fault"),
    ("axis", "following_error"): ("none", None, "the drive sets its following-error bit (13) without faulting"),
    ("axis", "internal_limit"): ("none", None, "the drive sets its internal-limit bit (11): it clamps the command"),
    ("axis", "disconnect"): ("none", None, "the drive falls off the EtherCAT line (working counter drops)"),
}

_SPEC_RE = re.compile(r"^(?P<device>[a-z_]+):(?P<fault>[a-z_]+)(?:=(?P<arg>[^@]*))?@(?P<t>[^@]+)$")
SPEC_FORM = "DEVICE:FAULT[=ARG]@SECONDS, e.g. axis:quick_stop@2.5 or axis:fault=0x2310@3"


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


def catalogue_lines() -> list[str]:
    """``DEVICE:FAULT[=ARG]  what it does``, one line per fault (for ``hil faults``)."""
    out = []
    for (device, fault), (kind, _default, what) in CATALOGUE.items():
        name = f"{device}:{fault}" + ("" if kind == "none" else "=ARG")
        out.append(f"{name:<26} {what}")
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
    entry = CATALOGUE.get((device, fault))
    if entry is None:
        known = ", ".join(f"{d}:{f}" for d, f in CATALOGUE)
        raise ValueError(f"{where}: no fault {device}:{fault}; expected one of {known}")
    if not (math.isfinite(t_s) and 0.0 <= t_s <= 1.0e6):
        raise ValueError(f"{where}: time {t_s!r}: expected seconds of world time in [0, 1e6]")
    kind, default, _what = entry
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


class _FtTwin(Protocol):
    def sim_drop_frames(self, n: int) -> None: ...
    def sim_corrupt_next_frame(self) -> None: ...
    def sim_inject(self, raw: bytes) -> None: ...


class FaultSchedule:
    """Fires scheduled faults at the world's twins as world time passes.

    Args:
        specs: the faults, in any order.
    """

    def __init__(self, specs: tuple[FaultSpec, ...]) -> None:
        self._pending = sorted(specs, key=lambda s: s.t_s)
        self.fired: list[tuple[float, FaultSpec]] = []
        self._corrupt_left = 0

    def step(self, t_s: float, ft: Any, slave: Any) -> None:
        """Fire every fault due at or before ``t_s``; called once per device step, before the twins
        run their own step."""
        while self._pending and self._pending[0].t_s <= t_s + 1e-12:
            spec = self._pending.pop(0)
            self._fire(spec, ft, slave)
            self.fired.append((t_s, spec))
        if self._corrupt_left:
            self._corrupt_left -= 1
            ft.sim_corrupt_next_frame()

    def _fire(self, spec: FaultSpec, ft: Any, slave: Any) -> None:
        name = (spec.device, spec.fault)
        if name == ("ft", "silent"):
            ft.sim_drop_frames(2**62)
        elif name == ("ft", "drop"):
            ft.sim_drop_frames(int(spec.arg or 0))
        elif name == ("ft", "corrupt"):
            self._corrupt_left += int(spec.arg or 0)
        elif name == ("ft", "garbage"):
            # deterministic line noise free of the frame codes 0x48/0x49, so it never forms a frame
            noise = bytes(b if b not in (0x48, 0x49) else 0x01 for b in ((i * 37 + 11) % 256 for i in range(int(spec.arg or 0))))
            ft.sim_inject(noise)
        elif name == ("axis", "fault"):
            slave.sim_inject_fault(int(spec.arg or 0x2310))
        elif name == ("axis", "quick_stop"):
            slave.sim_quick_stop()
        elif name == ("axis", "enable_dropped"):
            slave.sim_drop_enable()
        elif name == ("axis", "following_error"):
            slave.sim_following_error(True)
        elif name == ("axis", "internal_limit"):
            slave.sim_internal_limit(True)
        elif name == ("axis", "disconnect"):
            slave.sim_disconnect()
        else:  # pragma: no cover - CATALOGUE and this table are kept together
            raise AssertionError(f"fault {name} has no action")

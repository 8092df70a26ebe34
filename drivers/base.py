"""The device template every driver kind follows (docs/architecture.md, "Rigs").

A device kind declares what it offers and how it is configured; the runtime only ever talks to
this interface, never to a concrete class (``drivers.registry`` maps a kind to its class):

- ``kind``: the registry name (``"jr3"``, ``"cia402"``, ...);
- ``state_interfaces``: the names it reads (``force.x`` ... ``torque.z``, ``position``,
  ``velocity``, ``current``), SI units;
- ``command_interfaces``: the names it takes (``position`` m, ``torque`` N·m, ``voltage`` V);
- ``Settings``: a frozen dataclass of its config keys. Each field carries its unit and range in
  ``metadata`` (``unit``, ``range``) so the config reads and checks any kind's table the same
  way; ``__post_init__`` checks what the ranges cannot say;
- one lifecycle: ``open`` (from its URL), ``activate(wait_cycle)`` (a CiA 402 walk to
  OPERATION ENABLED, a sensor's start), ``read(now_s)`` once per tick, ``write(values)`` once per
  tick, ``deactivate(wait_cycle)`` (never raises: it returns the problems it met), ``close()``
  (idempotent).

The template does the error wrapping once, as python-can's ``BusABC`` does: whatever a
subclass's ``_activate`` / ``_read`` / ``_write`` raises that is not a ``DeviceError`` comes out
as a ``DeviceError`` naming the device and the exception, so the loop has one kind of error to
turn into a fault.

Decisions taken here:

* ``read`` returns a ``Reading`` (values by interface name, plus ``fresh``, ``problem`` and
  ``obeys``) rather than raising for a device that is alive but unwell: a drive that left
  OPERATION ENABLED, a sensor reporting saturation. The supervisor judges a problem; only a
  device that cannot be read at all raises.
* ``write`` takes only names from ``command_interfaces``; an unknown name is a ``ValueError``
  (a wiring bug of the rig, not a device failure).
* ``read`` and ``write`` do ``_wrap``'s error wrapping inline (the same messages): they run once
  a tick for every device, and at 10 kHz (seed 003) a call frame per device and tick is a
  measurable part of the tick (issue 18). The other lifecycle calls keep ``_wrap``.
"""
from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from drivers.errors import DeviceError

#: the state interface names a device may declare (SI units: N, N·m, m, m/s, A)
STATE_INTERFACES = ("force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z",
                    "position", "velocity", "current")
#: the command interface names a device may declare (m, N·m, V)
COMMAND_INTERFACES = ("position", "torque", "voltage")

WaitCycle = Callable[[], None]


@dataclass(frozen=True, slots=True)
class AxisLimits:
    """Limits a drive keeps to by itself (written at bring-up where the kind can store them), so
    they hold even when the runtime is dead or wrong.

    Attributes:
        position_min_m: lowest position, m (CiA 402 0x607D:1).
        position_max_m: highest position, m (0x607D:2).
        max_speed_m_per_s: largest speed, m/s (0x6080).
        max_torque_permille: largest torque, per mille of rated (0x6072), or None to leave it.
    """

    position_min_m: float
    position_max_m: float
    max_speed_m_per_s: float
    max_torque_permille: int | None = None


@dataclass(slots=True)
class Reading:
    """One tick's reading of a device.

    Attributes:
        values: state interface name -> value in SI units (NaN for a value not available).
        fresh: the device delivered new data for this tick (not a repeat of the last).
        problem: why the device can no longer be trusted, or None while it is healthy.
        obeys: the device still takes commands (False: send it nothing more).
    """

    values: dict[str, float]
    fresh: bool = True
    problem: str | None = None
    obeys: bool = True


def setting(default: Any, *, unit: str = "", lo: float | None = None, hi: float | None = None,
            choices: tuple[Any, ...] | None = None, doc: str = "") -> Any:
    """A ``Settings`` field with its unit, range or choices, read by the config generically."""
    meta = {"unit": unit, "range": (lo, hi), "choices": choices, "doc": doc}
    return field(default=default, metadata=meta)


def check_settings(settings: Any) -> None:
    """Check every field of a ``Settings`` dataclass against its metadata.

    Raises:
        ValueError: ``<field> = <value>: expected ...`` for the first field out of its range.
    """
    for f in dataclasses.fields(settings):
        v = getattr(settings, f.name)
        meta = f.metadata
        choices = meta.get("choices")
        if choices is not None:
            if v not in choices:
                raise ValueError(f"{f.name} = {v!r}: expected one of {', '.join(map(repr, choices))}")
            continue
        lo, hi = meta.get("range", (None, None))
        if lo is None and hi is None:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{f.name} = {v!r}: expected a finite number")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            unit = f" {meta['unit']}" if meta.get("unit") else ""
            raise ValueError(f"{f.name} = {v!r}: expected a value in [{lo}, {hi}]{unit}")


class Device(ABC):
    """Base of every device kind. Subclasses implement the underscored methods."""

    kind: ClassVar[str] = ""
    #: what ``hil probe`` calls it
    title: ClassVar[str] = ""
    #: the URL schemes of its hardware endpoints (``drivers.registry.kind_for_url``)
    url_schemes: ClassVar[tuple[str, ...]] = ()
    #: its hardware URLs' forms, for messages (``hil probe`` lists them)
    url_forms: ClassVar[tuple[str, ...]] = ()
    state_interfaces: ClassVar[tuple[str, ...]] = ()
    command_interfaces: ClassVar[tuple[str, ...]] = ()
    #: set by ``open`` before ``activate``: reset a drive found in FAULT at bring-up
    reset_faults: bool = False
    #: set by ``open`` before ``activate``: limits the drive keeps to by itself (kinds that can)
    limits: AxisLimits | None = None

    @dataclass(frozen=True)
    class Settings:
        """No settings: a kind with settings defines its own frozen dataclass (see ``setting``)."""

    def __init__(self, name: str, settings: Any = None) -> None:
        """Args:
            name: the device's name in the rig (``[devices.<name>]``), used in every error.
            settings: an instance of ``type(self).Settings`` (its defaults when None).
        """
        self.name = name
        self.settings = settings if settings is not None else type(self).Settings()
        check_settings(self.settings)
        self._closed = False
        self._active = False

    @classmethod
    def active_command_interfaces(cls, settings: Any) -> tuple[str, ...]:
        """The command interfaces a device with these settings takes (a drive in CSP takes no
        torque): the rig config checks an axis's binding against them. All of them by default."""
        return cls.command_interfaces

    @classmethod
    def min_period_s(cls, settings: Any) -> float:
        """The shortest loop period this device keeps up with when it is commanded every tick, s
        (a serial line's bytes per cycle); 0 when the transport is not the bound. The rig config
        refuses a faster rate for the force axis's command device."""
        return 0.0

    @classmethod
    def position_range_m(cls, settings: Any) -> tuple[float, float] | None:
        """The positions this device can be commanded to with these settings, m (a stage's travel,
        an analog output's span), or None where the kind cannot say. The rig config requires the
        workspace inside it, so the supervisor's clamp refuses a command beyond it before it is sent."""
        return None

    # -- opening -----------------------------------------------------------------------------------
    @classmethod
    def check_url(cls, url: str) -> None:
        """Check a hardware URL's form without opening anything.

        The kind's module-level ``parse_url`` decides (each driver package has one); a kind
        without one accepts any URL here and finds out when it opens it.

        Raises:
            ValueError: naming what is wrong and the expected form.
        """
        import sys

        parse = getattr(sys.modules[cls.__module__], "parse_url", None)
        if parse is not None:
            parse(url)

    @classmethod
    def open(cls, name: str, endpoint: Any, settings: Any = None, *, reset_faults: bool = False,
             limits: AxisLimits | None = None) -> Device:
        """Open a device of this kind on ``endpoint``.

        Args:
            name: The device's name in the rig.
            endpoint: A URL (hardware, or a twin's real-time endpoint such as a pty path) opened by
                the kind's ``from_url``, or a transport object (a twin's lockstep endpoint) given
                to its ``from_transport``.
            settings: An instance of ``cls.Settings``.
            reset_faults: Reset a drive found in FAULT at bring-up.
            limits: Limits the drive keeps to by itself, where the kind can store them.

        Raises:
            DeviceError: the transport cannot be opened.
            ValueError: a malformed URL or a setting out of range.
        """
        opener = getattr(cls, "from_url" if isinstance(endpoint, str) else "from_transport", None)
        if opener is None:
            raise TypeError(f"device kind {cls.kind!r} cannot be opened on {type(endpoint).__name__}")
        dev: Device = opener(name, endpoint, settings)
        dev.reset_faults = reset_faults
        dev.limits = limits
        return dev

    # -- the lifecycle the runtime calls ---------------------------------------------------------
    def activate(self, wait_cycle: WaitCycle) -> None:
        """Bring the device to where it delivers data and takes commands.

        Raises:
            DeviceError: naming the device.
        """
        if self._closed:
            raise DeviceError("activate() after close()", device=self.name)
        # active from the attempt on: a bring-up that failed half way is walked down by deactivate
        self._active = True
        self._wrap("activate", self._activate, wait_cycle)

    def read(self, now_s: float) -> Reading:
        """This tick's reading (non-blocking).

        Raises:
            DeviceError: the device cannot be read at all.
        """
        # ``_wrap`` inlined: one call frame less on every device's per-tick read (issue 18)
        try:
            return self._read(now_s)
        except DeviceError:
            raise
        except Exception as err:  # noqa: BLE001 - one error type for the loop, naming the device
            raise DeviceError(f"read: {type(err).__name__}: {err}", device=self.name) from err

    def write(self, values: Mapping[str, float]) -> None:
        """This tick's commands, by command interface name (non-blocking).

        Raises:
            ValueError: a name this kind does not take.
            DeviceError: the device cannot be written.
        """
        names = self.command_interfaces
        for k in values:
            if k not in names:
                raise ValueError(f"{self.name}: no command interface {k!r}: a {self.kind} takes "
                                 f"{', '.join(names) or 'no commands'}")
        try:  # ``_wrap`` inlined, as in ``read``
            self._write(values)
        except DeviceError:
            raise
        except Exception as err:  # noqa: BLE001
            raise DeviceError(f"write: {type(err).__name__}: {err}", device=self.name) from err

    def deactivate(self, wait_cycle: WaitCycle) -> tuple[DeviceError, ...]:
        """Bring the device to rest (a drive disabled, a sensor stopped). Never raises.

        Returns:
            The problems met on the way (empty when all went well).
        """
        if self._closed or not self._active:
            return ()
        self._active = False
        try:
            return tuple(self._deactivate(wait_cycle))
        except DeviceError as err:
            return (err,)
        except Exception as err:  # noqa: BLE001 - deactivate reports, it never raises
            return (DeviceError(f"deactivate: {type(err).__name__}: {err}", device=self.name),)

    def quick_stop(self) -> None:
        """From the next ``write`` on, have the drive stop itself (CiA 402 quick stop).

        Raises:
            NotImplementedError: the kind has no quick stop (the runtime then retracts instead).
        """
        raise NotImplementedError(f"a {self.kind} has no quick stop")

    def close(self) -> None:
        """Release the transport. Idempotent; never raises."""
        if self._closed:
            return
        self._closed = True
        try:
            self._close()
        except Exception:  # noqa: BLE001 - closing must go on; nothing is left to report it to
            pass

    # -- what a kind implements ------------------------------------------------------------------
    @abstractmethod
    def _activate(self, wait_cycle: WaitCycle) -> None: ...

    @abstractmethod
    def _read(self, now_s: float) -> Reading: ...

    def _write(self, values: Mapping[str, float]) -> None:
        """Kinds with command interfaces override this."""

    def _deactivate(self, wait_cycle: WaitCycle) -> list[DeviceError]:
        return []

    def _close(self) -> None:
        """Release the transport."""

    def _wrap(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except DeviceError:
            raise
        except Exception as err:  # noqa: BLE001 - one error type for the loop, naming the device
            raise DeviceError(f"{what}: {type(err).__name__}: {err}", device=self.name) from err

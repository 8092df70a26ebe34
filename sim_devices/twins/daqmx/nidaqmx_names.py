"""The names of ``nidaqmx.constants`` and ``nidaqmx.errors`` that the DAQ's twin offers.

With the nidaqmx package installed (``pip install '.[daqmx]'``; the test extra has it too) these
ARE nidaqmx's: its enums, ``READ_ALL_AVAILABLE``, ``WAIT_INFINITELY`` and ``errors.DaqError``,
so code written against nidaqmx compares the twin's constants and catches the twin's errors as
it would the library's. Without it, stand-ins with nidaqmx's names, values and signatures
(``DaqError(message, error_code, task_name='')`` with ``error_code`` and ``error_type``).
``SOURCE`` says which ("nidaqmx" or "twin").

Decisions taken here:

* nidaqmx's import (about 0.4 s, numpy aside) is paid when the twin is imported: only rigs with a
  ``daqmx`` device import it.
* The stand-in ``DAQmxErrors`` holds the codes ``drivers.daqmx.protocol`` names, plus ``UNKNOWN``
  (-1) for every other code, as nidaqmx's ``error_type`` does for a code it does not know.
"""
from __future__ import annotations

import enum
from typing import Any

from drivers.daqmx import protocol as _ch

__all__ = ["AcquisitionType", "DAQmxErrors", "DaqError", "Edge", "READ_ALL_AVAILABLE", "SOURCE", "TaskMode",
           "TerminalConfiguration", "TriggerType", "VoltageUnits", "WAIT_INFINITELY", "constants", "errors"]

try:
    import nidaqmx.constants as constants
    import nidaqmx.errors as errors
    from nidaqmx.constants import (
        READ_ALL_AVAILABLE,
        WAIT_INFINITELY,
        AcquisitionType,
        Edge,
        TaskMode,
        TerminalConfiguration,
        TriggerType,
        VoltageUnits,
    )
    from nidaqmx.error_codes import DAQmxErrors
    from nidaqmx.errors import DaqError

    SOURCE = "nidaqmx"
except ImportError:
    from types import SimpleNamespace

    SOURCE = "twin"
    READ_ALL_AVAILABLE = -1
    WAIT_INFINITELY = -1.0

    class AcquisitionType(enum.Enum):  # type: ignore[no-redef]
        """``nidaqmx.constants.AcquisitionType``."""

        FINITE = 10178
        CONTINUOUS = 10123
        HW_TIMED_SINGLE_POINT = 12522

    class TerminalConfiguration(enum.Enum):  # type: ignore[no-redef]
        """``nidaqmx.constants.TerminalConfiguration``."""

        RSE = 10083
        NRSE = 10078
        DIFF = 10106
        PSEUDO_DIFF = 12529
        DEFAULT = -1

    class Edge(enum.Enum):  # type: ignore[no-redef]
        """``nidaqmx.constants.Edge``."""

        RISING = 10280
        FALLING = 10171

    class VoltageUnits(enum.Enum):  # type: ignore[no-redef]
        """``nidaqmx.constants.VoltageUnits``."""

        VOLTS = 10348
        FROM_CUSTOM_SCALE = 10065
        FROM_TEDS = 12516

    class TaskMode(enum.Enum):  # type: ignore[no-redef]
        """``nidaqmx.constants.TaskMode``: the actions of ``Task.control``."""

        TASK_START = 0
        TASK_STOP = 1
        TASK_VERIFY = 2
        TASK_COMMIT = 3
        TASK_RESERVE = 4
        TASK_UNRESERVE = 5
        TASK_ABORT = 6

    class TriggerType(enum.Enum):  # type: ignore[no-redef]
        """``nidaqmx.constants.TriggerType`` (the start trigger's kinds the twin knows)."""

        DIGITAL_EDGE = 10150
        NONE = 10230
        SOFTWARE = 10292

    DAQmxErrors = enum.IntEnum("DAQmxErrors", {name: code for code, (name, _) in _ch.CODES.items()})  # type: ignore[misc]

    class DaqError(Exception):  # type: ignore[no-redef]
        """``nidaqmx.errors.DaqError``: ``DaqError(message, error_code, task_name='')``."""

        def __init__(self, message: str, error_code: int, task_name: str = "") -> None:
            self._error_code = int(error_code)
            try:
                self._error_type: Any = DAQmxErrors(self._error_code)
            except ValueError:
                self._error_type = DAQmxErrors.UNKNOWN
            if task_name:
                message = f"{message}\n\nTask Name: {task_name}"
            if str(self._error_code) not in message:
                message = f"{message}\n\nStatus Code: {self._error_code}"
            super().__init__(message)

        @property
        def error_code(self) -> int:
            """The DAQmx error code."""
            return self._error_code

        @property
        def error_type(self) -> Any:
            """The code's ``DAQmxErrors`` member (``UNKNOWN`` for a code the twin does not name)."""
            return self._error_type

    constants = SimpleNamespace(READ_ALL_AVAILABLE=READ_ALL_AVAILABLE, WAIT_INFINITELY=WAIT_INFINITELY,
                                AcquisitionType=AcquisitionType, TerminalConfiguration=TerminalConfiguration,
                                Edge=Edge, VoltageUnits=VoltageUnits, TaskMode=TaskMode, TriggerType=TriggerType)
    errors = SimpleNamespace(DaqError=DaqError)


def mode_value(mode: Any) -> int:
    """The value of an ``AcquisitionType`` (nidaqmx's or the stand-in's), or the int given."""
    return int(getattr(mode, "value", mode))

"""The KWR75 F/T sensor as a fast twin: the plant's wrench in the sensor's own float32 kgf units, no serial line.

The wire twin (``sim_devices.twins.kwr75.twin``) turns each 1 ms sample into a 28-byte frame of
float32 kgf and kgf·m plus its static offset; the driver parses the bytes, drops a frame that is
not finite or beyond the model's overload, and multiplies by g. This model keeps what changes the
numbers the runtime reads and drops what only the bytes carry.

Kept: the conversion to kgf and kgf·m with the static offset, the float32 rounding of each value
(one ``struct`` pack and unpack, the frame's own encoding), the overload and non-finite drop
(``drivers.kwr75.protocol.overload_limits_kgf``), newest-sample-wins when several samples arrive
between two reads (as the driver keeps the newest frame of its read), ``fresh`` only for a new
sample, and no samples before the sensor is started (the wire twin streams once it has read the
start command).

Dropped: the bytes (framing, resynchronisation after line noise), the pty or pipe buffer and its
overruns, and every fault of the wire twin (``silent``, ``drop``, ``corrupt``, ``garbage``): a fast
run fires no faults (``hil.runtime.fast_devices`` refuses them).

Decisions taken here:

* The conversion is made when the runtime reads, for the samples since its last read, newest
  first, up to the first that the frame could carry: the same sample the driver would keep (the
  newest valid frame of its read), converted once a read instead of once a world step (a 500 Hz
  loop reads every other of the sensor's 1 kHz samples).

* The stream starts when the runtime's device activates (``start``), not one world step later as
  the wire twin's does (it reads the start command at its next step): a sample sooner at
  bring-up, before the drives come up; nothing the loop reads differs.
"""
from __future__ import annotations

import struct
from collections.abc import Sequence

from drivers.kwr75.protocol import KGF_TO_N, overload_limits_kgf

_F32 = struct.Struct("<6f")
#: samples kept for the next read at most (1 s at 1 kHz); a sensor nobody reads keeps the newest
MAX_PENDING = 1000


class FastKwr75:
    """A KWR75 sampled by the world at its step, read by the runtime's fast device.

    Attributes:
        sample: the newest wrench read, N and N·m (Fx Fy Fz Mx My Mz, offset included), None before the first.
        streaming: the sensor was started (``start``) and not stopped.
    """

    def __init__(self, offset_N_Nm: Sequence[float], model: str = "B") -> None:
        """Args:
            offset_N_Nm: the sensor's static offset, N and N·m (six values).
            model: the range model (``drivers.kwr75.protocol.MODEL_RANGES``), for the overload drop.

        Raises:
            ValueError: not six offsets, or an unknown model.
        """
        if len(offset_N_Nm) != 6:
            raise ValueError(f"offset_N_Nm = {tuple(offset_N_Nm)!r}: expected six values (N, N·m)")
        self._offset_kgf = tuple(float(v) / KGF_TO_N for v in offset_N_Nm)
        self._limits_kgf = overload_limits_kgf(model)
        self.sample: tuple[float, ...] | None = None
        self.streaming = False
        self._pending: list[Sequence[float]] = []  # the samples since the last take, oldest first

    def sense(self, wrench_N_Nm: Sequence[float]) -> None:
        """One sensor period's sample of the world's wrench (N, N·m), kept for the next ``take``."""
        if self.streaming:
            pending = self._pending
            if len(pending) >= MAX_PENDING:  # nobody reads (a device given up): keep the newest only
                del pending[: MAX_PENDING // 2]
            pending.append(wrench_N_Nm)

    def _frame(self, wrench_N_Nm: Sequence[float]) -> tuple[float, ...] | None:
        """The wrench as the frame carries it and the driver decodes it, N and N·m; None for no frame."""
        g = KGF_TO_N
        oa, ob, oc, od, oe, of = self._offset_kgf
        a, b, c, d, e, f = wrench_N_Nm
        try:
            kgf = _F32.unpack(_F32.pack(a / g + oa, b / g + ob, c / g + oc, d / g + od, e / g + oe, f / g + of))
        except (OverflowError, struct.error):
            return None  # the wire twin could not encode it either: no frame
        ka, kb, kc, kd, ke, kf = kgf
        la, lb, lc, ld, le, lf = self._limits_kgf
        # NaN too: the driver's parser drops the frame
        if not (abs(ka) <= la and abs(kb) <= lb and abs(kc) <= lc and abs(kd) <= ld and abs(ke) <= le
                and abs(kf) <= lf):
            return None
        return (ka * g, kb * g, kc * g, kd * g, ke * g, kf * g)

    def take(self) -> tuple[tuple[float, ...] | None, bool]:
        """(the newest sample or None, whether a new one arrived since the last take)."""
        pending = self._pending
        if not pending:
            return self.sample, False
        fresh = False
        for w in reversed(pending):
            frame = self._frame(w)
            if frame is not None:
                self.sample, fresh = frame, True
                break
        pending.clear()
        return self.sample, fresh

    def start(self) -> None:
        """The start command: samples from the next world step on."""
        self.streaming = True

    def stop(self) -> None:
        """The stop command: no more samples."""
        self.streaming = False
        self._pending.clear()

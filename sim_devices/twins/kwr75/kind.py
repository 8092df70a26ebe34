"""The KWR75's twin in a world: a byte pipe in lockstep, a pty in real time; its faults."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sim_devices.twins.base import TwinHandle, TwinKind


class Kwr75Kind(TwinKind):
    """A Kunwei KWR75 streaming the world's wrench at the world's step (1 kHz in the default world)."""

    kind = "kwr75"
    sensor = True
    faults = {
        "silent": ("none", None, "the F/T sensor stops sending frames for good"),
        "drop": ("count", 100, "the F/T sensor loses ARG frames (default 100, one per ms)"),
        "corrupt": ("count", 1, "the next ARG F/T frames carry NaN in Fx (default 1)"),
        "garbage": ("count", 64, "ARG bytes of line noise are written into the F/T stream (default 64)"),
    }

    def __init__(self) -> None:
        self._corrupt_left = 0

    def make(self, name: str, settings: Any, params: dict[str, Any], *, realtime: bool, seed: int,
             offset_N_Nm: tuple[float, ...], shared: dict[str, Any]) -> TwinHandle:
        from drivers.kwr75.protocol import KGF_TO_N
        from sim_devices.twins.kwr75.twin import Kwr75Twin

        tw = Kwr75Twin(offset_kgf=tuple(v / KGF_TO_N for v in offset_N_Nm), endpoint="pty" if realtime else "pipe")
        tw.open()
        return TwinHandle(name, self.kind, tw, tw.port_path if realtime else tw.client(), closers=[tw.close], kinder=self)

    def sense(self, twin: Any, t_s: float, wrench: Sequence[float], *, publish: bool) -> None:
        twin.service()
        twin.emit(wrench)  # emit converts the values into its own tuple: no copy here

    def fire(self, twin: Any, fault: str, arg: int | None) -> None:
        if fault == "silent":
            twin.sim_drop_frames(2**62)
        elif fault == "drop":
            twin.sim_drop_frames(int(arg or 0))
        elif fault == "corrupt":
            self._corrupt_left += int(arg or 0)
        elif fault == "garbage":
            # deterministic line noise free of the frame codes 0x48/0x49, so it never forms a frame
            noise = bytes(b if b not in (0x48, 0x49) else 0x01 for b in ((i * 37 + 11) % 256 for i in range(int(arg or 0))))
            twin.sim_inject(noise)

    def each_step(self, twin: Any) -> None:
        if self._corrupt_left:
            self._corrupt_left -= 1
            twin.sim_corrupt_next_frame()

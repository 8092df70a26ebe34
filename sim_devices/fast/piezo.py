"""A piezosystem jena amplifier as a fast twin: its set value, its modulation input and its readback, no serial line.

The wire path (``drivers.piezojena.device`` against ``sim_devices.twins.piezojena.twin``): the
driver sends ``set,<ch>,<µm>`` (three decimals) and position queries as ASCII lines; the twin
answers each line when the world advances it (``advance_to``, after the world wrote the stage's
measured ``position_m``), and drives the stage to its set value plus the analog modulation input
(``modulation_V``, 0..10 V over the travel; the NV40 always adds it, the 30DV and d-Drive after
``modon,1``), clamped to the travel (``target_m``). This model offers the world the same four names.

Kept: the set value as the line carries it (``format_value``: three decimals of µm), taking effect
when the world next advances the amplifier (as a line is answered then), the modulation sum and
its clamp, the readback as the reply carries it (the dialect's quantisation, three decimals of
µm) taken when the world advances the amplifier after the query (a reply read at the next poll).

Dropped: the bytes and their terminators, XON, the status word and its error bits, remote
control gating (the fast amplifier takes ``set`` once enabled), the 30DV's 500 ms readback buffer
(the readback is the position when the query is answered), open loop (refused for fast twins:
``supported``), the stage model the twin runs standing alone, and every fault of the wire twin.
"""
from __future__ import annotations

from drivers.piezojena import protocol as p

#: the modulation input's full scale, V (0..10 V over the travel: the wire twin's assumption)
MODULATION_FULL_SCALE_V = 10.0


def supported(settings: object) -> str | None:
    """Why these amplifier settings have no fast twin, or None when they have one."""
    if not getattr(settings, "closed_loop", True):
        return "closed_loop = false (the fast amplifier is closed loop only)"
    return None


class FastPiezoAmp:
    """One amplifier channel and its stage as the world steps it.

    Attributes:
        position_m: the stage's measured position, m (the world writes it each step).
        modulation_V: the analog modulation input, V (the world writes it each step).
        enabled: takes ``set`` (between the device's activate and deactivate).
    """

    def __init__(self, settings: object) -> None:
        self._d = p.DIALECTS[settings.model]  # type: ignore[attr-defined]
        self.travel_m = float(settings.travel_m)  # type: ignore[attr-defined]
        self._mod = self._d is p.NV40 or bool(getattr(settings, "modulation_input", False))
        self.position_m = 0.0
        self.modulation_V = 0.0
        self.enabled = False
        self._set_um = 0.0  # power-up: 0 µm (the wire twin's)
        self._pending_set_um: float | None = None
        self._asked = False
        self.answer_m: float | None = None  # the readback of the last query, once answered

    @property
    def target_m(self) -> float:
        """Where the amplifier drives the stage now, m (set value plus modulation, clamped to the travel)."""
        um = self._set_um
        if self._mod:
            um += self.modulation_V / MODULATION_FULL_SCALE_V * (self.travel_m * 1e6)
        return min(max(um * 1e-6, 0.0), self.travel_m)

    def readback_m(self) -> float:
        """The position as a reply carries it and the driver reads it, m."""
        d = self._d
        um = p.quantise(self.position_m * 1e6, self.travel_m * 1e6, d.readback_bits)
        return float(p.format_value(um)) * 1e-6

    def set_um(self, um: float) -> None:
        """A ``set`` line (µm, the value as sent), taken when the world next advances the amplifier."""
        self._pending_set_um = float(p.format_value(um))

    def ask_position(self) -> None:
        """A position query, answered when the world next advances the amplifier."""
        self._asked, self.answer_m = True, None

    def advance_to(self, t_s: float) -> None:
        """The world's step: the lines that arrived are answered."""
        if self._pending_set_um is not None:
            if self.enabled:
                self._set_um = self._pending_set_um
            self._pending_set_um = None
        if self._asked:
            self._asked, self.answer_m = False, self.readback_m()

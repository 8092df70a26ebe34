"""Which commands the NV 40/3 twin refuses, and with which ``ErrorCode`` (``protocol.REFUSALS``).

psj-lib (piezosystem jena's library, ``nv_family_device.py``) reads a reply ``ErrorCode,<n>`` as
the device's refusal of the command just sent and names the codes: 11 unknown command, 15 and 16
unknown channel, 17 parameter missing, 18 admissible parameter range exceeded, 25 actuator not
connected. The NV 40/3 manual was not found (docs/protocols.md 5.5), so which command gets which
code is decided here:

* a name the amplifier does not know: 11. The names of docs/protocols.md 5.2 that the twin does
  not model (``dspvmin``, ``light``, ``ver``, ...) are known: they are ignored, not refused;
* a command needing a channel given none: 17; a channel that is not a number or not fitted: 15
  (of psj-lib's two "unknown channel" codes, 16's case is not known);
* ``set`` without a value: 17; a value that is not a number, a switch (``setk``, ``cloop``) that
  is not 0 or 1, or more values than the command takes: 18;
* 25 is not given: which commands a missing actuator refuses is not in the sources (the twin
  reports it in the ``ERROR`` words, as MM reads it).
"""
from __future__ import annotations

import math

from drivers.piezojena import protocol as p

#: the NV40 commands the twin acts on: name -> the most values after the channel
HANDLED = {"set": 1, "setk": 1, "cloop": 1, "rk": 0, "stat": 0}
#: commands of the NV 40/3 the twin does not model (docs/protocols.md 5.2): ignored, not refused
UNMODELLED = frozenset({"dspvmin", "dspvmax", "dspclmin", "dspclmax", "acdescr", "accoor", "monwpa", "fenable",
                        "fready", "light", "encmode", "enctime", "enclim", "encexp", "encstol", "encstcl", "ver",
                        "s", "setall", "measure", "unitol", "unitcl", "ERR?"})


def number(text: str) -> float | None:
    """A finite number, or None."""
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def nv40_refusal(cmd: p.Command | None, channels: int) -> int:
    """The ``ErrorCode`` an NV 40/3 with ``channels`` fitted answers ``cmd`` with, 0 for none.

    Args:
        cmd: the parsed command; None for a line whose channel is not a number.
        channels: how many channels are fitted.
    """
    if cmd is None:
        return 15
    name, args = cmd.name, cmd.args
    if name == "" or name == p.NV40.error_tag or name in UNMODELLED:
        return 0
    if name not in HANDLED:
        return 11
    if cmd.channel is None:
        return 17
    if not 0 <= cmd.channel < channels:
        return 15
    if len(args) > HANDLED[name]:
        return 18
    if name == "set":
        return 17 if not args else 18 if number(args[0]) is None else 0
    if name in ("setk", "cloop") and args and args[0] not in ("0", "1"):
        return 18
    return 0

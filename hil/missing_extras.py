"""Optional packages a hardware device needs, checked before anything starts.

The EtherCAT drives need ``pysoem`` and the NI DAQ needs ``nidaqmx`` on hardware URLs (their
``sim://`` twins need neither). Both are extras of the package. Without this check a missing
one surfaced at bring-up, after the sidecar had started, as exit 3 ("cannot bring up the rig",
or ``hil probe``'s "did not answer"): it is a set-up error, not a fault of the device, so it is
refused like a config error (exit 2) with the one install hint the house uses.

Decisions taken here:

* The install hint is ``pip install -e '.[EXTRA]'``, as the README's install steps and the
  ``[plot]`` hint say: the package is installed from its clone, not from an index.
* The check imports the package (not only ``importlib.util.find_spec``): a broken install
  that cannot be imported is the same set-up error as a missing one, and the import's own
  error is quoted.
* Only kinds built into ``drivers`` are listed; an installed kind brings its dependencies
  with its own package.
* ``hil run`` (``hil.launch.run``, so the Python API too) and ``hil probe`` refuse; ``hil check``
  does not: it validates the file, which is as valid on a desk or a CI machine without the
  extras as on the lab PC.
* ``hil probe`` checks the URL's own syntax first (the driver's parser): a malformed URL is
  named as such even where the extra is missing too.
"""
from __future__ import annotations

import importlib
from typing import Any

from hil.errors import ConfigError

#: kind -> (the module its hardware URLs import, the extra that installs it)
HARDWARE_EXTRAS: dict[str, tuple[str, str]] = {
    "ethercat": ("pysoem", "ethercat"),
    "daqmx": ("nidaqmx", "daqmx"),
}


def install_hint(extra: str) -> str:
    """The one install hint: ``pip install -e '.[EXTRA]'``."""
    return f"pip install -e '.[{extra}]'"


def missing_extra(kind: str, url: str) -> str | None:
    """What a device of ``kind`` at ``url`` lacks, as what is expected instead; None when nothing is.

    Args:
        kind: the device kind (``ethercat``, ``daqmx``, ...).
        url: the device's URL; a ``sim://`` URL needs no extra.

    Returns:
        e.g. ``"pysoem installed, which an ethercat device on hardware needs (No module named
        'pysoem'): pip install -e '.[ethercat]'"``, or None.
    """
    need = HARDWARE_EXTRAS.get(kind)
    if need is None or url.startswith("sim://"):
        return None
    module, extra = need
    try:
        importlib.import_module(module)
    except ImportError as err:
        return f"{module} installed, which an {kind} device on hardware needs ({err}): {install_hint(extra)}"
    return None


def check_extras(cfg: Any) -> None:
    """Refuse a rig whose hardware devices need a package that is not installed.

    Args:
        cfg: the rig (a ``hil.config.model.RigConfig``).

    Raises:
        ConfigError: the first such device, naming its ``devices.<name>.url`` key, the URL and
            the install hint.
    """
    for name, device in cfg.devices.items():
        lack = missing_extra(device.kind, device.url)
        if lack is not None:
            raise ConfigError(cfg.path, f"devices.{name}.url", device.url, lack)

"""A CSP drive's twin on EtherCAT in a world: a local wire in lockstep, shared memory in real
time; its parameters and faults.

Decisions taken here:

* ``twins.<device>.pdo_mapping`` is the one twin parameter: ``"writable"`` (default: the drive takes
  the master's mapping), ``"fixed"`` or ``"fixed_padded"`` (a drive that ships a read-only mapping,
  ``sim_devices.twins.ethercat.process_image``), so a rig runs its driver against either kind of drive.
  A world that passes no ``twins`` table (the force-axis plant's today) gives its drives
  ``EthercatKind.default_pdo_mapping``, which a test sets to run a whole rig on a fixed-mapping drive.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sim_devices.twins.base import Cia402DriveKind, TwinHandle


class EthercatKind(Cia402DriveKind):
    """A CiA 402 slave in CSP behind ``SimMaster`` (pysoem's API)."""

    kind = "ethercat"
    #: the mapping of a twin whose world passes no ``pdo_mapping`` (module docstring)
    default_pdo_mapping: str = "writable"
    faults = {
        **Cia402DriveKind.faults,
        "following_error": ("none", None, "the drive sets its following-error bit (13) without faulting"),
        "internal_limit": ("none", None, "the drive sets its internal-limit bit (11): it clamps the command"),
        "disconnect": ("none", None, "the drive falls off the EtherCAT line (working counter drops)"),
    }

    def check_params(self, params: Mapping[str, Any], settings: Any, where: str) -> dict[str, Any]:
        """The checked ``twins.<device>`` table: ``pdo_mapping`` only (module docstring).

        Raises:
            ValueError: ``<where>.<key> = <value>: expected ...``.
        """
        from sim_devices.twins.ethercat.process_image import PDO_MAPPINGS

        for k, v in params.items():
            if k != "pdo_mapping":
                raise ValueError(f"{where}.{k} = {v!r}: expected pdo_mapping (the only ethercat twin parameter)")
            if v not in PDO_MAPPINGS:
                raise ValueError(f"{where}.pdo_mapping = {v!r}: expected one of {', '.join(map(repr, PDO_MAPPINGS))}")
        return dict(params)

    def make(self, name: str, settings: Any, params: dict[str, Any], *, realtime: bool, seed: int,
             offset_N_Nm: tuple[float, ...], shared: dict[str, Any]) -> TwinHandle:
        from sim_devices.twins.ethercat.master import LocalWire, SimMaster
        from sim_devices.twins.ethercat.slave import CspSlaveTwin

        tw = CspSlaveTwin(counts_per_m=settings.counts_per_m, pdo_mapping=params.get("pdo_mapping", self.default_pdo_mapping))
        if realtime:
            from sim_devices.twins.ethercat.shm_wire import ShmWireHost

            host = ShmWireHost(tw)
            return TwinHandle(name, self.kind, tw, ("ethercat_shm", host.name), service=host.service,
                              closers=[host.close], kinder=self)
        master = SimMaster(LocalWire(tw))
        master.open("sim0")  # the interface name a pysoem master would open; the twin ignores it
        return TwinHandle(name, self.kind, tw, master, kinder=self)

    def step_alone(self, twin: Any, t_s: float) -> None:
        twin.cycle(t_s)
        demand = twin.position_demand_m
        if demand is not None:
            twin.position_actual_m = demand

    def fire_own(self, twin: Any, fault: str, arg: int | None) -> None:
        if fault == "following_error":
            twin.sim_following_error(True)
        elif fault == "internal_limit":
            twin.sim_internal_limit(True)
        elif fault == "disconnect":
            twin.sim_disconnect()
        else:
            super().fire_own(twin, fault, arg)

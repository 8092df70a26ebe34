"""The rig config: one strict, typed TOML file per rig (shared/DESIGN.md "Conventions").

Every error is found before anything starts and raised as ``ConfigError`` naming the file, the
dotted key, the value and what was expected. Unknown keys are errors (a misspelt key silently
ignored is a lab accident waiting to happen).

Sections: ``[rig]`` name and rate; ``[devices.ft]`` and ``[devices.axis]`` (URL plus settings);
``[controller]`` (``name`` plus the controller's own keyword parameters, checked against its
constructor); ``[task]`` (desired force profile); ``[scenario]`` (the simulated world: only allowed
when a device URL is ``sim://``); ``[telemetry]``; ``[safety]``; ``[recording]``.
"""
from __future__ import annotations

import inspect
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping
from urllib.parse import urlsplit

import controllers
from hil.errors import ConfigError

_NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
#: control rates the runtime accepts, Hz (the period must stay above the tick's own cost)
RATE_RANGE_HZ = (1.0, 10_000.0)

FT_SCHEMES = ("sim", "serial")
AXIS_SCHEMES = ("sim", "ethercat")


@dataclass(frozen=True)
class FtConfig:
    """The force/torque sensor on the force axis."""

    url: str
    model: str = "B"
    component: int = 2  # index into (Fx, Fy, Fz, Mx, My, Mz) of the force axis
    sign: float = 1.0  # +1 when the sensor's reading is positive in compression
    stale_after_s: float = 0.05
    tare_frames: int = 200
    #: the largest |offset| along the force axis a tare may remove, N: more is a contact (or a
    #: load on the tool) that zeroing would hide
    tare_max_N: float = 5.0
    #: the largest standard deviation along the force axis during the tare, N: more means the
    #: signal was not settled (the tool moving, touching, vibrating)
    tare_max_std_N: float = 0.5

    @property
    def simulated(self) -> bool:
        return self.url.startswith("sim://")


@dataclass(frozen=True)
class AxisConfig:
    """The position-controlled force axis (CSP over EtherCAT)."""

    url: str
    counts_per_m: float = 1.0e7
    max_step_m: float = 0.001
    #: the drive's process-data watchdog, s (the EtherCAT SM watchdog: 100 ms by default)
    watchdog_s: float = 0.1
    #: written into the drive as 0x6072 (per mille of rated torque) when given
    max_torque_permille: int | None = None

    @property
    def simulated(self) -> bool:
        return self.url.startswith("sim://")


@dataclass(frozen=True)
class TaskConfig:
    """Desired force profile and the contact logic around it."""

    fd_N: float = 10.0
    ramp_s: float = 0.5  # fd ramps up after contact and down on stop over this time
    contact_threshold_N: float = 1.0  # contact made above it, lost below half of it


#: fault classes: limit (force, position, speed, stall, contact loss: the supervisor's own), and
#: the part that failed
FAULT_CLASSES = ("limit", "ft", "axis", "controller", "sidecar", "world")
#: retract at a bounded speed and end the run (exit 3); quick stop and disable the drive and end
#: the run; hold position, the fault latched until `hil cmd RIG reset_fault` resumes or `stop` ends
FAULT_ACTIONS = ("retract", "quick_stop", "hold")


@dataclass(frozen=True)
class SafetyConfig:
    """Limits the supervisor enforces on every command (shared/DESIGN.md "One tick of the loop")."""

    max_force_N: float = 50.0
    x_min_m: float = -0.02
    x_max_m: float = 0.05
    max_speed_m_per_s: float = 0.05
    retract_m: float = 0.005
    retract_speed_m_per_s: float = 0.01
    stop_timeout_s: float = 5.0
    #: how far a measured position may lie outside [x_min_m, x_max_m] before it is a fault, m
    position_tolerance_m: float = 0.001
    #: the longest gap between two ticks before the loop calls itself stalled (a fault), s
    max_stall_s: float = 0.05
    #: the largest share of deadlines a second may miss before it is a fault
    max_miss_rate: float = 0.1
    #: losing contact in contact mode (not in a planned ramp-down) is a fault
    contact_loss_is_fault: bool = True
    #: per fault class (FAULT_CLASSES), what the supervisor does: FAULT_ACTIONS
    actions: Mapping[str, str] = field(default_factory=lambda: dict.fromkeys(FAULT_CLASSES, "retract"))


@dataclass(frozen=True)
class TelemetryConfig:
    """zenoh endpoints (peer mode, multicast scouting off)."""

    enabled: bool = True
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    #: zenoh TLS settings (``hil.telemetry.TLS_KEYS``: certificate paths, enable_mtls), empty for none
    tls: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class RigConfig:
    """A whole rig: everything the daemon needs, validated."""

    path: str
    name: str
    rate_hz: float
    ft: FtConfig
    axis: AxisConfig
    controller: str
    controller_params: Mapping[str, Any]
    task: TaskConfig
    safety: SafetyConfig
    telemetry: TelemetryConfig
    scenario: Mapping[str, Any] = field(default_factory=dict)
    record_dir: str = "runs"
    spin_fraction: float = 0.5  # of the period the real-time clock spins before each deadline

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def simulated(self) -> bool:
        return self.ft.simulated or self.axis.simulated


class _Table:
    """One TOML table being read: every key must be consumed, types and ranges are checked."""

    def __init__(self, path: str, prefix: str, data: Any) -> None:
        if not isinstance(data, dict):
            raise ConfigError(path, prefix, data, "a table")
        self.path, self.prefix, self.data = path, prefix, dict(data)

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def _take(self, k: str, default: Any) -> Any:
        if k in self.data:
            return self.data.pop(k)
        if default is _REQUIRED:
            raise ConfigError(self.path, self.key(k), None, "this key (it is required)")
        return default

    def number(self, k: str, default: Any, lo: float, hi: float, *, lo_open: bool = False) -> float:
        v = self._take(k, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(self.path, self.key(k), v, f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}]")
        f = float(v)
        if not math.isfinite(f) or f < lo or f > hi or (lo_open and f == lo):
            raise ConfigError(self.path, self.key(k), v, f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}]")
        return f

    def integer(self, k: str, default: Any, lo: int, hi: int) -> int:
        v = self._take(k, default)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ConfigError(self.path, self.key(k), v, f"an integer in [{lo}, {hi}]")
        return v

    def string(self, k: str, default: Any, choices: tuple[str, ...] | None = None) -> str:
        v = self._take(k, default)
        if not isinstance(v, str) or (choices is not None and v not in choices):
            raise ConfigError(self.path, self.key(k), v, f"one of {', '.join(map(repr, choices))}" if choices else "a string")
        return v

    def boolean(self, k: str, default: Any) -> bool:
        v = self._take(k, default)
        if not isinstance(v, bool):
            raise ConfigError(self.path, self.key(k), v, "true or false")
        return v

    def strings(self, k: str, default: Any) -> tuple[str, ...]:
        v = self._take(k, default)
        if isinstance(v, tuple):
            v = list(v)
        if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
            raise ConfigError(self.path, self.key(k), v, "a list of strings")
        return tuple(v)

    def table(self, k: str, required: bool = False) -> "_Table":
        if k not in self.data:
            if required:
                raise ConfigError(self.path, self.key(k), None, f"a [{self.key(k)}] table")
            return _Table(self.path, self.key(k), {})
        return _Table(self.path, self.key(k), self.data.pop(k))

    def rest(self) -> dict[str, Any]:
        out, self.data = self.data, {}
        return out

    def done(self) -> None:
        for k, v in self.data.items():
            raise ConfigError(self.path, self.key(k), v, "no such key here (unknown key; check the spelling)")


_REQUIRED = object()


def endpoint_ok(ep: str) -> bool:
    """Whether ``ep`` has the form of a zenoh endpoint (``<proto>/<address>``)."""
    return bool(re.match(r"^(tcp|udp|tls|quic|unixsock-stream)/.+", ep))


def _check_url(path: str, key: str, url: str, schemes: tuple[str, ...], sim_name: str, example: str) -> None:
    """The URL's form, checked by the driver's own parser (nothing is opened)."""
    parts = urlsplit(url)
    expected = f"'sim://{sim_name}' or {example}"
    if parts.scheme not in schemes:
        raise ConfigError(path, key, url, expected)
    if parts.scheme == "sim":
        if parts.netloc != sim_name or parts.path not in ("", "/") or parts.query or parts.fragment:
            raise ConfigError(path, key, url, expected)
        return
    if parts.scheme == "serial":
        from drivers.kwr75.driver import parse_url
    else:
        from drivers.ethercat.driver import parse_url  # type: ignore[assignment]
    try:
        parse_url(url)
    except ValueError as err:
        raise ConfigError(path, key, url, f"{expected} ({err})") from None


def _tls(path: str, tel: _Table) -> dict[str, Any]:
    if "tls" not in tel.data:
        return {}
    raw = tel.data.pop("tls")
    from hil.telemetry import check_tls

    try:
        return check_tls(raw)
    except (ValueError, TypeError) as err:
        raise ConfigError(path, "telemetry.tls", raw, f"zenoh TLS settings ({err})") from None


def _actions(t: _Table) -> dict[str, str]:
    out = {k: t.string(k, "retract", FAULT_ACTIONS) for k in FAULT_CLASSES}
    t.done()
    return out


def _check_rates(path: str, period_s: float, axis: AxisConfig, safety: SafetyConfig, ft: FtConfig) -> None:
    """Combinations of rate and limits that cannot work, found before anything moves."""
    # one late tick must not trip the drive: with the period at half its watchdog a single missed
    # deadline already leaves the drive without process data for a whole watchdog time
    if 2.0 * period_s > axis.watchdog_s:
        raise ConfigError(path, "rig.rate_hz", 1.0 / period_s,
                          f"a rate of at least {2.0 / axis.watchdog_s:g} Hz: the period must be at most half the "
                          f"drive's watchdog devices.axis.watchdog_s = {axis.watchdog_s:g} s")
    for key, speed in (("safety.max_speed_m_per_s", safety.max_speed_m_per_s),
                       ("safety.retract_speed_m_per_s", safety.retract_speed_m_per_s)):
        if speed * period_s > axis.max_step_m:
            raise ConfigError(path, key, speed,
                              f"at most {axis.max_step_m / period_s:g} m/s: at {1.0 / period_s:g} Hz one tick at this "
                              f"speed moves {speed * period_s:g} m, more than devices.axis.max_step_m = {axis.max_step_m:g} m, "
                              f"which the driver refuses")
    if safety.max_stall_s <= period_s:
        raise ConfigError(path, "safety.max_stall_s", safety.max_stall_s,
                          f"more than one period ({period_s:g} s): every tick would count as a stall")
    if ft.stale_after_s <= period_s:
        raise ConfigError(path, "devices.ft.stale_after_s", ft.stale_after_s,
                          f"more than one period ({period_s:g} s): a healthy sensor would read as dead between ticks")


def _controller_params(path: str, name: str, params: dict[str, Any], dt_s: float) -> dict[str, Any]:
    """Check the parameters against the controller's constructor, then build it once to validate."""
    try:
        cls = controllers.load(name)
    except KeyError:
        raise ConfigError(path, "controller.name", name, f"one of {', '.join(map(repr, sorted(controllers.REGISTRY)))}") from None
    if cls.command_kind != "position":
        raise ConfigError(path, "controller.name", name,
                          f"a controller that commands position for the CSP axis ({name} commands {cls.command_kind}: it needs a torque-mode drive)")
    sig = inspect.signature(cls.__init__)
    allowed = [p for p in sig.parameters if p not in ("self", "dt_s")]
    for k, v in params.items():
        if k not in allowed:
            raise ConfigError(path, f"controller.{k}", v, f"a parameter of {name} (one of {', '.join(allowed)})")
    try:
        cls(dt_s=dt_s, **params)
    except ValueError as err:
        bad = next((k for k in params if f"parameter {k} " in str(err)), None)
        key = f"controller.{bad}" if bad else "controller"
        raise ConfigError(path, key, params.get(bad) if bad else params, f"a valid value ({err})") from None
    except TypeError as err:
        raise ConfigError(path, "controller", params, f"parameters {name} accepts ({err})") from None
    return params


def parse_config(data: Mapping[str, Any], path: str = "<config>") -> RigConfig:
    """Validate an already-parsed TOML document. Raises ConfigError on the first problem."""
    top = _Table(path, "", data)
    rig = top.table("rig", required=True)
    name = rig.string("name", _REQUIRED)
    if not _NAME_RE.match(name):
        raise ConfigError(path, "rig.name", name, "1-64 characters of letters, digits, '_' or '-' (it becomes a zenoh key and a file name)")
    rate_hz = rig.number("rate_hz", 500.0, *RATE_RANGE_HZ)
    spin_fraction = rig.number("spin_fraction", 0.5, 0.0, 0.9)
    rig.done()

    devices = top.table("devices", required=True)
    ftt = devices.table("ft", required=True)
    ft_url = ftt.string("url", _REQUIRED)
    _check_url(path, "devices.ft.url", ft_url, FT_SCHEMES, "kwr75", "'serial:///dev/ttyUSB0?baudrate=460800'")
    ft = FtConfig(
        url=ft_url,
        model=ftt.string("model", "B", ("A", "B", "C", "D", "E", "F")),
        component=("fx", "fy", "fz", "mx", "my", "mz").index(ftt.string("component", "fz", ("fx", "fy", "fz", "mx", "my", "mz"))),
        sign=ftt.number("sign", 1.0, -1.0, 1.0),
        stale_after_s=ftt.number("stale_after_s", 0.05, 0.002, 5.0),
        tare_frames=ftt.integer("tare_frames", 200, 1, 100_000),
        tare_max_N=ftt.number("tare_max_N", 5.0, 0.0, 1.0e4, lo_open=True),
        tare_max_std_N=ftt.number("tare_max_std_N", 0.5, 0.0, 1.0e4, lo_open=True),
    )
    if ft.sign not in (-1.0, 1.0):
        raise ConfigError(path, "devices.ft.sign", ft.sign, "1 or -1")
    ftt.done()
    axt = devices.table("axis", required=True)
    ax_url = axt.string("url", _REQUIRED)
    _check_url(path, "devices.axis.url", ax_url, AXIS_SCHEMES, "ethercat", "'ethercat://eth0?slave=1'")
    axis = AxisConfig(
        url=ax_url,
        counts_per_m=axt.number("counts_per_m", 1.0e7, 1.0, 1.0e12, lo_open=True),
        max_step_m=axt.number("max_step_m", 0.001, 0.0, 1.0, lo_open=True),
        watchdog_s=axt.number("watchdog_s", 0.1, 0.001, 10.0),
        max_torque_permille=axt.integer("max_torque_permille", None, 1, 0xFFFF) if "max_torque_permille" in axt.data else None,
    )
    axt.done()
    devices.done()

    ct = top.table("controller", required=True)
    cname = ct.string("name", _REQUIRED)
    cparams = _controller_params(path, cname, ct.rest(), 1.0 / rate_hz)

    tt = top.table("task")
    task = TaskConfig(
        fd_N=tt.number("fd_N", 10.0, 0.0, 1.0e4),
        ramp_s=tt.number("ramp_s", 0.5, 0.0, 60.0),
        contact_threshold_N=tt.number("contact_threshold_N", 1.0, 0.0, 1.0e4, lo_open=True),
    )
    tt.done()

    st = top.table("safety")
    safety = SafetyConfig(
        max_force_N=st.number("max_force_N", 50.0, 0.0, 1.0e5, lo_open=True),
        x_min_m=st.number("x_min_m", -0.02, -10.0, 10.0),
        x_max_m=st.number("x_max_m", 0.05, -10.0, 10.0),
        max_speed_m_per_s=st.number("max_speed_m_per_s", 0.05, 0.0, 10.0, lo_open=True),
        retract_m=st.number("retract_m", 0.005, 0.0, 1.0),
        retract_speed_m_per_s=st.number("retract_speed_m_per_s", 0.01, 0.0, 1.0, lo_open=True),
        stop_timeout_s=st.number("stop_timeout_s", 5.0, 0.1, 600.0),
        position_tolerance_m=st.number("position_tolerance_m", 0.001, 0.0, 1.0),
        max_stall_s=st.number("max_stall_s", 0.05, 0.0, 10.0, lo_open=True),
        max_miss_rate=st.number("max_miss_rate", 0.1, 0.0, 1.0),
        contact_loss_is_fault=st.boolean("contact_loss_is_fault", True),
        actions=_actions(st.table("actions")),
    )
    if safety.x_min_m >= safety.x_max_m:
        raise ConfigError(path, "safety.x_max_m", safety.x_max_m, f"a value above safety.x_min_m = {safety.x_min_m}")
    if task.fd_N >= safety.max_force_N:
        raise ConfigError(path, "task.fd_N", task.fd_N, f"a value below safety.max_force_N = {safety.max_force_N}")
    st.done()
    _check_rates(path, 1.0 / rate_hz, axis, safety, ft)

    tel = top.table("telemetry")
    telemetry = TelemetryConfig(
        enabled=tel.boolean("enabled", True),
        listen=tel.strings("listen", ["tcp/127.0.0.1:7447"]),
        connect=tel.strings("connect", []),
        tls=_tls(path, tel),
    )
    for k, eps in (("listen", telemetry.listen), ("connect", telemetry.connect)):
        for ep in eps:
            if not endpoint_ok(ep):
                raise ConfigError(path, f"telemetry.{k}", ep, "a zenoh endpoint such as 'tcp/127.0.0.1:7447'")
    tel.done()

    rec = top.table("recording")
    record_dir = rec.string("dir", "runs")
    rec.done()

    scenario: dict[str, Any] = {}
    if "scenario" in top.data:
        sc = top.table("scenario")
        scenario = sc.rest()
        if not (ft.simulated and axis.simulated):
            raise ConfigError(path, "scenario", "...", "no [scenario] table unless every device is simulated (sim://)")
    elif ft.simulated or axis.simulated:
        raise ConfigError(path, "scenario", None, "a [scenario] table (the simulated world) since a device URL is sim://")
    if ft.simulated != axis.simulated:
        raise ConfigError(path, "devices.axis.url" if ft.simulated else "devices.ft.url", ax_url if ft.simulated else ft_url,
                          "both devices simulated (sim://) or both real: a mixed rig is not supported yet")
    top.done()
    cfg = RigConfig(path=path, name=name, rate_hz=rate_hz, ft=ft, axis=axis, controller=cname,
                    controller_params=cparams, task=task, safety=safety, telemetry=telemetry,
                    scenario=scenario, record_dir=record_dir, spin_fraction=spin_fraction)
    if scenario:
        _check_scenario(cfg)
    return cfg


def _check_scenario(cfg: RigConfig) -> None:
    """Build the simulated world's parts once so scenario errors surface as ConfigError."""
    from sim_devices.world import check_scenario  # sim only; hil may import everything

    try:
        check_scenario(cfg.scenario)
    except ValueError as err:
        msg = str(err)
        m = re.match(r"^(?:parameter |scenario\.)?([\w.]+) = (.*?): expected (.*)$", msg)
        if m:
            raise ConfigError(cfg.path, f"scenario.{m.group(1)}", m.group(2), m.group(3)) from None
        raise ConfigError(cfg.path, "scenario", dict(cfg.scenario), msg) from None


def load_config(path: str | Path) -> RigConfig:
    """Read and validate a rig config file."""
    p = Path(path)
    try:
        text = p.read_bytes()
    except OSError as err:
        raise ConfigError(str(p), "<file>", str(p), f"a readable rig config file ({err.strerror})") from None
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(str(p), "<file>", "...", f"valid TOML ({err})") from None
    return parse_config(data, str(p))


def check_record_dir(cfg: RigConfig, record_path: str | None = None) -> None:
    """Whether recordings can be written where this run would put them, creating nothing.

    ``hil check`` and ``hil run`` call it before anything starts: the directory must exist and be
    writable, or its nearest existing ancestor must be a writable directory (``hil run`` creates
    the rest). An explicit ``record_path`` that exists is refused: recordings are never overwritten.

    Raises:
        ConfigError: naming ``recording.dir`` (or the path) and what is wrong.
    """
    import os

    if record_path is not None and os.path.lexists(record_path):
        raise ConfigError(cfg.path, "--record", record_path, "a path that does not exist yet (recordings are never overwritten)")
    target = Path(record_path).parent if record_path is not None else Path(cfg.record_dir)
    key, value = ("--record", record_path) if record_path is not None else ("recording.dir", cfg.record_dir)
    probe = target if str(target) else Path(".")
    while not probe.exists():
        if probe.is_symlink():  # a dangling link: mkdir would fail on it
            raise ConfigError(cfg.path, key, value, f"a directory that can be created ({probe} is a broken symbolic link)")
        parent = probe.parent
        if parent == probe:
            break
        probe = parent
    if not probe.is_dir():
        raise ConfigError(cfg.path, key, value, f"a directory that can be created ({probe} exists and is not a directory)")
    if not os.access(probe, os.W_OK | os.X_OK):
        what = "writable" if probe == target else f"creatable ({probe} is not writable by this user)"
        raise ConfigError(cfg.path, key, value, f"a directory that is {what}")

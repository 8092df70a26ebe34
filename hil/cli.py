"""``hil``: the command line of the runtime.

::

    hil run RIG.toml [--lockstep] [--duration S] [--record PATH | --no-record] [--seed N]
                     [--listen EP]... [--connect EP]... [--no-telemetry] [--reset-faults]
                     [--fault DEVICE:FAULT[=ARG]@SECONDS]... [--set KEY=VALUE]... [--twins wire|fast]
    hil rerun RUN.mcap [--record PATH] [--set KEY=VALUE]...
    hil plot RUN.mcap [--out FILE.png]
    hil bench [--rig FILE]... [--controllers NAMES] [--out DIR] [--json FILE] [--jobs N]
    hil check RIG.toml
    hil faults RIG.toml
    hil cmd RIG VERB [ARGS]... [--connect EP]... [--token-file FILE|-]
    hil watch RIG [--connect EP]... [--duration S]
    hil recover FILE [--out PATH]
    hil probe URL [--samples N]
    hil perf loop [--rates 500,1000] [--seconds S] [--json FILE] [--rig RIG.toml] [--foxglove]
    hil perf controllers [--json FILE]
    hil perf lockstep [--rig RIG.toml] [--seconds S] [--json FILE] [--twins wire|fast]

``hil run`` never ends in a traceback: a config error is exit 2 with the key named, and anything
unforeseen is exit 1 with one line naming the exception (the safe stop has run by then: every
device error inside the loop is already a fault with a retract).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from typing import Any, Sequence

from hil.errors import ConfigError
from hil.system import log as hil_log
from hil.tools.args import endpoint, fault, positive_seconds, seed

DEFAULT_RIG = "deploy/rigs/default.toml"
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


EXIT_STATUSES = """exit status:
  0  normal end or safe stop (Ctrl-C and every terminating signal)
  1  an unforeseen error (one line naming it)
  2  a config, usage or set-up error (a missing extra: pysoem, nidaqmx), before anything starts
  3  a fault (device, controller, safety limit), after the safe stop where the axis still obeys
  4  the recording/telemetry sidecar failed, or the recording lost samples (a full disk)"""


PERF_EXIT_STATUSES = """exit status:
  0  measured (the figures are printed)
  1  an unforeseen error, or the Foxglove client received nothing (one line naming it)
  2  a config or usage error (--rates the rig cannot run), before anything starts
  3  the rig's run ended in a fault (one line naming the rig and the fault): nothing measured"""


def _version() -> str:
    import hil

    return str(hil.__version__)


def build_parser() -> argparse.ArgumentParser:
    """The whole command tree: every verb, with its options (rerun, plot and bench parse with the
    same argument definitions in their own modules, which ``main`` hands them to)."""
    p = argparse.ArgumentParser(prog="hil", description="Force-tracking HIL runtime", epilog=EXIT_STATUSES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="run a rig until Ctrl-C (or --duration)", epilog=EXIT_STATUSES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("rig", help="rig config (TOML), e.g. " + DEFAULT_RIG)
    r.add_argument("--lockstep", action="store_true", help="virtual clock: deterministic, as fast as the machine goes")
    r.add_argument("--duration", type=positive_seconds, default=None, metavar="S", help="safe stop after S seconds of loop time")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--record", default="", metavar="PATH", help="MCAP file (default runs/<rig>-<timestamp>.mcap)")
    g.add_argument("--no-record", action="store_true", help="do not record")
    r.add_argument("--seed", type=seed, default=None, help="seed of the simulated world (overrides scenario.seed)")
    r.add_argument("--listen", type=endpoint, action="append", default=None, metavar="EP", help="zenoh listen endpoint (replaces the config's)")
    r.add_argument("--connect", type=endpoint, action="append", default=None, metavar="EP",
                   help="zenoh connect endpoint (replaces the config's)")
    r.add_argument("--no-telemetry", action="store_true", help="no zenoh session")
    r.add_argument("--reset-faults", action="store_true",
                   help="reset a drive found in FAULT at bring-up (each reset is recorded); without it such a drive is refused")
    r.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="change one dotted key of the rig for this run (value as TOML: controller.name=\"impedance\")")
    r.add_argument("--controller", default=None, metavar="NAME",
                   help="run this controller variant of the rig (the same as --set controller.name=NAME)")
    r.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", default=None, metavar="HOST:PORT",
                   help="serve the live Foxglove view (default 127.0.0.1:8765; the same as --set telemetry.foxglove=...)")
    r.add_argument("--fault", type=fault, action="append", default=[], metavar="DEVICE:FAULT[=ARG]@S",
                   help="simulated rigs: fire a twin's fault at S seconds of world time (repeatable; `hil faults` lists them)")
    r.add_argument("--twins", choices=("wire", "fast"), default="wire",
                   help="simulated rigs: wire (default: twins speaking the devices' protocols to the real drivers) or "
                        "fast (plain models without the wire, for sweeps and tuning; --lockstep only)")

    from hil.benchmark import runner as bench_runner
    from hil.tools import plot_args, rerun

    rr = sub.add_parser("rerun", help="repeat a lockstep run from its recording", description=rerun.DESCRIPTION,
                        epilog=rerun.EXIT_STATUSES, formatter_class=argparse.RawDescriptionHelpFormatter)
    rerun.add_arguments(rr)
    pl = sub.add_parser("plot", help="plot a recorded run to a PNG (needs the [plot] extra)",
                        description=plot_args.DESCRIPTION)
    plot_args.add_arguments(pl)
    be = sub.add_parser("bench", help="every controller of each rig on each scenario of its [bench]",
                        description=bench_runner.DESCRIPTION, epilog=bench_runner.EXIT_STATUSES,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    bench_runner.add_arguments(be)

    fl = sub.add_parser("faults", help="list the faults a simulated rig's twins can fire, one DEVICE:FAULT a line")
    fl.add_argument("rig")
    fl.add_argument("--json", action="store_true", help="one JSON object per fault: device, fault, takes_arg, what")

    from hil.tools.cmd_client import add_cmd_parser

    add_cmd_parser(sub)

    pr = sub.add_parser("probe", help="open one device by URL (hardware or sim://<kind>), print its identity and readings")
    pr.add_argument("url", help="e.g. sim://jr3, serial:///dev/ttyUSB0?baudrate=460800, can://socketcan/can0?node=2")
    pr.add_argument("--samples", type=int, default=3, help="readings to print (default 3)")
    pr.add_argument("--json", action="store_true", help="print the identity and readings as one JSON object")

    rc = sub.add_parser("recover", help="turn a recording cut off by a kill or power loss into a finished file")
    rc.add_argument("file")
    rc.add_argument("--out", default=None, metavar="PATH", help="output (default FILE's stem + .recovered.mcap)")

    c = sub.add_parser("check", help="validate a rig config and exit")
    c.add_argument("rig")
    c.add_argument("--json", action="store_true",
                   help="print {ok, rig, rate_hz, controller} or {ok: false, file, key, value, expected}")

    w = sub.add_parser("watch", help="live view of a running rig's state and stats")
    w.add_argument("rig", help="the rig's name (its [rig] name), e.g. default")
    w.add_argument("--connect", type=endpoint, action="append", default=None, metavar="EP", help=f"zenoh endpoint (default {DEFAULT_CONNECT})")
    w.add_argument("--duration", type=positive_seconds, default=None, metavar="S")
    w.add_argument("--login", default=None, metavar="FILE",
                   help="a zenoh router's usrpwd login: a file with one user:password line, mode 0600")

    pf = sub.add_parser("perf", help="benchmarks", epilog=PERF_EXIT_STATUSES,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    pf.add_argument("what", choices=["loop", "controllers", "lockstep"],
                    help="loop: bare reference loop vs the rig's loop in real time; controllers: step cost per period; "
                         "lockstep: the rig's speed in lockstep with recording, as a multiple of real time")
    pf.add_argument("--rates", default="500,1000", help="comma-separated rates, Hz")
    pf.add_argument("--seconds", type=positive_seconds, default=None,
                    help="loop: seconds per loop and rate (default 10); lockstep: simulated seconds (default 20)")
    pf.add_argument("--json", default=None, metavar="FILE", help="also write the figures as JSON")
    pf.add_argument("--rig", default=DEFAULT_RIG, help="rig config to measure")
    pf.add_argument("--twins", choices=("wire", "fast"), default="wire",
                    help="lockstep: the rig's wire twins (default) or its fast twins (plain models, hil run --twins)")
    pf.add_argument("--foxglove", action="store_true",
                    help="loop: also run the rig with the live Foxglove view and a client attached")
    return p


def _lockstep_warnings(cfg: Any, duration_s: float | None) -> None:
    """What a lockstep run will not do that a user may expect, said before it starts."""
    if cfg.telemetry.foxglove:
        hil_log.say(f"warning: the Foxglove view ({cfg.telemetry.foxglove}) is off in lockstep (a virtual clock: "
                    "nothing to watch live); open the recording in Foxglove instead", level=logging.WARNING)
    ends = cfg.task.end_s is not None or any(m.path.end_s is not None for m in cfg.motion_axes)
    if duration_s is None and not ends:
        hil_log.say("warning: a lockstep run without --duration on a rig whose task has no end never stops by "
                    "itself and records as fast as the machine goes; Ctrl-C stops it", level=logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:  # one logger, one prefix, for every line the daemon and the tools write (hil.system.log)
        hil_log.configure()
    except ValueError as err:
        print(f"hil: {err}", file=sys.stderr)
        return 2
    if argv and argv[0] in ("rerun", "plot", "bench"):  # parsed in their modules, with the tree's definitions
        import importlib

        module = {"rerun": "hil.tools.rerun", "plot": "hil.tools.plot", "bench": "hil.benchmark.runner"}[argv[0]]
        try:
            entry = importlib.import_module(module).main
        except ImportError as err:
            if (err.name or "").split(".")[0] != "matplotlib":
                raise
            from hil.tools.plot_args import MISSING_MATPLOTLIB

            print(MISSING_MATPLOTLIB.replace("hil plot", f"hil {argv[0]}"), file=sys.stderr)
            return 2
        return int(entry(argv[1:]))
    args = build_parser().parse_args(argv)
    try:
        if args.cmd == "run":
            from hil.config.load import load_config
            from hil.launch import run

            sets = list(args.sets)
            if args.controller is not None:
                sets.append(f"controller.name={json.dumps(args.controller)}")
            if args.foxglove is not None:
                sets.append(f"telemetry.foxglove={json.dumps(args.foxglove)}")
            cfg = load_config(args.rig, sets)
            tel = cfg.telemetry
            if args.listen is not None or args.connect is not None or args.no_telemetry:
                tel = dataclasses.replace(
                    tel,
                    listen=tuple(args.listen) if args.listen is not None else tel.listen,
                    connect=tuple(args.connect) if args.connect is not None else tel.connect,
                    enabled=tel.enabled and not args.no_telemetry,
                )
                cfg = dataclasses.replace(cfg, telemetry=tel)
                if args.listen is not None:  # held to the rig's own rule: no plain listen on every interface
                    from hil.config.telemetry import check_listen

                    check_listen(cfg.path, "--listen", tel.listen, tel.tls, tel.allow_plain_listen_any)
            if args.lockstep and not cfg.simulated:
                # refused before anything starts: no sidecar, no recording left behind
                raise ConfigError(cfg.path, "--lockstep", True, "a simulated rig (every device sim://): hardware "
                                  "runs in real time")
            if args.lockstep:
                _lockstep_warnings(cfg, args.duration)
            if args.fault:
                from sim_devices.faults import check_devices

                try:
                    check_devices(tuple(args.fault), {n: d.kind for n, d in cfg.devices.items()})
                except ValueError as err:
                    hil_log.say(f"run: argument --fault: {err}", level=logging.ERROR)
                    return 2
            try:
                return run(cfg, lockstep=args.lockstep, duration_s=args.duration,
                           record_path=None if args.no_record else args.record, seed=args.seed,
                           reset_faults=args.reset_faults, faults=tuple(args.fault), twins=args.twins)
            except ConfigError:
                raise
            except Exception as err:  # noqa: BLE001 - never a traceback: say what broke, exit 1
                hil_log.say(f"run failed: {type(err).__name__}: {err}", level=logging.ERROR)
                return 1
        if args.cmd == "faults":
            from hil.config.load import load_config
            from sim_devices.faults import catalogue_lines

            cfg = load_config(args.rig)
            if not cfg.simulated:
                hil_log.say(f"{args.rig}: a hardware rig has no simulated faults", level=logging.ERROR)
                return 2
            kinds = {n: d.kind for n, d in cfg.devices.items()}
            if args.json:
                from sim_devices.faults import catalogue_entries

                print(json.dumps(catalogue_entries(kinds)))
            else:
                print("\n".join(catalogue_lines(kinds)))
            return 0
        if args.cmd == "cmd":
            from hil.tools.cmd_client import run_cmd

            return run_cmd(args)
        if args.cmd == "probe":
            from hil.tools.probe import probe

            lack = _probe_lacks(args.url)
            if lack is not None:  # a set-up error, not a device that did not answer (exit 3)
                print(json.dumps({"ok": False, "url": args.url, "error": lack}) if args.json else f"hil probe: {lack}",
                      file=sys.stdout if args.json else sys.stderr)
                return 2

            return probe(args.url, samples=max(1, args.samples), out=sys.stdout, err=sys.stderr, as_json=args.json)
        if args.cmd == "recover":
            from hil.tools.recover import recover_cli

            return recover_cli(args.file, args.out)
        if args.cmd == "check":
            from hil.config.load import check_record_dir, load_config

            try:
                cfg = load_config(args.rig)
                check_record_dir(cfg)
            except ConfigError as err:
                if not args.json:
                    raise
                print(json.dumps({"ok": False, "file": err.path, "key": err.key, "value": repr(err.value),
                                  "expected": err.expected}))
                return 2
            if args.json:
                print(json.dumps({"ok": True, "file": args.rig, "rig": cfg.name, "rate_hz": cfg.rate_hz,
                                  "controller": cfg.controller}))
            else:
                print(f"{args.rig}: ok (rig {cfg.name}, {cfg.rate_hz:g} Hz, controller {cfg.controller})")
            return 0
        if args.cmd == "watch":
            from hil.tools.watch import watch

            from hil.wire.session import read_login

            try:
                login = read_login(args.login) if args.login else None
            except ValueError as err:
                hil_log.say(f"watch: {err}", level=logging.ERROR)
                return 2
            return watch(args.rig, connect=args.connect or [DEFAULT_CONNECT], duration_s=args.duration, login=login)
        if args.cmd == "perf" and args.what == "controllers":
            from hil.tools.perf_controllers import perf_controllers

            return perf_controllers(args.json)
        if args.cmd == "perf" and args.what == "lockstep":
            from hil.tools.perf_lockstep import DEFAULT_SECONDS, perf_lockstep

            try:
                return perf_lockstep(args.rig, args.seconds or DEFAULT_SECONDS, args.json, twins=args.twins)
            except RuntimeError as err:  # a run that ended in a fault measured nothing: say so, no traceback
                hil_log.say(f"perf lockstep: {err}", level=logging.ERROR)
                return 1
        if args.cmd == "perf":
            from hil.tools.perf import perf_loop

            from hil.config.load import RATE_RANGE_HZ

            try:
                rates = [float(r) for r in args.rates.split(",") if r.strip()]
            except ValueError:
                rates = []
            if not rates or not all(RATE_RANGE_HZ[0] <= r <= RATE_RANGE_HZ[1] for r in rates):
                hil_log.say(f"perf: --rates {args.rates!r}: expected comma-separated rates in "
                            f"[{RATE_RANGE_HZ[0]:g}, {RATE_RANGE_HZ[1]:g}] Hz such as 500,1000", level=logging.ERROR)
                return 2
            from hil.tools.perf import PerfRunFault

            try:
                return perf_loop(args.rig, rates, args.seconds or 10.0, args.json, foxglove=args.foxglove)
            except PerfRunFault as err:  # a run that ended in a fault measured nothing: one line, its status
                hil_log.say(f"perf loop: {err}", level=logging.ERROR)
                return err.status
            except ConfigError:
                raise
            except Exception as err:  # noqa: BLE001 - never a traceback: one line naming it, exit 1
                hil_log.say(f"perf loop: {type(err).__name__}: {err}" if not isinstance(err, RuntimeError)
                            else f"perf loop: {err}", level=logging.ERROR)
                return 1
    except ConfigError as err:
        hil_log.say(f"config error: {err}", level=logging.ERROR)
        return 2
    except KeyboardInterrupt:
        return 0
    return 0


def _probe_lacks(url: str) -> str | None:
    """What ``hil probe URL`` lacks to open its device (a missing extra), or None."""
    from drivers.registry import kind_for_url
    from hil.missing_extras import missing_extra

    from drivers.registry import load

    try:
        kind = kind_for_url(url)
        if not url.startswith("sim://"):
            load(kind).check_url(url)
    except (KeyError, ValueError, ImportError):
        return None  # a URL probe itself refuses (unknown, malformed): it says what was expected
    lack = missing_extra(kind, url)
    return None if lack is None else f"{url}: expected {lack}"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

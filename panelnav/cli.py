"""The one console script, `panelnav`, with a subcommand per job.

Each subcommand parses its arguments and calls one library function; user
errors (bad file, bad argument, infeasible field) print one line to stderr and
exit non-zero, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import msgspec

from bridge.keys import BRIDGE_VERBS, GS_VERBS
from panelnav.errors import UserError


def _cmd_field(args: argparse.Namespace) -> int:
    from panelnav.field_report import format_report, solve_scenario
    from panelnav.scenario import load_scenario

    _, report = solve_scenario(load_scenario(args.scenario))
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def _cmd_fly(args: argparse.Namespace) -> int:
    import threading

    from bridge.stop_signals import signal_name, stop_on_signals
    from panelnav.flight_io import write_flight
    from panelnav.fly import fly
    from panelnav.plotting import draw_figures
    from panelnav.progress import Progress
    from panelnav.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    limit = scenario.time_limit_s
    bar = Progress()

    def progress(t: float) -> None:
        done = int(30 * min(t / limit, 1.0))
        bar.update(f"  [{'#' * done}{'.' * (30 - done)}] t = {t:6.1f} s")

    stop = threading.Event()
    with stop_on_signals(stop, "the flight") as received:
        result = fly(scenario, seed=args.seed, progress=progress, stop=stop)
        bar.finish()
        out = write_flight(result, args.out or f"out/{scenario.name}")
        columns = {name: result.column(name) for name in ("t_s", "east_m", "north_m", "up_m", "heading_deg",
                                                           "ref_heading_deg", "vrate_mps", "ref_vrate_mps",
                                                           "airspeed_mps")}
        true_boxes = msgspec.to_builtins(scenario.obstacles)
        if result.rows:
            draw_figures(columns, true_boxes, scenario.goals, out, scenario.name)
    s = result.summary
    if received:
        print(f"{scenario.name}: interrupted ({signal_name(received[0])}) at t {s['time_s']:.1f} s"
              f" over {s['path_length_m']:.0f} m; collisions {s['collisions']}")
        print(f"  wrote what it flew to {out}/ (summary.json says outcome: interrupted)")
        return 128 + received[0]
    print(f"{scenario.name}: {'reached the goal' if s['reached_goal'] else 'did NOT reach the goal'}"
          f" in {s['time_s']:.1f} s over {s['path_length_m']:.0f} m; collisions {s['collisions']},"
          f" min clearance {s['min_clearance_m']} m, min airspeed {s['min_airspeed_mps']:.1f} m/s"
          f" (stall {s['stall_speed_mps']:.0f}), |vrate| max {s['max_abs_vrate_mps']:.2f} m/s,"
          f" saturated {s['vrate_saturated_s']:.0f} s")
    if scenario.name == "paper-1":
        print("  paper (set 1, HIL): 171 s over 3,726 m")
    print(f"  wrote {out}/flight.csv, boxes.jsonl, summary.json, top.png, side.png, references.png")
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    from panelnav.record import record

    scene = None
    if args.scenario:  # the Foxglove view's channels too (panelnav.foxglove_scene)
        from panelnav.foxglove_scene import scene_for_scenario
        from panelnav.scenario import load_scenario

        scene = scene_for_scenario(load_scenario(args.scenario), args.vehicle)
    r = record(args.out, args.vehicle, _bus(args, "recorder"), args.duration, scene=scene)
    print(f"recorded {r['messages']} messages ({r['rejected']} rejected) to {r['out']}")
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from pathlib import Path

    from panelnav.flight_io import read_flight
    from panelnav.plotting import draw_figures
    from panelnav.record import read_mcap_columns
    from panelnav.scenario import load_scenario

    if str(args.log).endswith(".mcap"):
        notes: list[str] = []
        columns = read_mcap_columns(args.log, notes)
        for note in notes:
            print(f"panelnav plot: {note}", file=sys.stderr)
    else:
        columns, _, _ = read_flight(args.log)
    folder = Path(args.log) if Path(args.log).is_dir() else Path(args.log).parent
    scenario_path = folder / "scenario.yaml"
    true_boxes: list = []
    goals: list = []
    if scenario_path.exists():
        sc = load_scenario(scenario_path)
        true_boxes = msgspec.to_builtins(sc.obstacles)
        goals = sc.goals
    paths = draw_figures(columns, true_boxes, goals, args.out or folder)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _cmd_vehicle(args: argparse.Namespace) -> int:
    from panelnav.processes import run_vehicle

    if not args.speedup > 0:
        raise UserError(f"--speedup must be > 0, got {args.speedup}")
    if args.mavlink:
        from panelnav.processes import run_vehicle_mavlink

        if args.lockstep:
            raise UserError("--lockstep needs the bus command path; it does not combine with --mavlink")
        return run_vehicle_mavlink(args.scenario, args.vehicle, args.port, args.speedup, args.seed, args.mavlink,
                                   args.home, _bus(args, "vehicle"), signing_key=args.mavlink_signing_key)
    if args.time_limit is not None and not args.time_limit > 0:
        raise UserError(f"--time-limit must be > 0, got {args.time_limit}")
    return run_vehicle(args.scenario, args.vehicle, args.port, args.speedup, args.seed, _bus(args, "vehicle"),
                       lockstep=args.lockstep, time_limit_s=args.time_limit)


def _cmd_sensor(args: argparse.Namespace) -> int:
    from panelnav.processes import run_sensor

    return run_sensor(args.scenario, args.vehicle, args.port, args.seed, _bus(args, "sensor"))


def _cmd_planner(args: argparse.Namespace) -> int:
    from panelnav.processes import run_planner

    return run_planner(args.scenario, args.vehicle, args.port, _bus(args, "planner"), lockstep=args.lockstep)


def _cmd_gs(args: argparse.Namespace) -> int:
    from panelnav.bus_client import gs_request
    from panelnav.processes import run_gs

    verb = getattr(args, "gs_command", None)
    if verb is None:
        return run_gs(args.scenario, args.vehicle, args.port, _bus(args, "gs"))
    payload: dict = {}
    if verb in ("takeover", "pilot"):
        for name, key in (("heading", "heading_deg"), ("vrate", "vrate_mps"), ("airspeed", "airspeed_mps")):
            value = getattr(args, name)
            if value is not None:
                payload[key] = value
    if verb == "goal":
        payload = {"east_m": args.east, "north_m": args.north, "up_m": args.up}
    if verb == "ack" and args.kind:
        payload = {"kind": args.kind}
    if verb == "watch":
        from panelnav.gs_watch import watch

        return watch(args.vehicle, args.port, args.connect, args.secure, args.duration)
    reply = gs_request(verb, payload, args.vehicle, args.port, args.timeout, args.connect, args.secure)
    if not reply.get("ok"):
        raise UserError(f"ground station refused: {reply.get('error', 'no reason given')}")
    print(json.dumps(reply, indent=2) if args.json else _format_gs(verb, reply))
    return 0


def _cmd_bridge(args: argparse.Namespace) -> int:
    from panelnav.bus_client import bridge_request
    from panelnav.processes import run_bridge

    verb = getattr(args, "bridge_command", None)
    if verb is None:
        if not args.autopilot:
            raise UserError("--autopilot URL is required (e.g. udpin:0.0.0.0:14550, tcp:127.0.0.1:5760, "
                            "serial:/dev/ttyUSB0:57600)")
        if not args.heartbeat_timeout > 0:
            raise UserError(f"--heartbeat-timeout must be > 0, got {args.heartbeat_timeout}")
        return run_bridge(args.autopilot, args.vehicle, args.port, args.home, args.scenario, args.allow_any_type,
                          args.heartbeat_timeout, _bus(args, "bridge"), takeoff_m=args.takeoff,
                          signing_key=args.signing_key)
    reply = bridge_request(verb, args.vehicle, args.port, args.timeout, args.connect, args.secure)
    if not reply.get("ok"):
        raise UserError(f"bridge refused: {reply.get('error', 'no reason given')}")
    print(json.dumps(reply, indent=2) if args.json or verb == "status" else "engaged: commanding again")
    return 0


def _cmd_router(args: argparse.Namespace) -> int:
    from bridge.bus import BusConfig, BusOpenError, loopback
    from panelnav.router import run_router

    try:
        config = BusConfig(mode="router", listen=(args.listen or loopback(args.port),),
                           connect=(args.connect,) if args.connect else ())
    except BusOpenError as exc:
        raise UserError(str(exc)) from None
    return run_router(config)


def _cmd_health(args: argparse.Namespace) -> int:
    from pathlib import Path

    from panelnav.health import check_health, health_endpoint

    try:
        argv = Path(f"/proc/{args.pid}/cmdline").read_bytes().decode().split("\0")[:-1]
    except OSError as exc:
        print(f"unhealthy: no process {args.pid} ({exc.strerror})")
        return 1
    starts = [i for i, a in enumerate(argv) if Path(a).name == "panelnav" or a in ("panelnav", "panelnav.cli")]
    if not starts:
        print(f"unhealthy: process {args.pid} is not panelnav: {' '.join(argv)}")
        return 1
    try:
        target = build_parser().parse_args(argv[starts[0] + 1:])
    except SystemExit:
        print(f"unhealthy: process {args.pid}'s command line does not parse: {' '.join(argv)}")
        return 1
    role = {"record": "recorder"}.get(target.command, target.command)
    if role not in ("vehicle", "planner", "gs", "bridge", "sensor", "recorder", "router") or \
            getattr(target, "gs_command", None) or getattr(target, "bridge_command", None):
        raise UserError(f"`panelnav {target.command}` is not a process on the bus: nothing to check")
    endpoint = health_endpoint(target.listen, target.connect, target.port)
    healthy, why = check_health(role, getattr(target, "vehicle", "uav1"), endpoint, args.timeout,
                                getattr(target, "secure", None))
    print(("healthy: " if healthy else "unhealthy: ") + why)
    return 0 if healthy else 1


def _bus(args: argparse.Namespace, role: str):
    from panelnav.bus_roles import bus_for

    return bus_for(role, args.port, connect=args.connect, listen=args.listen, mode=args.mode, secure=args.secure)


def _format_gs(verb: str, reply: dict) -> str:
    if verb != "status":
        return " ".join(f"{k}: {v}" for k, v in reply.items() if k != "ok")
    from panelnav.gs_watch import status_lines

    return "\n".join(status_lines(reply))


def _cmd_view(args: argparse.Namespace) -> int:
    from panelnav.view import run_view

    return run_view(args.scenario, args.vehicle, args.port, args.foxglove_port, _bus(args, "recorder"), args.home)


def _cmd_up(args: argparse.Namespace) -> int:
    from panelnav.up import run_up

    if not args.speedup > 0:
        raise UserError(f"--speedup must be > 0, got {args.speedup}")
    s = run_up(args.scenario, args.speedup, args.out, args.vehicle, args.port, args.seed,
               status=True, lockstep=not args.free_run, secure=args.secure,
               view_port=args.foxglove_port if args.view else None)
    outcome = "reached the goal" if s["reached_goal"] else "did NOT reach the goal"
    if s["outcome"] == "interrupted":
        outcome = f"interrupted ({s.get('signal', 'stopped')})"
    print(f"{s['scenario']} (up, x{args.speedup:g}): {outcome}"
          f" {'at' if s['outcome'] == 'interrupted' else 'in'} {s['time_s']:.1f} s over {s['path_length_m']:.0f} m;"
          f" collisions {s['collisions']}, min clearance {s['min_clearance_m']} m; wrote {s['out']}")
    if "signal" in s:
        import signal

        return 128 + int(signal.Signals[s["signal"]])
    return 0


def _bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default="uav1", help="vehicle id (default uav1)")
    p.add_argument("--port", type=int, default=7447, help="embedded bus port on 127.0.0.1 (default 7447)")
    p.add_argument("--connect", help="connect to this Zenoh endpoint instead (e.g. tcp/10.0.0.2:7447)")
    p.add_argument("--listen", help="listen on this Zenoh endpoint instead (e.g. tcp/0.0.0.0:7447 in a container); "
                                    "the process then hosts the bus")
    p.add_argument("--mode", choices=["auto", "router", "client", "peer"], default="auto",
                   help="Zenoh mode (auto: a router where it listens, a client elsewhere; peer: Zenoh's own mesh)")
    p.add_argument("--secure", metavar="DIR", help="mutual TLS and access rules with the certificates of "
                                                   "`panelnav certs DIR` (every process of the chain alike)")


def _cmd_certs(args: argparse.Namespace) -> int:
    from bridge.security import make_certificates

    if args.days < 1:
        raise UserError("--days must be at least 1")
    written = make_certificates(args.dir, args.days)
    print(f"wrote {len(written) - 1} role certificates and the CA to {args.dir}: "
          + ", ".join(p.stem for p in written[1:]) + f"\nuse them with --secure {args.dir} on every process")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from panelnav.evaluate import DEFAULT_BASE, VARIANTS, evaluate, format_summary

    for name in ("n", "workers", "ablation_n"):
        value = getattr(args, name)
        if value is not None and value < (0 if name == "ablation_n" else 1):
            raise UserError(f"--{name.replace('_', '-')} must be at least {0 if name == 'ablation_n' else 1}")

    import time

    from bridge.stop_signals import signal_name
    from panelnav.eval_ray import EvalStoppedError
    from panelnav.progress import Progress, runs_line

    bar = Progress()
    t0 = time.monotonic()

    def progress(done: int, total: int, collisions: int) -> None:
        bar.update(runs_line(done, total, collisions, time.monotonic() - t0), force=done == total)

    variants = None
    if args.variants is not None:
        variants = [v.strip() for v in args.variants.split(",") if v.strip()]
        unknown = [v for v in variants if v not in VARIANTS]
        if unknown:
            raise UserError(f"--variants: unknown {', '.join(unknown)}; choose from {', '.join(VARIANTS)}")
    if args.ray is not None:
        from panelnav.eval_ray import require_ray

        require_ray()  # missing: one line saying how to install it, before any work
    ray = None if args.ray is None else True if args.ray == "" else args.ray
    try:
        summary = evaluate(args.n, args.seed, args.workers, args.out, args.ablation_n, args.base or DEFAULT_BASE,
                           progress=progress, variants=variants, ray=ray)
    except EvalStoppedError as stopped:
        bar.finish()
        print(f"panelnav eval: interrupted ({signal_name(stopped.signum)}) after {stopped.done} of "
              f"{stopped.total} flights; Ray shut down, nothing written", file=sys.stderr)
        return 128 + stopped.signum
    bar.finish()
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.target == "chain":
        from panelnav.bench_chain import format_chain_results, run_chain_bench

        if args.duration is not None and not args.duration > 0:
            raise UserError(f"--duration must be > 0, got {args.duration}")
        if args.samples is not None and not args.samples > 0:
            raise UserError(f"--samples must be > 0, got {args.samples}")
        if not 0.0 < args.speedup <= 100.0:
            raise UserError(f"--speedup must be in (0, 100], got {args.speedup}")
        samples = args.samples or (300 if args.quick else 3000)
        chain_results = run_chain_bench(duration_s=args.duration, scenario=args.scenario, samples=samples,
                                        speedup=args.speedup)
        print(json.dumps(chain_results, indent=2) if args.json else format_chain_results(chain_results))
        return 0
    if args.target == "mavlink":
        from panelnav.bench_mavlink import format_mavlink_results, run_mavlink_bench

        mav_results = run_mavlink_bench(duration_s=args.duration or (5.0 if args.quick else 20.0))
        print(json.dumps(mav_results, indent=2) if args.json else format_mavlink_results(mav_results))
        return 0
    if args.target == "fly":
        from panelnav.bench_fly import format_fly_results, run_fly_bench

        fly_results = run_fly_bench(args.scenario, repeats=1 if args.quick else max(1, args.repeats // 2))
        print(json.dumps(fly_results, indent=2) if args.json else format_fly_results(fly_results))
        return 0
    from panelnav.bench_planner import format_results, run_planner_bench

    results = run_planner_bench(quick=args.quick, repeats=args.repeats)
    print(json.dumps(results, indent=2) if args.json else format_results(results))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from panelnav.logs import LEVELS

    parser = argparse.ArgumentParser(
        prog="panelnav", description="Panel-method obstacle avoidance for fixed-wing UAVs."
    )
    parser.add_argument("--log-level", type=str.lower, choices=LEVELS, default=None,
                        help="what goes to stderr (default info for the chain's processes, record and up, "
                             "warning for one-shot commands; or $PANELNAV_LOG_LEVEL)")
    parser.add_argument("--log-json", action="store_true", default=None,
                        help="log one JSON object per line (or PANELNAV_LOG_JSON=1)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("field", help="solve the potential field of a scenario and print it")
    p.add_argument("scenario", help="scenario YAML file, e.g. configs/scenarios/paper-1.yaml")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=_cmd_field)

    p = sub.add_parser("fly", help="fly a scenario in one process and write log, summary and figures")
    p.add_argument("scenario", help="scenario YAML file")
    p.add_argument("--out", help="output folder (default out/<scenario name>)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.set_defaults(func=_cmd_fly)

    p = sub.add_parser("record", help="record every bus message of a vehicle to an MCAP file (Foxglove opens it)")
    p.add_argument("--out", required=True, help="MCAP file to write")
    p.add_argument("--duration", type=float, default=None, help="seconds of wall time (default: until Ctrl-C)")
    p.add_argument("--scenario", help="also record the Foxglove view's channels (3D scene, map, references) "
                                      "for this scenario's flight")
    _bus_args(p)
    p.set_defaults(func=_cmd_record)

    p = sub.add_parser("plot", help="redraw the figures from a flight log (folder, flight.csv or .mcap)")
    p.add_argument("log", help="output folder of `panelnav fly`/`up`, its flight.csv, or a recording .mcap")
    p.add_argument("--out", help="where to write the PNGs (default: beside the log)")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("vehicle", help="run the simulated vehicle on the bus (it hosts the bus; it owns the clock)")
    p.add_argument("scenario")
    p.add_argument("--speedup", type=float, default=1.0, help="vehicle time per wall time (default 1)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--lockstep", action="store_true",
                   help="at each guidance tick wait (at most 1 s) for the command answering the state")
    p.add_argument("--time-limit", type=float, help="seconds of vehicle time to fly (default: the scenario's)")
    p.add_argument("--mavlink", action="append", metavar="URL",
                   help="serve MAVLink like ArduPlane on URL (udpout:HOST:PORT, udpin:, tcpin:, serial:DEV[:BAUD]);"
                        " repeat for more links; state and commands then go over MAVLink, not the bus")
    p.add_argument("--home", help="LAT,LON,ALT of the ENU origin for --mavlink (default: the scenario's home)")
    p.add_argument("--mavlink-signing-key", metavar="FILE",
                   help="MAVLink 2 signing on the --mavlink links (64 hex digits or a passphrase)")
    _bus_args(p)
    p.set_defaults(func=_cmd_vehicle)

    p = sub.add_parser("bridge", help="connect a MAVLink autopilot (ArduPlane, PX4) to the bus"
                                      " (it hosts the bus), or ask the bridge")
    p.add_argument("--autopilot", metavar="URL",
                   help="udpin:0.0.0.0:14550, udpout:HOST:PORT, tcp:HOST:PORT, serial:/dev/ttyUSB0:57600, ...")
    p.add_argument("--home", help="LAT,LON,ALT of the ENU origin (default: the scenario's home, else SITL's CMAC)")
    p.add_argument("--scenario", help="scenario (its home, and the bank and vertical-rate limits of its aircraft)")
    p.add_argument("--allow-any-type", action="store_true", help="command a vehicle that is not a fixed wing")
    p.add_argument("--heartbeat-timeout", type=float, default=30.0, help="seconds to wait for the autopilot")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: sign every frame, accept only validly signed ones (64 hex or passphrase)")
    p.add_argument("--takeoff", type=float, metavar="ALT",
                   help="ArduPlane SITL convenience: set TKOFF_ALT, TAKEOFF mode, arm, wait for ALT m, then bridge")
    _bus_args(p)
    p.set_defaults(func=_cmd_bridge, bridge_command=None)
    verbs = p.add_subparsers(dest="bridge_command", metavar="VERB")
    for verb, text in BRIDGE_VERBS.items():
        v = verbs.add_parser(verb, help=text)
        _bus_args(v)
        v.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for an answer")
        v.add_argument("--json", action="store_true")

    p = sub.add_parser("sensor", help="run the scenario's simulated range finder on the bus state (SITL, hardware)")
    p.add_argument("scenario")
    p.add_argument("--seed", type=int, default=None)
    _bus_args(p)
    p.set_defaults(func=_cmd_sensor)

    p = sub.add_parser("planner", help="run the avoidance planner on the bus")
    p.add_argument("scenario")
    p.add_argument("--lockstep", action="store_true",
                   help="fold in the scans up to a state before answering it (pair with vehicle --lockstep)")
    _bus_args(p)
    p.set_defaults(func=_cmd_planner)

    p = sub.add_parser("gs", help="run the ground station, or talk to the running one (status, takeover, ...)")
    p.add_argument("--scenario", help="scenario (limits and cruise airspeed) when running the station")
    _bus_args(p)
    p.set_defaults(func=_cmd_gs, gs_command=None)
    verbs = p.add_subparsers(dest="gs_command", metavar="VERB")
    for verb, text in GS_VERBS.items():
        v = verbs.add_parser(verb, help=text)
        _bus_args(v)
        v.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for an answer")
        v.add_argument("--json", action="store_true")
        if verb in ("takeover", "pilot"):
            v.add_argument("--heading", type=float, help="degrees clockwise from North")
            v.add_argument("--vrate", type=float, help="m/s, up positive")
            v.add_argument("--airspeed", type=float, help="m/s")
        if verb == "goal":
            for name in ("east", "north", "up"):
                v.add_argument(name, type=float, help="metres (local ENU)")
        if verb == "ack":
            v.add_argument("--kind", help="the alarm to acknowledge (default: every acknowledgeable one)")
    v = verbs.add_parser("watch", help="live view: mode, position, reference vs actual, boxes, alarms, events")
    _bus_args(v)
    v.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: Ctrl-C)")

    p = sub.add_parser("up", help="start vehicle, planner and gs as processes, watch, stop, write the flight")
    p.add_argument("scenario")
    p.add_argument("--speedup", type=float, default=1.0, help="at most this many times real time (default 1)")
    p.add_argument("--free-run", action="store_true",
                   help="no lockstep: the vehicle never waits for the planner (latency then costs vehicle time)")
    p.add_argument("--out", help="output folder (default out/<scenario>-up)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--vehicle", default="uav1")
    p.add_argument("--port", type=int, default=7447)
    p.add_argument("--secure", metavar="DIR", help="the whole chain on mutual TLS with access rules "
                                                   "(certificates from `panelnav certs DIR`)")
    p.add_argument("--view", action="store_true",
                   help="also start `panelnav view`: the flight live in Foxglove on ws://127.0.0.1:FOXGLOVE_PORT")
    p.add_argument("--foxglove-port", type=int, default=8765, help="the view's WebSocket port (default 8765)")
    p.set_defaults(func=_cmd_up)

    p = sub.add_parser("view", help="serve the flight live to Foxglove (WebSocket on 127.0.0.1; a bus client)")
    p.add_argument("--scenario", help="scenario (map home, true obstacles, goals, wingspan) of a simulated flight")
    p.add_argument("--home", help="LAT,LON,ALT of the ENU origin (default: the scenario's, else SITL's CMAC)")
    p.add_argument("--foxglove-port", type=int, default=8765,
                   help="WebSocket port on 127.0.0.1 (default 8765, Foxglove's; 0: any free one)")
    _bus_args(p)
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser("router", help="run a Zenoh router (what zenohd is) for a chain across containers or hosts")
    p.add_argument("--port", type=int, default=7447, help="listen on 127.0.0.1:PORT (default 7447)")
    p.add_argument("--listen", help="listen on this Zenoh endpoint instead (e.g. tcp/0.0.0.0:7447 in a container)")
    p.add_argument("--connect", help="also link to this router (e.g. tcp/10.0.0.2:7447)")
    p.set_defaults(func=_cmd_router)

    p = sub.add_parser("health", help="is this container's panelnav process up and on the bus? (the image's "
                                      "healthcheck; exit 0 if so)")
    p.add_argument("--pid", type=int, default=1, help="the process to check (default 1, a container's own)")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the bus and the answer")
    p.set_defaults(func=_cmd_health)

    p = sub.add_parser("certs", help="make a CA and one certificate per role for a secured bus (--secure DIR)")
    p.add_argument("dir", help="folder to write ca.pem and <role>.pem / <role>-key.pem into")
    p.add_argument("--days", type=int, default=365, help="validity (default 365)")
    p.set_defaults(func=_cmd_certs)

    p = sub.add_parser("eval", help="Monte Carlo safety evaluation on seeded random obstacle fields")
    p.add_argument("--n", type=int, default=500, help="base runs (default 500)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--out", default="out/eval", help="output folder (default out/eval)")
    p.add_argument("--ablation-n", type=int, default=40, help="runs per ablation, on the first seeds (default 40)")
    p.add_argument("--base", help="scenario whose planner, map, sensor and aircraft settings every run uses "
                                  "(default configs/scenarios/paper-1.yaml)")
    p.add_argument("--variants", help="comma-separated ablations to fly (default all), e.g. 'monitor off'")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="fly as Ray tasks: alone, on a local Ray instance started for this run (--workers CPUs); "
                        "'auto' or HOST:PORT joins a cluster started with `ray start` (needs panelnav[ray])")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser("bench", help="measure speed (numbers for the README)")
    p.add_argument("target", choices=["planner", "fly", "chain", "mavlink"], help="what to measure")
    p.add_argument("--scenario", help="scenario for `bench fly` (default paper-1) and `bench chain` (default paper-2)")
    p.add_argument("--quick", action="store_true", help="smaller sizes and fewer repeats")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats per case (best is kept)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--duration", type=float,
                   help="`bench chain`: at most this many wall seconds (default: until --samples are taken); "
                        "`bench mavlink`: seconds (default 20)")
    p.add_argument("--samples", type=int,
                   help="`bench chain`: state -> command samples to take (default 3000, 300 with --quick)")
    p.add_argument("--speedup", type=float, default=2.0,
                   help="`bench chain`: vehicle time per wall second, free running (default 2)")
    p.set_defaults(func=_cmd_bench)
    return parser


LONG_RUNNING = ("vehicle", "planner", "gs", "sensor", "bridge", "record", "up", "view", "router")
"""Commands that run until stopped or done: they log at info by default (one-shot ones at warning)."""


def _process_name(args: argparse.Namespace) -> str:
    """How log lines name this process: the command, or ``gs status`` for a verb."""
    verb = getattr(args, "gs_command", None) or getattr(args, "bridge_command", None)
    return f"{args.command} {verb}" if verb else args.command


def _setup(args: argparse.Namespace) -> None:
    """Logging, stop signals and (for a child of `up`) following the parent, before any work."""
    import os

    from bridge.stop_signals import install_early_exit
    from panelnav.logs import default_json, default_level, setup_logging
    from panelnav.parent_death import follow_parent

    long_running = args.command in LONG_RUNNING and _process_name(args) == args.command
    level = args.log_level or (default_level() if long_running or "PANELNAV_LOG_LEVEL" in os.environ
                               else "warning")
    setup_logging(_process_name(args), level, default_json() if args.log_json is None else args.log_json)
    install_early_exit()
    follow_parent()


def main(argv: Sequence[str] | None = None) -> int:
    from bridge.bus import BusOpenError
    from bridge.stop_signals import StopRequested
    from planner.errors import FieldError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _setup(args)
        return int(args.func(args))
    except StopRequested as exc:  # a signal before (or after) the part that stops cleanly
        import logging

        logging.getLogger("panelnav.cli").warning("stopped by %s", exc)
        return exc.exit_status
    except (UserError, BusOpenError) as exc:
        print(f"panelnav: error: {exc}", file=sys.stderr)
        return 2
    except FieldError as exc:
        print(f"panelnav: field error ({type(exc).__name__}): {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("panelnav: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and closed: not an error
        sys.stderr.close()
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

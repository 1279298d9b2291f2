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

from panelnav.errors import UserError


def _cmd_field(args: argparse.Namespace) -> int:
    from panelnav.field_report import format_report, solve_scenario
    from panelnav.scenario import load_scenario

    _, report = solve_scenario(load_scenario(args.scenario))
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from panelnav.bench_planner import format_results, run_planner_bench

    if args.target != "planner":
        raise UserError(f"unknown benchmark {args.target!r}; available: planner")
    results = run_planner_bench(quick=args.quick, repeats=args.repeats)
    print(json.dumps(results, indent=2) if args.json else format_results(results))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="panelnav", description="Panel-method obstacle avoidance for fixed-wing UAVs."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("field", help="solve the potential field of a scenario and print it")
    p.add_argument("scenario", help="scenario YAML file, e.g. configs/scenarios/paper-1.yaml")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=_cmd_field)

    p = sub.add_parser("bench", help="measure speed (numbers for the README)")
    p.add_argument("target", choices=["planner"], help="what to measure")
    p.add_argument("--quick", action="store_true", help="smaller sizes and fewer repeats")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats per case (best is kept)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from planner.errors import FieldError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UserError as exc:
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

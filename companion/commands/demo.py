"""``companion demo``: plan, fly, avoid and land on the built-in simulator (README main job)."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "demo",
        help="fly an ASPSO mission with ECAVF avoidance on the built-in simulator",
        description=(
            "Start the built-in MAVLink vehicle simulator, the simulated obstacle sensor and "
            "the companion service in one process, request a mission over the bus, fly it "
            "(avoiding moving obstacles that cross the path), land, and write the run "
            "directory: flight_log.jsonl, truth.csv, summary.json, mission.plan, "
            "plan_report.json and (viz extra) flight.png. No broker needed."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--out", default="runs/demo", help="run directory")
    p.add_argument(
        "--autopilot", choices=("px4", "ardupilot"), default="px4", help="simulator personality"
    )
    p.add_argument(
        "--scenario",
        default="table4-1",
        help="scenario of the service's world (params/worlds/paper-4km.toml)",
    )
    p.add_argument("--seed", type=int, default=1, help="planner and sensor seed")
    p.add_argument(
        "--speedup",
        type=float,
        default=20.0,
        help="simulated seconds per wall second (simulator, sensors and service)",
    )
    p.add_argument("--params", default=None, help="service params TOML (default: packaged)")
    p.add_argument(
        "--obstacles",
        default=None,
        help="obstacle/encounter TOML (default: packaged demo_obstacles.toml)",
    )
    p.add_argument(
        "--broker",
        default=None,
        help="use MQTT at this URL (mqtt://host:port) instead of the in-process bus",
    )
    p.add_argument("--algorithm", choices=("pso", "spso", "aspso"), default=None)
    p.add_argument("--population", type=int, default=None)
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--method", default=None, help="avoidance method of avoidance.toml")
    p.add_argument("--timeout", type=float, default=600.0, help="wall-clock limit in seconds")
    p.add_argument("--no-plot", action="store_true", help="skip flight.png")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from companion.errors import CompanionError
    from companion.service.demo import DemoConfig, run_demo

    if not args.speedup > 0:
        raise CompanionError("--speedup must be > 0")
    for name in ("population", "iterations"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise CompanionError(f"--{name} must be >= 1")
    tty = sys.stderr.isatty()

    def progress(msg: str) -> None:
        if tty or args.verbose:
            print(f"[demo] {msg}", file=sys.stderr, flush=True)

    cfg = DemoConfig(
        out_dir=Path(args.out),
        autopilot=args.autopilot,
        scenario=args.scenario,
        seed=args.seed,
        speedup=args.speedup,
        params_file=args.params,
        obstacles_file=args.obstacles,
        broker=args.broker,
        algorithm=args.algorithm,
        population=args.population,
        iterations=args.iterations,
        method=args.method,
        timeout_s=args.timeout,
        plot=not args.no_plot,
        progress=progress,
    )
    summary = asyncio.run(run_demo(cfg))
    if args.json:
        print(json.dumps(summary, indent=1, default=str))
    else:
        clear = summary.get("min_obstacle_clearance_m")
        terrain = summary.get("min_terrain_clearance_en_route_agl_m")
        print(
            f"demo {summary['outcome']}: success={summary['success']} "
            f"reached_goal={summary['reached_goal']} landed={summary['landed']} "
            f"avoidance_episodes={summary['avoidance_episodes']} "
            f"min_obstacle_clearance={clear} m "
            f"min_terrain_clearance_en_route={terrain} m "
            f"sim_time={summary['sim_time_s']} s wall_time={summary['wall_time_s']} s\n"
            f"run directory: {args.out}"
        )
    return 0 if summary["success"] else 1

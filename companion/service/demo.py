"""``companion demo``: the whole product on one machine, no broker needed (issue 5 item 5).

Starts, on one scaled clock (``speedup``):

1. the built-in MAVLink vehicle simulator (PX4 or ArduPilot personality) at the scenario's
   start, on a UDP port of 127.0.0.1 -- the service talks to it in real MAVLink bytes;
2. the bus: the in-process bus by default, or MQTT when ``broker`` is given;
3. the obstacle world and the simulated sensor (``companion.sim.world`` / ``sensors``),
   with the moving obstacles of ``companion/params/demo_obstacles.toml`` placed across the
   planned path;
4. the companion service, and a ground-station side that requests the mission over the bus
   and waits for the outcome.

While it flies, a *truth monitor* samples the simulator's real state (not the telemetry) to
measure what the service cannot fake: the clearance to every obstacle surface and to the
terrain (DEM + Peak mountains). The run directory gets ``flight_log.jsonl`` (the service's
log), ``truth.csv``, ``summary.json``, ``mission.plan``, ``plan_report.json`` and, with the
viz extra, ``flight.png``.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import logging
import math
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import msgspec
import numpy as np

from companion.clock import ScaledClock
from companion.errors import CompanionError
from companion.geo.frames import GeoOrigin
from companion.messaging.bus import mission_ack_topic, mission_request_topic
from companion.messaging.schema import GoalScenario, MissionAck, MissionRequest, Validator
from companion.service.orchestrator import CompanionService
from companion.service.params import ServiceParams, load_service_params
from companion.service.states import ServiceState
from companion.sim.sensors import SensorParams, SimulatedSensor
from companion.sim.world import ObstacleWorld, load_obstacle_file
from companion.world.model import load_world

__all__ = ["DemoConfig", "run_demo", "simulated_vehicle"]

log = logging.getLogger("companion.demo")


@dataclass
class DemoConfig:
    out_dir: Path
    autopilot: Literal["px4", "ardupilot"] = "px4"
    scenario: str = "table4-1"
    seed: int = 1
    speedup: float = 10.0
    params_file: str | None = None
    obstacles_file: str | None = None
    broker: str | None = None
    algorithm: str | None = None
    population: int | None = None
    iterations: int | None = None
    method: str | None = None
    timeout_s: float = 600.0
    plot: bool = True
    replan_during_avoidance: bool = False
    progress: Callable[[str], None] | None = None
    sensor: SensorParams = field(default_factory=SensorParams)


def _params(cfg: DemoConfig) -> ServiceParams:
    p = load_service_params(cfg.params_file)
    planning = msgspec.structs.replace(
        p.planning,
        seed=cfg.seed,
        algorithm=cfg.algorithm or p.planning.algorithm,
        population=cfg.population if cfg.population is not None else p.planning.population,
        iterations=cfg.iterations if cfg.iterations is not None else p.planning.iterations,
    )
    avoidance = p.avoidance
    if cfg.method is not None:
        avoidance = msgspec.structs.replace(avoidance, method=cfg.method)
    return msgspec.structs.replace(p, planning=planning, avoidance=avoidance)


async def run_demo(cfg: DemoConfig) -> dict[str, Any]:
    """Fly the demo; returns the summary (also written to ``out_dir/summary.json``)."""
    from companion.sim.vehicle import SimulatorServer

    say = cfg.progress or (lambda _msg: None)
    t_wall0 = time.perf_counter()
    params = _params(cfg)
    world = load_world(params.planning.world)
    sc = world.scenario(cfg.scenario)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("flight_log.jsonl", "truth.csv", "summary.json", "flight.png"):
        (out / stale).unlink(missing_ok=True)

    clock = ScaledClock(cfg.speedup)
    sim = simulated_vehicle(world, sc.name, cfg.autopilot, clock)
    obstacles, encounters = load_obstacle_file(
        cfg.obstacles_file or str(_packaged("demo_obstacles.toml"))
    )
    oworld = ObstacleWorld(
        obstacles=list(obstacles), cruise_speed_m_s=params.mission.cruise_speed_m_s
    )
    rng = np.random.default_rng([cfg.seed, 5])
    truth: list[dict[str, Any]] = []
    summary: dict[str, Any] = {
        "autopilot": cfg.autopilot,
        "world": world.name,
        "scenario": sc.name,
        "seed": cfg.seed,
        "speedup": cfg.speedup,
        "bus": "mqtt" if cfg.broker else "in-process",
        "avoidance_method": params.avoidance.method,
    }

    async with contextlib.AsyncExitStack() as stack:
        server = await stack.enter_async_context(SimulatorServer(sim, "udpin:127.0.0.1:0"))
        svc_bus, gcs_bus = await _buses(stack, cfg, params, clock)
        service = CompanionService(
            params,
            bus=svc_bus,
            connect_url=server.client_url(),
            clock=clock,
            run_dir=out,
            world=world,
        )
        sensor = SimulatedSensor(oworld, svc_bus, params.vehicle_id, clock, cfg.sensor, rng)
        svc_task = asyncio.create_task(service.run(), name="demo-service")
        sensor_task = asyncio.create_task(sensor.run(), name="demo-sensor")
        replan_task = (
            asyncio.create_task(_background_replan(service, summary), name="demo-replan")
            if cfg.replan_during_avoidance
            else None
        )
        monitor_task = asyncio.create_task(
            _monitor(sim, world, oworld, clock, truth, lambda: str(service.sm.state)),
            name="demo-truth",
        )
        outcome = "timeout"
        try:
            say(f"simulator ({cfg.autopilot}) on {server.client_url()}, speedup {cfg.speedup:g}")
            await _wait(
                lambda: service.sm.state != ServiceState.CONNECTING or svc_task.done(), 30.0
            )
            if svc_task.done():
                svc_task.result()
            ack = await _request(gcs_bus, params.vehicle_id, sc.name, clock, say)
            summary["ack"] = msgspec.to_builtins(ack) if ack else None
            if ack is None or not ack.accepted:
                outcome = "rejected" if ack else "no-ack"
            else:
                await _wait(
                    lambda: (
                        service.mission is not None
                        or service.sm.state in (ServiceState.IDLE, ServiceState.HOLD)
                    ),
                    60.0,
                )
                if service.mission is not None:
                    oworld.set_path(service.mission.waypoints_enu_m, list(encounters))
                say(
                    f"planned {len(service.mission.waypoints_enu_m) if service.mission else 0} "
                    f"waypoints; flying"
                )
                last = [""]

                def finished() -> bool:
                    st = service.sm.state
                    if str(st) != last[0]:
                        last[0] = str(st)
                        say(f"state: {st}")
                    return st in (ServiceState.DONE, ServiceState.HOLD) or svc_task.done()

                done = await _wait(finished, cfg.timeout_s)
                outcome = str(service.sm.state) if done else "timeout"
        finally:
            summary["service"] = service.summary()
            service.stop("demo finished")
            with contextlib.suppress(Exception):
                await asyncio.wait_for(svc_task, 15.0)
            for t in (sensor_task, monitor_task, replan_task):
                if t is None:
                    continue
                t.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t

    summary["service_bus"] = {
        "reconnects": int(getattr(svc_bus, "reconnects", 0)),
        "status_seqs": list(service.status_seqs),
        "stats": msgspec.to_builtins(svc_bus.stats()),
    }
    summary.update(_truth_summary(truth, service, world, sc, outcome))
    summary["wall_time_s"] = round(time.perf_counter() - t_wall0, 2)
    summary["sim_time_s"] = round(truth[-1]["t_s"] - truth[0]["t_s"], 2) if truth else 0.0
    summary["max_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    summary["sensor"] = {
        "reports_sent": sensor.reports_sent,
        "reports_dropped": sensor.reports_dropped,
    }
    _write_truth(out / "truth.csv", truth)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    if cfg.plot:
        try:
            from companion.viz.flight_plots import plot_flight

            plot_flight(
                out / "flight.png",
                world,
                truth,
                oworld,
                service.mission.outcome.path_amsl if service.mission else None,
            )
            summary["plot"] = str(out / "flight.png")
        except ImportError as exc:
            summary["plot"] = f"skipped: {exc}"
    return summary


def simulated_vehicle(world: Any, scenario: str, autopilot: str, clock: ScaledClock) -> Any:
    """A built-in simulator vehicle standing on the terrain at the scenario's start, whose
    ground is the world's terrain (it lands and stands on the DEM + Peak mountains)."""
    from companion.sim.vehicle import VehicleSim

    sc = world.scenario(scenario)
    x0, y0 = float(sc.start_agl[0]), float(sc.start_agl[1])
    ground0 = float(world.terrain.height_m(x0, y0))
    lat, lon, _ = world.origin.local_to_geodetic(x0, y0, ground0)

    def ground_amsl(lat_deg: float, lon_deg: float) -> float:
        e, n, _u = world.origin.geodetic_to_local(lat_deg, lon_deg, 0.0)
        return float(world.terrain.height_m(float(e), float(n)))

    return VehicleSim(
        autopilot, GeoOrigin(float(lat), float(lon), ground0), clock, ground_amsl=ground_amsl
    )


def _packaged(name: str) -> Path:
    from companion.config import packaged_params

    return packaged_params(name)


async def _buses(
    stack: contextlib.AsyncExitStack, cfg: DemoConfig, params: ServiceParams, clock: ScaledClock
) -> tuple[Any, Any]:
    if cfg.broker is None:
        from companion.messaging.bus import InProcessBus

        bus = await stack.enter_async_context(InProcessBus(validator=Validator(wall=clock.utc_s)))
        return bus, bus
    from companion.messaging.mqtt_bus import MqttBus, mqtt_params_from_url

    mp = mqtt_params_from_url(cfg.broker)
    svc = await stack.enter_async_context(
        MqttBus(mp, vehicle_id=params.vehicle_id, clock=clock, wall=clock.utc_s)
    )
    gcs = await stack.enter_async_context(MqttBus(mp, clock=clock, wall=clock.utc_s))
    for b in (svc, gcs):
        if not await b.wait_connected(10.0):
            raise CompanionError(f"cannot reach MQTT broker {cfg.broker}: {b.last_error}")
    return svc, gcs


async def _background_replan(service: CompanionService, summary: dict[str, Any]) -> None:
    """At the first avoidance episode, run a full-size global plan in the planner worker
    while the setpoints stream (the jitter figure of the service benchmark)."""
    from companion.service.planning_job import PlanJob

    while service.sm.state != ServiceState.AVOIDING:
        await asyncio.sleep(0.01)
    t0 = time.perf_counter()
    summary["background_replan"] = {"started_sim_s": service.clock.now_s(), "finished": False}
    job = PlanJob(
        world=service.world.source or service.world.name,
        scenario="table4-2",
        algorithm="aspso",
        seed=99,
    )
    outcome = await service._plan(job)
    summary["background_replan"].update(
        finished=True,
        ok=outcome.ok,
        wall_s=round(time.perf_counter() - t0, 3),
        finished_sim_s=service.clock.now_s(),
        plan_time_s=outcome.plan_time_s,
    )


async def _wait(pred: Callable[[], bool], timeout_wall_s: float) -> bool:
    deadline = time.monotonic() + timeout_wall_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        await asyncio.sleep(0.05)
    return True


async def _request(
    bus: Any, vehicle_id: str, scenario: str, clock: ScaledClock, say: Callable[[str], None]
) -> MissionAck | None:
    req = MissionRequest(
        ts=clock.utc_s(),
        seq=1,
        request_id=f"demo-{int(time.time())}",
        vehicle_id=vehicle_id,
        goal=GoalScenario(scenario=scenario),
    )
    async with bus.subscribe(mission_ack_topic(vehicle_id)) as sub:
        await bus.publish(mission_request_topic(vehicle_id), req)
        say(f"mission requested: scenario {scenario}; planning")
        deadline = time.monotonic() + 300.0
        while time.monotonic() < deadline:
            try:
                item = await sub.next(5.0)
            except TimeoutError:
                continue
            if item is None:
                break
            _topic, msg = item
            if isinstance(msg, MissionAck) and msg.request_id == req.request_id:
                say(f"mission ack: accepted={msg.accepted} {msg.reason}")
                return msg
    return None


async def _monitor(
    sim: Any,
    world: Any,
    oworld: ObstacleWorld,
    clock: ScaledClock,
    truth: list[dict[str, Any]],
    service_state: Callable[[], str],
) -> None:
    """Sample the simulator's true state every 0.1 simulated seconds."""
    while True:
        await clock.sleep(0.1)
        st = sim.state
        e, n, u = world.origin.geodetic_to_local(st.lat_deg, st.lon_deg, st.alt_amsl_m)
        p = np.array([float(e), float(n), float(u)])
        t = clock.now_s()
        ground = float(world.terrain.height_m(p[0], p[1]))
        truth.append(
            {
                "t_s": round(t, 3),
                "x_m": p[0],
                "y_m": p[1],
                "z_amsl_m": p[2],
                "agl_m": p[2] - ground,
                "obstacle_clearance_m": oworld.clearance_m(t, p),
                "speed_m_s": float(np.linalg.norm(st.velocity_ned_m_s)),
                "armed": float(st.armed),
                "landed": float(st.landed),
                "mode": st.mode,
                "service_state": service_state(),
            }
        )


def _truth_summary(
    truth: list[dict[str, Any]], service: CompanionService, world: Any, sc: Any, outcome: str
) -> dict[str, Any]:
    airborne = [r for r in truth if not r["landed"]]
    clear = [r["obstacle_clearance_m"] for r in truth if math.isfinite(r["obstacle_clearance_m"])]
    min_clear = min(clear) if clear else None
    min_agl = min(r["agl_m"] for r in airborne) if airborne else None
    # en route = between takeoff and landing (the clearance the planner and the avoider own)
    en_route = [r for r in truth if r["service_state"] in ("mission", "avoiding", "resuming")]
    min_agl_route = min(r["agl_m"] for r in en_route) if en_route else None
    goal_xy = np.asarray(sc.goal_agl[:2], float)
    reached = False
    if service.mission is not None and truth:
        last_wp = service.mission.waypoints_enu_m[-1]
        closest = min(float(np.hypot(r["x_m"] - last_wp[0], r["y_m"] - last_wp[1])) for r in truth)
        reached = closest <= 3.0 * service.params.mission.acceptance_radius_m
        goal_xy = last_wp[:2]
    final = truth[-1] if truth else None
    return {
        "outcome": outcome,
        "success": outcome == "done" and reached and (min_clear is None or min_clear > 0),
        "reached_goal": reached,
        "landed": bool(final and final["landed"]),
        "disarmed": bool(final and not final["armed"]),
        "final_distance_to_goal_m": (
            round(float(np.hypot(final["x_m"] - goal_xy[0], final["y_m"] - goal_xy[1])), 2)
            if final
            else None
        ),
        "min_obstacle_clearance_m": None if min_clear is None else round(min_clear, 2),
        "collision": bool(min_clear is not None and min_clear <= 0),
        "min_terrain_clearance_agl_m": None if min_agl is None else round(min_agl, 2),
        "min_terrain_clearance_en_route_agl_m": (
            None if min_agl_route is None else round(min_agl_route, 2)
        ),
        "avoidance_episodes": len(service.episodes),
        "truth_samples": len(truth),
    }


def _write_truth(path: Path, truth: list[dict[str, Any]]) -> None:
    if not truth:
        return
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(truth[0]))
        w.writeheader()
        for r in truth:
            w.writerow(
                {
                    k: (round(v, 3) if isinstance(v, float) and math.isfinite(v) else v)
                    for k, v in r.items()
                }
            )


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)

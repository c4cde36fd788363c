"""`mmr-server`: serve robots from a configuration, or run one scenario against the emulator.

    mmr-server serve --config deploy/youbot.toml
    mmr-server run scenarios/sync_box.toml --lockstep --trace out/sync_box.mcap --summary out/sync_box.json

Exit status: 0 = success (run: completed and met the scenario's criteria); 1 = the run failed or did
not pass; 2 = bad command line, configuration or scenario (one line naming the file and field).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import signal
import sys
import time
from pathlib import Path

from .config import ConfigError, load_config
from .scenario import ScenarioError

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def _setup_logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def _loop_factory(use_uvloop: bool):
    if use_uvloop:
        try:
            import uvloop

            return uvloop.new_event_loop
        except ImportError:
            pass
    return None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mmr-server", description=__doc__.split("\n\n")[0])
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("serve", help="accept robots and run the configured groups until interrupted")
    s.add_argument("--config", required=True, type=Path, help="server configuration (TOML, schema mmr-server/1)")
    s.add_argument("--host", help="override server.host")
    s.add_argument("--port", type=int, help="override server.port")
    s.add_argument("--trace-dir", type=Path, help="write an MCAP trace of every run here (overrides server.trace_dir)")
    s.add_argument("--live", nargs="?", const="", default=None, metavar="HOST:PORT",
                   help="publish each run live over the Foxglove WebSocket protocol (default 127.0.0.1:8765; "
                        "group i of the configuration uses PORT + i)")
    s.add_argument("--live-rate", type=_rate_hz, default=None, metavar="HZ",
                   help=_LIVE_RATE_HELP)
    s.add_argument("--summary-dir", type=Path, help="write a JSON summary of every run here")
    r = sub.add_parser("run", help="run one scenario against the bundled emulator, to the end")
    r.add_argument("scenario", type=Path)
    mode = r.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", help="deterministic, as fast as the CPU allows")
    mode.add_argument("--realtime", action="store_true", help="real time at the scenario's period (default)")
    r.add_argument("--trace", type=Path, help="write the run's MCAP trace here")
    r.add_argument("--live", nargs="?", const="", default=None, metavar="HOST:PORT",
                   help="publish the run live over the Foxglove WebSocket protocol (default 127.0.0.1:8765)")
    r.add_argument("--live-rate", type=_rate_hz, default=None, metavar="HZ",
                   help=_LIVE_RATE_HELP)
    r.add_argument("--summary", type=Path, help="write the run's JSON summary here")
    r.add_argument("--plots", type=Path, help="write the paper's figures (PNG) from the trace into this directory")
    r.add_argument("--timeout", type=float, default=None, help="give up after this many wall-clock seconds")
    r.add_argument(
        "--stale-periods", type=int, default=10,
        help="real time: safe stop after this many periods without a State (default 10; a real robot uses 3)",
    )
    r.add_argument("--no-progress", action="store_true", help="do not print progress lines")
    r.add_argument("--client", choices=("python", "cpp"), default="python",
                   help="the robot side: the bundled Python emulator (default) or the C++ robot client's sim "
                        "backend (robot_client/, built with CMake)")
    from .sweep import add_sweep_parser  # issue 12: `mmr-server sweep`, all of it in sweep.py

    add_sweep_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    _setup_logging(args.log_level)
    try:
        if getattr(args, "live_rate", None) is not None and args.live is None:
            raise ConfigError("--live-rate needs --live")
        if args.command == "serve":
            return _serve(args)
        if args.command == "sweep":
            return args.sweep_main(args)
        return _run(args)
    except (ConfigError, ScenarioError) as err:
        print(f"mmr-server: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("mmr-server: interrupted", file=sys.stderr)
        return EXIT_FAILED


def _run(args) -> int:
    from .runner import emulator_settings, run_scenario
    from .summary import write_summary

    if not args.scenario.is_file():
        print(f"mmr-server: {args.scenario}: no such scenario file", file=sys.stderr)
        return EXIT_USAGE
    trace = args.trace
    if args.plots and trace is None:
        trace = args.plots / "trace.mcap"  # the figures are drawn from a trace
    lockstep = bool(args.lockstep)
    print(f"mmr-server: running {args.scenario} ({'lockstep' if lockstep else 'real time'})", file=sys.stderr)
    with asyncio.Runner(loop_factory=_loop_factory(True)) as runner:
        outcome = runner.run(
            run_scenario(
                args.scenario, lockstep=lockstep, trace_path=trace, timeout_s=args.timeout,
                live=_live_address(args.live), live_rate_hz=args.live_rate, client=args.client,
                settings=emulator_settings(stale_periods=args.stale_periods,
                                           command_timeout_periods=max(3, args.stale_periods)),
                progress_stream=None if args.no_progress else sys.stderr,
            )
        )
    for e in outcome.errors:
        print(f"mmr-server: {e}", file=sys.stderr)
    if outcome.result is None:
        print("mmr-server: the run produced no result", file=sys.stderr)
        return EXIT_FAILED
    summary = outcome.result.summary
    summary["wall_s"] = outcome.wall_s
    summary["emulator_returncode"] = outcome.emulator_returncode
    if args.summary:
        write_summary(args.summary, summary)
    if args.plots and trace is not None and Path(trace).exists():
        from mmr_trace import plot_trace

        for png in plot_trace(trace, args.plots):
            print(f"mmr-server: wrote {png}", file=sys.stderr)
    _print_summary(summary, sys.stderr)
    return EXIT_OK if outcome.ok else EXIT_FAILED


def _print_summary(summary: dict, out) -> None:
    stop = summary.get("stop") or {}
    print(
        f"mmr-server: {summary['scenario']}: {summary['ticks']} ticks, stop {stop.get('code')}"
        f"{' (' + str(stop.get('robot')) + ': ' + str(stop.get('reason')) + ')' if stop.get('robot') else ''}, "
        f"wall {summary.get('wall_s', 0):.1f} s",
        file=out,
    )
    for rid, m in summary.get("robots", {}).items():
        print(
            f"  {rid}: max base error {m['max_base_error_m'] * 1e3:.3f} mm, max EE error after 2 s "
            f"{m['max_ee_error_after_2s_m'] * 1e3:.3f} mm, clamped ticks {m['clamped_ticks']}, "
            f"condition (39) violations {m['condition_39_violations']}",
            file=out,
        )
    for pair, g in summary.get("ee_gap", {}).items():
        print(f"  EE gap {pair}: {g['min_m']:.5f} .. {g['max_m']:.5f} m", file=out)
    truth = summary.get("true_state") or {}  # issue 12: the plant's true state, where an emulator reported it
    if truth.get("available"):
        for rid, m in summary.get("robots", {}).items():
            print(f"  {rid} true state: max base error {m['true_max_base_error_m'] * 1e3:.3f} mm, max EE error "
                  f"{m['true_max_ee_error_m'] * 1e3:.3f} mm", file=out)
        for pair, g in summary.get("true_ee_gap", {}).items():
            print(f"  true EE gap {pair}: max |gap - {g['target_m']} m| {g['max_dev_m'] * 1e3:.3f} mm "
                  f"from {g['window_s'][0]} s", file=out)
    elif truth:
        print(f"  true state: none ({truth.get('why')})", file=out)
    d = summary.get("deadlines") or {}
    rt = d.get("round_trip_state_to_command")
    if rt:
        print(
            f"  state->command p50 {rt['p50_us']:.0f} us, p99 {rt['p99_us']:.0f} us, max {rt['max_us']:.0f} us; "
            f"late ticks {d.get('late_ticks')}, skipped {d.get('skipped_ticks')}",
            file=out,
        )
    for c in summary.get("criteria", []):
        mark = "skip" if c.get("skipped") else "ok  " if c["passed"] else "FAIL"  # skipped: issue 12 true_*
        print(f"  [{mark}] {c['metric']} {c['robot'] or ''}: {c['value']} (limit {c['limit']})", file=out)
    print(f"mmr-server: {'PASSED' if summary.get('passed') else 'FAILED'}", file=out)


def _serve(args) -> int:
    from .runner import trace_recorder_factory
    from .server import ControlServer
    from .summary import write_summary

    dep = load_config(args.config)
    settings = dep.config.server
    for name, plan in dep.plans.items():
        for w in plan.warnings:
            logging.getLogger("mmr.server").warning("group %s: %s", name, w)
    trace_dir = args.trace_dir or (Path(settings.trace_dir) if settings.trace_dir else None)
    summary_dir = args.summary_dir or (Path(settings.summary_dir) if settings.summary_dir else None)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    host = args.host or settings.host
    problem = dep.exposure_problem(host)
    if problem is not None:
        if not settings.insecure:
            print(f"mmr-server: {args.config}: refusing to start: {problem}", file=sys.stderr)
            return EXIT_USAGE
        logging.getLogger("mmr.server").warning("INSECURE (server.insecure = true): %s", problem)

    def path_for(run):
        return trace_dir / f"{run.group_name}-{stamp}-run{run.run_no}.mcap"

    live = _live_address(args.live)
    group_index = {g.name: i for i, g in enumerate(dep.config.groups)}

    def live_for(run):  # one port per group: two groups' runs may be live at once
        return live[0], live[1] + group_index[run.group_name]

    def on_end(result):
        if summary_dir is not None:
            write_summary(summary_dir / f"{result.group}-{stamp}-run{result.run_no}.json", result.summary)

    async def main_async() -> None:
        server = ControlServer(
            dep, on_run_end=on_end,
            recorder_factory=trace_recorder_factory(path_for if trace_dir else None, live_for if live else None,
                                                    live_rate_hz=args.live_rate)
            if (trace_dir or live) else None,
        )
        await server.start(args.host, args.port)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await stop.wait()
        logging.getLogger("mmr.server").info("shutting down")
        await server.close()

    factory = _loop_factory(settings.uvloop)
    with asyncio.Runner(loop_factory=factory) as runner:
        runner.run(main_async())
    return EXIT_OK


_LIVE_RATE_HELP = ("the live view's rate per topic, in Hz (default 60, a display's frame rate; 0: every tick). "
                   "The trace file, if any, keeps every tick whatever the rate")


def _rate_hz(text: str) -> float:
    try:
        hz = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of Hz") from None
    if not (math.isfinite(hz) and hz >= 0):
        raise argparse.ArgumentTypeError(f"{text!r}: the rate must be a finite number of Hz, 0 or more")
    return hz


def _live_address(text: str | None) -> tuple[str, int] | None:
    if text is None:
        return None
    from mmr_trace.live import parse_live_address

    try:
        return parse_live_address(text)
    except ValueError as err:
        raise ConfigError(str(err)) from None


if __name__ == "__main__":
    sys.exit(main())

"""The offline `postprocess` node: replay bags through the pipeline, smooth, write results.

Parameters are read the ROS way (an rclpy node named ``postprocess`` declares the same
parameter table as the live node, from ``--ros-args --params-file <line>.yaml``); ROS is then
shut down and the bags are processed without it, several at once in spawned processes.
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, NoReturn

NODE_NAME = "postprocess"

DESCRIPTION = """\
postprocess: replay rosbag2 bags (sqlite3 or MCAP) through the rail_localization pipeline
and the offline smoothers; per bag, DIR/<bag name>/ is itself a rosbag2 (MCAP, zstd chunks:
metadata.yaml + <bag name>.mcap) with /dead_reckoning/odom, /smoothed/odom, /rts/odom,
/filtered/odom, /calibrated/odom (with --calibration-bag) as nav_msgs/Odometry and
/smoothed/path (nav_msgs/Path); beside its files in the same directory:
  trajectory.csv     method,stamp,s,x,y,z,qx,qy,qz,qw,s_sigma (one row per method and stamp)
  plan_view.png      the rails, the smoothed trajectory (coloured by its error with
                     ground truth) and the fixes, in a local ENU frame
  summary.json       the replay's diagnostics ("replay": dropped and repaired messages,
                     fixes rejected and why, the measured encoder scale, warnings); with
                     /ground_truth/odom also every method's errors, and the *.png plots
A track_file with a network (GeoJSON, or YAML with `tracks:`) takes GNSS-only bags
(/fix): /filtered/odom and /smoothed/odom from the track-path matcher, a `track` column
in trajectory.csv and track_path.json. With a design alignment as track_file,
trajectory.csv has a `station` column (the design chainage).
Inputs are only read. Parameters as for `localizer` (track_file, wheel_radius, ...)."""

EPILOG = """\
example:
  postprocess run1 run2 --output results --calibration-bag cal \\
      --ros-args --params-file config/demo_line.yaml
exit status: 0 all bags done, 1 some bag failed, 2 bad arguments or parameters."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def parser() -> argparse.ArgumentParser:
    """The command-line parser (plain arguments before ``--ros-args``)."""
    p = _Parser(
        prog=NODE_NAME,
        usage="postprocess BAG [BAG ...] --output DIR [--calibration-bag BAG] [--overwrite] "
        "[--jobs N] [--no-progress] --ros-args --params-file LINE.yaml [-p name:=value ...]",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("bags", nargs="+", metavar="BAG", help="input rosbag2 (directory or file)")
    p.add_argument("--output", required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--calibration-bag",
        metavar="BAG",
        help="short bag with two global observations: its encoder scale is applied to every "
        "input bag as /calibrated/odom",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing DIR/<bag name>")
    p.add_argument(
        "--jobs",
        type=int,
        default=0,
        metavar="N",
        help="bags processed in parallel (default: min(bags, CPUs / 2): one bag keeps about "
        "1.5 cores busy)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def default_jobs(bags: int, cpus: int | None = None) -> int:
    """Bags processed at once without ``--jobs``: one per two CPUs (a bag's job keeps about
    1.5 cores busy: the evaluation and plots run beside the replay), at least 1, at most
    ``bags``."""
    n = (os.cpu_count() or 1) if cpus is None else cpus
    return max(1, min(bags, n // 2))


def _line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def read_settings(ros_args: Sequence[str]) -> Any:
    """NodeSettings from ``--ros-args ...`` via a short-lived rclpy node; ROS shut down after."""
    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation

    from rail_localization.params import declare_parameters

    context = rclpy.Context()
    try:
        rclpy.init(args=[NODE_NAME, *ros_args], context=context)
        node = rclpy.create_node(NODE_NAME, context=context)
        try:
            return declare_parameters(node, ros_args)
        finally:
            node.destroy_node()
    except rclpy_implementation.RCLError as exc:
        raise ValueError(_line(exc)) from None
    finally:
        context.try_shutdown()


def _worker(
    bag: str,
    output: str,
    settings: Any,
    calibration_scale: float | None,
    overwrite: bool,
    progress: bool,
    position: int,
    encoders: Any = None,
) -> tuple[bool, str, Any]:
    """One bag in a (spawned) process: (ok, one-line message or '', report); ``encoders``:
    its `prefetch.EncoderPrefetch`, if one reads it already."""
    from rail_localization.heap import bound_heap
    from rail_localization.offline import process_bag

    bound_heap()  # (a spawned process does not inherit the parent's heap settings)

    try:
        report = process_bag(
            bag,
            output,
            settings,
            calibration_scale=calibration_scale,
            overwrite=overwrite,
            progress=progress,
            position=position,
            map_datum=settings.map_datum,
            map_frame_id=settings.map_frame_id,
            encoders=encoders,
        )
    except Exception as exc:  # every failure of a bag is one line; the others go on
        text = _line(exc)
        return False, text if str(bag) in text else f"{bag}: {text}", None
    return True, "", report


def _init_worker() -> None:
    """A bag worker: dies with the parent (also after kill -9)."""
    from rail_localization.background import die_with_parent

    die_with_parent()


def _describe(report: Any) -> str:
    text = (
        f"{report.bag}: {report.increments} poses, {report.fixes_accepted} fixes used "
        f"-> {report.output}"
    )
    if report.summary and report.summary.get("methods"):
        rms = {k: v["position_rms_m"] for k, v in report.summary["methods"].items()}
        text += " (position RMS " + ", ".join(f"{k} {v:.3f} m" for k, v in rms.items()) + ")"
    path = report.summary.get("replay", {}).get("track_path_smoothed") if report.summary else None
    if path:
        text += " (track path " + " ".join(path) + ")"
    return text


def run(argv: Sequence[str]) -> int:
    """Parse, read parameters, process every bag; the exit code."""
    raw = list(argv)
    ros_args: list[str] = []
    if "--ros-args" in raw:
        i = raw.index("--ros-args")
        raw, ros_args = raw[:i], raw[i:]
    args = parser().parse_args(raw)  # --help exits here, before ROS starts
    if args.jobs < 0:
        parser().error(f"--jobs must be >= 0, got {args.jobs}")
    if not ros_args:
        parser().error("parameters are required: --ros-args --params-file LINE.yaml")

    try:
        settings = read_settings(ros_args)
    except (ValueError, OSError) as exc:
        print(f"{NODE_NAME}: error: {_line(exc)}", file=sys.stderr)
        return 2
    progress = not args.no_progress and sys.stderr.isatty()
    prefetch = None
    if (args.jobs or default_jobs(len(args.bags))) <= 1 or len(args.bags) == 1:
        from rail_localization.prefetch import EncoderPrefetch

        # the first bag's encoders read on the second core while this process imports
        # the pipeline and loads the track (~1 s of a one-bag run's start-up)
        prefetch = EncoderPrefetch(args.bags[0], settings, progress=progress)
    try:
        return _run(args, settings, progress, prefetch)
    finally:
        if prefetch is not None:
            prefetch.cancel()


def _run(args: argparse.Namespace, settings: Any, progress: bool, prefetch: Any) -> int:
    """`run` once the parameters are read (``prefetch``: the first bag's
    `prefetch.EncoderPrefetch`, or None)."""
    from rail_localization import outputs, replay
    from rail_localization.network import TrackNetwork
    from rail_localization.params import load_track_for

    network = False
    try:
        track = load_track_for(settings)  # bad track files fail here, once
        network = isinstance(track, TrackNetwork)
        if network and args.calibration_bag:  # GNSS-only bags (offline.process_network_bag)
            raise ValueError(
                "--calibration-bag: encoder localisation on a network is not supported "
                "yet; leave it out for GNSS-only bags"
            )
    except (ValueError, OSError) as exc:
        print(f"{NODE_NAME}: error: {_line(exc)}", file=sys.stderr)
        return 2
    if network and prefetch is not None:  # GNSS-only bags: no encoders to read
        prefetch.cancel()
        prefetch = None
    scale = None
    if args.calibration_bag and not network:
        try:
            scale = replay.calibration_from_bag(args.calibration_bag, track, settings)
        except (ValueError, OSError) as exc:
            print(f"{NODE_NAME}: error: calibration: {_line(exc)}", file=sys.stderr)
            return 2
        print(f"calibration: encoder scale {scale:.6f} from {args.calibration_bag}")
    failed = 0
    todo: list[tuple[int, str]] = []
    seen: dict[str, str] = {}
    for k, bag in enumerate(args.bags):
        try:
            out = outputs.output_dir(args.output, bag)
            if str(out) in seen:
                raise replay.ReplayError(
                    f"{bag}: same output {out} as {seen[str(out)]} (bags need distinct names)"
                )
            seen[str(out)] = bag
            outputs.check_output(bag, out, overwrite=args.overwrite)
        except (ValueError, OSError) as exc:
            print(f"{NODE_NAME}: error: {_line(exc)}", file=sys.stderr)
            failed += 1
            continue
        todo.append((k, bag))
    jobs = args.jobs or default_jobs(len(todo))
    results: list[tuple[bool, str, Any]] = []
    if jobs <= 1 or len(todo) <= 1:
        for pos, (_, bag) in enumerate(todo):
            mine = prefetch if prefetch is not None and prefetch.bag == bag else None
            results.append(
                _worker(bag, args.output, settings, scale, args.overwrite, progress, pos, mine)
            )
            if prefetch is not None:  # the first bag's only
                prefetch.cancel()
                prefetch = None
            _report(results[-1])
    else:
        ctx = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_init_worker)
        try:
            futures = [
                pool.submit(
                    _worker, bag, args.output, settings, scale, args.overwrite, progress, pos
                )
                for pos, (_, bag) in enumerate(todo)
            ]
            for fut in futures:
                try:
                    results.append(fut.result())
                except Exception as exc:  # a worker that died (killed, out of memory)
                    results.append((False, f"worker failed: {_line(exc)}", None))
                _report(results[-1])
        except KeyboardInterrupt:  # SIGINT or SIGTERM: the workers clean up as on Ctrl-C
            workers = multiprocessing.active_children()
            for w in workers:
                with contextlib.suppress(OSError):
                    os.kill(w.pid or 0, signal.SIGINT)
            deadline = time.monotonic() + 10.0
            for w in workers:
                w.join(max(0.0, deadline - time.monotonic()))
            for w in workers:  # stuck: killed
                if w.is_alive():
                    w.kill()
                    w.join(1.0)
            pool.shutdown(wait=False, cancel_futures=True)
            # a worker interrupted before it took charge of its temporary output (or killed
            # above) leaves it behind: remove every one whose writer process is gone
            for _, bag in todo:
                with contextlib.suppress(OSError, ValueError):
                    outputs.remove_stale_temporaries(outputs.output_dir(args.output, bag))
            raise
        pool.shutdown(wait=True)
    failed += sum(1 for ok, _, _ in results if not ok)
    return 1 if failed else 0


def _report(result: tuple[bool, str, Any]) -> None:
    ok, message, report = result
    if ok:
        for w in report.warnings:
            print(f"{NODE_NAME}: warning: {report.bag}: {w}", file=sys.stderr, flush=True)
        print(_describe(report), flush=True)
    else:
        print(f"{NODE_NAME}: error: {message}", file=sys.stderr, flush=True)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that it cleans up as SIGINT does."""


def _on_sigterm(signum: int, frame: Any) -> None:
    raise _Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    """Console script `postprocess`."""
    from rail_localization.heap import bound_heap

    signal.signal(signal.SIGTERM, _on_sigterm)
    bound_heap()  # freed whole-run arrays go back to the system, not kept in the heap
    try:
        return run(sys.argv[1:] if argv is None else argv)
    except _Terminated:
        print(f"{NODE_NAME}: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"{NODE_NAME}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # stdout closed (e.g. `| head`): nothing left to report to
        with contextlib.suppress(OSError):
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115
        return 1


def cli() -> NoReturn:
    """Console script `postprocess`: `main`, then the process ends at once (``os._exit``)
    with stdout and stderr flushed. Every output is closed and renamed and every worker
    reaped by then; what is skipped is the interpreter's teardown of the modules and of
    rclpy's and Fast DDS's static state, ~0.4 s per run here (a tenth of a 10-minute
    bag's job)."""
    code = main()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # closed, or a broken pipe
            stream.flush()
    os._exit(code)


if __name__ == "__main__":
    cli()

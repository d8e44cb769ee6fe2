"""The post-processor's output files: the rosbag2 (MCAP) of every method and the CSV.

`write_outputs` writes ``DIR/<bag name>/`` under a temporary name renamed when complete: the
bag (`write_bag`, through `mcap_bag.McapBagWriter`) with ``trajectory.csv`` (`write_csv`) and,
with ground truth, ``summary.json`` and plots beside its files (the evaluation runs on the
second core meanwhile). `output_dir` and `check_output` guard what may be replaced: only
``DIR/<bag name>``, never the input bag and never ``DIR`` itself.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from rail_localization import bag_io
from rail_localization.background import Job
from rail_localization.bag_reader import ReplayError, bag_name, chunk_size
from rail_localization.cdr import OdometryEncoder, path_bytes
from rail_localization.mcap_bag import McapBagWriter
from rail_localization.methods import MethodTrajectory, decimate

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

PATH_SPACING = 0.1  # m of travel between the poses of /smoothed/path
CSV_HEADER = "method,stamp,s,x,y,z,qx,qy,qz,qw,s_sigma"
CSV_DECIMALS = (6, 4, 4, 4, 9, 9, 9, 9, 9)  # s, x, y, z, qx, qy, qz, qw, s_sigma
STATION_DECIMALS = 6  # m, as s


_PAD = 0  # byte dropped from the formatted text (left padding of numbers)


def _digits(v: IntArray, width: int) -> NDArray[np.uint8]:
    """(N, width) ASCII digits of non-negative ints, zero-padded on the left."""
    out = np.empty((width, len(v)), dtype=np.uint8)  # digit-major: contiguous rows
    x = v.copy()
    for j in range(width - 1, -1, -1):
        x, d = np.divmod(x, 10)
        out[j] = d
    out += 48
    return out.T


def _fixed(v: FloatArray, decimals: int) -> NDArray[np.uint8]:
    """(N, W) ASCII of ``v`` in fixed point with ``decimals`` digits ("%.{d}f"; "nan" for
    non-finite values); left padding bytes are `_PAD`."""
    finite = np.isfinite(v)
    a = np.where(finite, np.abs(v), 0.0)
    scaled = np.rint(a * 10.0**decimals).astype(np.int64)
    ip, fp = np.divmod(scaled, 10**decimals)
    wi = max(1, len(str(int(ip.max())))) if len(ip) else 1
    ichars = np.ascontiguousarray(_digits(ip, wi))
    for j in range(wi - 1):  # leading zeros (the units digit stays)
        ichars[ip < 10 ** (wi - 1 - j), j] = _PAD
    neg = finite & (np.signbit(v)) & (scaled > 0)
    sign = np.where(neg, 45, _PAD).astype(np.uint8)[:, None]
    parts = [sign, ichars]
    if decimals:
        parts += [np.full((len(v), 1), 46, dtype=np.uint8), _digits(fp, decimals)]
    out = np.concatenate(parts, axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        out[bad] = _PAD
        if out.shape[1] < 3:
            out = np.concatenate([np.full((len(v), 3 - out.shape[1]), _PAD, np.uint8), out], 1)
        out[bad, -3:] = np.frombuffer(b"nan", dtype=np.uint8)
    return out


def _stamp_chars(t_ns: IntArray) -> NDArray[np.uint8]:
    """(N, W) ASCII of exact stamps "sec.nanosec" (9 digits)."""
    sec, nsec = np.divmod(np.asarray(t_ns, dtype=np.int64), 1_000_000_000)
    return np.concatenate(
        [_fixed(sec.astype(float), 0), np.full((len(sec), 1), 46, np.uint8), _digits(nsec, 9)],
        axis=1,
    )


def csv_bytes(
    m: MethodTrajectory,
    *,
    station: FloatArray | None = None,
    track_ids: Sequence[str] | None = None,
) -> bytes:
    """The CSV rows (no header) of one method: ``CSV_HEADER`` columns, then ``station`` (m,
    the design chainage at s; nan off the track) and ``track`` (the track id) when given."""
    n = len(m.s)
    sigma = m.s_sigma if m.s_sigma is not None else np.full(n, np.nan)
    cols = [m.s, *m.positions.T, *m.quaternions.T, sigma]
    decimals = list(CSV_DECIMALS)
    if station is not None:
        cols.append(station)
        decimals.append(STATION_DECIMALS)
    comma = np.full((n, 1), 44, dtype=np.uint8)
    parts = [
        np.frombuffer(m.method.encode() + b",", np.uint8)[None, :].repeat(n, 0),
        _stamp_chars(m.stamps_ns),
    ]
    for c, d in zip(cols, decimals, strict=True):
        parts += [comma, _fixed(np.asarray(c, dtype=float), d)]
    if track_ids is not None:
        ids = np.asarray([str(i).encode() for i in track_ids], dtype=bytes)
        if n:
            width = max(1, ids.dtype.itemsize)
            chars = np.frombuffer(ids.astype(f"S{width}").tobytes(), np.uint8).reshape(n, width)
            parts += [comma, chars]  # zero padding bytes are dropped below
    parts.append(np.full((n, 1), 10, dtype=np.uint8))
    text = np.concatenate(parts, axis=1).ravel()
    return text[text != _PAD].tobytes()


def stations(track: Any, s: FloatArray) -> FloatArray:
    """Design station (m) at every s (m) of a track with stationing; nan outside [0, L]."""
    s = np.asarray(s, dtype=float)
    out = np.full(len(s), np.nan)
    inside = np.isfinite(s) & (s >= 0.0) & (s <= track.length)
    if inside.any():
        out[inside] = track.station(s[inside])
    return out


def write_csv(
    path: Path,
    methods: Mapping[str, MethodTrajectory],
    *,
    track: Any = None,
    track_ids: Mapping[str, Sequence[str]] | None = None,
    chunk: int | None = None,
) -> None:
    """Long-format CSV: one row per method and stamp (``s_sigma`` nan without a variance).

    With a ``track`` that has stationing (a design alignment) a ``station`` column follows;
    with ``track_ids`` (method -> the track id of every row, a network) a ``track`` column.
    Written ``chunk`` rows at a time (`bag_reader.chunk_size`)."""
    with_station = track is not None and bool(getattr(track, "has_stationing", False))
    header = CSV_HEADER + (",station" if with_station else "") + (",track" if track_ids else "")
    with path.open("wb") as fh:
        fh.write((header + "\n").encode())
        step = chunk_size(chunk)
        for m in methods.values():
            ids = None if not track_ids else list(track_ids[m.method])
            for a in range(0, len(m.s), step):  # bounded temporaries
                part = _slice(m, a, a + step, covariances=False)
                fh.write(
                    csv_bytes(
                        part,
                        station=stations(track, np.asarray(part.s)) if with_station else None,
                        track_ids=None if ids is None else ids[a : a + step],
                    )
                )


def _slice(m: MethodTrajectory, a: int, b: int, *, covariances: bool = True) -> MethodTrajectory:
    """Samples ``a:b`` of ``m`` (the pose covariances computed now, unless not wanted)."""
    cut = None if m.covariances is None or not covariances else m.covariances[a:b]
    sig = None if m.s_sigma is None else m.s_sigma[a:b]
    return MethodTrajectory(
        m.method,
        m.stamps_ns[a:b],
        m.s[a:b],
        sig,
        m.positions[a:b],
        m.quaternions[a:b],
        cut,
        m.speed[a:b],
    )


def write_bag(
    path: Path,
    methods: Mapping[str, MethodTrajectory],
    settings: Any,
    *,
    track: Any = None,
    map_datum: Sequence[float] | None = None,
    map_frame_id: str = "map",
    errors: Mapping[str, tuple[IntArray, FloatArray]] | None = None,
    chunk: int | None = None,
) -> None:
    """The output rosbag2 (MCAP, zstd) in the new directory ``path``: ``/<method>/odom`` per
    method (earth) and ``/smoothed/path``.

    With ``map_datum`` ([lat deg, lon deg, h m]) also the map-frame topics of
    `map_messages.write_map_topics` (``/tf_static`` earth → map, ``/rails`` from ``track``,
    ``/map/<method>/odom``, ``/<method>/navsat``, ``/<method>/track_distance`` and, with
    ``errors`` (method -> (stamps ns, Euclidean error m)), ``/<method>/position_error``);
    ``/smoothed/path`` is then in ``map_frame_id`` (and not also in earth).

    Each write is in stamp order (the earth odometry of all methods of one stamp together);
    receive time = header stamp = the encoder message's stamp, exact ns. The odometry is
    built and written ``chunk`` stamps at a time (`bag_reader.chunk_size`; pose covariances
    computed then), so the messages never all sit in memory.
    """
    frame, child = settings.frame_id, settings.child_frame_id
    enc = OdometryEncoder(frame, child)
    with McapBagWriter(path, bag_io.TYPESTORE) as w:
        topics = [f"/{name}/odom" for name in methods]
        for topic in topics:
            w.add_topic(topic, bag_io.ODOMETRY)
        first = next(iter(methods.values()))
        n = len(first.stamps_ns)
        step = chunk_size(chunk)
        for a in range(0, n, step):  # bounded memory: ~15 MB of messages per method
            parts = [_slice(m, a, a + step) for m in methods.values()]
            blobs = [enc.encode_trajectory(m) for m in parts]
            w.write_columns(topics, parts[0].stamps_ns, blobs)
        if map_datum is not None:
            from rail_localization.map_messages import write_map_topics
            from rail_localization.mapframe import MapFrame

            write_map_topics(
                w,
                MapFrame(map_datum),
                cast(Any, methods),  # frozen dataclasses fit its (read-only) protocol
                tracks=_rail_tracks(track),
                errors=errors,
                earth_frame_id=frame,
                map_frame_id=map_frame_id,
                child_frame_id=child,
                path_spacing=PATH_SPACING,
            )
            return
        w.add_topic("/smoothed/path", bag_io.PATH)
        sm = methods["smoothed"]
        keep = decimate(np.asarray(sm.s), PATH_SPACING)
        data = path_bytes(
            frame,
            sm.stamps_ns[keep],
            sm.positions[keep],
            sm.quaternions[keep],
            stamp_ns=int(sm.stamps_ns[-1]),
        )
        w.write("/smoothed/path", int(sm.stamps_ns[-1]), data)


def _rail_tracks(track: Any) -> Any:
    """``track`` as `visualization.rail_polylines` takes it: a `TrackModel` as is; a
    network as {track id: model} (3-D) or (id, centreline ECEF, None) tuples; None."""
    if track is None or not hasattr(track, "tracks"):
        return track
    out = []
    for k, tr in enumerate(track.tracks):
        model = getattr(tr, "model", None)
        if model is not None:
            out.append((tr.id, model.left, model.right))
        else:
            s = np.linspace(0.0, tr.length, max(2, int(np.ceil(tr.length / 1.0)) + 1))
            out.append((tr.id, np.asarray(track.ecef(k, s), dtype=float), None))
    return out


# ---------------------------------------------------------------- the output directory

TMP_SUFFIX = ".tmp"
PID_FILE = ".postprocess.pid"  # in a temporary output: the id of the process writing it


def output_dir(output: str | Path, bag: str | Path) -> Path:
    """``DIR/<bag name>``: the output rosbag2, with the CSV, summary and plots beside it.

    The bag name comes from the bag's resolved path; ReplayError for one that cannot name
    a directory (`bag_reader.bag_name`).
    """
    return Path(output) / bag_name(bag)


def check_output(bag: str | Path, out: Path, *, overwrite: bool) -> None:
    """Refuse an output that exists (without overwrite), would touch the input bag, or is not
    a child of its output directory named after the bag."""
    b = Path(bag).resolve()
    o = out.resolve()
    if o.name in ("", ".", "..") or o.parent != out.parent.resolve():
        raise ReplayError(f"{bag}: output {out} is not a directory inside {out.parent}")
    if o == b or b.is_relative_to(o) or o.is_relative_to(b):
        raise ReplayError(f"{bag}: output {out} would overwrite or nest in the input bag")
    if out.exists() and not overwrite:
        raise ReplayError(f"{out} exists already (use --overwrite to replace it)")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(out: Path) -> list[Path]:
    """Remove the temporary outputs ``.<bag name>.*.tmp`` beside ``out`` that an interrupted
    run left (their writer process is gone); the removed paths."""
    removed: list[Path] = []
    if not out.parent.is_dir():
        return removed
    for tmp in out.parent.glob(f".{out.name}.*{TMP_SUFFIX}"):
        if not tmp.is_dir() or tmp.is_symlink():
            continue
        pid_file = tmp / PID_FILE
        try:
            pid = int(pid_file.read_text().strip())
        except (OSError, ValueError):
            pid = 0
        if pid and _alive(pid) and pid != os.getpid():
            continue  # another run writes it now
        shutil.rmtree(tmp, ignore_errors=True)
        removed.append(tmp)
    return removed


def _install(tmp: Path, out: Path, *, overwrite: bool) -> None:
    """Rename the finished ``tmp`` to ``out``; the old ``out`` goes only once the new is in.

    Only ``out`` itself is ever removed (it was checked to be ``DIR/<bag name>``)."""
    if not out.exists():
        os.rename(tmp, out)
        return
    if not overwrite:
        raise ReplayError(f"{out} appeared while processing; not overwriting")
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", suffix=TMP_SUFFIX, dir=out.parent))
    (old / PID_FILE).write_text(f"{os.getpid()}\n")
    os.rename(out, old / out.name)
    os.rename(tmp, out)
    shutil.rmtree(old, ignore_errors=True)


def write_outputs(
    out: Path,
    methods: Mapping[str, MethodTrajectory],
    settings: Any,
    *,
    replay_report: Mapping[str, Any],
    tmp: Path | None = None,
    evaluation_job: Job | None = None,
    floor: float | None = None,
    overwrite: bool = False,
    track: Any = None,
    map_datum: Sequence[float] | None = None,
    map_frame_id: str = "map",
    plan_view_job: Job | None = None,
    track_ids: Mapping[str, Sequence[str]] | None = None,
    extra_files: Mapping[str, bytes] | None = None,
    chunk: int | None = None,
) -> dict[str, Any]:
    """Write ``out`` (the bag, with the CSV, summary.json and plots beside its files) via a
    temporary directory; returns the summary.

    ``tmp``: from `temporary_output` (made here if None); ``evaluation_job``: a `background.Job`
    of `plots.evaluate_and_plot` into ``tmp.parent / "plots"`` giving the statistics per
    method (None without ground truth); ``floor``: the model floor RMS (m);
    ``replay_report``: the replay's diagnostics (summary key "replay"); ``track``: for the
    CSV's ``station`` column (with stationing) and the ``/rails`` of the map topics;
    ``map_datum`` / ``map_frame_id``: see `write_bag` (with ground truth the evaluation's
    errors go into ``/<method>/position_error``, so the bag is written after it);
    ``plan_view_job``: a `background.Job` writing ``tmp.parent / "plots" / "plan_view.png"``;
    ``track_ids``: the CSV's ``track`` column (a network); ``extra_files``: name -> bytes
    written beside the bag (e.g. ``track_path.json``); ``chunk``: rows built at a time
    (`bag_reader.chunk_size`).
    """
    import json

    from rail_localization import evaluation

    if tmp is None:
        tmp = temporary_output(out)
    work = tmp.parent
    try:
        stats: dict[str, Any] = {}
        errors = None
        # With map topics and ground truth the bag waits for the evaluation's errors: the
        # CSV is written first (beside the temporary output), meanwhile.
        late = map_datum is not None and evaluation_job is not None
        bag_args: dict[str, Any] = {
            "track": track,
            "map_datum": map_datum,
            "map_frame_id": map_frame_id,
            "chunk": chunk,
        }
        if not late:
            write_bag(tmp, methods, settings, **bag_args)
        csv = (work if late else tmp) / "trajectory.csv"
        write_csv(csv, methods, track=track, track_ids=track_ids, chunk=chunk)
        if evaluation_job is not None:
            stats, errors = _stats_and_errors(evaluation_job.result())
        if late:
            write_bag(tmp, methods, settings, errors=errors, **bag_args)
            os.replace(csv, tmp / "trajectory.csv")
        umask = os.umask(0)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)  # an ordinary directory, whatever the temporary one was
        for name, data in (extra_files or {}).items():
            (tmp / name).write_bytes(data)
        if plan_view_job is not None:
            plan_view_job.result()
        for png in sorted((work / "plots").glob("*.png")):
            os.replace(png, tmp / png.name)
        summary = evaluation.summary_dict(stats, floor)
        summary["replay"] = dict(replay_report)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        _install(tmp, out, overwrite=overwrite)
    finally:
        if evaluation_job is not None:
            evaluation_job.cancel()
        if plan_view_job is not None:
            plan_view_job.cancel()
        shutil.rmtree(work, ignore_errors=True)
    return summary


def _stats_and_errors(result: Any) -> tuple[dict[str, Any], Any]:
    """The evaluation job's (statistics, errors) (`plots.evaluate_plot_errors`) or statistics."""
    if isinstance(result, tuple):
        return result[0], result[1]
    return result, None


def temporary_output(out: Path) -> Path:
    """A new hidden ``DIR/.<bag name>.XXXX.tmp/`` (marked with this process's id) with a
    ``plots`` directory; returns the path of the output inside it (not yet created)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=TMP_SUFFIX, dir=out.parent))
    (work / PID_FILE).write_text(f"{os.getpid()}\n")
    (work / "plots").mkdir()
    return work / out.name  # the bag's storage file is named after its directory

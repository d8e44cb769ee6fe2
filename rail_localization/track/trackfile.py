"""Track files (../shared/INTERFACE.md): YAML parsing, validation, `load_track`, `write_track`.

`load_track` reads a YAML track file (rails and landmarks in any 3-D CRS pyproj knows),
validates it and builds a `TrackModel` through `track_from_points` (ECEF arrays → model),
which a loader of another format can call directly. Rail blocks in the plain ``- [x, y, z]``
form that `write_track` writes are read by a strict decimal grammar (~30× faster than PyYAML);
everything else goes through ``yaml.safe_load``.
"""

from __future__ import annotations

import json
import math
import re
import reprlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from rail_localization.errors import TrackFileError
from rail_localization.geodesy import (
    ECEF_CRS,
    MissingGridError,
    UnknownCRSError,
    crs_to_ecef,
    has_orthometric_height,
    plausibility_warnings,
)
from rail_localization.track.checks import check_pair, check_points, check_progress
from rail_localization.track.constants import (
    MAX_FILE_BYTES,
    MAX_LENGTH_MISMATCH,
    MAX_POINTS,
    QUOTE_CHARS,
)
from rail_localization.track.decimals import NUM as _NUM
from rail_localization.track.decimals import available as decimals_available
from rail_localization.track.decimals import read_rows
from rail_localization.track.model import Landmark, TrackModel
from rail_localization.track.projection import RailSpline
from rail_localization.track.survey_smoothing import smooth_survey
from rail_localization.track.workers import both, each, use_threads

FloatArray = NDArray[np.float64]

_KEYS = (
    "crs",
    "left_rail",
    "right_rail",
    "landmarks",
    "survey_sigma",
    "rail_head_distance",
    "geoid_undulation",
)


# The fast path reads rail blocks exactly as ``write_track`` writes them: spaces only (YAML
# forbids tab indentation), ``- [x, y, z]`` rows of YAML 1.1 decimals, the same indentation
# on every row, no comments or blank lines inside the block. Whenever it is not sure, the
# text goes to the safe loader as it is.
_TAIL = r" *(?: #[^\n]*)?"  # trailing spaces, or a comment after at least one space
_KEYLINE = {
    key: re.compile(rf"^{key}:{_TAIL}\n", re.MULTILINE) for key in ("left_rail", "right_rail")
}
_FIRST_ROW = re.compile(r"( *)- \[")
_PUNCT = str.maketrans({",": " ", "]": " "})


def _rows_pattern(indent: str) -> re.Pattern[str]:
    # possessive: no backtracking state is kept per row (memory O(1), not O(rows))
    return re.compile(rf"(?:{indent}- \[ *{_NUM} *, *{_NUM} *, *{_NUM} *\] *\n)++")


_SAFE_BASE: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _DuplicateKeysRefused:
    """Mixin for a safe loader: a mapping with a repeated key is an error."""

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=deep)  # type: ignore[attr-defined]
            try:
                dup = key in seen
            except TypeError:  # unhashable: the base class reports it
                break
            if dup:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping",
                    node.start_mark,
                    f"found duplicate key {_quote(key)}",
                    key_node.start_mark,
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)  # type: ignore[misc]


class _FastLoader(_DuplicateKeysRefused, _SAFE_BASE):
    """libyaml's safe loader (C), duplicate keys refused."""


class _PureLoader(_DuplicateKeysRefused, yaml.SafeLoader):
    """yaml.safe_load's own loader (pure Python), duplicate keys refused: used whenever the
    text holds a tab, where libyaml accepts what safe_load refuses."""


def _quote(value: Any) -> str:
    """repr of a value, bounded in size and in the work it takes (aliases, deep nesting)."""
    r = reprlib.Repr()
    r.maxlevel, r.maxlist, r.maxdict, r.maxstring, r.maxother = 2, 4, 4, QUOTE_CHARS, QUOTE_CHARS
    text = r.repr(value)
    return text if len(text) <= QUOTE_CHARS else text[: QUOTE_CHARS - 3] + "..."


def _yaml_error(exc: yaml.YAMLError, source: str) -> TrackFileError:
    """One line: file, line and column, what PyYAML found."""
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    parts = [getattr(exc, "context", None), getattr(exc, "problem", None)]
    what = ": ".join(str(p) for p in parts if p) or " ".join(str(exc).split())
    what = " ".join(what.split())[:200]
    return TrackFileError(f"{source}: YAML does not parse{where}: {what}")


def _fast_block(
    text: str, key: str, data: NDArray[np.uint8] | None, newlines: NDArray[np.intp] | None
) -> tuple[FloatArray, int, int] | None:
    """(N, 3) points of a plain rail block and its span in ``text``, or None (not sure).

    ``data``/``newlines``: the text as ASCII bytes and its newline indices for the vectorised
    reader (`decimals`), or None (the regex reader: non-ASCII text, or no 80-bit extended)."""
    line = 0 if text.startswith(f"{key}:") else text.find(f"\n{key}:") + 1
    if line == 0 and not text.startswith(f"{key}:"):
        return None
    m = _KEYLINE[key].match(text, line)  # (str.find: a regex search is ~100x slower here)
    if m is None:
        return None
    start = m.end()
    first = _FIRST_ROW.match(text, start)
    if first is None:
        return None
    indent = first.group(1)
    if data is not None and newlines is not None:
        got = _vector_rows(data, newlines, start, f"{indent}- [".encode("ascii"))
        if got is None:
            return None
        points, end = got
    else:
        rows = _rows_pattern(indent).match(text, start)
        if rows is None:
            return None
        end = rows.end()
        body = text[start:end]
        n_rows = body.count("\n")
        nums = np.fromstring(body.replace(f"{indent}- [", " ").translate(_PUNCT), sep=" ")
        if nums.size != 3 * n_rows:
            return None
        points = nums.reshape(-1, 3)
    after = end
    while text.startswith("\n", after):
        after += 1
    if text[after : after + 1] in (" ", "\t", "-", "#"):
        return None  # the block goes on in a form the fast path does not read
    # the key on one line only: none before its first line (find), none on the key line or
    # the rows (each begins with the indent and "- ["), so none after the rows either
    if text.find(f"\n{key}:", end - 1) != -1:
        return None
    return points, start, end


def _vector_rows(
    data: NDArray[np.uint8], newlines: NDArray[np.intp], start: int, prefix: bytes
) -> tuple[FloatArray, int] | None:
    """The rows from ``start`` on: the run of lines that begin with ``prefix``, read by
    `decimals.read_rows` (one of them not a plain row gives None, as the regex reader's block
    would end there and the line after it would refuse it); (points, end of the block)."""
    ends = newlines[np.searchsorted(newlines, start) :]
    begins = np.concatenate(([start], ends[:-1] + 1))
    n = 0
    step = 65536
    while n < len(begins):  # in steps: the run stops at the first other line
        b, e = begins[n : n + step], ends[n : n + step]
        ok = np.ones(len(b), dtype=bool)
        for j, ch in enumerate(prefix):
            pos = b + j
            ok &= (pos < e) & (data[np.minimum(pos, len(data) - 1)] == ch)
        if not ok.all():
            n += int(np.argmin(ok))
            break
        n += len(b)
    if n == 0:
        return None
    points = read_rows(data, begins[:n], ends[:n], prefix)
    return None if points is None else (points, int(ends[n - 1]) + 1)


def _newlines(data: NDArray[np.uint8], step: int = 1 << 22) -> NDArray[np.intp]:
    """Indices of the '\n' bytes of ``data``, in steps of ``step`` bytes: the comparison's
    temporary stays in cache (a third faster than one pass, and no file-sized bool array);
    a long file's steps on two threads (`workers`)."""
    starts = range(0, len(data), step)
    parts: list[NDArray[np.intp]] = [np.zeros(0, dtype=np.intp)] * len(starts)

    def part(a: int) -> None:
        parts[a // step] = np.flatnonzero(data[a : a + step] == 10) + a

    each(part, starts, parallel=use_threads(len(data) // 64))  # (~64 bytes a row)
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.intp)


def _parse_yaml(text: str, source: str, raw: bytes | None = None) -> Any:
    """yaml.safe_load (duplicate keys refused), with rail blocks in the plain ``- [x, y, z]``
    form read by a strict decimal grammar that gives what safe_load gives, ~30× faster.
    ``raw``: ``text`` as ASCII bytes if the caller has them (saves encoding it again)."""
    if "\r" in text:
        text = text.replace("\r\n", "\n")
        raw = None
    if not text.endswith("\n"):
        text += "\n"
        raw = None
    fast: dict[str, FloatArray] = {}
    spans: list[tuple[int, int, str]] = []
    if "\r" not in text and "\t" not in text:  # rare characters: let the safe loader decide
        data = newlines = None
        if decimals_available and text.isascii():
            data = np.frombuffer(text.encode("ascii") if raw is None else raw, dtype=np.uint8)
            newlines = _newlines(data)
        # the two rails' rows on two threads (most of the reader is numpy without the GIL)
        got_l, got_r = both(
            lambda: _fast_block(text, "left_rail", data, newlines),
            lambda: _fast_block(text, "right_rail", data, newlines),
            parallel=newlines is not None and use_threads(len(newlines)),
        )
        for key, got in (("left_rail", got_l), ("right_rail", got_r)):
            if got is not None:
                fast[key] = got[0]
                spans.append((got[1], got[2], key))
        del data, newlines, raw
    pieces: list[str] = []
    pos = 0
    for a, b, key in sorted(spans):
        # the key line becomes "key: []" (its row block removed), same line count kept: one
        # line per row read
        ks = text.rfind(f"{key}:", 0, a)
        pieces += [text[pos:ks], f"{key}: []\n", "\n" * len(fast[key])]
        pos = b
    rest = "".join([*pieces, text[pos:]]) if spans else text
    try:
        loader = _PureLoader if "\t" in rest else _FastLoader
        doc = yaml.load(rest, Loader=loader)
    except yaml.YAMLError as exc:
        raise _yaml_error(exc, source) from None
    except RecursionError:
        raise TrackFileError(f"{source}: YAML nesting is too deep") from None
    except ValueError as exc:  # PyYAML's int(): e.g. more digits than Python converts
        msg = " ".join(str(exc).split())[:QUOTE_CHARS]
        raise TrackFileError(f"{source}: YAML value cannot be read ({msg})") from None
    if isinstance(doc, dict):
        for key, arr in fast.items():
            doc[key] = arr
    return doc


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _points_from_yaml(value: Any, source: str, key: str) -> FloatArray:
    """Validate a YAML list of [x, y, z] (or a fast-parsed array) into (N, 3) floats."""
    if isinstance(value, np.ndarray):
        return value
    if not isinstance(value, list):
        raise TrackFileError(
            f"{source}: key '{key}': expected a list of [x, y, z] points,"
            f" got {type(value).__name__}"
        )
    if len(value) > MAX_POINTS:
        raise TrackFileError(
            f"{source}: key '{key}': expected at most {MAX_POINTS} points, got {len(value)}"
        )
    for i, item in enumerate(value):
        if not (isinstance(item, list) and len(item) == 3 and all(_is_number(v) for v in item)):
            hint = ""
            if isinstance(item, list) and any(isinstance(v, str) for v in item[:3]):
                hint = " (YAML 1.1 reads e.g. 1e5 as a string: write 1.0e+5)"
            raise TrackFileError(
                f"{source}: key '{key}', point {i}: expected 3 numbers [x, y, z], got"
                f" {_quote(item)}{hint}"
            )
    try:
        return np.array(value, dtype=float).reshape(-1, 3)
    except OverflowError:  # an integer too large for a float (e.g. 400 digits)
        i = next(i for i, item in enumerate(value) if not all(_fits_float(v) for v in item))
        raise TrackFileError(
            f"{source}: key '{key}', point {i}: expected finite numbers, got an integer too"
            " large for a float"
        ) from None


def _fits_float(v: Any) -> bool:
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _check_points(p: FloatArray, source: str, key: str, *, spacing: bool) -> None:
    check_points(p, source, key, spacing=spacing)


def _as_landmarks(items: Iterable[Any], source: str, key: str = "landmarks") -> list[Landmark]:
    out: list[Landmark] = []
    seen: set[str] = set()
    for i, item in enumerate(items):
        if isinstance(item, Landmark):
            lid, pos = item.id, list(item.position.tolist())
        elif isinstance(item, Mapping) and "id" in item and "position" in item:
            lid, pos = item["id"], item["position"]
        else:
            raise TrackFileError(
                f"{source}: key '{key}', landmark {i}: expected {{id: ..., position: [x, y, z]}},"
                f" got {_quote(item)}"
            )
        if isinstance(lid, bool) or not isinstance(lid, (str, int)):
            raise TrackFileError(f"{source}: key '{key}', landmark {i}: id must be a string")
        lid = str(lid)
        if lid in seen:
            raise TrackFileError(f"{source}: key '{key}', landmark {i}: duplicate id {_quote(lid)}")
        seen.add(lid)
        if isinstance(pos, np.ndarray):
            pos = list(pos.ravel().tolist())
        if not (
            isinstance(pos, (list, tuple)) and len(pos) == 3 and all(_is_number(v) for v in pos)
        ):
            raise TrackFileError(
                f"{source}: key '{key}', landmark {i} ({_quote(lid)}): position: expected 3"
                f" numbers, got {_quote(pos)}"
            )
        q = np.array([float(v) if _fits_float(v) else math.inf for v in pos])
        if not np.all(np.isfinite(q)):
            raise TrackFileError(
                f"{source}: key '{key}', landmark {i} ({_quote(lid)}): position: expected finite"
                " numbers"
            )
        out.append(Landmark(id=lid, position=q))
    return out


def _positive(value: Any, source: str, key: str) -> float:
    if not (_is_number(value) and _fits_float(value) and math.isfinite(value) and value > 0):
        raise TrackFileError(
            f"{source}: key '{key}': expected a positive number of metres, got {_quote(value)}"
        )
    return float(value)


def track_from_points(
    left: ArrayLike,
    right: ArrayLike,
    *,
    landmarks: Iterable[Landmark | Mapping[str, Any]] = (),
    survey_sigma: float | None = None,
    rail_head_distance: float | None = None,
    source: str = "<memory>",
    crs: str = ECEF_CRS,
    warnings: Sequence[str] = (),
) -> TrackModel:
    """Build a validated TrackModel from (N, 3) ECEF rail points (m) and landmarks.

    ``survey_sigma`` (m, 1σ per coordinate): fit smoothing splines that honour that survey noise
    (and smooth the cant) instead of interpolating the points exactly. ``rail_head_distance``
    (m; default: the median separation, which must lie within GAUGE_RANGE): the rails'
    separation, checked ± GAUGE_TOLERANCE along the line. ``crs``
    and ``warnings`` are only recorded on the model (a loader passes the file's). Every check
    (`checks`) raises a one-line TrackFileError naming the check, the key and the index.
    """

    def rail_points(key: str, value: ArrayLike) -> FloatArray:
        try:
            p = np.asarray(value, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            msg = " ".join(str(exc).split())[:QUOTE_CHARS]
            raise TrackFileError(
                f"{source}: key '{key}': expected (N, 3) numbers ({msg})"
            ) from None
        check_points(p, source, key, spacing=True)
        check_progress(p, source, key)
        return p

    # both rails' point checks on two threads when long (the left rail's error first)
    pts = dict(
        zip(
            ("left_rail", "right_rail"),
            both(
                partial(rail_points, "left_rail", left),
                partial(rail_points, "right_rail", right),
                parallel=isinstance(left, np.ndarray)
                and isinstance(right, np.ndarray)
                and use_threads(len(left) + len(right)),
            ),
            strict=True,
        )
    )
    sigma = None if survey_sigma is None else _positive(survey_sigma, source, "survey_sigma")
    gauge = (
        None
        if rail_head_distance is None
        else _positive(rail_head_distance, source, "rail_head_distance")
    )
    lm = _as_landmarks(landmarks, source)
    lp, rp = pts["left_rail"], pts["right_rail"]
    if sigma is not None:
        # the raw pair must be sane before the smoother pairs and divides by it
        _checked_pair(lp, rp, gauge, source)
        lp, rp = smooth_survey(lp, rp, sigma)
        for key, p in (("left_rail", lp), ("right_rail", rp)):
            check_points(p, f"{source} (after survey_sigma smoothing)", key, spacing=True)
    lrail, rrail = _rails(lp, rp, source)
    del left, right, pts, lp, rp  # the points are not needed from here on

    def model() -> TrackModel:
        return TrackModel(
            lrail,
            rrail,
            landmarks=lm,
            survey_sigma=sigma,
            source=source,
            crs=crs,
            warnings=warnings,
        )

    # the pair checks beside the model's tables (a long line: on two threads); a failed
    # check is the error, as when the checks ran first
    checked, track = both(
        lambda: check_pair(lrail, rrail, gauge, source),
        model,
        parallel=use_threads(lrail.n_segments),
    )
    track.rail_head_distance = checked  # the separation checked against (see check_pair)
    return track


def _checked_pair(
    lp: FloatArray, rp: FloatArray, gauge: float | None, source: str
) -> tuple[RailSpline, RailSpline, float]:
    """Both rail splines (the right one in the left one's local frame), after the checks, and
    the rail separation checked against (m; see `check_pair`)."""
    lrail, rrail = _rails(lp, rp, source)
    return lrail, rrail, check_pair(lrail, rrail, gauge, source)


def _rails(lp: FloatArray, rp: FloatArray, source: str) -> tuple[RailSpline, RailSpline]:
    """Both rail splines (the right one in the left one's local frame), lengths checked."""
    # both rails on two threads; the right one in the left one's frame (origin: its first
    # point, as RailSpline takes it); the left rail's error first, as built one after the other
    lrail, rrail = both(
        lambda: RailSpline(lp, name=f"{source}: left_rail"),
        lambda: RailSpline(rp, name=f"{source}: right_rail", origin=lp[0]),
        parallel=use_threads(len(lp) + len(rp)),
    )
    if abs(rrail.length - lrail.length) > MAX_LENGTH_MISMATCH * lrail.length:
        raise TrackFileError(
            f"{source}: keys 'left_rail' and 'right_rail': expected rail lengths within"
            f" {MAX_LENGTH_MISMATCH:.0%} of each other, got {lrail.length:.3f} m and"
            f" {rrail.length:.3f} m"
        )
    return lrail, rrail


TrackLoader = Callable[..., TrackModel]
_LOADERS: dict[str, TrackLoader] = {}


def register_loader(suffix: str, loader: TrackLoader) -> None:
    """Make `load_track` read files ending in ``suffix`` (e.g. ".xml") with ``loader``.

    ``loader(path, **options) -> TrackModel``; it should build the model through
    `track_from_points` (ECEF rails) so that every geometry check applies.
    """
    _LOADERS[suffix.lower()] = loader


def load_track(path: str | Path, **options: Any) -> TrackModel:
    """Load a track file; TrackFileError (one line) names file, key and index.

    Dispatches on the file suffix (`register_loader`): ``.yaml``/``.yml`` (and, for
    compatibility, any unregistered suffix) is the YAML track file of ../shared/INTERFACE.md.
    ``options`` go to the format's loader (the YAML loader takes none).
    """
    loader = _LOADERS.get(Path(path).suffix.lower(), load_yaml_track)
    return loader(path, **options)


def _read_text(path: str | Path) -> tuple[str, bytes | None]:
    """The file's text as ``Path.read_text(encoding="utf-8")`` gives it (universal newlines),
    and its bytes when they are that text in ASCII (else None)."""
    src = str(path)
    try:
        size = Path(path).stat().st_size
        if size > MAX_FILE_BYTES:
            raise TrackFileError(
                f"{src}: expected a track file of at most {MAX_FILE_BYTES // 2**20} MiB, got"
                f" {size / 2**20:.0f} MiB"
            )
        raw = Path(path).read_bytes()
        text = raw.decode("utf-8")
        if "\r" in text:  # what text mode's universal newlines make of them
            return text.replace("\r\n", "\n").replace("\r", "\n"), None
        return text, raw if text.isascii() else None
    except FileNotFoundError:
        raise TrackFileError(f"{src}: file not found (expected a YAML track file)") from None
    except (OSError, UnicodeDecodeError) as exc:
        msg = " ".join(str(exc).split())[:200]
        raise TrackFileError(f"{src}: cannot read the track file ({msg})") from None


def load_yaml_track(path: str | Path, **options: Any) -> TrackModel:
    """The YAML track file (keys: crs, left_rail, right_rail, landmarks, survey_sigma,
    rail_head_distance, geoid_undulation); see README "Track files"."""
    src = str(path)
    text, raw = _read_text(path)
    doc = _parse_yaml(text, src, raw)
    del text, raw
    if not isinstance(doc, dict):
        raise TrackFileError(
            f"{src}: expected a mapping with keys crs, left_rail, right_rail, got"
            f" {type(doc).__name__}"
        )
    if "tracks" in doc:
        raise TrackFileError(
            f"{src}: key 'tracks': this file is a track network; load it with"
            " rail_localization.network.load_network"
        )
    if isinstance(doc.get("alignment"), dict) and "left_rail" not in doc:
        return _load_design_wrapper(doc, src, Path(path).parent, options)
    if options:
        raise TrackFileError(
            f"{src}: options {', '.join(sorted(options))} apply to design alignments (.xml,"
            " .ifc, or a track YAML with an 'alignment' mapping), not to surveyed rails"
        )
    notes: list[str] = []
    unknown = sorted(str(k)[:QUOTE_CHARS] for k in doc if k not in _KEYS)
    if unknown:
        more = f" and {len(unknown) - 10} more" if len(unknown) > 10 else ""
        notes.append(f"ignoring unknown keys {', '.join(unknown[:10])}{more}")
    crs = doc.get("crs", ECEF_CRS)
    if crs is None:
        crs = ECEF_CRS
    if not isinstance(crs, str):
        raise TrackFileError(
            f"{src}: key 'crs': expected a CRS string such as EPSG:4978, got {_quote(crs)}"
        )
    rails = {}
    for key in ("left_rail", "right_rail"):
        if key not in doc:
            raise TrackFileError(f"{src}: key '{key}': missing (expected a list of [x, y, z])")
        p = _points_from_yaml(doc.pop(key), src, key)  # (the model is built from copies)
        check_points(p, src, key, spacing=False)
        rails[key] = p
    del p
    raw_lm = doc.get("landmarks") or []
    if not isinstance(raw_lm, list):
        raise TrackFileError(f"{src}: key 'landmarks': expected a list of {{id, position}}")
    lms = _as_landmarks(raw_lm, src)
    n_geoid = doc.get("geoid_undulation")
    if n_geoid is not None and not (
        _is_number(n_geoid) and _fits_float(n_geoid) and abs(float(n_geoid)) < 200.0
    ):
        raise TrackFileError(
            f"{src}: key 'geoid_undulation': expected a number of metres within ±200 (N:"
            f" ellipsoidal height = orthometric height + N), got {_quote(n_geoid)}"
        )
    und = None if n_geoid is None else float(n_geoid)
    try:
        notes += plausibility_warnings(rails["left_rail"][0], crs)
        for key in rails:
            rails[key] = crs_to_ecef(rails[key], crs, geoid_undulation=und)
        if lms:
            lpos = crs_to_ecef(np.array([lm.position for lm in lms]), crs, geoid_undulation=und)
            lms = [Landmark(lm.id, q) for lm, q in zip(lms, lpos, strict=True)]
    except MissingGridError as exc:
        raise TrackFileError(f"{src}: key 'crs': {exc}") from None
    except UnknownCRSError as exc:
        key = "geoid_undulation" if und is not None and "geoid_undulation" in str(exc) else "crs"
        msg = " ".join(str(exc).split())[:300]
        raise TrackFileError(
            f"{src}: key '{key}': expected a 3D CRS pyproj knows ({msg})"
        ) from None
    try:
        return track_from_points(
            rails.pop("left_rail"),  # held by the callee only: freed once the rails are built
            rails.pop("right_rail"),
            landmarks=lms,
            survey_sigma=doc.get("survey_sigma"),
            rail_head_distance=doc.get("rail_head_distance"),
            source=src,
            crs=crs,
            warnings=[f"{src}: {w}" for w in notes],
        )
    except TrackFileError as exc:
        if not notes:
            raise
        # a failed check may have this cause (e.g. lon/lat swapped mirrors the rails)
        raise TrackFileError(f"{exc}; note: {notes[-1]}") from None


def _load_design_wrapper(
    doc: Mapping[str, Any], src: str, base_dir: Path, options: Mapping[str, Any]
) -> TrackModel:
    """A track YAML whose ``alignment`` mapping names a design file; its landmarks are in the
    YAML's ``crs`` (ECEF by default). ``options`` (the nodes' parameters) fill in keys the
    mapping does not give; a key given in both with different values is an error."""
    from rail_localization.design import load_design_mapping

    mapping = dict(doc["alignment"])
    for key, value in options.items():
        if value is None:
            continue
        if key in mapping and mapping[key] != value:
            raise TrackFileError(
                f"{src}: key 'alignment.{key}': {_quote(mapping[key])} in the file but"
                f" {_quote(value)} as a parameter; give it once"
            )
        mapping[key] = value
    extra = sorted(str(k)[:QUOTE_CHARS] for k in doc if k not in ("alignment", "landmarks", "crs"))
    if extra:
        raise TrackFileError(
            f"{src}: keys {', '.join(extra)}: not allowed beside 'alignment' (expected"
            " alignment, landmarks, crs)"
        )
    raw_lm = doc.get("landmarks") or []
    if not isinstance(raw_lm, list):
        raise TrackFileError(f"{src}: key 'landmarks': expected a list of {{id, position}}")
    lms = _as_landmarks(raw_lm, src)
    crs = doc.get("crs") or ECEF_CRS
    if lms:
        und = mapping.get("geoid_undulation")
        try:
            lpos = crs_to_ecef(
                np.array([lm.position for lm in lms]),
                str(crs),
                geoid_undulation=(
                    float(und) if und is not None and has_orthometric_height(str(crs)) else None
                ),
            )
        except (MissingGridError, UnknownCRSError) as exc:
            msg = " ".join(str(exc).split())[:300]
            raise TrackFileError(f"{src}: key 'crs' (landmarks): {msg}") from None
        lms = [Landmark(lm.id, q) for lm, q in zip(lms, lpos, strict=True)]
    return load_design_mapping(mapping, base_dir, source=src, landmarks=lms)


def _load_design(path: str | Path, **options: Any) -> TrackModel:
    """A design alignment file (LandXML 1.2 or IFC 4.3); options as `design.load_design`."""
    from rail_localization.design import load_design

    return load_design(path, **{k: v for k, v in options.items() if v is not None})


register_loader(".yaml", load_yaml_track)
register_loader(".yml", load_yaml_track)
for _suffix in (".xml", ".landxml", ".ifc"):
    register_loader(_suffix, _load_design)


def _yaml_float(v: float) -> str:
    """repr of a float (round-trips exactly) in a form YAML 1.1 reads back as a float."""
    f = float(v)
    if not math.isfinite(f):
        raise TrackFileError(f"cannot write a non-finite coordinate {v!r}")
    r = repr(f)
    if "e" in r and "." not in r:
        r = r.replace("e", ".0e")
    return r


def write_track(
    path: str | Path,
    *,
    left: ArrayLike,
    right: ArrayLike,
    landmarks: Iterable[Landmark | Mapping[str, Any]] = (),
    crs: str = ECEF_CRS,
    survey_sigma: float | None = None,
    rail_head_distance: float | None = None,
) -> None:
    """Write a track file; coordinates (in ``crs``, always_xy order) at full float precision."""
    out = [f"crs: {json.dumps(str(crs))}"]
    for key, value in (("left_rail", left), ("right_rail", right)):
        p = np.asarray(value, dtype=float)
        _check_points(p, str(path), key, spacing=False)
        out.append(f"{key}:")
        out.extend(f"  - [{_yaml_float(a)}, {_yaml_float(b)}, {_yaml_float(c)}]" for a, b, c in p)
    lms = _as_landmarks(landmarks, str(path))
    if lms:
        out.append("landmarks:")
        for lm in lms:
            a, b, c = (_yaml_float(v) for v in lm.position)
            out.append(f"  - {{id: {json.dumps(lm.id)}, position: [{a}, {b}, {c}]}}")
    if survey_sigma is not None:
        out.append(f"survey_sigma: {_yaml_float(survey_sigma)}")
    if rail_head_distance is not None:
        out.append(f"rail_head_distance: {_yaml_float(rail_head_distance)}")
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")

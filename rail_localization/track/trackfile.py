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
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from rail_localization.errors import TrackFileError
from rail_localization.geodesy import ECEF_CRS, UnknownCRSError, to_ecef
from rail_localization.track.constants import MAX_LENGTH_MISMATCH, MIN_POINT_SPACING
from rail_localization.track.model import Landmark, TrackModel
from rail_localization.track.projection import RailSpline
from rail_localization.track.survey_smoothing import smooth_survey

FloatArray = NDArray[np.float64]

_KEYS = ("crs", "left_rail", "right_rail", "landmarks", "survey_sigma")


_NUM = r"[-+]?(?:[0-9]+\.[0-9]*(?:[eE][-+][0-9]+)?|0|[1-9][0-9]*)"  # YAML 1.1 decimals
_ITEM = re.compile(rf"(\s*)-\s*\[\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*\]\s*(?:#.*)?")
_KEYLINE = re.compile(r"(left_rail|right_rail):\s*(?:#.*)?")
_BLANK = re.compile(r"\s*(?:#.*)?")


def _parse_yaml(text: str, source: str) -> Any:
    """yaml.safe_load, with rail blocks in the plain ``- [x, y, z]`` form (as write_track writes
    them) read by a strict decimal-number grammar that gives what safe_load gives, ~30× faster."""
    lines = text.splitlines()
    fast: dict[str, FloatArray] = {}
    drop: set[int] = set()
    for key in ("left_rail", "right_rail"):
        starts = [i for i, ln in enumerate(lines) if _KEYLINE.fullmatch(ln) and ln.startswith(key)]
        if len(starts) != 1:
            continue
        rows: list[tuple[str, str, str]] = []
        indent: str | None = None
        j = starts[0] + 1
        ok = True
        while j < len(lines):
            ln = lines[j]
            if _BLANK.fullmatch(ln):
                j += 1
                continue
            m = _ITEM.fullmatch(ln)
            if m is None:
                if ln[:1] not in (" ", "\t", "-"):
                    break  # next top-level key
                ok = False
                break
            if indent is None:
                indent = m.group(1)
            elif m.group(1) != indent:
                ok = False
                break
            rows.append((m.group(2), m.group(3), m.group(4)))
            j += 1
        if ok and rows:
            fast[key] = np.array(rows, dtype=float)
            drop.update(range(starts[0] + 1, j))
            lines[starts[0]] = f"{key}: []"
    try:
        doc = yaml.load(
            "\n".join(ln for i, ln in enumerate(lines) if i not in drop),
            Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader),
        )
    except yaml.YAMLError as exc:
        raise TrackFileError(f"{source}: YAML does not parse ({exc})") from exc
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
    for i, item in enumerate(value):
        if not (isinstance(item, list) and len(item) == 3 and all(_is_number(v) for v in item)):
            hint = ""
            if isinstance(item, list) and any(isinstance(v, str) for v in item):
                hint = " (YAML 1.1 reads e.g. 1e5 as a string: write 1.0e+5)"
            raise TrackFileError(
                f"{source}: key '{key}', point {i}: expected 3 numbers [x, y, z], got {item!r}"
                f"{hint}"
            )
    return np.array(value, dtype=float).reshape(-1, 3)


def _check_points(p: FloatArray, source: str, key: str, *, spacing: bool) -> None:
    if p.ndim != 2 or p.shape[1] != 3:
        raise TrackFileError(f"{source}: key '{key}': expected (N, 3) points, got shape {p.shape}")
    finite = np.isfinite(p).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        raise TrackFileError(
            f"{source}: key '{key}', point {i}: expected finite numbers, got {p[i].tolist()!r}"
        )
    if len(p) < 4:
        raise TrackFileError(f"{source}: key '{key}': expected at least 4 points, got {len(p)}")
    if spacing:
        gaps = np.linalg.norm(np.diff(p, axis=0), axis=1)
        if np.any(gaps < MIN_POINT_SPACING):
            i = int(np.argmax(gaps < MIN_POINT_SPACING))
            raise TrackFileError(
                f"{source}: key '{key}', points {i} and {i + 1}: expected consecutive points at"
                f" least {MIN_POINT_SPACING * 1e3:g} mm apart, got {gaps[i] * 1e3:.6g} mm"
            )


def _as_landmarks(items: Iterable[Any], source: str, key: str = "landmarks") -> list[Landmark]:
    out: list[Landmark] = []
    seen: set[str] = set()
    for i, item in enumerate(items):
        if isinstance(item, Landmark):
            lid, pos = item.id, item.position
        elif isinstance(item, Mapping) and "id" in item and "position" in item:
            lid, pos = item["id"], item["position"]
        else:
            raise TrackFileError(
                f"{source}: key '{key}', landmark {i}: expected {{id: ..., position: [x, y, z]}},"
                f" got {item!r}"
            )
        if isinstance(lid, bool) or not isinstance(lid, (str, int)):
            raise TrackFileError(f"{source}: key '{key}', landmark {i}: id must be a string")
        lid = str(lid)
        if lid in seen:
            raise TrackFileError(f"{source}: key '{key}', landmark {i}: duplicate id {lid!r}")
        seen.add(lid)
        p = np.asarray(pos, dtype=object).ravel()
        if not (p.size == 3 and all(_is_number(v) for v in p.tolist())):
            raise TrackFileError(
                f"{source}: key '{key}', landmark {i} ({lid}): position: expected 3 numbers,"
                f" got {pos!r}"
            )
        q = p.astype(float)
        if not np.all(np.isfinite(q)):
            raise TrackFileError(
                f"{source}: key '{key}', landmark {i} ({lid}): position: expected finite numbers"
            )
        out.append(Landmark(id=lid, position=q))
    return out


def track_from_points(
    left: ArrayLike,
    right: ArrayLike,
    *,
    landmarks: Iterable[Landmark | Mapping[str, Any]] = (),
    survey_sigma: float | None = None,
    source: str = "<memory>",
) -> TrackModel:
    """Build a validated TrackModel from (N, 3) ECEF rail points (m) and landmarks.

    ``survey_sigma`` (m, 1σ per coordinate): fit smoothing splines that honour that survey noise
    (and smooth the cant) instead of interpolating the points exactly.
    """
    pts = {}
    for key, value in (("left_rail", left), ("right_rail", right)):
        try:
            p = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TrackFileError(f"{source}: key '{key}': expected (N, 3) numbers ({exc})") from exc
        _check_points(p, source, key, spacing=True)
        pts[key] = p
    sigma: float | None = None
    if survey_sigma is not None:
        if not (_is_number(survey_sigma) and math.isfinite(survey_sigma) and survey_sigma > 0):
            raise TrackFileError(
                f"{source}: key 'survey_sigma': expected a positive number of metres,"
                f" got {survey_sigma!r}"
            )
        sigma = float(survey_sigma)
    lm = _as_landmarks(landmarks, source)
    lp, rp = pts["left_rail"], pts["right_rail"]
    if sigma is not None:
        lp, rp = smooth_survey(lp, rp, sigma)
    lrail = RailSpline(lp, name=f"{source}: left_rail")
    rrail = RailSpline(rp, name=f"{source}: right_rail", origin=lrail.origin)
    if abs(rrail.length - lrail.length) > MAX_LENGTH_MISMATCH * lrail.length:
        raise TrackFileError(
            f"{source}: keys 'left_rail' and 'right_rail': expected rail lengths within"
            f" {MAX_LENGTH_MISMATCH:.0%} of each other, got {lrail.length:.3f} m and"
            f" {rrail.length:.3f} m"
        )
    return TrackModel(lrail, rrail, landmarks=lm, survey_sigma=sigma, source=source)


def load_track(path: str | Path) -> TrackModel:
    """Load a track file (../shared/INTERFACE.md); TrackFileError names file, key and index."""
    src = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise TrackFileError(f"{src}: file not found (expected a YAML track file)") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise TrackFileError(f"{src}: cannot read the track file ({exc})") from exc
    doc = _parse_yaml(text, src)
    if not isinstance(doc, dict):
        raise TrackFileError(
            f"{src}: expected a mapping with keys crs, left_rail, right_rail, got"
            f" {type(doc).__name__}"
        )
    unknown = sorted(str(k) for k in doc if k not in _KEYS)
    if unknown:
        warnings.warn(f"{src}: ignoring unknown keys {unknown}", stacklevel=2)
    crs = doc.get("crs", ECEF_CRS)
    if crs is None:
        crs = ECEF_CRS
    if not isinstance(crs, str):
        raise TrackFileError(
            f"{src}: key 'crs': expected a CRS string such as EPSG:4978, got {crs!r}"
        )
    rails = {}
    for key in ("left_rail", "right_rail"):
        if key not in doc:
            raise TrackFileError(f"{src}: key '{key}': missing (expected a list of [x, y, z])")
        p = _points_from_yaml(doc[key], src, key)
        _check_points(p, src, key, spacing=False)
        rails[key] = p
    raw_lm = doc.get("landmarks") or []
    if not isinstance(raw_lm, list):
        raise TrackFileError(f"{src}: key 'landmarks': expected a list of {{id, position}}")
    lms = _as_landmarks(raw_lm, src)
    try:
        for key in rails:
            rails[key] = to_ecef(rails[key], crs)
        if lms:
            lpos = to_ecef(np.array([lm.position for lm in lms]), crs)
            lms = [Landmark(lm.id, q) for lm, q in zip(lms, lpos, strict=True)]
    except UnknownCRSError as exc:
        raise TrackFileError(f"{src}: key 'crs': expected a 3D CRS pyproj knows ({exc})") from exc
    sigma = doc.get("survey_sigma")
    return track_from_points(
        rails["left_rail"], rails["right_rail"], landmarks=lms, survey_sigma=sigma, source=src
    )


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
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")

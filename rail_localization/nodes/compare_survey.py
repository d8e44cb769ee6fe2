"""`compare-survey TRACK_DESIGN SURVEY.yaml`: survey points' deviations from a design alignment.

Writes ``DIR/deviations.csv``, ``DIR/deviations.png`` and ``DIR/summary.json``; no ROS needed.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import yaml

from rail_localization.errors import RailLocalizationError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="compare-survey",
        description=(
            "Deviation of every surveyed rail point from a design alignment (along, cross, "
            "vertical, mm): a CSV, a plot and a summary."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "design",
        metavar="TRACK_DESIGN",
        help="LandXML 1.2 (.xml) or IFC 4.3 (.ifc) file, or a track YAML whose "
        "'alignment:' names one",
    )
    p.add_argument("survey", metavar="SURVEY.yaml", help="surveyed rails (a contract track file)")
    p.add_argument(
        "--output",
        metavar="DIR",
        default="compare_survey_output",
        help="directory for deviations.csv, deviations.png, summary.json",
    )
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs in DIR")
    g = p.add_argument_group("design options (as the track file parameters)")
    g.add_argument("--alignment", metavar="NAME", help="name or id of the alignment")
    g.add_argument("--crs", metavar="CRS", help="the design's CRS when the file names none")
    g.add_argument(
        "--geoid-undulation",
        type=float,
        metavar="M",
        help="explicit N, ellipsoidal = orthometric + N",
    )
    g.add_argument(
        "--rail-head-distance",
        type=float,
        metavar="M",
        help="rail-head centre distance when the file gives none (default 1.5)",
    )
    g.add_argument(
        "--cant-pivot",
        choices=("low_rail", "centreline"),
        help="cant rotation axis (default low_rail)",
    )
    return p


def _load(args: argparse.Namespace) -> Any:
    from rail_localization.design import DesignError, load_design, load_design_mapping

    keys = ("alignment", "crs", "geoid_undulation", "rail_head_distance", "cant_pivot")
    opts = {k: getattr(args, k) for k in keys if getattr(args, k) is not None}
    path = Path(args.design)
    if path.suffix.lower() in (".yaml", ".yml"):
        try:
            doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        except FileNotFoundError as exc:
            raise DesignError(f"{path}: file not found") from exc
        if not isinstance(doc, dict) or not isinstance(doc.get("alignment"), dict):
            raise DesignError(f"{path}: key 'alignment': expected a mapping naming a design file")
        return load_design_mapping({**doc["alignment"], **opts}, path.parent, source=str(path))
    return load_design(path, **opts)


def run_cli(argv: Sequence[str]) -> int:
    """Parse and compare; raises the package's errors (main turns them into exit 2)."""
    from rail_localization.design import compare

    args = _parser().parse_args(list(argv))
    out = Path(args.output)
    files = [out / n for n in ("deviations.csv", "deviations.png", "summary.json")]
    existing = [str(f) for f in files if f.exists()]
    if existing and not args.overwrite:
        raise RailLocalizationError(f"{existing[0]} exists already (use --overwrite)")
    track = _load(args)
    left, right = compare.read_survey(args.survey)
    devs = compare.compare(track, left, right)
    out.mkdir(parents=True, exist_ok=True)
    compare.write_csv(files[0], devs)
    compare.plot(files[1], devs, title=f"{Path(args.survey).name} − {Path(args.design).name}")
    summ = compare.summary(devs)
    files[2].write_text(json.dumps(summ, indent=2) + "\n", encoding="utf-8")
    for rail, st in summ.items():
        print(
            f"{rail:5s} rail {st['points']:5d} points  RMS / max (mm): along "
            f"{st['along_rms_mm']:.1f} / {st['along_max_mm']:.1f}, cross "
            f"{st['cross_rms_mm']:.1f} / {st['cross_max_mm']:.1f}, vertical "
            f"{st['vertical_rms_mm']:.1f} / {st['vertical_max_mm']:.1f}"
        )
    print(f"wrote {files[0]}, {files[1]}, {files[2]}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console script entry point."""
    raw = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in raw:
        raw = raw[: raw.index("--ros-args")]
    try:
        return run_cli(raw)
    except (RailLocalizationError, ValueError, OSError, yaml.YAMLError) as exc:
        print(f"compare-survey: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

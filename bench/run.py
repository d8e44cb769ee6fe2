"""`make bench`: every benchmark side by side with its baseline, one table, bench_results.json.

Each ``bench/bench_<part>.py`` exposes ``run(*, quick: bool) -> dict[str, float]``; keys
ending in ``_met`` are targets (1.0 met, 0.0 missed).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
import time
import traceback
from pathlib import Path

from rail_localization.isolation import claim_ros_domain

PARTS = (
    "track",
    "pipeline",
    "simulation",
    "node",
    "postprocess",
    "accuracy",
    "network",
    "network_sim",
    "design",
    "shape",
    "turnout",
)


def _format(value: float) -> str:
    if isinstance(value, bool) or (isinstance(value, float) and value in (0.0, 1.0)):
        return str(value)
    if isinstance(value, (int, float)) and math.isfinite(value):
        return f"{value:.4g}"
    return str(value)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="small smoke run (seconds)")
    parser.add_argument("--only", nargs="*", choices=PARTS, help="run only these parts")
    parser.add_argument("--output", type=Path, default=Path("bench_results.json"))
    args = parser.parse_args(argv)
    claim_ros_domain()

    results: dict[str, float] = {}
    failed: list[str] = []
    for part in args.only or PARTS:
        start = time.perf_counter()
        try:
            module = importlib.import_module(f"bench.bench_{part}")
            part_results = module.run(quick=args.quick)
        except Exception:  # a broken benchmark is reported, the others still run
            traceback.print_exc()
            failed.append(part)
            continue
        results.update({k: float(v) for k, v in part_results.items()})
        print(f"[bench] {part}: {time.perf_counter() - start:.1f} s", file=sys.stderr)

    width = max((len(k) for k in results), default=10)
    print(f"{'metric':<{width}}  value")
    print(f"{'-' * width}  -----")
    for key in sorted(results):
        print(f"{key:<{width}}  {_format(results[key])}")
    targets = sorted(k for k in results if k.endswith("_met"))
    missed = [k for k in targets if results[k] < 1.0]
    line = f"\ntargets met: {len(targets) - len(missed)}/{len(targets)}"
    print(line + (f"; missed: {', '.join(missed)}" if missed else ""))
    args.output.write_text(
        json.dumps(
            {**results, "quick": args.quick, "failed_parts": failed}, indent=2, sort_keys=True
        )
        + "\n"
    )
    print(f"wrote {args.output}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

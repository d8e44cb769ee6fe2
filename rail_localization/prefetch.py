"""A bag's encoder stream read in a forked worker (`background.Background`) while the
parent imports the pipeline and loads the track: `postprocess` starts one as soon as it has
its parameters, before the imports that take most of its start-up (about 1 s), and
`offline.process_bag` takes it instead of reading the bag itself. The same
`bag_reader.read_encoders`, the same `bag_reader.RawBag` and the same one-line errors.

This module imports nothing heavy (no numpy, rosbags or scipy): the worker imports the
reader itself, on the second core.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rail_localization.background import Background


def _read(bag: str, settings: Any, progress: bool, position: int) -> tuple[str, Any]:
    """In the worker: ("ok", RawBag), or the failure as ("replay", message) for a
    `bag_reader.ReplayError` and ("error", one line) for another bad input."""
    from rail_localization.bag_reader import ReplayError, _line, read_encoders
    from rail_localization.errors import RailLocalizationError

    try:
        return "ok", read_encoders(bag, settings, progress=progress, position=position)
    except ReplayError as exc:
        return "replay", str(exc)
    except (RailLocalizationError, OSError) as exc:
        return "error", _line(exc)


class EncoderPrefetch:
    """`bag_reader.read_encoders` of ``bag`` (default chunk size) in a worker process;
    `result` waits for it (raising `bag_reader.ReplayError` as the read would, a failure
    other than the bag's own with the bag's path in front), `cancel` stops it."""

    def __init__(
        self, bag: str | Path, settings: Any, *, progress: bool = False, position: int = 0
    ) -> None:
        self.bag = str(bag)
        self._job: Background | None = Background(_read, self.bag, settings, progress, position)

    def result(self) -> Any:
        """The `bag_reader.RawBag` (once: the worker is reaped)."""
        from rail_localization.bag_reader import ReplayError

        if self._job is None:
            raise RuntimeError("EncoderPrefetch.result: already taken or cancelled")
        job, self._job = self._job, None
        kind, value = job.result()
        if kind == "replay":
            raise ReplayError(value)
        if kind == "error":
            raise ReplayError(f"{self.bag}: {value}")
        return value

    def cancel(self) -> None:
        """Stop the worker if it still runs (idempotent)."""
        job, self._job = self._job, None
        if job is not None:
            job.cancel()

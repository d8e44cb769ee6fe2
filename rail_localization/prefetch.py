"""A bag's encoder stream read in a forked worker (`background.Background`) while the
parent imports the pipeline and loads the track: `postprocess` starts one as soon as it has
its parameters, before the imports that take most of its start-up (about 1 s), and
`offline.process_bag` takes it instead of reading the bag itself. The same
`bag_reader.read_encoders`, the same `bag_reader.RawBag` and the same one-line errors.

The worker hands the stream over in a temporary file (pickled), read once the worker has
exited, so the stream is never in memory twice (a pipe would hold it in both processes at
once: the replay's peak). This module imports nothing heavy (no numpy, rosbags or scipy):
the worker imports the reader itself, on the second core.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import tempfile
from pathlib import Path
from typing import Any

from rail_localization.background import Background


def _read(bag: str, settings: Any, progress: bool, position: int, out: str) -> tuple[str, str]:
    """In the worker: ("ok", "") with the RawBag pickled into the file ``out``, or the
    failure as ("replay", message) for a `bag_reader.ReplayError` and ("error", one line)
    for another bad input."""
    from rail_localization.bag_reader import ReplayError, _line, read_encoders
    from rail_localization.errors import RailLocalizationError

    try:
        raw = read_encoders(bag, settings, progress=progress, position=position)
        with open(out, "wb") as fh:
            pickle.dump(raw, fh, protocol=pickle.HIGHEST_PROTOCOL)
        return "ok", ""
    except ReplayError as exc:
        return "replay", str(exc)
    except (RailLocalizationError, OSError) as exc:
        return "error", _line(exc)


class EncoderPrefetch:
    """`bag_reader.read_encoders` of ``bag`` (default chunk size) in a worker process;
    `result` waits for it (raising `bag_reader.ReplayError` as the read would, a failure
    other than the bag's own with the bag's path in front), `cancel` stops it. The hand-over
    file is made here (in the system's temporary directory) and removed by `result` or
    `cancel`, whatever the worker did."""

    def __init__(
        self, bag: str | Path, settings: Any, *, progress: bool = False, position: int = 0
    ) -> None:
        self.bag = str(bag)
        fd, self._file = tempfile.mkstemp(prefix="rail_localization_encoders_", suffix=".pkl")
        os.close(fd)
        self._job: Background | None = Background(
            _read, self.bag, settings, progress, position, self._file
        )

    def result(self) -> Any:
        """The `bag_reader.RawBag` (once: the worker is reaped first)."""
        from rail_localization.bag_reader import ReplayError

        if self._job is None:
            raise RuntimeError("EncoderPrefetch.result: already taken or cancelled")
        job, self._job = self._job, None
        try:
            kind, value = job.result()  # (the worker has exited when this returns)
            if kind == "replay":
                raise ReplayError(value)
            if kind == "error":
                raise ReplayError(f"{self.bag}: {value}")
            with open(self._file, "rb") as fh:
                return pickle.load(fh)
        finally:
            self._remove()

    def cancel(self) -> None:
        """Stop the worker if it still runs and remove the hand-over file (idempotent)."""
        job, self._job = self._job, None
        if job is not None:
            job.cancel()
        self._remove()

    def _remove(self) -> None:
        with contextlib.suppress(OSError):
            os.unlink(self._file)

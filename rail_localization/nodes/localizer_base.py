"""What every part of the `localizer` node shares: its settings, counters and helpers.

`LocalizerNode` (nodes/localizer.py) is composed of this base and the mixins of
nodes/localizer_diagnostics.py, nodes/localizer_map.py and nodes/localizer_network.py; each
mixin derives from `LocalizerBase`, so the attributes below are what they may rely on.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.timer import Timer

from rail_localization import stamps
from rail_localization.params import SPECS, NodeSettings, validate_value

NODE_NAME = "localizer"
DIAGNOSTIC_NAME = "rail_localization: localizer"
LOG_PERIOD = 1.0  # s, at most one log line per rejection reason per period
FIX_DEPTH = 100  # reliable queue of fix, landmarks, initialpose: none lost while busy


class LocalizerBase(Node):
    """The state the node's parts share; set up by `LocalizerNode.__init__`."""

    settings: NodeSettings
    track: Any  # a track.TrackModel, or a network.TrackNetwork in network mode
    config: Any  # pipeline.PipelineConfig
    network: Any  # network.TrackNetwork in network mode, else None
    network_pose: bool = False  # True when a NetworkPipeline gives the pose (3-D network)
    map: Any  # ros_map.MapPublishers when map_datum is set, else None
    dropped: Counter[str]  # rejected messages per reason
    counts: Counter[str]  # messages, outcomes and events per kind (/diagnostics)
    pub_diag: Publisher
    _diag_timer: Timer
    _last_log: dict[str, float]

    def _init_counters(self) -> None:
        self.dropped = Counter()
        self.counts = Counter()
        self._last_log = {}
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)

    def _reject(self, reason: str, detail: str) -> None:
        """Count a dropped message; log it at most once per LOG_PERIOD s per reason."""
        self.dropped[reason] += 1
        now = time.monotonic()
        if now - self._last_log.get(reason, -math.inf) >= LOG_PERIOD:
            self._last_log[reason] = now
            self.get_logger().warning(
                f"dropped message ({reason}): {detail} [{self.dropped[reason]} so far]"
            )

    def _stamp(self, stamp_msg: Any) -> int:
        """The message stamp in int ns, or the clock's now when the stamp is zero."""
        if stamps.is_zero(stamp_msg):
            return int(self.get_clock().now().nanoseconds)
        return stamps.of_time(stamp_msg)

    def _diag_callback(self) -> Any:
        """The /diagnostics timer callback of this node's mode (set by the mode)."""
        raise NotImplementedError

    def _start_diagnostics(self) -> None:
        """The /diagnostics timer and the handler of a changed ``diagnostics_period``."""
        self._diag_timer = self.create_timer(
            self.settings.diagnostics_period, self._diag_callback()
        )
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _on_set_parameters(self, params: list[Any]) -> Any:
        for p in params:
            if p.name == "diagnostics_period":
                try:
                    period = validate_value(SPECS[p.name], p.value)
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
                self._diag_timer.cancel()
                self.destroy_timer(self._diag_timer)
                self._diag_timer = self.create_timer(period, self._diag_callback())
        return SetParametersResult(successful=True)

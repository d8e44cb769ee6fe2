"""Network mode of the `localizer` node: on a network track file, which track and where.

Two ways, picked by `LocalizerNode` from the network file:

- a 3-D network (YAML tracks with rails, `TrackNetwork.is_3d`): `NetworkPoseMode`. The
  encoders drive a `network.NetworkPipeline` (a bank of (track, s, facing) hypotheses) on
  the node's single-track message path (the same `adapter` calls, input policy, watchdog,
  held fixes): ``odom``, ``pose``, ``track_distance`` (s on the current track), plus
  ``track_id`` (on change and at TRACK_ID_PERIOD) and /diagnostics ``track``,
  ``hypotheses``, ``track_probability``, ``facing``.
- a 2-D network (GeoJSON centrelines): `NetworkMode`, GNSS only. ``fix`` (NavSatFix) → a
  `NetworkEstimator` → ``track_id`` and /diagnostics; no encoders, no pose.

The GNSS seam: `NetworkMode` drives its estimator only through the `NetworkEstimator`
protocol, and `make_network_estimator` is the one place that picks the implementation (the
GNSS-only `network.NetworkFilter`, wrapped by `GnssNetworkEstimator`).
"""

from __future__ import annotations

import math
import time
from typing import Any, Protocol

import numpy as np
from sensor_msgs.msg import NavSatFix
from std_msgs.msg import String

from rail_localization import inputs
from rail_localization import ros_conversions as rc
from rail_localization.nodes.localizer_base import DIAGNOSTIC_NAME, FIX_DEPTH, LocalizerBase
from rail_localization.nodes.localizer_diagnostics import DiagnosticsMixin

TRACK_ID_PERIOD = 1.0  # s, track_id is also published on every change


class NetworkEstimate(Protocol):
    """What the node reads of an estimate (`network.FilterEstimate` has it)."""

    @property
    def track(self) -> str: ...  # id of the most probable track

    @property
    def s(self) -> float: ...  # m along that track

    @property
    def probability(self) -> float: ...  # of that track, 0..1

    @property
    def hypotheses(self) -> int: ...  # live hypotheses (tracks with probability >= 1e-3)


class NetworkEstimator(Protocol):
    """The network-mode core the node drives (one fix at a time)."""

    def describe(self) -> str:
        """One start-up log line: what the estimator is and its size."""
        ...

    def start_on(self, track_id: str, s: float | None) -> None:
        """Prior: most probably on ``track_id`` (near ``s`` m when given)."""
        ...

    def on_fix(
        self, stamp_ns: int, lat: float, lon: float, sigma_h: float, status: int
    ) -> NetworkEstimate:
        """One fix (WGS84 deg, horizontal 1σ m, NavSatStatus status, -1 = no position);
        raises ValueError for a fix it cannot take (e.g. a stamp not after the last)."""
        ...


class GnssNetworkEstimator:
    """`NetworkEstimator` over the GNSS-only `network.NetworkFilter` (forward algorithm on
    the track lattice)."""

    def __init__(self, network: Any) -> None:
        from rail_localization.network import NetworkFilter

        t0 = time.monotonic()
        self.filter = NetworkFilter(network)
        self.build_s = time.monotonic() - t0
        self.network = network

    def describe(self) -> str:
        lat_ = self.filter.lattice
        return (
            f"track filter: {lat_.n_states} states ({lat_.n_cells} cells x 2 directions), "
            f"built in {self.build_s:.2f} s"
        )

    def start_on(self, track_id: str, s: float | None) -> None:
        """99 % of the probability on ``track_id`` (near ``s`` when given, both directions),
        1 % spread over the network so that a wrong start recovers."""
        f = self.filter
        lat_ = f.lattice
        k = self.network.index(track_id)
        lo, hi = int(lat_.track_first[k]), int(lat_.track_first[k + 1])
        if s is None:
            cells = np.arange(lo, hi)
        else:
            cells = np.array([lo + int(np.argmin(np.abs(lat_.cell_s[lo:hi] - s)))])
        prior = np.full(lat_.n_states, 0.01 / lat_.n_states)
        share = 0.99 / (2 * len(cells))
        prior[2 * cells] += share
        prior[2 * cells + 1] += share
        f.alpha = prior / prior.sum()

    def on_fix(
        self, stamp_ns: int, lat: float, lon: float, sigma_h: float, status: int
    ) -> NetworkEstimate:
        return self.filter.update(stamp_ns, lat, lon, sigma_h, status)


def make_network_estimator(network: Any, settings: Any) -> NetworkEstimator:
    """The network-mode estimator of the node (``settings``: `params.NodeSettings`, for an
    estimator that needs the encoder or fusion configuration)."""
    return GnssNetworkEstimator(network)


class NetworkMode(LocalizerBase):
    """The node's network mode (`LocalizerNode` runs `_start_network` on a network file)."""

    estimator: NetworkEstimator

    def _start_network(self) -> None:
        """Network mode: ``fix`` → the estimator → ``track_id``; /diagnostics; map frame."""
        s, log = self.settings, self.get_logger()
        self.network = self.track
        self._init_counters()
        self._period_rejected = 0
        self._net_est: NetworkEstimate | None = None  # estimate after the last fix
        self._track_sent: str | None = None
        self._legs: dict[str, float] = {}  # leg id -> probability while a turnout is undecided
        self.pub_track = self.create_publisher(String, "track_id", 10)
        self.create_subscription(NavSatFix, "fix", self._on_network_fix, FIX_DEPTH)
        for line in self._network_lines():
            log.info(line)
        self.estimator = make_network_estimator(self.network, s)
        log.info(self.estimator.describe())
        if s.initial_track is not None:
            self.estimator.start_on(s.initial_track, s.initial_track_distance)
            where = (
                "anywhere on it"
                if s.initial_track_distance is None
                else f"at s = {s.initial_track_distance:.3f} m"
            )
            log.info(f"starting on track {s.initial_track} {where}")
        else:
            log.info("waiting for fix (no initial_track: every track equally likely)")
        self._start_diagnostics()
        self._track_timer = self.create_timer(TRACK_ID_PERIOD, self._publish_track_id)

    def _network_lines(self) -> list[str]:
        """Start-up lines of network mode: file, size of the network, what is published."""
        net = self.network
        length = sum(t.length for t in net.tracks)
        kind = (
            "3-D rails" if net.is_3d else "2-D centrelines (GeoJSON: fixes compared horizontally)"
        )
        return [
            f"track file {self.settings.track_path}",
            f"track network: {len(net.tracks)} tracks, {len(net.connections)} connections, "
            f"{length / 1000.0:.3f} km of track, {kind}; {len(net.landmarks)} landmarks",
            (
                "network mode with encoders: (track, s) from a bank of at most "
                f"{self.settings.network_max_hypotheses} hypotheses (encoders, fixes, "
                "landmarks) -> odom, pose, track_distance (s on the current track), track_id "
                "(std_msgs/msg/String)"
                if self.network_pose
                else "network mode: the track from GNSS fixes on fix (sensor_msgs/msg/NavSatFix) "
                "-> track_id (std_msgs/msg/String); encoders and landmarks are not used and "
                "odom, pose, track_distance are not published on a network (2-D, GeoJSON)"
            ),
        ]

    def _on_network_fix(self, msg: Any) -> None:
        self.counts["fix_messages"] += 1
        cov9 = np.asarray(msg.position_covariance, dtype=float)
        status = int(msg.status.status)
        reason = inputs.first(
            inputs.navsat_reasons(
                status,
                msg.latitude,
                msg.longitude,
                msg.altitude,
                msg.position_covariance_type,
                cov9,
            )
        )
        if reason is not None and reason != inputs.NAVSAT_NO_FIX:
            self._reject(
                reason,
                f"NavSatFix status {status}, {msg.latitude}, {msg.longitude}, {msg.altitude}",
            )
            return
        sigma_h = self.config.gnss_sigma
        if msg.position_covariance_type != NavSatFix.COVARIANCE_TYPE_UNKNOWN:
            var = max(float(cov9[0]), float(cov9[4]))
            if math.isfinite(var) and var > 0.0:
                sigma_h = math.sqrt(var)
        stamp = self._stamp(msg.header.stamp)
        lat, lon = float(msg.latitude), float(msg.longitude)
        if reason is not None:  # NO_FIX: no position, but the motion model still advances
            status = -1
            if not (math.isfinite(lat) and math.isfinite(lon)):  # a placeholder, not used
                lon, lat = (float(v) for v in self.network.lonlat(0, 0.0).reshape(-1)[:2])
        try:
            est = self.estimator.on_fix(stamp, lat, lon, sigma_h, status)
        except ValueError as exc:  # e.g. a stamp not after the last one
            self._reject("fix_rejected", str(exc))
            return
        self.counts["fix_used" if reason is None else "fix_without_position"] += 1
        self._track_estimate(est)

    def _track_estimate(self, est: NetworkEstimate) -> None:
        """Keep the latest estimate; on a change of track, log it and publish track_id."""
        self._net_est = est
        if est.track != self._track_sent:
            if self._track_sent is not None:
                self.counts["track_changes"] += 1
            self.get_logger().info(
                f"on track {est.track} (probability {est.probability:.3f}, "
                f"{est.hypotheses} hypotheses)"
            )
            self._publish_track_id()

    def _publish_track_id(self) -> None:
        """Publish the current track on ``track_id`` (on change and at 1 Hz): the best one, or
        while the legs of a facing turnout are undecided the track before its toe."""
        if self._net_est is None:
            return
        if self._legs and self._track_sent is not None:
            self.pub_track.publish(String(data=self._track_sent))
            return
        self.pub_track.publish(String(data=self._net_est.track))
        self._track_sent = self._net_est.track

    def network_diagnostics_values(self) -> dict[str, Any]:
        """/diagnostics of network mode: ``track``, ``hypotheses``, ``track_probability``,
        ``track_distance`` (m), the fix counters and drops."""
        est = self._net_est
        values: dict[str, Any] = {
            "initialised": est is not None,
            "track": est.track if est is not None else "none",
            "hypotheses": est.hypotheses if est is not None else 0,
            "track_probability": float(est.probability) if est is not None else 0.0,
            "track_distance": float(est.s) if est is not None else "none",
        }
        values.update(self.counts)
        values["dropped_messages"] = sum(self.dropped.values())
        values.update({f"dropped.{k}": v for k, v in sorted(self.dropped.items())})
        return values

    def publish_network_diagnostics(self) -> None:
        """Publish one DiagnosticArray on /diagnostics (network mode)."""
        values = self.network_diagnostics_values()
        rejected = sum(self.dropped.values())
        d_rej, self._period_rejected = rejected - self._period_rejected, rejected
        est = self._net_est
        level, message = "OK", f"on track {est.track}" if est is not None else ""
        if est is None:
            level, message = "WARN", "waiting for a fix (network mode)"
        elif d_rej > 0:
            level, message = "WARN", f"{message}; {d_rej} messages dropped in the last period"
        self.pub_diag.publish(
            rc.diagnostics_msg(
                stamp=self.get_clock().now().nanoseconds * 1e-9,
                name=DIAGNOSTIC_NAME,
                level=level,
                message=message,
                values=values,
                hardware_id=self.get_name(),
            )
        )


class NetworkPoseMode(DiagnosticsMixin, NetworkMode):
    """The node on a 3-D network with encoders: `LocalizerNode`'s single-track message path
    with a `NetworkPipeline` as its ``pipeline`` (same call surface), plus track_id and the
    network keys of /diagnostics."""

    def _network_pipeline(self) -> Any:
        """The `NetworkPipeline` of ``self.track`` (a 3-D `TrackNetwork`); enters this mode."""
        from rail_localization.network.pipeline import NetworkPipeline
        from rail_localization.network.tracker import TrackerConfig

        self.network, self.network_pose = self.track, True
        tcfg = TrackerConfig(max_hypotheses=self.settings.network_max_hypotheses)
        return NetworkPipeline(self.track, self.config, tracker_config=tcfg)

    def _start_network_pose(self) -> None:
        """track_id (publisher, 1 Hz timer); the start on ``initial_track`` at
        ``initial_track_distance`` when both are set, else wait for a fix or initialpose."""
        s, log = self.settings, self.get_logger()
        self._net_est = None
        self._track_sent = None
        self._legs = {}
        self.pub_track = self.create_publisher(String, "track_id", 10)
        self._track_timer = self.create_timer(TRACK_ID_PERIOD, self._publish_track_id)
        if s.initial_track is not None and s.initial_track_distance is not None:
            self.pipeline.initialise(track=s.initial_track, s=s.initial_track_distance)
            log.info(
                f"initialised on track {s.initial_track} at s = {s.initial_track_distance:.3f} m"
            )
            return
        if s.initial_track is not None:
            log.info(
                f"initial_track {s.initial_track} without initial_track_distance: the encoder "
                "bank needs s; waiting for fix or initialpose"
            )
            return
        log.info("waiting for fix or initialpose")

    def _network_pose_tuple(self, sample: Any) -> tuple[float, ...]:
        """The pose of the best hypothesis as `PoseSolver.solve` floats: what
        `NetworkPoseBuilder.build` wraps in a `PoseEstimate`, for the node's messages."""
        tracker = self.pipeline.tracker
        return tracker.pose_tuple(tracker.best)

    def _network_sample(self, sample: Any) -> None:
        """A published `NetworkSample` (the best hypothesis): track_id on a change. While a
        facing turnout's legs are undecided (``leg_probabilities``), track_id stays on the
        track before the toe and switches when the branch decision is made (no flip-flop
        between legs near 50/50)."""
        self._legs = dict(sample.leg_probabilities)
        if sample.track_id != sample.track:  # held by the core's rule (NetworkPipeline.track_id)
            self._net_est = sample
            return
        self._track_estimate(sample)

    def diagnostics_values(self) -> dict[str, Any]:
        """The single-track keys, and on a network ``track``, ``hypotheses``,
        ``track_probability`` and ``facing`` (+1: base_link x along increasing s, -1
        against) of the last published sample."""
        values = super().diagnostics_values()
        if self.network_pose:
            est = self._net_est
            values["track"] = est.track if est is not None else "none"
            values["hypotheses"] = est.hypotheses if est is not None else 0
            values["track_probability"] = float(est.probability) if est is not None else 0.0
            values["facing"] = int(getattr(est, "facing", 0))
            values["branch_undecided"] = bool(self._legs)
            for leg, p in sorted(self._legs.items()):
                values[f"branch.{leg}"] = float(p)
        return values

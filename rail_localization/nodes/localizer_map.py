"""Map frame and visualisation of the `localizer` node (parameter ``map_datum``).

With ``map_datum``: `ros_map.MapPublishers` (``map/odom`` per published odom, latched
``rails`` markers, ``/tf_static`` earth → map where tf2_msgs is importable). Without: one
start-up line suggesting a datum near the track. The frame is ENU at the datum
(`mapframe.MapFrame`); see README "Map frame".
"""

from __future__ import annotations

from typing import Any

from rail_localization.geodesy import ecef_to_lla
from rail_localization.mapframe import MapFrame, datum_hint
from rail_localization.nodes.localizer_base import LocalizerBase


class MapMode(LocalizerBase):
    """The map-frame publishers of the node (both modes); ``self.map`` is None without
    ``map_datum``."""

    def _map_tracks(self) -> Any:
        """The rails to draw: the TrackModel, or (id, left, right) per network track (a 2-D
        track's centreline, at ellipsoidal height 0, as its only rail)."""
        if self.network is None:
            return self.track
        net = self.network
        items: list[tuple[str, Any, Any]] = []
        for k, t in enumerate(net.tracks):
            if t.model is not None:
                items.append((t.id, t.model.left, t.model.right))
            else:
                items.append((t.id, net.ecef(k, t.s), None))
        return items

    def _datum_hint(self) -> str:
        if self.network is None:
            return datum_hint(self.track)
        lat, lon, h = (float(v) for v in ecef_to_lla(self.network.ecef(0, 0.0)[0]))
        return f"map_datum not set; e.g. map_datum: [{lat:.7f}, {lon:.7f}, {h:.3f}]"

    def _start_map(self) -> None:
        """With ``map_datum``: the map-frame publishers (``map/odom``, latched ``rails``,
        ``/tf_static`` where tf2_msgs is importable). Without: one line suggesting a datum."""
        s, log = self.settings, self.get_logger()
        self.map = None
        if s.map_datum is None:
            log.info(self._datum_hint())
            return
        from rail_localization.ros_map import MapPublishers

        landmarks = self.network.landmarks if self.network is not None else None
        self.map = MapPublishers(
            self,
            MapFrame(s.map_datum),
            tracks=self._map_tracks(),
            landmarks=landmarks,
            map_frame_id=s.map_frame_id,
            earth_frame_id=s.frame_id,
        )
        self.map.publish_static()
        lat, lon, h = s.map_datum
        log.info(
            f"map frame {s.map_frame_id!r}: ENU at lat {lat:.7f} deg, lon {lon:.7f} deg, "
            f"h {h:.3f} m; publishing {self.map.odom_pub.topic_name}"
            + (
                " (not on a 2-D network)"
                if self.network is not None and not self.network_pose
                else ""
            )
            + f" and latched {self.map.rails_pub.topic_name} ({len(self.map.polylines)} rails, "
            f"{len(self.map.landmarks)} landmarks)"
        )
        if self.map.tf_available:
            log.info(f"publishing /tf_static {s.frame_id} -> {s.map_frame_id}")
        else:
            log.info(
                f"tf2_msgs is not importable (PyPI set-up): /tf_static {s.frame_id} -> "
                f"{s.map_frame_id} is not published; map/odom and rails are in "
                f"{s.map_frame_id} already"
            )

    def _publish_map_odom(self, odom: Any) -> None:
        """``map/odom``: the odom just published, in the map frame (with ``map_datum``)."""
        if self.map is not None:
            self.map.publish_odom(odom)

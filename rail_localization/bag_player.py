"""A small rosbag2 player over real DDS (there is no ``ros2 bag play`` here).

Publishes a bag's messages in stamp order, already CDR-serialised as recorded,
paced at ``rate`` × real time, and optionally records what a node answers.
Used by ``make demo``; handy for replaying a field bag into a live ``localizer``.
"""

from __future__ import annotations

import importlib
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rosbags.highlevel import AnyReader

# Encoders are best-effort sensor streams on the live trolley; the rest is reliable.
SENSOR_TOPICS = {"/joint_states", "/front_left/ticks", "/front_right/ticks"}


def message_class(msgtype: str) -> type:
    """The rclpy message class of a rosbags type name such as ``sensor_msgs/msg/JointState``."""
    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


@dataclass
class Recorder:
    """Messages received on one topic, with their receive times (monotonic s)."""

    messages: list[Any] = field(default_factory=list)
    received: list[float] = field(default_factory=list)
    event: threading.Event = field(default_factory=threading.Event)

    def __call__(self, msg: Any) -> None:
        self.messages.append(msg)
        self.received.append(time.monotonic())
        self.event.set()


def wait_for_subscribers(node: Node, topics: Iterable[str], timeout: float) -> bool:
    """Wait until every topic has at least one subscriber (bounded)."""
    deadline = time.monotonic() + timeout
    pending = set(topics)
    while pending and time.monotonic() < deadline:
        pending = {t for t in pending if node.count_subscribers(t) == 0}
        time.sleep(0.05)
    return not pending


def play(
    node: Node,
    bag: Path,
    *,
    rate: float = 1.0,
    exclude: Iterable[str] = (),
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Publish ``bag`` on ``node`` (topics without their leading ``/`` resolve the same).

    Returns the number of messages published. Publishing is paced by the bag's
    receive timestamps divided by ``rate``.
    """
    skip = set(exclude)
    with AnyReader([Path(bag)]) as reader:
        connections = [c for c in reader.connections if c.topic not in skip]
        publishers = {}
        for c in connections:
            qos = qos_profile_sensor_data if c.topic in SENSOR_TOPICS else QoSProfile(depth=100)
            publishers[c.id] = node.create_publisher(message_class(c.msgtype), c.topic, qos)
        wait_for_subscribers(node, {c.topic for c in connections}, timeout=10.0)
        total = sum(c.msgcount for c in connections)
        start_wall = time.monotonic()
        start_bag: int | None = None
        count = 0
        for connection, timestamp, raw in reader.messages(connections=connections):
            if start_bag is None:
                start_bag = timestamp
            due = start_wall + (timestamp - start_bag) * 1e-9 / rate
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            publishers[connection.id].publish(bytes(raw))
            count += 1
            if progress is not None and count % 1000 == 0:
                progress(count, total)
    return count


class SpinThread:
    """Spin a node in a background thread (for recording while the main thread plays)."""

    def __init__(self, node: Node) -> None:
        self._executor = SingleThreadedExecutor(context=node.context)
        self._executor.add_node(node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._stop = threading.Event()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=0.05)

    def __enter__(self) -> SpinThread:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._executor.shutdown(timeout_sec=1.0)

"""A ROS 2 node on a zenoh session, the rmw_zenoh way: liveliness tokens, rmw keys, CDR payloads."""

from __future__ import annotations

import itertools
import logging
import os
from collections.abc import Callable
from typing import Any

import zenoh
import zenoh.ext

from services.ros2_bridge.rmw import (
    DEFAULT_QOS,
    HUMBLE_TYPE_HASH,
    LATCHED_QOS,
    Attachment,
    NodeName,
    fully_qualified,
    topic_key,
)
from shared import ros_msgs

log = logging.getLogger(__name__)


class RosPublisher:
    """One topic: a zenoh publisher on the rmw key plus its ``MP`` liveliness token."""

    def __init__(self, node: RosNode, topic: str, msgtype: str, *, latest_only: bool = False) -> None:
        self.topic, self.msgtype = topic, msgtype
        self.key = topic_key(node.name.domain_id, topic, msgtype, node.hash_of(msgtype))
        self.gid = os.urandom(16)
        self._seq = itertools.count(1)
        cc = zenoh.CongestionControl.DROP if latest_only else zenoh.CongestionControl.BLOCK
        self._pub = node.session.declare_publisher(self.key, congestion_control=cc)
        self.token_key = node.name.entity_token(node.next_entity_id(), "MP", topic, msgtype, node.hash_of(msgtype))
        self._token = node.session.liveliness().declare_token(self.token_key)

    def publish(self, message: Any) -> None:
        """Serialise and put (blocks under congestion unless ``latest_only``: call it off the loop)."""
        self._pub.put(ros_msgs.serialize(message), attachment=Attachment(next(self._seq), gid=self.gid).encode())

    def undeclare(self) -> None:
        for entity in (self._token, self._pub):
            entity.undeclare()


class RosNode:
    """A node named ``namespace/name`` in ROS domain ``domain_id`` on ``session``. Publishers hash
    their types for ``distro`` (``humble``: the rmw_zenoh placeholder); subscriptions match any hash."""

    def __init__(self, session: zenoh.Session, *, domain_id: int = 0, namespace: str = "", name: str = "aft_handover",
                 distro: str = ros_msgs.DEFAULT_DISTRO) -> None:
        self.session = session
        self.distro = distro
        self.name = NodeName(domain_id, str(session.info.zid()), 0, namespace, name)
        self._ids = itertools.count(1)
        self._entities: list[Any] = [session.liveliness().declare_token(self.name.node_token())]

    def hash_of(self, msgtype: str) -> str:
        return HUMBLE_TYPE_HASH if self.distro == "humble" else ros_msgs.type_hash(msgtype)

    def next_entity_id(self) -> int:
        return next(self._ids)

    def topic(self, name: str) -> str:
        return fully_qualified(name, self.name.namespace)

    def publisher(self, topic: str, msgtype: str, *, latest_only: bool = False) -> RosPublisher:
        pub = RosPublisher(self, self.topic(topic), msgtype, latest_only=latest_only)
        self._entities.append(pub)
        return pub

    def subscribe(self, topic: str, msgtype: str, callback: Callable[[Any], None], *,
                  transient_local: bool = False) -> str:
        """Call ``callback(message)`` (on a zenoh thread) for each sample of ``topic`` of any type hash;
        a sample that does not decode is logged and dropped. ``transient_local`` (``/tf_static``): also
        what publishers cached before we joined. Returns the key expression."""
        topic = self.topic(topic)
        key = topic_key(self.name.domain_id, topic, msgtype, "*")

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = ros_msgs.deserialize(sample.payload.to_bytes(), msgtype)
            except ros_msgs.RosMessageError as exc:
                log.warning("%s: dropped a sample: %s", topic, exc)
                return
            callback(message)

        handler = zenoh.handlers.Callback(on_sample)
        if transient_local:
            history = zenoh.ext.HistoryConfig(detect_late_publishers=True)
            self._entities.append(zenoh.ext.declare_advanced_subscriber(self.session, key, handler, history=history))
        else:
            self._entities.append(self.session.declare_subscriber(key, handler))
        token = self.name.entity_token(self.next_entity_id(), "MS", topic, msgtype, self.hash_of(msgtype),
                                       LATCHED_QOS if transient_local else DEFAULT_QOS)
        self._entities.append(self.session.liveliness().declare_token(token))
        return key

    def close(self) -> None:
        """Undeclare every token, publisher and subscriber (the session stays open)."""
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception as exc:  # an already-closed session: nothing left to undeclare
                log.debug("undeclare: %s", exc)
        self._entities.clear()

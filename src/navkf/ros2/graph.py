"""rmw_zenoh_cpp's names on a Zenoh network: data keys, liveliness tokens, QoS, GIDs, attachments.

The specification is rmw_zenoh's ``docs/design.md`` ("Topic and Service name
mapping to Zenoh key expressions", "Graph Cache", "Publishers") and its source
(``liveliness_utils.cpp``: ``qos_to_keyexpr``, ``mangle_name``, the entity GID;
``attachment_helpers.cpp``; ``rmw_publisher_data.cpp``)::

    data key   <domain_id>/<fully qualified topic, no leading '/'>/<DDS type name>/<RIHS01 hash>
    node       @ros2_lv/<domain_id>/<zid>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<node>
    publisher  @ros2_lv/<domain_id>/<zid>/<node_id>/<entity_id>/MP/<enclave>/<namespace>/<node>/
               <topic>/<DDS type name>/<RIHS01 hash>/<qos>

with enclave, namespace, node and topic *mangled* (every ``/`` → ``%``; the
empty namespace and enclave are ``/``, so ``%``). The attachment of each put is
the int64 LE sequence number (from 1), the int64 LE source timestamp (ns since
the Unix epoch, at publication), one byte 16, then the 16-byte publisher GID: the
XXH3-128 hash of the publisher's liveliness key, low 64 bits then high 64 bits,
each little-endian.

Pure functions of strings and numbers; the Zenoh side is ``navkf.service.ros2``
(publishing) and ``navkf.client`` (subscribing).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from typing import Final

import xxhash

from navkf.errors import DecodeError

__all__ = [
    "ADMIN_SPACE",
    "DEFAULT_QOS",
    "ENTITY_KINDS",
    "Attachment",
    "Entity",
    "Qos",
    "attachment",
    "data_key",
    "data_key_expr",
    "fully_qualified",
    "gid_of",
    "mangle",
    "msgtype_of",
    "name_problem",
    "namespace_problem",
    "node_token",
    "parse_attachment",
    "parse_token",
    "publisher_token",
    "qos_string",
]

ADMIN_SPACE: Final = "@ros2_lv"
ENTITY_KINDS: dict[str, str] = {
    "NN": "node",
    "MP": "publisher",
    "MS": "subscription",
    "SS": "service server",
    "SC": "service client",
}
_ATTACHMENT: Final = struct.Struct("<qqB16s")
_GID_SIZE: Final = 16
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_INFINITE_S: Final = 9223372036  # RMW_DURATION_INFINITE: {sec 9223372036, nsec 854775807}
_INFINITE_NS: Final = 854775807


@dataclass(frozen=True, slots=True)
class Qos:
    """A ROS 2 QoS profile in rmw's enum numbers (``rmw/types.h``).

    reliability: 1 RELIABLE, 2 BEST_EFFORT; durability: 1 TRANSIENT_LOCAL,
    2 VOLATILE; history: 1 KEEP_LAST, 2 KEEP_ALL; liveliness: 1 AUTOMATIC.
    Durations are (sec, nsec); infinite is rmw's ``RMW_DURATION_INFINITE``.
    """

    reliability: int = 1
    durability: int = 2
    history: int = 1
    depth: int = 42
    deadline: tuple[int, int] = (_INFINITE_S, _INFINITE_NS)
    lifespan: tuple[int, int] = (_INFINITE_S, _INFINITE_NS)
    liveliness: int = 1
    liveliness_lease: tuple[int, int] = (_INFINITE_S, _INFINITE_NS)


DEFAULT_QOS: Final = Qos()
"""rmw_zenoh's defaults (``qos.cpp``): RELIABLE, VOLATILE, KEEP_LAST 42, infinite durations,
AUTOMATIC liveliness. A field equal to its default is left empty in :func:`qos_string`."""


def qos_string(qos: Qos) -> str:
    """rmw_zenoh's ``qos_to_keyexpr``.

    ``rel:dur:hist,depth:deadline_s,deadline_ns:lifespan_s,lifespan_ns:live,lease_s,lease_ns``.

    Each field is written only where it differs from :data:`DEFAULT_QOS`, so
    RELIABLE, VOLATILE, KEEP_LAST 10 is ``::,10:,:,:,,``.
    """
    d = DEFAULT_QOS

    def f(value: int, default: int) -> str:
        return "" if value == default else str(value)

    return ":".join(
        (
            f(qos.reliability, d.reliability),
            f(qos.durability, d.durability),
            f"{f(qos.history, d.history)},{f(qos.depth, d.depth)}",
            f"{f(qos.deadline[0], d.deadline[0])},{f(qos.deadline[1], d.deadline[1])}",
            f"{f(qos.lifespan[0], d.lifespan[0])},{f(qos.lifespan[1], d.lifespan[1])}",
            f"{f(qos.liveliness, d.liveliness)},{f(qos.liveliness_lease[0], d.liveliness_lease[0])}"
            f",{f(qos.liveliness_lease[1], d.liveliness_lease[1])}",
        )
    )


def name_problem(name: str) -> str | None:
    """Why ``name`` is not a valid ROS 2 node name or name token (None if it is)."""
    if not _NAME_RE.match(name):
        return f"{name!r} is not a ROS 2 name: letters, digits and '_', not starting with a digit"
    return None


def namespace_problem(namespace: str) -> str | None:
    """Why ``namespace`` is not a valid absolute ROS 2 namespace (``/`` or ``/a/b``)."""
    if namespace == "/":
        return None
    if not namespace.startswith("/") or namespace.endswith("/"):
        return f"{namespace!r} is not a ROS 2 namespace: it starts with '/', does not end with it"
    for token in namespace[1:].split("/"):
        if name_problem(token) is not None:
            return (
                f"{namespace!r} is not a ROS 2 namespace: {token!r} is not a name "
                "(letters, digits, '_', not starting with a digit)"
            )
    return None


def fully_qualified(namespace: str, node: str, topic: str) -> str:
    """A topic's fully qualified name: ``~/x`` is private to the node, ``x`` relative to the ns."""
    base = namespace.rstrip("/")
    if topic.startswith("/"):
        return topic
    if topic.startswith("~/"):
        return f"{base}/{node}/{topic[2:]}"
    return f"{base}/{topic}"


def mangle(name: str) -> str:
    """rmw_zenoh's ``mangle_name``: every ``/`` becomes ``%`` (a liveliness key chunk)."""
    return name.replace("/", "%")


def data_key(domain_id: int, topic: str, dds_type: str, type_hash: str) -> str:
    """The key expression messages of ``topic`` (fully qualified) travel on."""
    return f"{domain_id}/{topic.strip('/')}/{dds_type}/{type_hash}"


def data_key_expr(domain_id: int, topic: str) -> str:
    """``<domain>/<topic>/*/*``: every type of ``topic`` (a subscriber that does not know it)."""
    return f"{domain_id}/{topic.strip('/')}/*/*"


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str) -> str:
    """The ``NN`` liveliness key of a node (enclave ``/``: no SROS2)."""
    return "/".join(
        (
            ADMIN_SPACE,
            str(domain_id),
            zid,
            str(node_id),
            str(node_id),
            "NN",
            mangle("/"),
            mangle(namespace),
            mangle(node),
        )
    )


def publisher_token(
    domain_id: int,
    zid: str,
    node_id: int,
    entity_id: int,
    namespace: str,
    node: str,
    topic: str,
    dds_type: str,
    type_hash: str,
    qos: Qos,
) -> str:
    """The ``MP`` liveliness key of a publisher of ``topic`` (fully qualified)."""
    return "/".join(
        (
            ADMIN_SPACE,
            str(domain_id),
            zid,
            str(node_id),
            str(entity_id),
            "MP",
            mangle("/"),
            mangle(namespace),
            mangle(node),
            mangle(topic),
            mangle(dds_type),
            mangle(type_hash),
            qos_string(qos),
        )
    )


def gid_of(token: str) -> bytes:
    """The entity's 16-byte GID: XXH3-128 of its liveliness key, low then high 64 bits (LE)."""
    value = xxhash.xxh3_128_intdigest(token.encode("utf-8"))
    return value.to_bytes(_GID_SIZE, "little")


@dataclass(frozen=True, slots=True)
class Attachment:
    """The attachment of one rmw_zenoh message."""

    sequence_number: int
    source_timestamp_ns: int
    gid: bytes


def attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """33 bytes: int64 LE sequence number, int64 LE source timestamp, 16, the 16-byte GID."""
    return _ATTACHMENT.pack(sequence_number, source_timestamp_ns, _GID_SIZE, gid)


def parse_attachment(data: bytes) -> Attachment:
    """The fields of an attachment; :class:`DecodeError` unless it has rmw_zenoh's form."""
    if len(data) != _ATTACHMENT.size:
        raise DecodeError(
            f"attachment of {len(data)} bytes, rmw_zenoh's has {_ATTACHMENT.size}",
            reason="bad_attachment",
        )
    seq, stamp, size, gid = _ATTACHMENT.unpack(data)
    if size != _GID_SIZE:
        raise DecodeError(f"attachment GID length {size}, expected 16", reason="bad_attachment")
    return Attachment(seq, stamp, gid)


@dataclass(frozen=True, slots=True)
class Entity:
    """One liveliness token of a ROS 2 graph, demangled.

    ``topic``, ``dds_type``, ``type_hash`` and ``qos`` are empty for a node.
    """

    domain_id: int
    zid: str
    node_id: str
    entity_id: str
    kind: str
    enclave: str
    namespace: str
    node: str
    topic: str = ""
    dds_type: str = ""
    type_hash: str = ""
    qos: str = ""

    @property
    def msgtype(self) -> str:
        """``nav_msgs/msg/Odometry`` ("" for a node)."""
        return msgtype_of(self.dds_type)


def msgtype_of(dds_type: str) -> str:
    """``nav_msgs::msg::dds_::Odometry_`` → ``nav_msgs/msg/Odometry`` ("" if it is not one)."""
    parts = dds_type.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_") or not parts[3][:-1]:
        return ""
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def parse_token(key: str) -> Entity:
    """A ``@ros2_lv/...`` key as its fields; :class:`DecodeError` unless it has the form above."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or any(not p for p in parts):
        raise DecodeError(f"{key!r} is not an rmw_zenoh liveliness token", reason="bad_token")
    kind = parts[5]
    if kind not in ENTITY_KINDS or not parts[1].isdigit():
        raise DecodeError(f"{key!r}: unknown entity kind or domain", reason="bad_token")
    enclave, namespace, node = (p.replace("%", "/") for p in parts[6:9])
    if kind == "NN":
        if len(parts) != 9:
            raise DecodeError(f"{key!r}: a node token has 9 chunks", reason="bad_token")
        return Entity(int(parts[1]), parts[2], parts[3], parts[4], kind, enclave, namespace, node)
    if len(parts) != 13:
        raise DecodeError(f"{key!r}: an endpoint token has 13 chunks", reason="bad_token")
    return Entity(
        int(parts[1]),
        parts[2],
        parts[3],
        parts[4],
        kind,
        enclave,
        namespace,
        node,
        topic=parts[9].replace("%", "/"),
        dds_type=parts[10],
        type_hash=parts[11],
        qos=parts[12],
    )

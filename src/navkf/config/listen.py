"""Which addresses navkf may listen on: the one rule for Zenoh and the Foxglove view.

A listen host is read as the system's resolver reads it, not as it looks:
``0``, ``0x0``, ``0000.0.0.0`` and ``127.1`` are IPv4 addresses to
``inet_aton``/``getaddrinfo`` (and so to zenoh and the WebSocket server, which
bind what the resolver returns); ``::ffff:0.0.0.0`` and ``::ffff:0:0`` are the
IPv4 wildcard mapped into IPv6. Every address a host stands for must be a
loopback address (``127.0.0.0/8``, ``::1``, their mapped forms) or one
interface's own unicast address, named explicitly. Refused: the unspecified
address in any spelling, multicast, broadcast and reserved addresses, and a
name that does not resolve. Names other than numeric forms are resolved with
``getaddrinfo`` (the system's resolver: ``/etc/hosts``, then DNS).
"""

from __future__ import annotations

import ipaddress
import socket

__all__ = ["listen_host_problem", "resolve_listen_host"]

Address = ipaddress.IPv4Address | ipaddress.IPv6Address


def resolve_listen_host(host: str) -> list[Address]:
    """Every address ``host`` (brackets allowed) stands for, by the resolver's rules.

    :class:`ValueError` if it stands for none (not an address, a name that does not resolve).
    """
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not host or host != host.strip():
        raise ValueError("empty or padded host")
    try:
        return [ipaddress.ip_address(host)]
    except ValueError:
        pass
    try:  # the legacy numeric forms getaddrinfo accepts too: 0, 0x0, 0000.0.0.0, 127.1
        return [ipaddress.IPv4Address(socket.inet_aton(host))]
    except OSError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, proto=socket.IPPROTO_TCP)
    except (OSError, UnicodeError) as exc:
        raise ValueError(f"does not resolve ({exc})") from None
    out: list[Address] = []
    for info in infos:
        text = str(info[4][0]).split("%", 1)[0]
        address = ipaddress.ip_address(text)
        if address not in out:
            out.append(address)
    if not out:
        raise ValueError("resolves to no address")
    return out


def _refusal(address: Address) -> str | None:
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        address = address.ipv4_mapped
    if address.is_loopback:
        return None
    if address.is_unspecified:
        return "listens on every interface"
    if address.is_multicast:
        return "is a multicast address"
    if isinstance(address, ipaddress.IPv4Address) and address == ipaddress.IPv4Address(
        "255.255.255.255"
    ):
        return "is the broadcast address"
    if address.is_reserved:
        return "is a reserved address, not an interface's"
    return None


def listen_host_problem(host: str) -> str | None:
    """Why navkf must not listen on ``host``, or ``None`` if it may."""
    try:
        addresses = resolve_listen_host(host)
    except ValueError as exc:
        return f"host {host!r} {exc}"
    for address in addresses:
        why = _refusal(address)
        if why is not None:
            shown = str(address)
            spelled = "" if shown == host.strip("[]") else f" ({shown})"
            return f"{host}{spelled} {why}"
    return None

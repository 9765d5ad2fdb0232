"""The ``[foxglove]`` table: the live-view WebSocket server for Foxglove (off by default)."""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from navkf.config.listen import listen_host_problem
from navkf.config.tables import build

__all__ = ["FoxgloveSettings"]


@dataclass(frozen=True, slots=True)
class FoxgloveSettings:
    """The ``[foxglove]`` table: the live-view WebSocket server (off by default)."""

    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = 8765

    @classmethod
    def from_table(cls, table: Mapping[str, Any], problems: list[str]) -> FoxgloveSettings | None:
        keys = build(_Keys, table, "foxglove", problems)
        if keys is None:
            return None
        address = _listen(keys.listen, "foxglove.listen", problems)
        return None if address is None else FoxgloveSettings(keys.enabled, *address)

    def to_table(self) -> dict[str, Any]:
        return {"enabled": self.enabled, "listen": self.listen}

    @property
    def listen(self) -> str:
        """``host:port`` as written in the config (IPv6 in brackets)."""
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"


_DEFAULT = FoxgloveSettings()


@dataclass(frozen=True, slots=True)
class _Keys:
    """The keys as TOML spells them (``listen``: ``HOST:PORT``); the defaults are
    :class:`FoxgloveSettings`'s."""

    enabled: bool = _DEFAULT.enabled
    listen: str = _DEFAULT.listen


def _listen(value: str, where: str, problems: list[str]) -> tuple[str, int] | None:
    """``HOST:PORT`` → (host, port): an IP literal (IPv6 in brackets) or ``localhost``.

    Port 0 lets the system pick one (the start line says which). Wildcard
    addresses are refused as for Zenoh: the server has no authentication, so
    exposing it is a deliberate choice of one interface's address.
    """
    host, sep, port_text = value.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        host = ""  # an IPv6 address without brackets: ambiguous with the port
    why = None
    if not sep or not host or not port_text.isdigit() or int(port_text) > 65535:
        why = "expected HOST:PORT, e.g. 127.0.0.1:8765 or [::1]:8765 (port 0..65535)"
    elif host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError:
            why = f"host {host!r} is not an IP address or localhost"
        else:
            why = listen_host_problem(host)
            if why is not None:
                why += (
                    "; name loopback or one interface's address "
                    "(the live view has no authentication)"
                )
    if why is not None:
        problems.append(f"{where}: {value!r}: {why}")
        return None
    return host, int(port_text)

"""Three "hosts" on one machine: network namespaces joined by veth links (needs root, `ip`).

::

    vehicle ns                router ns                 ground ns
    veth 10.77.1.2/24 ─────── 10.77.1.1/24 | 10.77.2.1/24 ─────── veth 10.77.2.2/24

No forwarding between the links: the router *process* (a Zenoh router in the
router namespace) is the only path from the vehicle to the ground. Each
namespace has only its own loopback and its veth: nothing here can reach the
machine's real network, and nothing is multicast. ``close()`` deletes the
namespaces (and with them the veths) whatever state they are in.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass, field

__all__ = ["Topology", "netns_unavailable"]

VEHICLE_IP = "10.77.1.2"
ROUTER_VEHICLE_IP = "10.77.1.1"
ROUTER_GROUND_IP = "10.77.2.1"
GROUND_IP = "10.77.2.2"


def netns_unavailable() -> str | None:
    """Why the namespace tests cannot run here, or None."""
    if os.geteuid() != 0:
        return "network namespaces need root (run as root to test multi-host)"
    if shutil.which("ip") is None:
        return "`ip` (iproute2) is not installed"
    probe = f"nkprobe{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"`ip netns add` is not available here: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")


@dataclass
class Topology:
    """The three namespaces; ``tag`` keeps names unique per test run."""

    tag: str
    names: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.names = {role: f"nk{role[0]}-{self.tag}" for role in ("router", "vehicle", "ground")}
        self.vehicle_link = f"nkv{self.tag}"[:15]  # the vehicle-side veth (cut by the tests)

    def create(self) -> None:
        r, v, g = self.names["router"], self.names["vehicle"], self.names["ground"]
        for ns in (r, v, g):
            _ip("netns", "add", ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        for end, peer_ns, end_ip, router_end, router_ip in (
            (self.vehicle_link, v, VEHICLE_IP, f"nkrv{self.tag}"[:15], ROUTER_VEHICLE_IP),
            (f"nkg{self.tag}"[:15], g, GROUND_IP, f"nkrg{self.tag}"[:15], ROUTER_GROUND_IP),
        ):
            _ip("link", "add", end, "netns", peer_ns, "type", "veth", "peer", router_end,
                "netns", r)  # fmt: skip
            _ip("-n", peer_ns, "addr", "add", f"{end_ip}/24", "dev", end)
            _ip("-n", r, "addr", "add", f"{router_ip}/24", "dev", router_end)
            _ip("-n", peer_ns, "link", "set", end, "up")
            _ip("-n", r, "link", "set", router_end, "up")

    def prefix(self, role: str) -> Sequence[str]:
        """Command prefix that runs a program on that "host"."""
        return ("ip", "netns", "exec", self.names[role])

    def set_vehicle_link(self, up: bool) -> None:
        _ip("-n", self.names["vehicle"], "link", "set", self.vehicle_link, "up" if up else "down")

    def close(self) -> None:
        for ns in self.names.values():
            with contextlib.suppress(Exception):
                subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)

    def leftovers(self) -> list[str]:
        listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        return [ns for ns in self.names.values() if ns in listed]

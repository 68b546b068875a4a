"""Free UDP ports for the simulated vehicle's links, so benchmarks and tests run side by side."""

from __future__ import annotations

import socket


def free_udp_ports(n: int) -> list[int]:
    """n distinct free UDP ports (bound together so they differ)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()

"""Loopback helpers several test files share: a free port, polling, and a pymavlink peer speaking MAVLink 2.

Import it like the other shared test modules (`from loopback import mavlink_peer`); pytest puts tests/ on
sys.path. Timeouts here bound a broken run; nothing asserts speed.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.vehicle import TrackCommand


def free_port(kind: socket.SocketKind = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (TCP by default; SOCK_DGRAM for UDP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(pred: Callable[[], bool], timeout: float = 3.0, poll: float = 0.005) -> bool:
    """Poll `pred` until true or `timeout` real seconds pass; the final answer of `pred`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll)
    return pred()


def mavlink_peer(port: int, sysid: int, compid: int, key: bytes | None = None, link_id: int = 7) -> Any:
    """A pymavlink connection sending MAVLink 2 from (sysid, compid) to udp 127.0.0.1:`port`.

    The dialect object is replaced so the source ids are ours and parsing survives the link's other
    traffic; with `key`, everything it sends is signed on `link_id`.
    """
    conn: Any = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=compid)
    conn.mav = mavlink.MAVLink(conn, srcSystem=sysid, srcComponent=compid)
    conn.mav.robust_parsing = True
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    conn.first_byte = False
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True, link_id=link_id)
    return conn


def recv_match(conn: Any, mtype: str, cond: Callable[[Any], bool] = lambda m: True, timeout: float = 3.0) -> Any:
    """The first `mtype` message on `conn` for which `cond` holds within `timeout` s, else None."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        m = conn.recv_match(type=mtype, blocking=True, timeout=left)
        if m is not None and cond(m):
            return m
    return None


def recorder(calls: list[TrackCommand], answer: tuple[bool, str] = (True, "")) -> Callable[[TrackCommand], tuple[bool, str]]:
    """A track handler that records each command and answers `answer`."""

    def handler(cmd: TrackCommand) -> tuple[bool, str]:
        calls.append(cmd)
        return answer

    return handler

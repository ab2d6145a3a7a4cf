"""The ground station's zenoh session: a peer that only connects out (it listens nowhere), no scouting.

It reaches the vehicle (or a zenohd router) at the endpoints given on the command line.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import zenoh

from app.gcs_ui.errors import GcsUiError


def open_session(connect: Sequence[str]) -> zenoh.Session:
    """Open a zenoh peer session connecting to `connect`; GcsUiError names a bad endpoint."""
    if not connect:
        raise GcsUiError("at least one --connect endpoint is needed (e.g. tcp/127.0.0.1:7447)")
    config = {
        "mode": "peer",
        "listen": {"endpoints": []},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    try:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
    except zenoh.ZError as exc:
        raise GcsUiError(f"cannot open a zenoh session to {', '.join(connect)}: {exc}") from exc

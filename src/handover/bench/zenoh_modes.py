"""How the processes of a benchmark join zenoh on one host: as clients of the router, or as
peers that also link to each other directly."""

from __future__ import annotations

from handover.tools.procs import free_port
from handover.transport.zenoh_config import ZenohSettings

__all__ = ["ZENOH_MODES", "process_settings"]

#: ``client``: every sample goes publisher → router → subscriber (two transits), the default
#: deployment. ``peer``: each process also listens on its own loopback port, which the router's
#: gossip hands to the other peers; they link directly, so a hop is one transit.
ZENOH_MODES = ("client", "peer")


def process_settings(mode: str, router_endpoint: str) -> ZenohSettings:
    """The session of one benchmark process (each call gets its own listen port as a peer)."""
    if mode not in ZENOH_MODES:
        raise ValueError(f"zenoh mode must be one of {', '.join(ZENOH_MODES)}, got {mode!r}")
    if mode == "client":
        return ZenohSettings(connect=(router_endpoint,))
    return ZenohSettings(
        mode="peer", connect=(router_endpoint,), listen=(f"tcp/127.0.0.1:{free_port()}",)
    )

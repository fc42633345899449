"""VRPN 07.xx protocol, sans-I/O: `wire` (layouts and constants) and `connection` (the endpoint state machine).

The asyncio shells that own sockets are `lander_hil.mocap.vrpn_client` and `lander_hil.lab.vrpn_server`.
"""

from lander_hil.protocols.vrpn.connection import State, VrpnEndpoint
from lander_hil.protocols.vrpn.wire import DEFAULT_PORT

__all__ = ["DEFAULT_PORT", "State", "VrpnEndpoint"]

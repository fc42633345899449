"""CRTP, sans-I/O: the codec (`codec`), the TOCs (`toc`) and the simulated Crazyflie's protocol."""

from lander_hil.protocols.crtp.codec import MalformedPacket, Packet, Port, build_datagram, parse_datagram
from lander_hil.protocols.crtp.simulated_crazyflie import CrazyflieBackend, CrtpStats, SimulatedCrazyflie

__all__ = ["MalformedPacket", "Packet", "Port", "build_datagram", "parse_datagram",
           "CrazyflieBackend", "CrtpStats", "SimulatedCrazyflie"]

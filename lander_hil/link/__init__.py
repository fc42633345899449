"""The service's link to the Crazyflie (cflib, radio:// and udp://)."""

from lander_hil.link.crazyflie_link import CrazyflieLink, LinkError, Telemetry

__all__ = ["CrazyflieLink", "LinkError", "Telemetry"]

"""The drone models shipped with lander-hil (package data `lander_hil.drones`; see lander_hil/shipped.py)."""

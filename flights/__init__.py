"""The flight files shipped with lander-hil (package data `lander_hil.flights`; see lander_hil/shipped.py)."""

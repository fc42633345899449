"""The firmware parameter sets shipped with lander-hil (package data `lander_hil.firmware_params`; see lander_hil/shipped.py)."""

"""Shipped with lander-hil as package data `lander_hil.sweeps` (see lander_hil/shipped.py)."""

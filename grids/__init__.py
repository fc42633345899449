"""Shipped with lander-hil as package data `lander_hil.grids` (see lander_hil/shipped.py)."""

"""Shipped with lander-hil as package data `lander_hil.recipes` (see lander_hil/shipped.py)."""

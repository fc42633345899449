"""Identification of a drone model from a flight log (`lander-hil identify`).

`flight_data.py` reads a flight log folder into arrays, `fit.py` fits the model (sans-I/O),
`flight_data.identified_drone` writes the result as a drone file, and `excite.py` flies an
identification manoeuvre in lockstep simulation and writes it as a flight log (tests, tools).
"""

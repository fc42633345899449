"""lander-hil: land a Crazyflie 2.x on a moving pad from a motion-capture ground station."""

__version__ = "0.1.0"

"""One palette for every picture of a flight: the rerun scene, replay's plots and eval's plots.

The paper's Fig. 7 draws the pad red and the drone blue; everything else here follows from that.
Colours are 8-bit RGB; `mpl` gives matplotlib's 0-1 form.
"""

from __future__ import annotations

RGB = tuple[int, int, int]

DRONE: RGB = (31, 119, 230)        # blue
PAD: RGB = (214, 39, 40)           # red
SETPOINT: RGB = (44, 160, 44)      # green
VOLUME: RGB = (128, 128, 128)      # grey
EVENT: RGB = (148, 103, 189)       # purple: the 3-D markers of decisions
TOUCHDOWN: RGB = (20, 20, 20)      # black: where the motors were cut
DISTANCE: RGB = (255, 127, 14)     # orange: drone-to-pad distance


def mpl(rgb: RGB) -> tuple[float, float, float]:
    """The colour as matplotlib takes it (0-1 floats)."""
    return (rgb[0] / 255.0, rgb[1] / 255.0, rgb[2] / 255.0)

"""Recording: what a flight saw and decided, kept for people and tools.

- `recorder.py`: the `Recorder` one call fans out to its sinks (the CSV flight log, the rerun
  recording); a sink that fails is switched off and the flight goes on.
- `flight_log.py`: the CSV/JSON flight log folder (writer and reader).
- `viewer.py`: the rerun recording (`FlightViewer`) and its reader.
- `replay.py`: a flight log read back through a `Recorder` (`lander-hil replay`), and its overlay.
- `plots.py`: the PNG plots of a flight log.
"""

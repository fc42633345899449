"""`python -m lander_hil.lab`: the simulated lab as a process of its own (see lab/serve.py)."""

import sys

from lander_hil.lab.serve import main

sys.exit(main())

import sys

from lander_hil.cli import main

sys.exit(main())

"""Fly a trained policy through a tunnel in closed loop: sim + onboard process (see --help)."""

import sys

from bee_sitl.flight.launch import main

if __name__ == "__main__":
    sys.exit(main())

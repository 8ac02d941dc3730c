"""Explain a recorded flight with SHAP: the same command as `bee-sitl analyse` (see --help)."""

import sys

from bee_sitl.cli import main

if __name__ == "__main__":
    sys.exit(main(["analyse", *sys.argv[1:]]))

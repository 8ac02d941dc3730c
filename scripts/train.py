"""Train the paper's agents: the same command as `bee-sitl train` (see --help)."""

import sys

from bee_sitl.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", *sys.argv[1:]]))

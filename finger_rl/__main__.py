"""`python -m finger_rl ...` is the `finger-rl` command (finger_rl/cli/app.py)."""

import sys

from finger_rl.cli.app import main

if __name__ == "__main__":
    sys.exit(main())

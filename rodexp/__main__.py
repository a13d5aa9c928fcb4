"""``python -m rodexp`` does what the ``rodexp`` command does."""

import sys

from rodexp.launch import main

if __name__ == "__main__":
    sys.exit(main())  # as the rodexp command: its exit status

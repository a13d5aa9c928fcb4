"""``python -m rodexp`` does what the ``rodexp`` command does."""

from rodexp.cli import main

if __name__ == "__main__":
    main()

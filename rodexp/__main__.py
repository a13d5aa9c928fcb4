"""``python -m rodexp`` does what the ``rodexp`` command does."""

from rodexp.launch import main

if __name__ == "__main__":
    main()

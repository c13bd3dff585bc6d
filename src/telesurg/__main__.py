"""``python -m telesurg``: the ``telesurg`` command (how ``telesurg teleop`` starts its processes)."""

from telesurg.cli import main

if __name__ == "__main__":
    main()

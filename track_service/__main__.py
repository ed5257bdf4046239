"""`python -m track_service`: the same as `railcosim track-service`."""

from __future__ import annotations

import argparse
import sys

from track_service.cli import add_arguments, main

if __name__ == "__main__":
    parser = argparse.ArgumentParser(
        prog="python -m track_service",
        description="railcosim track/contact service over Eclipse Zenoh",
    )
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))

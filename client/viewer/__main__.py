"""``python -m racbot.client.viewer [options]``: the same as ``racbot view``."""

import argparse
import sys

from racbot.client.viewer import add_view_args, main

parser = argparse.ArgumentParser(prog="racbot view", description="serve the live web viewer of a RACBOT-RT field")
add_view_args(parser)
sys.exit(main(parser.parse_args()))

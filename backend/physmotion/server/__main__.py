"""python -m physmotion.server [--host 127.0.0.1] [--port 8000] [--data DIR]"""

import argparse
import sys

from . import add_args, main

parser = argparse.ArgumentParser(prog="python -m physmotion.server", description="the physmotion HTTP service")
add_args(parser)
sys.exit(main(parser.parse_args()))

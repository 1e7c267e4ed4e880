"""The `physmotion` command line. Each subcommand's options live with the stage that runs it."""

from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__

# name -> (module, help). Each module defines add_args(parser) and main(args) -> int.
COMMANDS = {
    "detect": ("physmotion.video.detect", "detect 2d/3d landmarks in a video -> detections.json"),
    "import": ("physmotion.io.importers", "convert keypoints from other detectors -> detections.json"),
    "reconstruct": ("physmotion.reconstruct", "video or detections -> physically simulated motion (result.json)"),
    "bench": (
        "physmotion.bench.suite",
        "benchmark: synthetic (motion capture) or real (calibrated multi-view footage)",
    ),
    "export": ("physmotion.io.export", "result.json -> BVH, GLB, CSV or JSON of the motion"),
    "serve": ("physmotion.server", "the HTTP service and the studio (binds 127.0.0.1 by default)"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Only the chosen command's module is imported (detection pulls in mediapipe, which is slow)."""
    parser = argparse.ArgumentParser(
        prog="physmotion", description="Physically plausible 3d human motion from monocular video."
    )
    parser.add_argument("--version", action="version", version=f"physmotion {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if command is not None and name != command:
            continue
        try:
            mod = importlib.import_module(module)
        except ImportError as e:  # an optional install group is missing
            p.set_defaults(_missing=f"`physmotion {name}` needs a part that is not installed: {e}. Run scripts/setup.")
            continue
        mod.add_args(p)
        p.set_defaults(_main=mod.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if not a.startswith("-")), None)
    if command is None and "--version" in argv:
        command = ""  # the answer needs none of the commands' modules
    args = build_parser(command if command in COMMANDS or command == "" else None).parse_args(argv)
    if getattr(args, "_missing", None):
        print(f"error: {args._missing}", file=sys.stderr)
        return 2
    return int(args._main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

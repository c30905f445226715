"""The ``clarity-gym`` command: one subcommand per module of :mod:`clarity_gym.commands`, each listed in
:data:`COMMANDS` with ``add_parser(subparsers)``, which adds its parser and sets ``func`` on it."""

from __future__ import annotations

import argparse
import importlib
import sys

#: What ``clarity-gym --help`` says of the command.
DESCRIPTION = (
    "Robotic information gathering with the clarity measure: Gymnasium envs, baseline policies and an HJB "
    "perceivability oracle. The main job, evaluate, runs the baselines on fixed seeds of an env."
)
EPILOG = "'clarity-gym COMMAND --help' describes a command and its options; the docs start at README.md."

#: Subcommand modules, in ``--help`` order.
COMMANDS = [
    "clarity_gym.commands.dataset",
    "clarity_gym.commands.demo",
    "clarity_gym.commands.evaluate",
    "clarity_gym.commands.perceive",
    "clarity_gym.commands.sweep",
    "clarity_gym.commands.train",
]


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(prog="clarity-gym", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"clarity-gym {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", title="commands")
    for name in COMMANDS:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

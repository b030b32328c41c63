"""``aft-handover``: one console script, one module per command group.

Each module in :data:`COMMAND_MODULES` exposes ``register(subparsers)`` which adds its parsers and
sets ``func`` (a callable taking the parsed ``argparse.Namespace`` and returning an exit code).
Modules are imported lazily so that ``aft-handover status`` on the robot never loads torch.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from shared.service import package_version, setup_logging

#: Command-group modules, in the order ``--help`` lists them.
COMMAND_MODULES: list[str] = [
    "cli.stack",
    "cli.bench",
    "cli.bench_handover",
    "cli.demo",
    "cli.certs",
    "cli.deploy",
    "cli.plan",
    "cli.loadtest",
    "cli.faults",
    "cli.handover",
    "cli.reason",
    "cli.transfer",
    "cli.eval_toh",
    "cli.eval_real",
    "cli.eval_ends",
    "cli.db",
    "cli.scenes",
    "cli.perception",
]


def command_group(sub: argparse._SubParsersAction, name: str, help: str) -> argparse._SubParsersAction:
    """The sub-command table of the ``name`` group (``eval``, ``train`` ...), created by whichever
    module asks first, so several modules can add targets to one group."""
    parser = sub.choices.get(name) or sub.add_parser(name, help=help)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    return parser.add_subparsers(dest=f"{name}_target", required=True, metavar="WHAT")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aft-handover", epilog="New here? `aft-handover demo` runs the whole job on the bundled scenes.",
        description="Hand a tool to a person the way a person would: oriented for what they will do next.")
    parser.add_argument("--version", action="version", version=f"aft-handover {package_version()}")
    parser.add_argument("--log-level", default=None, help="DEBUG, INFO, WARNING (default) ...")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level or "WARNING")
    try:
        code = args.func(args)
        sys.stdout.flush()
    except BrokenPipeError:
        # the reader went away (``aft-handover ... | head``): stop quietly, as a Unix tool does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())

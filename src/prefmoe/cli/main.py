"""`prefmoe`: the entry point. Each command group lives in its own module with a `register(subparsers)`."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from prefmoe import __version__
from prefmoe.cli.config_flags import flag_message
from prefmoe.cli.parser import CLIParser
from prefmoe.cli.threads import default_thread_environment
from prefmoe.errors import InvalidField, PrefMoEError

# Command-group modules under prefmoe.cli, in the order `--help` lists them; each registers the command of its name.
GROUPS = ("tasks", "data", "labels", "reward", "relabel", "policy", "run", "report", "bench")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; with `only`, just that group is imported (a command need not pay for torch it never uses)."""
    parser = CLIParser(
        prog="prefmoe",
        description="Robust preference-based reward learning for offline RL (PrefMoE and baselines).",
    )
    parser.add_argument("--version", action="version", version=f"prefmoe {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in GROUPS if only is None else (only,):
        importlib.import_module(f"prefmoe.cli.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    default_thread_environment(os.environ)  # before any command imports torch
    parser = build_parser(argv[0] if argv and argv[0] in GROUPS else None)
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except InvalidField as exc:
        print(f"prefmoe: error: {flag_message(args, exc)}", file=sys.stderr)
        return 2
    except PrefMoEError as exc:
        print(f"prefmoe: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115  (output piped into `head`)
        return 0
    except OSError as exc:  # the file system refused something no library call named a file for
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"prefmoe: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("prefmoe: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

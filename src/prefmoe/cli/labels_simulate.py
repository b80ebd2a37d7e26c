"""Placeholder while the command is written."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    """Add this command to its group's subparsers."""
    del sub

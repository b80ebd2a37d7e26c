"""`prefmoe demo`: placeholder while the group is written."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    del sub

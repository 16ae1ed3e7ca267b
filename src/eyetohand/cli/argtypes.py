"""Argument types shared by the subcommands."""

from __future__ import annotations

import argparse
from typing import Callable


def int_pair(what: str, example: str, minimum: int = 1) -> Callable[[str], tuple[int, int]]:
    """An argparse type for ``AxB`` (two integers, each at least ``minimum``), e.g. a grid or a size;
    messages name ``what`` and show ``example``."""
    def parse(text: str) -> tuple[int, int]:
        try:
            a, b = (int(s) for s in text.lower().split("x"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must look like {example}; got {text!r}") from None
        if a < minimum or b < minimum:
            raise argparse.ArgumentTypeError(f"{what} must be at least {minimum}x{minimum}; got {text!r}")
        return a, b
    return parse

"""A tqdm progress bar as an optimizer progress callback."""

from __future__ import annotations

import contextlib
import sys
from typing import Iterator

from ..optimize import Progress


@contextlib.contextmanager
def progress_bar(enabled: bool = True, desc: str = "") -> Iterator[Progress | None]:
    if not enabled or not sys.stderr.isatty():
        yield None
        return
    from tqdm import tqdm
    bar = None

    def update(gen: int, total: int, best: float) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=desc, unit="gen", leave=False, file=sys.stderr)
        bar.n = gen
        bar.set_postfix(fitness=f"{best:.5g}", refresh=False)
        bar.refresh()

    try:
        yield update
    finally:
        if bar is not None:
            bar.close()

"""A process that writes to a registry, for the concurrency and kill tests of test_registry.py.

``python registry_worker.py URL CELL N``: adds N versions to CELL (N = 0: until killed), each
activated, and activates an earlier version after every third; prints ``ready`` once it has
opened the registry and ``done`` at the end.
"""

from __future__ import annotations

import random
import sys

import eyetohand
from eyetohand.registry import Registry


def main(url: str, cell: str, n: int) -> None:
    reg = Registry(url, cache_ttl=0)
    cal = eyetohand.calibrate(eyetohand.data.datasets.paper().calibration, model="paper", optimizer="none")
    rng = random.Random(int.from_bytes(reg.instance.encode()[-8:], "big"))
    mine: list[str] = []
    print("ready", flush=True)
    i = 0
    while n == 0 or i < n:
        mine.append(reg.add(cal, cell=cell, activate=True, actor=f"worker-{reg.instance}"))
        if i % 3 == 2:
            reg.activate(cell, rng.choice(mine), actor=f"worker-{reg.instance}")
        i += 1
    print("done", flush=True)
    reg.close()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))

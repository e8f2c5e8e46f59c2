"""Per-flight seeds of an experiment, derived from its ``--seed`` without arithmetic that can overlap.

Each flight's seed is a keyed derivation with ``numpy.random.SeedSequence``: the entropy is the experiment's
seed and the spawn key names the purpose and the flight's number, ``SeedSequence(seed, spawn_key=(purpose,
n))``, which is the same sequence as ``SeedSequence(seed).spawn(...)`` would give for child ``purpose`` and its
grandchild ``n``. Different (seed, purpose, n) give independent streams; two of them share a seed only by a
64-bit hash collision. (The earlier ``seed * 1000 + 100 + n``, ``+ 500 + k``, ``+ 900`` ranges met after 400
attempts and across neighbouring seeds: seed 1's attempt 900 was seed 2's first flight.)

The value handed to the graph is 63 bits (StartFlight.seed and repair_seed are uint64, 0 = no repair for the
latter), so it also fits an int64 ROS parameter or environment variable.
"""
from __future__ import annotations

import numpy as np

# purpose -> first spawn-key element; never renumber (a number is part of every flight's noise)
PURPOSES = {
    "trim": 1,          # closed-loop trimming flight n (the campaign's, ./bee trim's, ./bee track's before comparing)
    "open_loop": 2,     # open-loop trimming flight n (sec. 5.2)
    "attempt": 3,       # perching attempt n of the campaign (n = attempts flown before it)
    "repair": 4,        # the robot's repair (sec. 5.6), n = 0
    "flight": 5,        # compared flight n of ./bee hover / track: the same for each controller (paired)
}


def flight_seed(seed: int, purpose: str, n: int = 0) -> int:
    """The seed of flight ``n`` of ``purpose`` in an experiment seeded ``seed`` (1 .. 2**63 - 1)."""
    if purpose not in PURPOSES:
        raise ValueError(f"purpose must be one of {sorted(PURPOSES)}, got {purpose!r}")
    if int(seed) != seed or seed < 0 or int(n) != n or n < 0:
        raise ValueError(f"seed and n must be integers >= 0, got {seed!r}, {n!r}")
    ss = np.random.SeedSequence(int(seed), spawn_key=(PURPOSES[purpose], int(n)))
    return max(1, int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1)))

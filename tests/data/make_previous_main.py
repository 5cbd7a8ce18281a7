"""Write previous_main.json: what the last commit before the architecture change computed.

Run from a checkout of that commit (13c0486) with its own ``alloc`` on the path::

    PYTHONPATH=<checkout> python tests/data/make_previous_main.py tests/data/previous_main.json

``test_architecture.py`` checks that the rebuilt loops still compute these numbers to 1e-9
relative: the regression reference is the previous code, so it is taken from that code.
"""

import json
import sys

import numpy as np

from alloc import simulate

RUNS = {
    "fl3-pinv-2000": ("fl3", "pinv", 2000.0, []),
    "fl3-nullspace-200": ("fl3", "nullspace", 200.0, []),
    "fl3-qp-wmin20-500": ("fl3", "qp", 500.0, ["limits.omega_min=20"]),
    "gait-pinv-10": ("gait", "pinv", 10.0, []),
    "gait-qp-10": ("gait", "qp", 10.0, []),
    "fl4-pinv-clip-1000": ("fl4", "pinv", 1000.0, ["plant.saturation=clip"]),
    "fl4-pinv-clamp-1000": ("fl4", "pinv", 1000.0, ["plant.saturation=clamp"]),
    "fl4-gait-100": ("fl4", "gait", 100.0, []),
}
COLS = ("t", "x", "y", "vx", "vy", "omega1", "omega2", "alpha", "err")

out = {}
for key, (sc, al, dur, sets) in RUNS.items():
    r = simulate(sc, al, duration=dur, overrides=sets, every=100)
    idx = np.linspace(0, len(r.data) - 1, 21).astype(int)
    out[key] = {"scenario": sc, "allocator": al, "duration": dur, "overrides": sets,
                "every": 100, "status": r.status,
                "rows": {c: r[c][idx].tolist() for c in COLS},
                "final_q1": r.summary()["final_q1"], "final_q2": r.summary()["final_q2"]}
with open(sys.argv[1], "w") as fh:
    json.dump(out, fh, indent=1)

"""The conformance battery's numbers: module constants, so that a test or a user can
read them (and the assertions default to them)."""

from __future__ import annotations

from typing import Any

__all__ = ["DURATION", "TRACK_TOL", "TRACK_AFTER", "SPLIT_MAX_ANGLE", "START_POSITION",
           "START_VELOCITY", "STARTS", "MASS_MISMATCH", "MISMATCH_TOL", "N_RANDOM_PROBLEMS",
           "LIMIT_OVERRIDES", "SPLIT_LOOPS", "CIRCLE_SCENARIOS", "ELLIPSE", "DEGENERATE_CASES",
           "NONFINITE_OK", "GENERAL_SHAPES", "N_GENERAL_PROBLEMS"]

DURATION = 25.0          # s: length of every run of the battery
TRACK_TOL = 1e-3         # m: largest position error allowed after TRACK_AFTER
TRACK_AFTER = 20.0       # s: end of the transient (the designed poles are at -1 or -2)
SPLIT_MAX_ANGLE = 1e-3   # rad: largest |split| after TRACK_AFTER for a split-holding method
START_POSITION = 1.0     # m: radius of the random initial position offsets
START_VELOCITY = 0.5     # m/s: radius of the random initial velocity offsets
STARTS = 8               # random starts per loop
MASS_MISMATCH = 0.1      # relative error of the plant's mass against the controller's
MISMATCH_TOL = 2.0       # m: largest position error after TRACK_AFTER under that mismatch
#   (the controller's model is then wrong: every loop settles at a steady offset of its own,
#   0.5 m (gait) to 1.2 m (FL3), the same for every built-in; a lost loop is far beyond)
N_RANDOM_PROBLEMS = 200  # random problems per loop shape
#: the m x n shapes (beyond the loops' 2 x 3 and 2 x 2) whose random and degenerate problems
#: the battery also draws for a method that claims ``any_shape``: a 4 x 6 mixer, a 6 x 8
#: tilt-rotor quadrotor
GENERAL_SHAPES: tuple[tuple[int, int], ...] = ((4, 6), (6, 8))
N_GENERAL_PROBLEMS = 50  # random problems per general shape
#: scenario overrides under which the omega limits and rate caps are active in each loop
#: (``pinv`` violates every one of them in a DURATION run; ``qp`` meets them)
LIMIT_OVERRIDES: dict[str, dict[str, Any]] = {
    "fl3": {"limits.omega_min": 40.0, "limits.tilt_rate": 5.0},
    "gait": {"limits.omega_min": 20.0, "limits.omega_max": 120.0},
    "fl4": {"limits.omega_min": 65.0, "limits.tilt_rate": 60.0},
}
#: loops whose problem has a null space (where a split can drift or be held)
SPLIT_LOOPS = ("fl3", "fl4")
#: the built-in scenario of each loop on the circle; on the ellipse every loop flies the
#: reference of the built-in scenario ``ellipse`` (FL3 on an ellipse 12 m x 8 m)
CIRCLE_SCENARIOS = {"fl3": "fl3", "gait": "gait", "fl4": "fl4"}
ELLIPSE = "ellipse"
DEGENERATE_CASES = ("singular-B", "nonfinite-nu", "nonfinite-B", "empty-box")
#: statuses allowed where the input itself is not finite
NONFINITE_OK = ("fallback", "singular", "nonfinite")

"""What the experiments are run on: disturbance readings, payload panels, channels, and the paper's numbers.

The paper's Tables II and III (flight data, RMSE averaged over five trials) are kept here as printed:
per panel and axis, the sub-optimal RMSE, the optimal RMSE and the printed % improvement.
"""

from __future__ import annotations

__all__ = [
    "ADDED_MASS_FRACTION",
    "CHANNELS",
    "DECOUPLED_PP",
    "MAIN",
    "PANELS",
    "PAPER_HOVER",
    "PAPER_WIND",
    "READINGS",
    "STATE_INDEX",
    "UNITS",
]

#: The two readings of the paper's ``B_d`` (see the script's docstring); ``MAIN`` is the one the findings use.
READINGS = ("physical", "unit")
MAIN = "physical"
PANELS = ("panel-a", "panel-b", "panel-c")
CHANNELS = ("x", "y", "z", "yaw", "pitch", "roll")  # the paper's row order
STATE_INDEX = {"x": 0, "y": 1, "z": 2, "roll": 6, "pitch": 7, "yaw": 8}
UNITS = {"x": "m", "y": "m", "z": "m", "yaw": "rad", "pitch": "rad", "roll": "rad"}
#: The added mass as a fraction of the total mass, per panel it is flown on.
ADDED_MASS_FRACTION = {"panel-a": 0.10, "panel-b": 0.07}
# The paper's Tables II and III (flight data, RMSE averaged over five trials): S-opt., Opt., and the printed %.
PAPER_HOVER = {
    "panel-a": {
        "x": (0.284, 0.1390, 51),
        "y": (0.1440, 0.0775, 46),
        "z": (0.0713, 0.0674, 5.5),
        "yaw": (0.0547, 0.0537, 1.8),
        "pitch": (0.0235, 0.0163, 31),
        "roll": (0.0213, 0.0149, 30),
    },
    "panel-b": {
        "x": (0.320, 0.0547, 83),
        "y": (0.1240, 0.0909, 27),
        "z": (0.0690, 0.0619, 10),
        "yaw": (0.0687, 0.0608, 12),
        "pitch": (0.0231, 0.0146, 37),
        "roll": (0.0206, 0.0161, 21),
    },
}
PAPER_WIND = {
    "panel-a": {
        "x": (0.6374, 0.216, 66),
        "y": (0.1520, 0.1373, 9.6),
        "z": (0.5203, 0.465, 10.5),
        "yaw": (0.1168, 0.0890, 24),
        "pitch": (0.0257, 0.0182, 29),
        "roll": (0.0232, 0.0156, 33),
    },
    "panel-b": {
        "x": (None, 0.1285, None),
        "y": (None, 0.1144, None),
        "z": (None, 0.0773, None),
        "yaw": (None, 0.1031, None),
        "pitch": (None, 0.0282, None),
        "roll": (None, 0.0407, None),
    },
}
#: A predicted improvement below this (percentage points) means the axis does not see the layout.
DECOUPLED_PP = 0.5

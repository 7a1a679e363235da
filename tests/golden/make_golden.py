"""Write the golden series tests/test_golden.py compares against.

python -m tests.golden.make_golden

Run it only when a change to the simulated trial's numbers is intended, and say so in the
commit: the golden files are what keeps refactorings honest.
"""

from __future__ import annotations

import math
from pathlib import Path

from controller.simulation import run_trial
from controller.subject import load_subjects
from data.config import ProtocolConfig, strategy_config
from phri.commands.common import SUBJECTS_FILE

HERE = Path(__file__).resolve().parent
#: A short two-cycle line (assist, resist): about 10 s of simulated trial.
PROTOCOL = ProtocolConfig.model_validate(
    {
        "name": "golden_line",
        "description": "short line for the golden series",
        "path": {"kind": "line", "start": [0.45, -0.1, 0.25], "end": [0.45, 0.1, 0.25]},
        "period": 4.0,
        "cycles": ["assist", "resist"],
        "settle": 1.0,
    }
)
#: A closed spline through twelve points (an ellipse tilted out of the horizontal plane), one
#: assist and one resist lap: the point path's spline, tangent and nearest-point search.
LOOP_PROTOCOL = ProtocolConfig.model_validate(
    {
        "name": "golden_loop",
        "description": "short point path for the golden series",
        "path": {
            "kind": "points",
            "points": [
                [
                    round(0.45 + 0.04 * math.sin(2 * math.pi * k / 12), 6),
                    round(0.1 * math.cos(2 * math.pi * k / 12), 6),
                    round(0.3 + 0.03 * math.sin(2 * math.pi * k / 12), 6),
                ]
                for k in range(12)
            ],
        },
        "period": 4.0,
        "cycles": ["assist", "resist"],
        "settle": 1.0,
    }
)
#: (protocol, strategy) of every golden series.
CASES = (
    (PROTOCOL, "fla"),
    (PROTOCOL, "fha"),
    (PROTOCOL, "fva"),
    (PROTOCOL, "mpva"),
    (LOOP_PROTOCOL, "fva"),
)
SUBJECT = "V02"
#: Columns that depend on the machine's speed, not on the science.
TIMING_COLUMNS = ("t_comp",)


def golden_series(protocol: ProtocolConfig, strategy: str):
    """The simulated trial's time series, without its timing columns."""
    subject = load_subjects(SUBJECTS_FILE).get(SUBJECT)
    result = run_trial(protocol, strategy_config(strategy), subject, ft_noise_std=0.1)
    return result.frame.drop(columns=list(TIMING_COLUMNS))


def path_of(protocol: ProtocolConfig, strategy: str) -> Path:
    """Where a golden series is kept."""
    return HERE / f"{protocol.name}_{strategy}_{SUBJECT}.parquet"


if __name__ == "__main__":
    for protocol, name in CASES:
        golden_series(protocol, name).to_parquet(
            path_of(protocol, name), index=False, compression="zstd"
        )
        print("written", path_of(protocol, name))

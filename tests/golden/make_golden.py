"""Write the golden series tests/test_golden.py compares against.

python -m tests.golden.make_golden

Run it only when a change to the simulated trial's numbers is intended, and say so in the
commit: the golden files are what keeps refactorings honest.
"""

from __future__ import annotations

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
STRATEGIES = ("fla", "fva", "mpva")
SUBJECT = "V02"
#: Columns that depend on the machine's speed, not on the science.
TIMING_COLUMNS = ("t_comp",)


def golden_series(strategy: str):
    """The simulated trial's time series, without its timing columns."""
    subject = load_subjects(SUBJECTS_FILE).get(SUBJECT)
    result = run_trial(PROTOCOL, strategy_config(strategy), subject, ft_noise_std=0.1)
    return result.frame.drop(columns=list(TIMING_COLUMNS))


def path_of(strategy: str) -> Path:
    """Where a strategy's golden series is kept."""
    return HERE / f"{PROTOCOL.name}_{strategy}_{SUBJECT}.parquet"


if __name__ == "__main__":
    for name in STRATEGIES:
        golden_series(name).to_parquet(path_of(name), index=False, compression="zstd")
        print("written", path_of(name))

"""The trial runner's dispatch: longest trials first, results in the order asked for."""

from __future__ import annotations

import pandas as pd

from controller import runner
from controller.runner import Engine, TrialOutcome, TrialSpec, run_trials
from controller.subject import load_subjects
from data.config import strategy_config
from phri.commands.common import SUBJECTS_FILE
from tests.protocol_support import jaco2_protocol


def test_longest_trials_run_first_and_results_keep_the_order_asked_for(monkeypatch):
    started: list[str] = []

    def fake_run(spec: TrialSpec) -> TrialOutcome:
        started.append(f"{spec.subject.name} {spec.strategy.name}")
        return TrialOutcome(spec.key(), spec, pd.DataFrame(), 0, 0)

    monkeypatch.setattr(runner, "run_spec", fake_run)
    protocol = jaco2_protocol("straight_line")
    subjects = load_subjects(SUBJECTS_FILE).subjects[:2]
    specs = [
        TrialSpec(protocol, strategy_config(name), subject)
        for subject in subjects
        for name in ("fla", "fha", "fva", "mpva")
    ]
    outcomes = run_trials(specs, Engine(workers=1))
    assert started == ["V01 mpva", "V02 mpva", "V01 fva", "V02 fva",
                       "V01 fla", "V01 fha", "V02 fla", "V02 fha"]  # fmt: skip
    assert [o.spec for o in outcomes] == specs

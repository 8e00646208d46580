"""Each MPC policy at its own setting: ``policy_settings.<policy>`` over the run's prediction, control and
decision groups, checked in one line before anything runs."""

import pytest
from conftest import ROOT, compose_config

from controller.experiment.config import (
    EvaluationError,
    evaluation_road,
    make_driver_factory,
    policy_config,
    validate,
)

CKPT = ROOT / "checkpoints" / "cslstm.pt"


def _cfg(*overrides: str):
    return compose_config("evaluate", [f"checkpoint={CKPT}", "duration=4", *overrides])


def test_a_policy_setting_reaches_that_policys_driver_only():
    cfg = _cfg("+policy_settings.cslstm.prediction.kappa=0.5", "+policy_settings.cslstm.decision.J_th=0.25")
    validate(cfg)
    assert policy_config(cfg, "cslstm").prediction.kappa == 0.5
    assert policy_config(cfg, "frozen_time") is cfg and cfg.prediction.kappa == 1.0
    road = evaluation_road(cfg)
    own = make_driver_factory(cfg, "cslstm", road)()
    other = make_driver_factory(cfg, "frozen_time", road)()
    assert own.prediction.kappa == 0.5 and other.prediction.kappa == 1.0
    assert own.decision.params.J_th == 0.25 and other.decision.params.J_th == cfg.decision.J_th


@pytest.mark.parametrize(
    "override, message",
    [
        ("+policy_settings.cslstm.prediction.kapa=0.5", "prediction has no such key"),
        ("+policy_settings.cslstm.road.lanes=2", "a policy sets only"),
        ("+policy_settings.sumo.prediction.kappa=1", "not an MPC policy"),
        ("+policy_settings.cslstm.prediction.use=bad", "prediction.use 'bad' unknown"),
    ],
)
def test_a_bad_policy_setting_is_refused_in_one_line(override, message):
    with pytest.raises(EvaluationError, match=message) as err:
        validate(_cfg(override))
    assert "\n" not in str(err.value)

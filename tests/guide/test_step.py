"""The intuition's once-per-rollout step: the order of its parts, what it asks for only when
needed, and a trust it knows nothing about passed through."""

from __future__ import annotations

import math

import torch

from shire_dsl.guide.auxiliary import CoefSchedule
from shire_dsl.guide.step import IntuitionStep, Rollout


class _Aux:
    def __init__(self):
        self.calls: list[str] = []

    def prepare(self, raw_obs):
        self.calls.append("prepare")
        return torch.stack([raw_obs[:, 0], torch.ones(raw_obs.shape[0])], 1)

    def agreement(self, rows, output):
        self.calls.append("agreement")
        assert output == "OUT"  # the caller's output, untouched
        return torch.tensor(0.25)


class _OtherTrust:
    """A trust of some other kind: its own rows rule and its own state."""

    def __init__(self, calls):
        self.calls, self.seen = calls, 0

    def step(self, rows, raw_obs, actions, advantages, output):
        self.calls.append("trust")
        assert output == "OUT" and actions.shape == (3,) and advantages.shape == (3,)
        self.seen += 1
        return rows * 0.5

    def mean(self):
        return 0.75

    def state_dict(self):
        return {"seen": self.seen, "anything": [1, 2]}

    def load_state_dict(self, state):
        self.seen = state["seen"]


def _rollout(counter):
    def output():
        counter.append(1)
        return "OUT"
    return Rollout(torch.arange(3.0).unsqueeze(1), torch.zeros(3), torch.ones(3), output)


def test_schedule_prepare_trust_agreement_in_order_with_one_output():
    aux = _Aux()
    trust = _OtherTrust(aux.calls)
    step = IntuitionStep(aux, CoefSchedule(2.0, "linear", 100.0), trust)
    made = []
    out = step(_rollout(made), 50, lambda: (_ for _ in ()).throw(AssertionError("not asked")))
    assert aux.calls == ["prepare", "trust", "agreement"] and made == [1]
    assert out.coef == 1.0
    torch.testing.assert_close(out.rows, 0.5 * aux.prepare(torch.arange(3.0).unsqueeze(1)))
    assert out.log() == {"intuition_coef": 1.0, "agreement": 0.25, "trust_mean": 0.75,
                         "intuition_return": None, "random_return": None}


def test_no_trust_no_agreement_never_makes_the_output():
    aux = _Aux()
    made = []
    out = IntuitionStep(aux, CoefSchedule(0.3), None, agreement=False)(_rollout(made), 0,
                                                                      lambda: None)
    assert made == [] and aux.calls == ["prepare"]
    assert out.agreement is None and out.trust_mean is None and out.coef == 0.3


def test_until_reward_reads_the_return_and_the_latch_is_state():
    aux = _Aux()
    trust = _OtherTrust(aux.calls)
    step = IntuitionStep(aux, CoefSchedule(1.0, "until_reward", 10.0), trust)
    assert step(_rollout([]), 0, lambda: 5.0).coef == 1.0
    assert step(_rollout([]), 0, lambda: 12.0).coef == 0.0
    state = step.state_dict()
    assert state == {"schedule_latched_off": True, "trust": {"seen": 2, "anything": [1, 2]}}
    fresh = IntuitionStep(aux, CoefSchedule(1.0, "until_reward", 10.0), _OtherTrust([]))
    fresh.load_state_dict(state)
    assert fresh.schedule.latched_off and fresh.trust.seen == 2
    assert fresh(_rollout([]), 0, lambda: math.nan).coef == 0.0

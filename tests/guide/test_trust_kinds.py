"""The trust kinds on synthetic rollouts of a real two-row CartPole intuition: a wrong row
loses weight, a right row keeps it, and (``critic``) a row right in half its states and
wrong in the other half is split per sample. Also: every kind's state round-trips."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from shire_dsl.guide.critic import CriticTrust
from shire_dsl.guide.intuition import compile_source
from shire_dsl.guide.policy_output import CategoricalOutput

SOURCE = """
intuition sides for "CartPole-v1" {
  observe x = obs[0]
  state side {left, right} = threshold(x, 0.0)
  node push {left, right} given side {
    left: 0.9, 0.1
    right: 0.1, 0.9
  }
  actions discrete {
    0: push=left
    1: push=right
  }
  loss hinge margin 0.8 coef 1.0
}
"""


@pytest.fixture(scope="module")
def intuition():
    return compile_source(SOURCE)


def _rollout(n, gap_fn, seed, pi_follow=0.5):
    """Raw CartPole-shaped observations (x = obs[0] picks the row, u = obs[1] is a second
    feature); following the row's preferred action is worth gap_fn(x, u) in Q."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, 4, generator=g, dtype=torch.float64) * 2 - 1
    x, u = obs[:, 0], obs[:, 1]
    preferred = (x > 0).long()  # row left prefers action 0, row right action 1
    follow = torch.rand(n, generator=g) < pi_follow
    actions = torch.where(follow, preferred, 1 - preferred)
    gap = gap_fn(x, u)
    adv = torch.where(follow, (1 - pi_follow) * gap, -pi_follow * gap)
    adv = adv + 0.5 * torch.randn(n, generator=g, dtype=torch.float64)
    p0 = torch.where(preferred == 0, pi_follow, 1 - pi_follow).to(torch.float64)
    probs = torch.stack([p0, 1 - p0], 1)
    return obs.float(), actions, adv, CategoricalOutput(probs.log(), probs)


def _run(trust, intuition, gap_fn, rollouts, n=512):
    for k in range(rollouts):
        obs, actions, adv, out = _rollout(n, gap_fn, seed=k)
        trust.step(intuition.prepare(obs), obs, actions, adv, out)
    return trust


def wrong_left(x, u):
    return torch.where(x <= 0, -1.0, 1.0).to(torch.float64)


def split_left(x, u):  # row left: right where u > 0, wrong where u <= 0; row right: right
    return torch.where((x > 0) | (u > 0), 1.0, -1.0).to(torch.float64)


@pytest.mark.parametrize("kind", ["advantage", "gated", "critic"])
def test_a_wrong_row_loses_its_weight_and_a_right_row_keeps_it(intuition, kind):
    trust = _run(intuition.new_trust(kind), intuition, wrong_left, 6)
    left, right = trust.values().tolist()
    assert left < 0.05
    assert right > 0.95


def test_gated_keeps_the_prior_while_the_evidence_is_not_significant(intuition):
    def faint(x, u):  # a small cost in row left, thin evidence: well under two SE
        return torch.where(x <= 0, -0.05, 0.0).to(torch.float64)

    gated = _run(intuition.new_trust("gated"), intuition, faint, 1, n=64)
    plain = _run(intuition.new_trust("advantage"), intuition, faint, 1, n=64)
    assert gated.values()[0] > plain.values()[0]
    assert gated.values()[0] > 0.9


def test_critic_splits_a_row_that_is_right_in_half_its_states(intuition):
    trust = _run(intuition.new_trust("critic"), intuition, split_left, 30)
    obs, actions, adv, out = _rollout(2048, split_left, seed=999)
    trust.step(intuition.prepare(obs), obs, actions, adv, out)
    t = torch.from_numpy(trust.last_weights)
    x, u = obs[:, 0], obs[:, 1]
    right_half, wrong_half = t[(x <= 0) & (u > 0.3)], t[(x <= 0) & (u < -0.3)]
    assert right_half.mean() > 0.8
    assert wrong_half.mean() < 0.2
    # the per-row kind can only half-trust the whole row
    plain = _run(intuition.new_trust("advantage"), intuition, split_left, 30)
    assert 0.1 < plain.values()[0] < 0.9


def test_critic_starts_as_the_per_row_verdict(intuition):
    """Untrained heads (their last layer is zero) leave the gated per-row verdict as it is."""
    critic = intuition.new_trust("critic")
    plain = intuition.new_trust("gated")
    obs, actions, adv, out = _rollout(256, wrong_left, seed=0)
    a = critic.step(intuition.prepare(obs), obs, actions, adv, out)
    b = plain.step(intuition.prepare(obs), obs, actions, adv, out)
    assert torch.allclose(a, b)


@pytest.mark.parametrize("kind", ["advantage", "gated", "critic"])
def test_state_round_trips_and_continues_identically(intuition, kind):
    first = _run(intuition.new_trust(kind), intuition, split_left, 4)
    again = intuition.new_trust(kind)
    again.load_state_dict(first.state_dict())
    assert again.values().tolist() == first.values().tolist()
    obs, actions, adv, out = _rollout(512, split_left, seed=77)
    a = first.step(intuition.prepare(obs), obs, actions, adv, out)
    b = again.step(intuition.prepare(obs), obs, actions, adv, out)
    assert torch.equal(a, b)
    assert again.values().tolist() == first.values().tolist()
    assert isinstance(again, CriticTrust) == (kind == "critic")
    assert np.isfinite(again.mean())


def test_gated_does_not_return_to_the_prior_once_its_evidence_was_significant(intuition):
    """A wrong row, cut on clear evidence, whose gap then fades (the policy has learnt to
    act well there): its gate stays open, so it goes towards one half, not back to 1."""
    trust = _run(intuition.new_trust("gated"), intuition, wrong_left, 3)
    assert trust.values()[0] < 0.05
    fade = _run(trust, intuition, lambda x, u: torch.where(x <= 0, 0.0, 1.0).to(torch.float64), 20)
    assert fade.row_trust.opened[0] == 1.0
    assert fade.values()[0] < 0.9


@pytest.mark.parametrize("kind", ["gated", "critic"])
def test_the_language_takes_the_new_kinds_and_the_run_gets_them(kind):
    loss = compile_source(SOURCE.replace("coef 1.0", f"coef 1.0 trust {kind} prior 0.8"))
    assert loss.checked.loss.trust == kind and loss.checked.loss.trust_prior == 0.8
    trust = loss.new_trust()
    assert trust.settings.kind == kind and trust.settings.prior == 0.8
    assert loss.new_trust("off") is None
    assert (loss.new_trust("advantage").settings.kind, loss.new_trust().settings.kind) == (
        "advantage", kind)


def test_a_state_from_before_the_gate_is_refused_with_what_to_do(intuition):
    state = _run(intuition.new_trust("gated"), intuition, split_left, 2).state_dict()
    del state["opened"]  # what states saved before gated lacked
    with pytest.raises(ValueError, match=r"no 'opened' gate.*train the run again"):
        intuition.new_trust("gated").load_state_dict(state)

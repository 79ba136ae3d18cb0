"""Per-evidence-row trust on synthetic rollouts: it falls where following the intuition
earns lower advantages, rises where it earns more, holds where there is no evidence."""

from __future__ import annotations

import math

import pytest
import torch

from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput
from shire_dsl.guide.preference import box_preference, discrete_preference, follows
from shire_dsl.guide.trust import RowTrust, TrustSettings

# Two evidence rows of a CartPole-like net: row 0 prefers action 0, row 1 action 1;
# row 2 has no opinion (0.5 / 0.5).
TABLE = torch.tensor([[0.9, 0.1], [0.1, 0.9], [0.5, 0.5]], dtype=torch.float64)


def _rollout(n, gaps, pi_follow=0.5, seed=0, rows=(0, 1, 2)):
    """Samples in ``rows``; in row e following the intuition is worth ``gaps[e]`` in Q."""
    g = torch.Generator().manual_seed(seed)
    e = torch.tensor(rows)[torch.randint(len(rows), (n,), generator=g)]
    pref = discrete_preference(TABLE, (0, 1)).preferred
    preferred_action = pref.long().argmax(1)[e]  # row 2: no preference, argmax 0
    follow = torch.rand(n, generator=g) < pi_follow
    actions = torch.where(follow, preferred_action, 1 - preferred_action)
    gap = torch.tensor(gaps, dtype=torch.float64)[e]
    # A = Q(s, a) - V(s) with V = pi Q_follow + (1 - pi) Q_not, plus noise
    adv = torch.where(follow, (1 - pi_follow) * gap, -pi_follow * gap)
    adv = adv + 0.5 * torch.randn(n, generator=g, dtype=torch.float64)
    p_pref = torch.full((n,), pi_follow, dtype=torch.float64)
    p0 = torch.where(preferred_action == 0, p_pref, 1 - p_pref)
    probs = torch.stack([p0, 1 - p0], 1)
    return e, actions, adv, CategoricalOutput(probs.log(), probs)


def test_preference_tables():
    p = discrete_preference(TABLE, (0, 1))
    assert p.preferred.tolist() == [[True, False], [False, True], [False, False]]
    assert p.opinion.tolist() == [True, True, False]
    # Box: node 0 -> dim 1, node 1 -> dim 0; configurations (n0, n1) in mixed radix
    table = torch.tensor([[0.1, 0.1, 0.1, 0.7], [0.25, 0.25, 0.25, 0.25]], dtype=torch.float64)
    b = box_preference(table, (2, 2), (1, 0), 2)
    assert b.signs.tolist() == [[1, 1], [0, 0]]
    assert b.opinion.tolist() == [True, False]


def test_follows_on_a_row_is_that_rows_column_of_the_soft_answer():
    """Hard evidence asks the follow test of each sample's own row, soft evidence of every
    row: on one-hot memberships they agree (Discrete and Box)."""
    e, actions, _, output = _rollout(64, gaps=(0.0, 0.0, 0.0))
    pref = discrete_preference(TABLE, (0, 1))
    f, pi = follows(pref, e, actions, output)
    f_all, pi_all = follows(pref, torch.nn.functional.one_hot(e, 3).double(), actions, output)
    rows = (range(64), e.numpy())
    assert f.tolist() == f_all[rows].tolist() and pi.tolist() == pi_all[rows].tolist()
    assert set(f[e.numpy() == 2].tolist()) == {0.0}  # no preference: nothing follows it
    table = torch.tensor([[0.2, 0.8], [0.8, 0.2]], dtype=torch.float64)
    box = box_preference(table, (2,), (0,), 1)
    act = torch.tensor([[0.5], [0.5], [-0.5]], dtype=torch.float64)
    out = GaussianOutput(torch.tensor([[1.0], [1.0], [1.0]], dtype=torch.float64),
                         torch.ones(1, dtype=torch.float64))
    f, pi = follows(box, torch.tensor([0, 1, 1]), act, out)
    assert f.tolist() == [1.0, 0.0, 1.0]  # row 0 wants positive, row 1 negative
    assert pi == pytest.approx([0.8413447, 0.1586553, 0.1586553])  # Phi(+-loc / scale)
    with pytest.raises(TypeError, match="CategoricalOutput"):
        follows(pref, e, actions, out)


def test_trust_falls_where_following_costs_and_rises_where_it_pays():
    trust = RowTrust(discrete_preference(TABLE, (0, 1)), TrustSettings(prior=0.5))
    for k in range(5):
        trust.update(*_rollout(2048, gaps=(-1.0, 1.0, 0.0), seed=k))
    t = trust.values().tolist()
    assert t[0] == pytest.approx(0.0, abs=0.01)  # following costs: trust gone
    assert t[1] == pytest.approx(1.0, abs=0.01)  # following pays: full trust
    assert t[2] == 0.5  # no opinion: the prior
    gap = trust.gap()
    assert gap[0] < -0.5 and gap[1] > 0.5 and math.isnan(gap[2])


def test_little_evidence_keeps_the_prior():
    trust = RowTrust(discrete_preference(TABLE, (0, 1)), TrustSettings(prior=1.0))
    trust.update(*_rollout(16, gaps=(-0.2, 0.0, 0.0), seed=1))
    assert trust.values()[0].item() > 0.7  # a few samples: mostly the prior


def test_a_gap_that_fades_into_noise_leaves_a_wrong_row_near_one_half_not_at_the_prior():
    trust = RowTrust(discrete_preference(TABLE, (0, 1)), TrustSettings(prior=1.0, memory=200.0))
    for k in range(3):
        trust.update(*_rollout(2048, gaps=(-1.0, 1.0, 0.0), seed=k))
    assert trust.values()[0].item() < 0.05
    for k in range(40):  # the action stops mattering there: pure noise
        trust.update(*_rollout(2048, gaps=(0.0, 1.0, 0.0), seed=50 + k))
    assert 0.2 < trust.values()[0].item() < 0.8


def test_a_row_right_in_most_of_its_states_keeps_its_trust():
    """Row 0's intuition is right in 90 % of its states; the policy has learnt the other
    10 % and mostly deviates there. The gap is the pi (1 - pi)-weighted mean of
    Q_follow - Q_not over the row's states: 0.9 * 1 + 0.1 * (-1) = 0.8 (before the
    rollout's normalisation of the advantages)."""
    n = 20000
    g = torch.Generator().manual_seed(3)
    exception = torch.rand(n, generator=g) < 0.1
    pi_follow = torch.where(exception, 0.1, 0.9).double()
    gap = torch.where(exception, -1.0, 1.0).double()  # Q_follow - Q_not
    follow = torch.rand(n, generator=g).double() < pi_follow
    adv = torch.where(follow, (1 - pi_follow) * gap, -pi_follow * gap)
    adv = adv + 0.3 * torch.randn(n, generator=g, dtype=torch.float64)
    actions = torch.where(follow, 0, 1)
    probs = torch.stack([pi_follow, 1 - pi_follow], 1)
    e = torch.zeros(n, dtype=torch.long)
    trust = RowTrust(discrete_preference(TABLE, (0, 1)))
    trust.update(e, actions, adv, CategoricalOutput(probs.log(), probs))
    assert trust.values()[0].item() == pytest.approx(1.0, abs=0.01)
    assert trust.gap()[0].item() * adv.std().item() == pytest.approx(0.8, abs=0.05)


def test_no_contrast_does_not_restore_a_lost_trust():
    """After a wrong row is distrusted, rollouts in which the policy always follows it
    (pi = 1: no contrast) leave the verdict where it was."""
    trust = RowTrust(discrete_preference(TABLE, (0, 1)), TrustSettings(memory=200.0))
    for k in range(3):
        trust.update(*_rollout(2048, gaps=(-1.0, 1.0, 0.0), seed=k))
    lost = trust.values()[0].item()
    assert lost < 0.05
    for k in range(30):
        e, a, adv, _ = _rollout(2048, gaps=(0.0, 0.0, 0.0), pi_follow=1.0, seed=10 + k)
        ones = torch.ones(len(e), dtype=torch.float64)
        probs = torch.stack([torch.where(e == 0, ones, 1 - ones), torch.where(e == 0, 0 * ones, ones)], 1)
        trust.update(e, a, adv, CategoricalOutput(probs.clamp_min(1e-12).log(), probs))
    assert trust.values()[0].item() == pytest.approx(lost)
    # new contrast does move it: following now pays in row 0
    for k in range(40):
        trust.update(*_rollout(2048, gaps=(1.0, 1.0, 0.0), seed=100 + k))
    assert trust.values()[0].item() > 0.99


def test_soft_evidence_equals_hard_for_one_hot_memberships():
    pref = discrete_preference(TABLE, (0, 1))
    hard, soft = RowTrust(pref, TrustSettings(prior=0.5)), RowTrust(pref, TrustSettings(prior=0.5))
    for k in range(3):
        e, a, adv, out = _rollout(1024, gaps=(-0.5, 0.7, 0.0), seed=k)
        hard.update(e, a, adv, out)
        soft.update(torch.nn.functional.one_hot(e, 3).double(), a, adv, out)
    torch.testing.assert_close(hard.sums, soft.sums)
    torch.testing.assert_close(hard.values(), soft.values())
    m = torch.tensor([[0.25, 0.75, 0.0]])
    assert soft.sample_weights(m).item() == pytest.approx(
        0.25 * soft.values()[0].item() + 0.75 * soft.values()[1].item())


def test_box_trust():
    # one dimension whose node prefers positive in row 0, negative in row 1
    table = torch.tensor([[0.2, 0.8], [0.8, 0.2]], dtype=torch.float64)
    pref = box_preference(table, (2,), (0,), 1)
    trust = RowTrust(pref, TrustSettings(prior=0.5))
    g = torch.Generator().manual_seed(0)
    n = 4096
    e = torch.randint(2, (n,), generator=g)
    loc = torch.zeros(n, 1, dtype=torch.float64)
    scale = torch.ones(1, dtype=torch.float64)
    act = torch.randn(n, 1, generator=g, dtype=torch.float64)
    # positive actions are good everywhere: row 0 (wants positive) right, row 1 wrong
    adv = torch.sign(act[:, 0]) * 0.5 + 0.3 * torch.randn(n, generator=g, dtype=torch.float64)
    trust.update(e, act, adv, GaussianOutput(loc, scale))
    assert trust.values().tolist() == pytest.approx([1.0, 0.0], abs=0.01)


def test_state_dict_round_trip():
    pref = discrete_preference(TABLE, (0, 1))
    a = RowTrust(pref)
    a.update(*_rollout(1024, gaps=(-1.0, 1.0, 0.0)))
    b = RowTrust(pref)
    b.load_state_dict(a.state_dict())
    torch.testing.assert_close(a.values(), b.values())
    assert b.updates == 1
    with pytest.raises(ValueError, match="evidence rows"):
        RowTrust(discrete_preference(TABLE[:2], (0, 1))).load_state_dict(a.state_dict())


def test_settings_are_checked():
    with pytest.raises(ValueError, match="prior"):
        TrustSettings(prior=1.5)
    with pytest.raises(ValueError, match="rate"):
        TrustSettings(rate=math.nan)

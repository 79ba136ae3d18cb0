"""The policy side and the loss: p(c | s), the hinge and cross-entropy against references,
gradients into a real policy, agreement, preferred actions and the PPO protocol."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from shire_dsl.guide import compile_source, load
from tests.compiler.helpers import (
    SHIPPED,
    TEST_NETS,
    MLPPolicy,
    loss_of,
    obs_tensor,
    policy_dist,
    random_obs,
    reference_loss,
)

NET = {p.stem: p for p in TEST_NETS}
ALL = SHIPPED + [NET[n] for n in ("hidden_chain", "soft_multi", "soft_cases", "cross_entropy",
                                  "box_free", "no_states")]


def _indicator(ir, k: int) -> np.ndarray:
    node = ir.action_nodes[k]
    ind = np.zeros((ir.n_configs, len(node.states)))
    for c in range(ir.n_configs):
        ind[c, ir.config_digits(c)[k]] = 1
    return ind


def reference_hinge(it, q: np.ndarray, p: np.ndarray) -> float:
    """docs/design.md's hinge, one-vs-rest over every state of every action node (no
    shortcut): each state's lean is its q less the mean q of the node's other states."""
    ir = it.ir
    loss = it.checked.loss
    weights = dict(loss.weights)
    total = np.zeros(len(q))
    for k, node in enumerate(ir.action_nodes):
        ind = _indicator(ir, k)
        qk = q @ ind
        t = qk - (1 - qk) / (ind.shape[1] - 1)
        z = 2 * (p @ ind) - 1
        per = np.abs(t) * np.maximum(0, loss.margin - np.sign(t) * z)
        total += weights.get(node.name, 1.0) * per.mean(-1)
    return float(total.mean())


def reference_cross_entropy(it, q: np.ndarray, p: np.ndarray) -> float:
    reach = np.asarray(it.ir.reachable_configs(), dtype=float)
    qt = q * reach
    qt = qt / np.maximum(qt.sum(-1, keepdims=True), 1e-30)
    return float(-(qt * np.log(np.maximum(p, 1e-8))).sum(-1).mean())


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.stem)
def test_loss_matches_the_reference(path):
    it = load(path)
    obs = random_obs(it, 64, seed=11, scale=1.0)
    dist, _ = policy_dist(it, 64, seed=2, dtype=torch.float64)
    q = it.q(obs, torch.float64).numpy()
    p = it.policy_probs(dist).detach().numpy()
    want = (reference_hinge if it.checked.loss.kind == "hinge" else reference_cross_entropy)(it, q, p)
    got = loss_of(it, obs, dist).detach()
    assert got.dim() == 0 and got.dtype == torch.float64
    assert math.isclose(float(got), want, rel_tol=1e-9, abs_tol=1e-12)
    # PPO's float32 rows give the same number.
    via = it.loss(it.prepare(obs), dist)
    assert math.isclose(float(via.detach()), want, rel_tol=1e-5, abs_tol=1e-6)
    # ... and so does the torch reference, in value and gradient.
    p_t = it.policy_probs(dist)
    ref = reference_loss(it, torch.from_numpy(q), p_t)
    assert math.isclose(float(ref.detach()), want, rel_tol=1e-9, abs_tol=1e-12)


def test_hinge_two_state_node_is_the_binary_formula():
    it = load(next(p for p in SHIPPED if p.stem == "lunarlander"))
    obs = obs_tensor(it)
    dist, _ = policy_dist(it, len(obs), seed=4, dtype=torch.float64)
    q = it.q(obs, torch.float64).numpy()
    p = it.policy_probs(dist).detach().numpy()
    weights = dict(it.checked.loss.weights)
    total = np.zeros(len(q))
    for k, node in enumerate(it.ir.action_nodes):
        ind = _indicator(it.ir, k)
        y = np.sign(2 * (q @ ind)[:, 1] - 1)
        z = 2 * (p @ ind)[:, 1] - 1
        conf = np.abs(2 * (q @ ind)[:, 1] - 1)
        total += weights[node.name] * conf * np.maximum(0, it.checked.loss.margin - y * z)
    binary = total.mean()
    assert math.isclose(float(loss_of(it, obs, dist).detach()), binary, rel_tol=1e-9)
    assert math.isclose(reference_hinge(it, q, p), binary, rel_tol=1e-12)  # mean over 2 states


def test_multi_state_hinge_is_one_vs_rest():
    it = load(next(p for p in SHIPPED if p.stem == "taxi"))
    assert len(it.ir.action_nodes[0].states) == 6
    obs = torch.arange(500)
    dist, _ = policy_dist(it, 500, seed=5, dtype=torch.float64)
    q = it.q(obs, torch.float64).numpy()
    p = it.policy_probs(dist).detach().numpy()
    assert math.isclose(float(loss_of(it, obs, dist).detach()), reference_hinge(it, q, p), rel_tol=1e-9)


def test_policy_probs_discrete_and_box():
    it = load(next(p for p in SHIPPED if p.stem == "lunarlander"))
    dist, logits = policy_dist(it, 10, dtype=torch.float64)
    p = it.policy_probs(dist)
    probs = torch.softmax(logits, -1)
    expected = torch.zeros(10, it.ir.n_configs, dtype=torch.float64)
    for a, c in enumerate(it.ir.action_configs):
        expected[:, c] += probs[:, a]
    torch.testing.assert_close(p, expected)

    box = load(NET["box_free"])  # dimension 0 free, dimension 1 is torque2
    loc = torch.tensor([[3.0, 0.5], [-2.0, -1.0]], dtype=torch.float64)
    scale = torch.tensor([[1.0, 2.0], [0.5, 0.25]], dtype=torch.float64)
    p = box.policy_probs(torch.distributions.Normal(loc, scale))
    up = torch.distributions.Normal(0.0, 1.0).cdf(loc[:, 1] / scale[:, 1])
    torch.testing.assert_close(p, torch.stack([1 - up, up], -1))

    swim = load(next(p for p in SHIPPED if p.stem == "swimmer"))
    p = swim.policy_probs(torch.distributions.Normal(loc, scale))
    phi = torch.distributions.Normal(0.0, 1.0).cdf(loc / scale)
    expected = torch.stack([(1 - phi[:, 0]) * (1 - phi[:, 1]), (1 - phi[:, 0]) * phi[:, 1],
                            phi[:, 0] * (1 - phi[:, 1]), phi[:, 0] * phi[:, 1]], -1)
    torch.testing.assert_close(p, expected)
    # Independent(Normal) is unwrapped.
    indep = torch.distributions.Independent(torch.distributions.Normal(loc, scale), 1)
    torch.testing.assert_close(swim.policy_probs(indep), expected)


GRADIENT_CASES = [*SHIPPED, NET["soft_multi"], NET["box_free"], NET["cross_entropy"]]


@pytest.mark.parametrize("path", GRADIENT_CASES, ids=lambda p: p.stem)
def test_loss_gives_gradients_to_a_real_policy(path):
    it = load(path)
    policy = MLPPolicy(it, seed=1)
    obs = obs_tensor(it, 256)
    loss = loss_of(it, obs, policy(obs))
    assert loss.requires_grad
    loss.backward()
    grads = {n: p.grad for n, p in policy.named_parameters()}
    for name in ("net.0.weight", "net.2.weight", "net.2.bias"):
        assert grads[name] is not None and float(grads[name].abs().sum()) > 0, name
    if it.ir.is_box_action:
        assert float(grads["log_std"].abs().sum()) > 0
    # The PPO route (rows prepared once, then a minibatch of them) gives gradients too.
    policy.zero_grad()
    prepared = it.prepare(obs)
    it.loss(prepared[:128], policy(obs[:128])).backward()
    assert float(policy.net[2].weight.grad.abs().sum()) > 0


def test_uniform_rows_exert_no_pull():
    it = compile_source("""intuition flat for "CartPole-v1" {
      observe theta = obs[2]
      state lean {left, right} = threshold(theta, 0.0)
      node push {left, right} given lean { left: 0.5, 0.5  right: 0.9, 0.1 }
      actions discrete { 0: push=left  1: push=right }
    }""", "flat.intuit")
    obs = torch.tensor([[0, 0, -0.1, 0]] * 8, dtype=torch.float32)  # all in the uniform row
    dist, logits = policy_dist(it, 8, seed=1)
    loss = loss_of(it, obs, dist)
    loss.backward()
    assert float(loss.detach()) == 0.0
    assert float(logits.grad.abs().sum()) == 0.0


def test_hinge_is_zero_once_the_policy_agrees_beyond_the_margin():
    it = load(next(p for p in SHIPPED if p.stem == "cartpole"))
    obs = torch.tensor([[0, 0, 0.1, 0]], dtype=torch.float32)  # lean right: q = (0.2, 0.8)
    m = it.checked.loss.margin  # 0.8: the pull stops at p = (1 + m) / 2 = 0.9
    sure = torch.distributions.Categorical(logits=torch.tensor([[-50.0, 50.0]]))
    assert float(loss_of(it, obs, sure).detach()) == pytest.approx(0.0, abs=1e-6)  # z = 1 > margin
    at = torch.distributions.Categorical(probs=torch.tensor([[0.1, 0.9]]))
    assert float(loss_of(it, obs, at).detach()) == pytest.approx(0.0, abs=1e-6)  # z = 0.8 = margin
    wrong = torch.distributions.Categorical(logits=torch.tensor([[50.0, -50.0]]))
    assert float(loss_of(it, obs, wrong).detach()) == pytest.approx(0.6 * (m + 1))  # |2*0.8-1| (m + 1)


def test_float64_policy_and_float32_obs():
    it = load(next(p for p in SHIPPED if p.stem == "cartpole_angvel"))
    obs = obs_tensor(it, dtype=torch.float32)
    d32, _ = policy_dist(it, len(obs), dtype=torch.float32)
    d64, _ = policy_dist(it, len(obs), dtype=torch.float64)
    l32, l64 = loss_of(it, obs, d32), loss_of(it, obs.double(), d64)
    assert l32.dtype == torch.float32 and l64.dtype == torch.float64
    assert math.isclose(float(l32.detach()), float(l64.detach()), rel_tol=1e-5)


def test_wrong_distribution_kind_is_a_clear_error():
    it = load(next(p for p in SHIPPED if p.stem == "cartpole"))
    obs = torch.zeros(3, 4)
    with pytest.raises(TypeError, match="Categorical"):
        loss_of(it, obs, torch.distributions.Normal(torch.zeros(3, 2), torch.ones(3, 2)))
    with pytest.raises(ValueError, match=r"\[B, 2\]"):
        loss_of(it, obs, torch.distributions.Categorical(logits=torch.zeros(3, 5)))
    swim = load(next(p for p in SHIPPED if p.stem == "swimmer"))
    with pytest.raises(TypeError, match="Normal"):
        loss_of(swim, torch.zeros(3, 8), torch.distributions.Categorical(logits=torch.zeros(3, 2)))


# ---------------------------------------------------------------- agreement, preferred

def test_preferred_action_discrete():
    it = load(next(p for p in SHIPPED if p.stem == "lunarlander"))
    obs = obs_tensor(it)
    q = it.q(obs)
    scores = torch.stack([q[:, c] for c in it.ir.action_configs], -1)
    assert it.preferred_action(obs).tolist() == scores.argmax(-1).tolist()
    assert it.preferred_action(obs).dtype == torch.long


def test_preferred_action_box_signs_with_a_free_dimension():
    it = load(NET["box_free"])
    obs = torch.tensor([[0, -1.0, -1.0, 0, 0, 0, 0, 0], [0, 1.0, 1.0, 0, 0, 0, 0, 0],
                        [0, 1.0, -1.0, 0, 0, 0, 0, 0]], dtype=torch.float64)
    signs = it.preferred_action(obs)
    assert signs.shape == (3, 2)
    assert signs[:, 0].tolist() == [0, 0, 0]  # free
    assert signs[:, 1].tolist() == [1.0, -1.0, 0.0]  # rising -> positive; falling; undecided


def test_agreement_discrete():
    it = load(next(p for p in SHIPPED if p.stem == "cartpole"))
    obs = torch.tensor([[0, 0, 0.1, 0], [0, 0, -0.1, 0]])  # right, left
    prepared = it.prepare(obs)
    follow = torch.distributions.Categorical(logits=torch.tensor([[0.0, 3.0], [3.0, 0.0]]))
    against = torch.distributions.Categorical(logits=torch.tensor([[3.0, 0.0], [3.0, 0.0]]))
    assert float(it.agreement(prepared, follow)) == 1.0
    assert float(it.agreement(prepared, against)) == 0.5
    flat = compile_source("""intuition flat for "CartPole-v1" {
      node push {left, right} { default: 0.52, 0.48 }
      actions discrete { 0: push=left  1: push=right }
    }""", "flat.intuit")
    assert math.isnan(float(flat.agreement(flat.prepare(obs), follow)))  # not confident


def test_agreement_box():
    it = load(next(p for p in SHIPPED if p.stem == "swimmer"))
    obs = torch.zeros(2, 8)
    obs[0, 1], obs[0, 2] = 0.5, -0.5
    obs[1, 1], obs[1, 2] = -0.5, 0.5
    prepared = it.prepare(obs)
    signs = it.preferred_action(obs)
    follow = torch.distributions.Normal(signs * 0.3, torch.ones(2, 2))
    half = torch.distributions.Normal(torch.stack([signs[0], -signs[1]]) * 0.3, torch.ones(2, 2))
    assert float(it.agreement(prepared, follow)) == 1.0
    assert float(it.agreement(prepared, half)) == 0.5


def test_aux_loss_protocol():
    from shire_dsl.guide.auxiliary import AuxiliaryLoss

    it = load(NET["hidden_chain"])
    assert isinstance(it, AuxiliaryLoss)
    assert (it.coef, it.schedule, it.schedule_value, it.env_id) == (
        0.2, "linear", 10000.0, "CartPole-v1")
    soft = load(NET["soft_multi"])
    assert (soft.coef, soft.schedule, soft.schedule_value) == (0.5, "until_reward", -120.0)
    obs = obs_tensor(it)
    rows = it.prepare(obs)
    assert rows.shape == (len(obs), it.spec.loss_columns + it.ir.n_actions)
    assert rows.dtype == torch.float32 and not rows.requires_grad
    targets = rows[:, it.loss_columns:]  # the agreement's: 1 on preferred actions, or NaN
    assert bool(((targets == 0) | (targets == 1) | targets.isnan()).all())


def test_policy_output_values_and_distributions_give_the_same_loss():
    from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput

    for path in (SHIPPED[0], NET["box_free"]):
        it = load(path)
        obs = obs_tensor(it, 64)
        dist, leaf = policy_dist(it, 64, seed=6)
        rows = it.prepare(obs)
        output = (GaussianOutput(leaf, torch.full((it.ir.n_actions,), 0.7))
                  if it.ir.is_box_action else CategoricalOutput.from_logits(leaf))
        torch.testing.assert_close(it.loss(rows, output), it.loss(rows, dist))
        assert float(it.agreement(rows, output)) == pytest.approx(
            float(it.agreement(rows, dist)), nan_ok=True)


def test_scaled_rows_scale_each_samples_loss():
    it = load(next(p for p in SHIPPED if p.stem == "lunarlander"))
    obs = obs_tensor(it, 64)
    dist, _ = policy_dist(it, 64, seed=7)
    rows = it.prepare(obs)
    weight = torch.rand(64, generator=torch.Generator().manual_seed(0))
    scaled = it.scale_rows(rows, weight)
    per_sample = torch.stack([it.loss(rows[i:i + 1], dist.__class__(logits=dist.logits[i:i + 1]))
                              for i in range(64)])
    torch.testing.assert_close(it.loss(scaled, dist), (per_sample * weight).mean())
    torch.testing.assert_close(scaled[:, it.loss_columns:], rows[:, it.loss_columns:])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("path", [*SHIPPED, NET["soft_cases"], NET["cross_entropy"],
                                  NET["box_free"]], ids=lambda p: p.stem)
def test_cuda_matches_cpu(path):
    it = load(path)
    obs = obs_tensor(it, 256)
    dist, leaf = policy_dist(it, 256, seed=3)
    cpu_loss = loss_of(it, obs, dist)
    cpu_loss.backward()
    cpu_grad = leaf.grad.clone()
    gdist, gleaf = policy_dist(it, 256, seed=3)
    gleaf = gleaf.detach().cuda().requires_grad_()
    gdist = (torch.distributions.Normal(gleaf, torch.full_like(gleaf, 0.7))
             if it.ir.is_box_action else torch.distributions.Categorical(logits=gleaf))
    gobs = obs.cuda()
    gpu_loss = loss_of(it, gobs, gdist)
    gpu_loss.backward()
    assert gpu_loss.device.type == "cuda"
    torch.testing.assert_close(gpu_loss.detach().cpu(), cpu_loss.detach(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(gleaf.grad.cpu(), cpu_grad, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(it.q(gobs).cpu(), it.q(obs))
    torch.testing.assert_close(it.preferred_action(gobs).cpu(), it.preferred_action(obs))
    prepared = it.prepare(gobs)
    assert float(it.agreement(prepared, gdist)) == pytest.approx(
        float(it.agreement(it.prepare(obs), dist)), nan_ok=True)
    if it.checked.env.obs_kind == "box":
        bad = gobs.clone()
        bad[7, it.ir.observations[0].index] = float("nan")
        from shire_dsl.guide import ObservationError

        with pytest.raises(ObservationError, match="batch index 7"):
            it.encode(bad)

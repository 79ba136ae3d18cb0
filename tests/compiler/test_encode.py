"""Encoding observations into abstract states: the kernel against the reference evaluator,
the exact edge semantics, Taxi's decode, and soft memberships."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from shire_dsl.compiler.reference import encode_sample, evaluate, evidence_weights
from shire_dsl.guide import compile_source, load
from tests.compiler.helpers import SHIPPED, TEST_NETS, kernel_values, obs_tensor, random_obs

NET = {p.stem: p for p in TEST_NETS}


def _expected_evidence(it, obs: torch.Tensor) -> list[int]:
    out = []
    for row in obs:
        sample = encode_sample(it.checked, row.tolist() if row.dim() else int(row))
        out.append(sum(i * s for i, s in zip(sample.indices, it.ir.evidence_strides, strict=True)))
    return out


def _expected_weights(it, obs: torch.Tensor) -> torch.Tensor:
    """[N, n_evidence]: the reference's evidence memberships (one-hot for a hard file)."""
    if not it.soft:
        index = torch.tensor(_expected_evidence(it, obs))
        return torch.nn.functional.one_hot(index, it.ir.n_evidence).double()
    return torch.tensor(np.array([evidence_weights(it.checked, encode_sample(it.checked, row.tolist()))
                                  for row in obs]))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_kernel_encodes_env_observations_like_the_reference(path):
    it = load(path)
    for obs in (obs_tensor(it), random_obs(it, 300, seed=3)):
        if it.soft:  # a shipped file may have soft states: memberships, not indices
            torch.testing.assert_close(it.encode(obs).double(), _expected_weights(it, obs),
                                       atol=1e-5, rtol=0)
        else:
            assert it.encode(obs).tolist() == _expected_evidence(it, obs)
        q = it.q(obs)
        assert q.shape == (len(obs), it.ir.n_configs)
        torch.testing.assert_close(q.sum(-1), torch.ones(len(obs), dtype=q.dtype))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_float32_and_float64(path, dtype):
    it = load(path)
    obs = obs_tensor(it, dtype=dtype)
    q = it.q(obs, dtype) if it.checked.env.obs_kind == "discrete" else it.q(obs)
    assert q.dtype == dtype
    expected = (_expected_weights(it, obs) @ it.table.double()).to(dtype)
    torch.testing.assert_close(q, expected, atol=1e-5 if it.soft else None, rtol=0 if it.soft else None)
    rows = it.prepare(obs)
    assert rows.dtype == torch.float32
    k = it.constants(torch.device("cpu"), torch.float64)
    torch.testing.assert_close(rows, k.rows(expected.double()).float(), equal_nan=True)


def test_values_and_every_function_match_the_reference():
    it = load(NET["functions"])
    for seed, scale in ((0, 1.0), (1, 3.0), (2, 0.2)):
        obs = random_obs(it, 200, seed=seed, scale=scale)
        obs[:5, 1] = obs[:5, 0]  # a == b and c == 0 exercise sign(a - b) and ==
        obs[5:10, 2] = 0.0
        obs[10:15, 0] = torch.tensor([0.25, -0.25, 0.75, 1.25, -0.75])  # select at .5 steps
        pairs = [(m.name, value) for m, value in kernel_values(it, obs)]
        for i, row in enumerate(obs.tolist()):
            sample = encode_sample(it.checked, row)
            for name, value in pairs:
                if "#" in name:
                    continue
                got = float(value[i]) if isinstance(value, torch.Tensor) else float(value)
                want = sample.env[name]
                assert math.isclose(got, want, rel_tol=1e-12, abs_tol=1e-12) or (
                    math.isnan(got) and math.isnan(want)), (name, row, got, want)
        # The encoded states too (row by row through the mixed-radix evidence index).
        e = it.encode(obs)
        assert e.tolist() == _expected_evidence(it, obs)


def test_threshold_and_bins_edges_belong_to_the_upper_state():
    text = """intuition edges for "CartPole-v1" {
      observe x = obs[0], y = obs[1]
      state t {below, above} = threshold(x, 0.25)
      state b {s0, s1, s2, s3} = bins(y, [-1.0, 0.0, 2.5])
      node push {left, right} given t, b { default: 0.5, 0.5 }
      actions discrete { 0: push=left  1: push=right }
    }"""
    it = compile_source(text, "edges.intuit")
    xs = [0.25, 0.2499999, 0.2500001, -math.inf, math.inf]
    ys = [-1.0, -1.0000001, 0.0, -0.0, 2.5, 2.4999, 100.0, -100.0]
    obs = torch.tensor([[x, y, 0.0, 0.0] for x in xs[:3] for y in ys], dtype=torch.float64)
    e = it.encode(obs)
    t, b = e // 4, e % 4
    expected_t = [1 if x >= 0.25 else 0 for x in xs[:3] for _ in ys]
    expected_b = [sum(1 for edge in (-1.0, 0.0, 2.5) if y >= edge) for _ in xs[:3] for y in ys]
    assert t.tolist() == expected_t
    assert b.tolist() == expected_b
    assert b[:4].tolist() == [1, 0, 2, 2]  # -0.0 >= 0.0: the upper state, as bucketize right=True


def test_cases_first_true_condition_wins_and_otherwise_is_last():
    text = """intuition order for "CartPole-v1" {
      observe x = obs[0]
      state c {small, big, huge, other} = cases {
        huge if x > 10
        big if x > 1
        small if x > -1
        other otherwise
      }
      node push {left, right} given c { default: 0.5, 0.5 }
      actions discrete { 0: push=left  1: push=right }
    }"""
    it = compile_source(text, "order.intuit")
    xs = [20.0, 10.0, 5.0, 1.0, 0.0, -1.0, -5.0]
    obs = torch.tensor([[x, 0, 0, 0] for x in xs])
    assert it.encode(obs).tolist() == [2, 1, 1, 0, 0, 3, 3]


def test_taxi_decode_matches_the_environment():
    import gymnasium as gym

    it = load(next(p for p in SHIPPED if p.stem == "taxi"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(it.env_id)
    obs = torch.arange(500)
    v = {m.name: value for m, value in kernel_values(it, obs)}
    decoded = np.stack([v[n].numpy() for n in ("row", "col", "passenger", "destination")], 1)
    expected = np.array([list(env.unwrapped.decode(i)) for i in range(500)])
    np.testing.assert_array_equal(decoded, expected)
    # [N, 1] observations are accepted as well as [N].
    assert it.encode(obs.reshape(-1, 1)).tolist() == it.encode(obs).tolist()
    # The lookup table over all 500 values is what the computed path gives.
    direct = it.kernel.encode.direct(obs, torch.float32)
    assert it.encode(obs).tolist() == direct.tolist()


# ---------------------------------------------------------------- soft states

@pytest.mark.parametrize("name", ["soft_multi", "soft_cases", "box_free"])
def test_soft_memberships_match_the_reference_and_sum_to_one(name):
    it = load(NET[name])
    assert it.soft
    obs = random_obs(it, 200, seed=5, scale=1.5)
    m = it.encode(obs)
    assert m.shape == (200, it.ir.n_evidence)
    torch.testing.assert_close(m.sum(-1), torch.ones(200, dtype=m.dtype))
    assert bool((m >= -1e-12).all())
    for i in range(len(obs)):
        sample = encode_sample(it.checked, obs[i].tolist())
        np.testing.assert_allclose(m[i].numpy(), evidence_weights(it.checked, sample), atol=1e-9)
    q = it.q(obs)
    torch.testing.assert_close(q, m @ it.table)


@pytest.mark.parametrize("kind", ["threshold", "bins", "cases"])
def test_soft_approaches_hard_as_the_temperature_goes_to_zero(kind):
    encoder = {
        "threshold": "threshold(x, 0.3)",
        "bins": "bins(x, [-0.5, 0.3, 1.0])",
        "cases": "cases { s0 if x < -0.5 or y > 1  s1 if x < 0.3 and not (y < -1)  s2 otherwise }",
    }[kind]
    names = {"threshold": "s0, s1", "bins": "s0, s1, s2, s3", "cases": "s0, s1, s2"}[kind]

    def build(softness: str) -> object:
        return compile_source(f"""intuition soft for "CartPole-v1" {{
          observe x = obs[0], y = obs[1]
          state s {{{names}}} = {encoder}{softness}
          node push {{left, right}} given s {{ default: 0.5, 0.5 }}
          actions discrete {{ 0: push=left  1: push=right }}
        }}""", "soft.intuit")

    hard = build("")
    obs = random_obs(hard, 300, seed=7, scale=1.5)
    # Keep away from the cuts, where a sigmoid is 1/2 for every temperature.
    cuts = torch.tensor([-0.5, 0.3, 1.0, -1.0], dtype=torch.float64)
    near = ((obs[:, :2, None] - cuts).abs() < 0.02).any(-1).any(-1)
    obs = obs[~near]
    index = hard.encode(obs)
    one_hot = torch.nn.functional.one_hot(index, hard.ir.n_evidence).double()
    errors = []
    for t in (0.5, 0.05, 0.005, 1e-4):
        m = build(f" softness {t}").encode(obs)
        torch.testing.assert_close(m.sum(-1), torch.ones(len(obs), dtype=m.dtype))
        errors.append(float((m - one_hot).abs().max()))
    assert errors == sorted(errors, reverse=True)
    assert errors[-1] < 1e-6


def test_soft_threshold_formula():
    it = load(NET["soft_multi"])
    obs = torch.tensor([[-0.5, 0.001], [-0.5, -0.004], [-0.5, 0.0]], dtype=torch.float64)
    parts = it.kernel.encode.states(obs, torch.float64)
    up = torch.sigmoid((obs[:, 1] - 0.0) / 0.002)
    torch.testing.assert_close(parts[0][:, 1], up)
    torch.testing.assert_close(parts[0][:, 0], 1 - up)
    # bins membership i = sigmoid((x - e_(i-1))/T) - sigmoid((x - e_i)/T)
    x = obs[:, 0]
    s = lambda e: torch.sigmoid((x - e) / 0.05)  # noqa: E731
    expected = torch.stack([1 - s(-0.8), s(-0.8) - s(-0.2), s(-0.2)], -1)
    torch.testing.assert_close(parts[1], expected)


def test_soft_cases_use_sigmoids_products_and_keep_equality_hard():
    it = load(NET["soft_cases"])
    x, v = 0.2, 0.5
    obs = torch.tensor([[x, v, 0.0, 0.0], [0.0, v, 0.0, 0.0]], dtype=torch.float64)
    parts = it.kernel.encode.states(obs, torch.float64)
    sig = lambda z: 1 / (1 + math.exp(-z))  # noqa: E731
    t = 0.3
    fast = sig((abs(v) - 1.0) / t)
    c0 = sig((-1.0 - x) / t) * (1 - fast)
    c1a = sig((x - 1.0) / t)
    c1b = fast * sig((v - 0) / t)
    c1 = c1a + c1b - c1a * c1b  # `or` of the first two; `centred` (x == 0) is hard: 0 here
    expected = [c0, (1 - c0) * (1 - c1), (1 - c0) * c1]  # states far_left, near, far_right
    np.testing.assert_allclose(parts[0][0].numpy(), expected, atol=1e-12)
    # x == 0 holds exactly in the second row: far_right takes everything the first case left.
    c0 = sig((-1.0 - 0.0) / t) * (1 - fast)
    np.testing.assert_allclose(parts[0][1].numpy(), [c0, 0.0, 1 - c0], atol=1e-12)


def test_constant_expressions_fold_like_the_front_end():
    from shire_dsl.lang import ast

    text = """intuition consts for "CartPole-v1" {
      observe x = obs[0]
      let k = select(2.5, 1, 2, 3, 4) + mod(-7, 3) + wrap(4) + max(1, 2, 3)
      state s {lo, hi} = threshold(x + k, 9.0)
      node push {left, right} given s { default: 0.5, 0.5 }
      actions discrete { 0: push=left  1: push=right }
    }"""
    it = compile_source(text, "consts.intuit")
    k = evaluate(it.checked.lets[0].expr, {})
    assert k == 3 + 2 + (4 - 2 * math.pi) + 3
    assert "l_k = " + repr(k) in it.kernel_source  # folded at compile time
    obs = torch.tensor([[9.0 - k - 1e-9, 0, 0, 0], [9.0 - k, 0, 0, 0]], dtype=torch.float64)
    assert it.encode(obs).tolist() == [0, 1]
    del ast

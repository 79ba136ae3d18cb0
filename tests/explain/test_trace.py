"""``trace`` walks the lowered IR (through the reference evaluator), not the kernel's
helpers: its values, memberships and evidence weights must still be the kernel's."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from shire_dsl.compiler.runtime import ObservationError
from shire_dsl.explain.trace import trace
from shire_dsl.guide import compile_source, load
from tests.compiler.helpers import SHIPPED, TEST_NETS, kernel_values

NET = {p.stem: p for p in TEST_NETS}
N = 300
TOL = 1e-9


def _space_obs(it, n: int, seed: int = 0) -> torch.Tensor:
    """n observations sampled from the env's observation space (bounds clipped to +-10,
    where CartPole's unbounded velocities would otherwise be drawn up to 3e38)."""
    env = it.checked.env
    rng = np.random.default_rng(seed)
    if env.obs_kind == "discrete":
        return torch.as_tensor(rng.integers(0, env.obs_n, n))
    try:
        import gymnasium as gym

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            space = gym.make(env.env_id).observation_space
        low, high = (np.clip(np.asarray(b, dtype=np.float64), -10, 10) for b in (space.low, space.high))
    except Exception:  # the env cannot be made here (Box2D or MuJoCo missing): +-10
        low, high = np.full(env.obs_n, -10.0), np.full(env.obs_n, 10.0)
    return torch.as_tensor(rng.uniform(low, high, (n, env.obs_n)))


def _close(a: float, b: float) -> bool:
    return a == b or abs(a - b) <= TOL or (math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_trace_values_memberships_and_evidence_equal_the_kernels(path):
    it = load(path)
    ir = it.ir
    obs = _space_obs(it, N, seed=len(path.stem))
    dt = torch.float64
    batch = obs if obs.dim() == 1 else obs.to(dt)
    evidence = it.encode(batch, dt)
    parts = it.kernel.encode.states(batch, dt)
    pairs = [(m, val) for m, val in kernel_values(it, batch, dt) if m.kind != "input"]
    shown = [(m.kind, m.name) for m, _ in pairs]
    label_index = {ir.evidence_label(e): e for e in range(ir.n_evidence)}
    for i, row in enumerate(obs):
        t = trace(it, int(row) if row.dim() == 0 else row.tolist())
        assert [(kind, name) for kind, name, _ in t.values] == shown
        for (_kind, name, got), (_, val) in zip(t.values, pairs, strict=True):
            want = float(val[i]) if isinstance(val, torch.Tensor) else float(val)
            assert _close(float(got), want), (path.stem, i, name, got, want)

        for s, part, st in zip(ir.states, parts, t.states, strict=True):
            if part.dim() == 1:
                want_m = [0.0] * len(s.states)
                want_m[int(part[i])] = 1.0
            else:
                want_m = part[i].tolist()
            got_m = list(st.memberships.values())
            assert all(_close(a, b) for a, b in zip(got_m, want_m, strict=True)), (path.stem, i, s.name)

        if evidence.dim() == 1:
            want_w = [0.0] * ir.n_evidence
            want_w[int(evidence[i])] = 1.0
        else:
            want_w = evidence[i].tolist()
        got_w = [0.0] * ir.n_evidence
        for label, w in t.evidence:
            got_w[label_index[label]] = w
        assert all(abs(a - b) <= TOL for a, b in zip(got_w, want_w, strict=True)), (path.stem, i)

        q = (torch.tensor(want_w, dtype=dt) @ it.table).tolist()
        assert all(abs(a - b) <= TOL for a, b in zip(t.q.values(), q, strict=True))


@pytest.mark.parametrize("name", sorted(n for n in NET if n.startswith("soft")))
def test_soft_test_nets_trace_like_the_kernel(name):
    it = load(NET[name])
    obs = _space_obs(it, 50, seed=1)
    m = it.encode(obs if obs.dim() == 1 else obs.to(torch.float64), torch.float64)
    for i, row in enumerate(obs):
        t = trace(it, int(row) if row.dim() == 0 else row.tolist())
        got = dict(t.evidence)
        for e in range(it.ir.n_evidence):
            want = float(m[i, e]) if m.dim() == 2 else float(int(m[i]) == e)
            assert abs(got.get(it.ir.evidence_label(e), 0.0) - want) <= TOL


def test_trace_raises_the_kernels_error_for_nan_observations_and_values():
    it = load(SHIPPED[0])
    with pytest.raises(ObservationError, match="NaN"):
        trace(it, [0.0, 0.0, math.nan, 0.0])
    guarded = load(NET["guarded"])
    with pytest.raises(ObservationError, match="let 'root' is NaN"):
        trace(guarded, [-1.0, 0.0, 0.5, 0.0])


def test_trace_of_an_inf_state_input_names_the_state():
    src = """intuition inf_input for "CartPole-v1" {
  observe x = obs[0]
  state s {lo, hi} = threshold(exp(x), 1.0)
  node push {left, right} given s {
    lo: 0.8, 0.2
    hi: 0.2, 0.8
  }
  actions discrete {
    0: push=left
    1: push=right
  }
}
"""
    it = compile_source(src)
    assert trace(it, [0.0, 0.0, 0.0, 0.0]).states[0].chosen == "hi"
    with pytest.raises(ObservationError, match="inf") as info:
        trace(it, [1000.0, 0.0, 0.0, 0.0])
    assert info.value.component == "s"

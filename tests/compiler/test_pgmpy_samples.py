"""pgmpy per sample, as the overhead benchmark queries it, against the kernel's q in float64:
hard states as evidence, soft states' memberships as pgmpy's virtual evidence. Every shipped
file and every control, so that Table II compares like for like on soft files too."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from shire_dsl import registry
from shire_dsl.bench.overhead import pgmpy_inference, pgmpy_q
from shire_dsl.guide import load
from shire_dsl.io.bif import sample_evidence
from tests.compiler.helpers import ROOT, SHIPPED, TEST_NETS, env_observations, random_obs

CONTROLS = sorted((ROOT / "benchmarks" / "controls").glob("*.intuit"))
SOFT_NETS = [p for p in TEST_NETS if p.stem in ("soft_multi", "soft_cases", "box_free")]


def _observations(it) -> torch.Tensor:
    """150 observations of a random policy's rollouts (what the benchmark times) and 150
    drawn wider, so that states a random policy seldom reaches are asked too."""
    rolled = torch.as_tensor(env_observations(it.env_id, 150, seed=0))
    drawn = random_obs(it, 150, seed=1)
    if it.checked.env.obs_kind == "discrete":
        return torch.cat([rolled.long(), drawn])
    return torch.cat([rolled.double(), drawn])


def test_every_shipped_file_is_asked():
    assert {p.name for p in SHIPPED} == set(registry.shipped())
    assert CONTROLS and any(load(p).soft for p in SHIPPED)


@pytest.mark.parametrize("path", SHIPPED + CONTROLS + SOFT_NETS, ids=lambda p: p.stem)
def test_pgmpy_per_sample_equals_the_kernel(path):
    it = load(path)
    obs = _observations(it)
    inference = pgmpy_inference(it)
    theirs = np.stack([pgmpy_q(it, inference, row) for row in obs.numpy()])
    ours = it.q(obs, torch.float64).numpy()
    np.testing.assert_allclose(theirs, ours, atol=1e-9, rtol=0)


def test_soft_states_become_virtual_evidence_and_hard_ones_stay_hard():
    it = load(ROOT / "intuitions" / "lunarlander_lander.intuit")
    ir = it.ir
    members = [[0.0] * len(s.states) for s in ir.states]
    for m in members:
        m[-1] = 1.0
    turn = [s.name for s in ir.states].index("turn")
    members[turn] = [0.2, 0.3, 0.5]
    hard, virtual = sample_evidence(ir, members)
    soft_names = {s.name for s in ir.states if s.softness is not None}
    assert set(hard) == {s.name for s in ir.states} - soft_names
    assert all(hard[s.name] == s.states[-1] for s in ir.states if s.name in hard)
    assert {cpd.variables[0] for cpd in virtual} == soft_names
    cpd = next(c for c in virtual if c.variables[0] == "turn")
    np.testing.assert_allclose(cpd.values, [0.2, 0.3, 0.5])


def test_soft_evidence_is_the_mixture_not_the_likeliest_state():
    """On a sample between two soft states, pgmpy's answer is the memberships' mixture of
    the table's rows (the kernel's), not the row of the likeliest state (argmax evidence)."""
    it = load(ROOT / "intuitions" / "lunarlander_lander.intuit")
    inference = pgmpy_inference(it)
    obs = _observations(it)
    q = it.q(obs, torch.float64).numpy()
    hard_rows = it.table.double().numpy()[it.encode(obs.float()).argmax(-1).numpy()]
    differ = np.abs(q - hard_rows).max(-1) > 1e-3
    assert differ.any()
    row = obs.numpy()[int(np.argmax(differ))]
    np.testing.assert_allclose(pgmpy_q(it, inference, row), q[int(np.argmax(differ))],
                               atol=1e-9, rtol=0)

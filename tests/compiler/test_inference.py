"""Exact inference: the compiled table against pgmpy's VariableElimination, entry by entry."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shire_dsl.compiler import infer
from shire_dsl.compiler.lower import lower
from shire_dsl.compiler.reference import encode_sample, evidence_weights
from shire_dsl.guide import compile_source, load
from shire_dsl.io.bif import pgmpy_table, to_pgmpy
from shire_dsl.lang import check_file
from tests.compiler.helpers import SHIPPED, TEST_NETS, random_obs
from tests.profiles import examples

SMALL_NETS = [p for p in TEST_NETS if p.stem != "functions"]  # that one has 331776 rows


@pytest.mark.parametrize("path", SHIPPED + SMALL_NETS, ids=lambda p: p.stem)
def test_table_matches_pgmpy(path):
    ir = lower(check_file(path))
    ours = infer.exact_table(ir)
    theirs = pgmpy_table(ir)
    assert ours.shape == (ir.n_evidence, ir.n_configs)
    np.testing.assert_allclose(ours, theirs, atol=1e-6, rtol=0)
    np.testing.assert_allclose(ours.sum(1), 1.0, atol=1e-12)


def test_pgmpy_model_is_valid_and_has_uniform_evidence_priors():
    ir = lower(check_file(SHIPPED[0]))
    model = to_pgmpy(ir)
    assert model.check_model()
    for s in ir.states:
        cpd = model.get_cpds(s.name)
        np.testing.assert_allclose(cpd.values, 1 / len(s.states))


def test_hidden_child_of_action_node_does_not_change_q():
    path = next(p for p in TEST_NETS if p.stem == "hidden_chain")
    ir = lower(check_file(path))
    table = infer.exact_table(ir)
    # q(push | lean, spin) by hand: sum over danger of P(danger | lean, spin) P(push | danger, lean).
    danger = {("left", "ccw"): 0.9, ("right", "cw"): 0.9}
    push_right = {("low", "left"): 0.4, ("low", "right"): 0.6, ("high", "left"): 0.05,
                  ("high", "right"): 0.95}
    for e in range(ir.n_evidence):
        lean_i, spin_i = ir.evidence_digits(e)
        lean, spin = ("left", "right")[lean_i], ("ccw", "still", "cw")[spin_i]
        high = danger.get((lean, spin), 0.3)
        right = (1 - high) * push_right[("low", lean)] + high * push_right[("high", lean)]
        np.testing.assert_allclose(table[e], [1 - right, right], atol=1e-12)


def test_no_states_gives_the_prior():
    it = load(next(p for p in TEST_NETS if p.stem == "no_states"))
    assert it.table.shape == (1, 2)
    q = it.q(torch.zeros(5, 4))
    torch.testing.assert_close(q, torch.tensor([[0.25, 0.75]] * 5))


# ---------------------------------------------------------------- random nets

@st.composite
def random_nets(draw):
    """Random .intuit text: 1-3 abstract states (2-4 states each), then nodes forming a random
    DAG over the states and earlier nodes (8 variables at most), some of them action nodes,
    the rest hidden (above, between or below the action nodes)."""
    n_states = draw(st.integers(1, 3))
    n_nodes = draw(st.integers(1, 8 - n_states))
    lines = ['intuition rnd for "CartPole-v1" {',
             "  observe a = obs[0], b = obs[1], c = obs[2], d = obs[3]"]
    variables: list[tuple[str, int]] = []
    inputs = ["a", "b", "c", "d"]
    evidence = 1
    for i in range(n_states):
        k = draw(st.integers(2, 4 if evidence <= 6 else 2))
        evidence *= k
        names = ", ".join(f"e{i}s{j}" for j in range(k))
        x = inputs[i]
        if k == 2 and draw(st.booleans()):
            enc = f"threshold({x}, 0.0)"
        else:
            edges = ", ".join(f"{-1.0 + 2.0 * (j + 1) / k:.3f}" for j in range(k - 1))
            enc = f"bins({x}, [{edges}])"
        soft = " softness 0.1" if draw(st.integers(0, 3)) == 0 else ""
        lines.append(f"  state e{i} {{{names}}} = {enc}{soft}")
        variables.append((f"e{i}", k))
    node_cards = []
    for i in range(n_nodes):
        k = draw(st.integers(2, 4))
        candidates = variables[:]  # states and earlier nodes
        parents = draw(st.lists(st.sampled_from(candidates), max_size=3, unique=True))
        if i == 0 and not parents:
            parents = [variables[0]]  # keep every state in play through the first node
        names = ", ".join(f"n{i}s{j}" for j in range(k))
        given = f" given {', '.join(p for p, _ in parents)}" if parents else ""
        lines.append(f"  node n{i} {{{names}}}{given} {{")
        combos = [[]]
        for _, pk in parents:
            combos = [[*c, j] for c in combos for j in range(pk)]
        use_default = draw(st.booleans()) and len(combos) > 1
        listed = combos[: len(combos) // 2] if use_default else combos
        for combo in listed:
            weights = draw(st.lists(st.integers(0, 5), min_size=k, max_size=k).filter(sum))
            total = sum(weights)
            probs = ", ".join(f"{w}/{total}" for w in weights)
            if parents:
                key = "(" + ", ".join(f"{p}s{j}" for (p, _), j in zip(parents, combo, strict=True)) + ")"
                lines.append(f"    {key}: {probs}")
            else:
                lines.append(f"    default: {probs}")
        if use_default:
            lines.append(f"    default: {', '.join(['1/' + str(k)] * k)}")
        lines.append("  }")
        variables.append((f"n{i}", k))
        node_cards.append(k)
    n_action = draw(st.integers(1, min(2, n_nodes)))
    action = sorted(draw(st.lists(st.integers(0, n_nodes - 1), min_size=n_action,
                                  max_size=n_action, unique=True)))
    first = action[0]
    lines.append("  actions discrete {")
    lines.append(f"    0: n{first}=n{first}s0")
    lines.append("    1: " + ", ".join(f"n{a}=n{a}s{node_cards[a] - 1}" for a in action))
    lines.append("  }")
    lines.append("}")
    return "\n".join(lines) + "\n"


@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_nets())
def test_random_nets_match_pgmpy_and_the_kernel_uses_the_table(text):
    it = compile_source(text, "rnd.intuit")
    ir = it.ir
    ours = it.table.numpy()
    np.testing.assert_allclose(ours, pgmpy_table(ir), atol=1e-6, rtol=0)
    # The kernel's q is the table row of each sample's evidence (or the mixture of rows).
    obs = random_obs(it, 16, seed=1, scale=1.0)
    q = it.q(obs).numpy()
    for i in range(len(obs)):
        sample = encode_sample(it.checked, obs[i].tolist())
        expected = np.asarray(evidence_weights(it.checked, sample)) @ ours
        np.testing.assert_allclose(q[i], expected, atol=1e-9)

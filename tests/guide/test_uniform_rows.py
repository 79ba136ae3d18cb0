"""A row with no opinion (every state of a node at 1/S) pulls on nothing, for any S: zero
loss and zero gradient in every hinge form, hard or soft, weighted or not; and a training
with an all-uniform file is the vanilla training, bit for bit."""

from __future__ import annotations

import pytest
import torch

from shire_dsl.guide import compile_source
from shire_dsl.guide.loss import LossConstants, LossSpec, autograd_loss_function
from shire_dsl.guide.loss_grad import loss_function
from shire_dsl.guide.policy_output import CategoricalOutput
from shire_dsl.ppo import resolve_config, train


def _uniform(n: int, env: str = "Acrobot-v1", margin: float = 0.8, soft: bool = False) -> str:
    """A one-node file whose rows are all uniform over the node's n states (n env actions
    of ``env``); ``soft``: its state is a sigmoid membership, so q mixes the rows."""
    states = ", ".join(f"a{i}" for i in range(n))
    row = ", ".join([f"1 / {n}"] * n)
    actions = "  ".join(f"{i}: act=a{i}" for i in range(n))
    softness = " softness 0.5" if soft else ""
    observe = ("observe (x, col, passenger, goal) = decode(obs, [5, 5, 5, 4])"
               if env == "Taxi-v4" else "observe x = obs[0]")
    return f"""intuition flat for "{env}" {{
      {observe}
      state side {{low, high}} = threshold(x, 0.0){softness}
      node act {{{states}}} given side {{ low: {row}  high: {row} }}
      actions discrete {{ {actions} }}
      loss hinge margin {margin} weight act 2.5 coef 0.1
    }}"""


CASES = [  # (states, env with that many actions, margin: < 1 clips, >= 1 the affine form)
    (3, "Acrobot-v1", 0.8), (3, "Acrobot-v1", 1.0), (6, "Taxi-v4", 0.8), (6, "Taxi-v4", 1.5),
]


@pytest.mark.parametrize("soft", [False, True])
@pytest.mark.parametrize("n, env, margin", CASES)
def test_a_uniform_multi_state_row_gives_zero_loss_and_zero_gradient(n, env, margin, soft):
    if soft and env == "Taxi-v4":
        pytest.skip("Taxi's observation is Discrete: no soft threshold on it")
    it = compile_source(_uniform(n, env, margin, soft), "flat.intuit")
    obs = (torch.arange(64) % 500 if env == "Taxi-v4"
           else torch.randn(64, 6, generator=torch.Generator().manual_seed(0)))
    for dtype in (torch.float32, torch.float64):
        rows = it.prepare(obs, dtype)
        for fused in (False, True):
            logits = torch.randn(64, n, dtype=dtype, generator=torch.Generator().manual_seed(1))
            logits.requires_grad_(True)
            log_probs = torch.log_softmax(logits, -1)
            out = CategoricalOutput(log_probs, log_probs.exp())
            loss = (loss_function(it.spec, it.constants, fused) if fused
                    else autograd_loss_function(it.spec, it.constants))(rows, out)
            loss.backward()
            assert float(loss.detach()) == 0.0, (dtype, fused)
            assert float(logits.grad.abs().max()) == 0.0, (dtype, fused)


@pytest.mark.parametrize("sizes", [(3,), (5,), (6,), (7,), (2, 3), (3, 4), (2, 2, 6)])
@pytest.mark.parametrize("margin", [0.5, 1.0])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_every_hinge_column_of_a_uniform_row_is_zero(sizes, margin, dtype):
    n_configs = torch.tensor(sizes).prod().item()
    spec = LossSpec(env_id="test", discrete_actions=True, n_actions=n_configs, node_sizes=sizes,
                    action_configs=tuple(range(n_configs)), box_dims=(), kind="hinge",
                    margin=margin, node_weights=tuple(0.5 + k for k in range(len(sizes))))
    uniform = torch.full((1, n_configs), 1.0 / n_configs, dtype=torch.float64)
    k = LossConstants(spec, uniform, torch.device("cpu"), dtype)
    assert torch.equal(k.row_table[:, :spec.loss_columns], torch.zeros(1, spec.loss_columns,
                                                                     dtype=dtype))
    # One state off uniform by more than rounding does lean (and so pulls).
    q = uniform.clone()
    q[0, 0] += 1e-3
    q[0, 1] -= 1e-3
    assert k.lean(q.to(dtype)).abs().max() > 1e-4


def test_cross_entropy_pulls_a_uniform_row_towards_the_uniform_policy():
    spec = LossSpec(env_id="test", discrete_actions=True, n_actions=3, node_sizes=(3,),
                    action_configs=(0, 1, 2), box_dims=(), kind="cross_entropy", margin=1.0,
                    node_weights=(1.0,))
    k = LossConstants(spec, torch.full((1, 3), 1 / 3, dtype=torch.float64),
                      torch.device("cpu"), torch.float64)
    loss = autograd_loss_function(spec, lambda d, t: k)
    grads = []
    for logits in ([0.0, 0.0, 0.0], [2.0, 0.0, -1.0]):
        leaf = torch.tensor([logits], dtype=torch.float64, requires_grad=True)
        log_probs = torch.log_softmax(leaf, -1)
        loss(k.row_table, CategoricalOutput(log_probs, log_probs.exp())).backward()
        grads.append(leaf.grad[0])
    assert grads[0].abs().max() < 1e-15  # at the uniform policy: nothing to pull
    assert grads[1][0] > 0 > grads[1][2]  # elsewhere: down the favoured logit, up the other


def test_a_uniform_three_state_file_trains_exactly_as_vanilla():
    # A constant pull (trust off): nothing but the hinge decides what a uniform row pulls on
    # (the default trust would also spend steps measuring the file first).
    cfg = resolve_config("Acrobot-v1", overrides=dict(total_steps=1536, num_steps=512,
                                                      batch_size=128, final_eval_episodes=0,
                                                      intuition_trust="off"))
    vanilla = train(cfg)
    flat = train(cfg, aux=compile_source(_uniform(3), "flat.intuit"))
    for key in ("policy_loss", "value_loss", "entropy", "approx_kl", "ep_return_mean"):
        assert [r[key] for r in flat.metrics] == [r[key] for r in vanilla.metrics], key
    assert all(r["intuition_loss"] == 0.0 for r in flat.metrics)
    assert torch.equal(torch.nn.utils.parameters_to_vector(vanilla.policy.parameters()),
                       torch.nn.utils.parameters_to_vector(flat.policy.parameters()))

"""The guide interface and its mechanisms: the logit prior, the roll-in, shaping, and the
greedy check that judges them (short real trainings on CartPole)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from shire_dsl.guide import load
from shire_dsl.guide.mechanism import Guide, Mechanism
from shire_dsl.guide.mechanisms import build_guide, guide_text, resolve_parts
from shire_dsl.guide.prior import LogitPrior
from shire_dsl.ppo.algorithm import PPO
from shire_dsl.ppo.config import ConfigError
from shire_dsl.ppo.config_sources import resolve_config
from shire_dsl.ppo.run import run_guide, train


@pytest.fixture(scope="module")
def angvel():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    return load(root / "intuitions" / "cartpole_angvel.intuit")


@pytest.fixture(scope="module")
def halfwrong():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    return load(root / "benchmarks" / "controls" / "cartpole_angvel_halfwrong.intuit")


def _obs(n=64, seed=0):
    rng = np.random.default_rng(seed)
    return torch.as_tensor(rng.uniform(-0.2, 0.2, size=(n, 4)).astype(np.float32))


def test_the_prior_is_beta_log_of_the_floored_action_distribution(angvel):
    from shire_dsl.guide import preference

    prior = LogitPrior(angvel, {"beta": 2.0, "floor": 0.2})
    obs = _obs()
    k = angvel.constants(torch.device("cpu"), torch.float64)
    qa = preference.action_probs(angvel.q(obs, torch.float64), k.config_to_action)
    want = 2.0 * torch.log(0.8 * qa + 0.2 / 2)
    assert torch.allclose(prior.logit_bias(obs).double(), want, atol=1e-6)
    # with a zero network the greedy action is the intuition's preferred one
    assert torch.equal(prior.logit_bias(obs).argmax(-1), angvel.preferred_action(obs))


def test_the_floor_bounds_the_bias(angvel):
    prior = LogitPrior(angvel, {"beta": 1.0, "floor": 0.1})
    b = prior.logit_bias(_obs(256))
    assert float((b.max(-1).values - b.min(-1).values).max()) <= math.log(0.95 / 0.05) + 1e-5


@pytest.mark.parametrize("text", ["prior beta 0", "prior floor 0", "rollin share 1",
                                  "shaping lambda 2", "prior + prior", "nonsense"])
def test_bad_guide_text_is_a_config_error_naming_the_key(text):
    with pytest.raises(ConfigError, match="guide"):
        resolve_config("CartPole-v1", overrides={"guide": text})


def test_guide_text_is_canonical_and_the_file_or_default_applies(angvel):
    cfg = resolve_config("CartPole-v1", overrides={"guide": "rollin + prior beta 2"})
    assert cfg.guide == "prior beta 2 floor 0.1 + rollin share 0.3 continue 0.97"
    assert guide_text(None, angvel) == "hinge"  # the file names none: the default
    assert [k for k, _ in resolve_parts(cfg.guide)] == ["prior", "rollin"]


def test_one_mechanism_acts_for_the_student():
    class Taker(Mechanism):
        kind = "taker"

        def take_over(self, raw_obs, starts):
            return None

    with pytest.raises(ValueError, match="at most one"):
        Guide([Taker(None, {}), Taker(None, {})])


def _config(**over):
    base = dict(total_steps=2048, final_eval_episodes=0, checkpoint_every=0, greedy_every=0)
    return resolve_config("CartPole-v1", overrides={**base, **over})


def test_the_prior_acts_in_the_rollout_the_old_logprobs_and_the_loss(angvel):
    cfg, guide = run_guide(_config(guide="prior beta 1 floor 0.1"), angvel)
    ppo = PPO(cfg, guide)
    try:
        batch = ppo.compute_advantages(ppo.collect_rollout())
        bias = guide.logit_bias(batch["raw_obs"])
        want = torch.log_softmax(ppo.policy.actor(batch["obs"]) + bias, -1)
        got = want.gather(-1, batch["actions"].unsqueeze(-1)).squeeze(-1)
        assert torch.allclose(batch["logprobs"], got, atol=1e-6)
        assert torch.equal(batch["bias"], bias)
        # the untrained network is near zero: the rollout follows the prior mostly
        follows = (batch["actions"] == angvel.preferred_action(batch["raw_obs"])).float().mean()
        assert float(follows) > 0.65
    finally:
        ppo.envs.close()


def test_the_fused_and_autograd_updates_agree_with_the_prior(angvel):
    outs = []
    for fused in (True, False):
        cfg, guide = run_guide(_config(guide="prior beta 1 floor 0.1", fused_update=fused,
                                       total_steps=512), angvel)
        ppo = PPO(cfg, guide)
        try:
            ppo.iterate()
            outs.append(ppo.flat_param.clone())
        finally:
            ppo.envs.close()
    assert torch.allclose(outs[0], outs[1], atol=1e-6)


def test_the_rollin_steps_leave_the_batch_and_the_training_return(angvel):
    cfg, guide = run_guide(_config(guide="rollin share 0.9 continue 0.9"), angvel)
    ppo = PPO(cfg, guide)
    try:
        from shire_dsl.guide.mechanism import StartContext

        guide.start(StartContext(0, 2048, "CartPole-v1", {}, 0.98, 500.0))
        for _ in range(4):
            row = ppo.iterate()
        assert 0.2 < row["rollin_share"] < 0.95
        student = ppo.student.reshape(-1)
        batch = ppo.compute_advantages(ppo.collect_rollout())
        assert batch["obs"].shape[0] == int(ppo.student.sum()) < cfg.rollout_size
        assert not student.all()
    finally:
        ppo.envs.close()


def test_shaping_values_rows_by_the_intuitions_return_and_lambda_rises(angvel):
    parts = resolve_parts("shaping lambda 0.5 rise 1000")
    guide = build_guide(parts, angvel)
    from shire_dsl.guide.mechanism import StartContext

    steps = guide.start(StartContext(3, 10_000, "CartPole-v1", {}, 0.98, 500.0))
    shaping = guide.mechanisms[0]
    assert steps >= 10 * 400  # the right file balances: its episodes are long, and counted
    assert shaping.h.max() > 10  # a discounted return of many +1 steps
    obs = _obs(8).numpy()
    r = np.ones(8, np.float32)
    term = np.zeros(8, bool)
    term[0] = True
    shaped = guide.reward(r, obs, term, term, step=0)
    assert shaped[0] == 1.0 and (shaped[1:] > 1.0).all()  # no value at a true terminal
    assert guide.discount(0) == 0.5 and guide.discount(500) == 0.75 and guide.discount(10**6) == 1
    assert np.array_equal(guide.reward(r, obs, term, term, step=1000), r)


def test_the_greedy_check_counts_nothing_and_keeps_the_best(angvel, tmp_path):
    out = train(_config(guide="prior beta 1 floor 0.1", greedy_every=256, total_steps=1024,
                        stop_on_solve=True, solve_stop="greedy"), angvel, run_dir=tmp_path / "r")
    r = out.result
    assert r["greedy_solved"] and r["greedy_steps_to_solve"] == 256  # the right prior, at once
    assert r["total_steps"] == 256  # the check's episodes are not training steps
    assert r["greedy_eval_steps"] >= 100 * 500
    assert (tmp_path / "r" / "best.pt").exists()
    assert r["guide"] == "prior beta 1 floor 0.1"


def test_a_vanilla_run_is_unchanged_by_the_greedy_check():
    a = train(_config(total_steps=4096, greedy_every=0))
    b = train(_config(total_steps=4096, greedy_every=512))
    assert [m["ep_return_mean"] for m in a.metrics] == [m["ep_return_mean"] for m in b.metrics]
    assert b.result["greedy_checks"] == 8


def test_the_overrule_share_is_logged_on_a_halfwrong_file(halfwrong):
    out = train(_config(guide="prior beta 1 floor 0.3", total_steps=1024), halfwrong)
    vals = [m["prior_overruled"] for m in out.metrics]
    assert all(v is None or 0.0 <= v <= 1.0 for v in vals) and any(v is not None for v in vals)


def test_every_guide_kind_of_the_language_has_its_mechanism():
    from shire_dsl.guide.mechanisms import mechanism_classes
    from shire_dsl.lang.model import GUIDE_KINDS, GUIDE_OFF

    classes = mechanism_classes()
    assert set(classes) == set(GUIDE_KINDS) - {GUIDE_OFF}
    assert all(cls.kind == kind for kind, cls in classes.items())


@pytest.mark.parametrize(("stop", "trigger", "greedy", "ends"), [
    ("both", True, True, True), ("both", True, False, False), ("both", False, True, False),
    ("greedy", False, True, True), ("greedy", True, False, False),
    ("trigger", True, False, True), ("trigger", False, True, False),
    ("both", True, None, True), ("greedy", True, None, True), ("greedy", False, None, False),
])
def test_which_solves_end_a_run(stop, trigger, greedy, ends):
    from shire_dsl.ppo.solve import stops_at_solve

    assert stops_at_solve(stop, trigger, greedy) is ends


def test_the_guide_prints_as_the_language_does(angvel):
    guide = build_guide(resolve_parts("rollin + prior beta 2"), angvel)
    assert guide.text == "prior beta 2 floor 0.1 + rollin share 0.3 continue 0.97"

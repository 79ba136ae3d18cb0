"""trust returns: the probe (the intuition as a policy, its steps counted), the gate on λ, and
the run around them."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import shire_dsl
from shire_dsl.guide.episode import run_episode
from shire_dsl.guide.kinds import make_trust
from shire_dsl.guide.probe import ProbeSettings, Teacher, probe, probe_seed
from shire_dsl.guide.returns import MIN_FACTOR, ReturnsTrust
from shire_dsl.guide.trust import TrustSettings
from shire_dsl.io import runlog
from shire_dsl.lang.model import TRUST_KINDS

ROOT = Path(__file__).resolve().parents[2]
RIGHT = ROOT / "intuitions" / "cartpole_angvel.intuit"
SWAPPED = ROOT / "benchmarks" / "controls" / "cartpole_angvel_swapped.intuit"


def _labels(it):
    return tuple(it.ir.evidence_label(e) for e in range(it.ir.n_evidence))


def test_grammar_spells_the_one_list_of_trust_kinds():
    grammar = (ROOT / "shire_dsl" / "lang" / "grammar.lark").read_text()
    words = re.search(r"^TRUST_KIND:(.*)$", grammar, re.M).group(1)
    assert tuple(re.findall(r'"(\w+)"', words)) == TRUST_KINDS


def test_probe_of_a_right_intuition_counts_its_steps_and_is_useful():
    it = shire_dsl.load(RIGHT)
    p = probe(it, 123, labels=_labels(it))
    assert p.teacher.returns == (500.0,) * len(p.teacher.returns)  # it balances every time
    assert p.random.mean < 60 and p.useful()
    assert p.steps == 500 * len(p.teacher.returns) + sum(int(r) for r in p.random.returns)
    again = probe(it, 123, labels=_labels(it))
    assert again.as_dict() == p.as_dict()  # seeded: the same episodes


def test_probe_of_an_all_wrong_intuition_is_not_useful():
    it = shire_dsl.load(SWAPPED)
    p = probe(it, 7)
    assert p.teacher.mean < p.random.mean and not p.useful()


def test_rollout_measures_with_the_probes_teacher():
    it = shire_dsl.load(RIGHT)
    import gymnasium as gym

    from shire_dsl.explain import rollout_intuition

    res = rollout_intuition(it, episodes=3, seed=40)
    env = gym.make("CartPole-v1")
    teacher = Teacher(it, env.action_space)
    ours = tuple(run_episode(env, teacher.act, 40 + i).total for i in range(3))
    assert res.intuition_returns == ours


def test_a_dropped_row_acts_at_random_and_visits_are_counted():
    it = shire_dsl.load(RIGHT)
    import gymnasium as gym

    env = gym.make("CartPole-v1")
    keep = Teacher(it, env.action_space)
    drop = Teacher(it, env.action_space, drop=(0, 1), rng=np.random.default_rng(1))
    obs, _ = env.reset(seed=0)
    acts = {drop.act(obs) for _ in range(40)}
    assert acts == {0, 1}  # no opinion anywhere: both actions
    assert {keep.act(obs) for _ in range(5)} == {keep.act(obs)}
    assert drop.visits.sum() == 40


def test_probe_seeds_differ_between_neighbouring_runs():
    assert abs(probe_seed(100) - probe_seed(101)) > 1000
    assert probe_seed(5) == probe_seed(5) and 0 <= probe_seed(5) < 2**31


def _trust(it, **kw) -> ReturnsTrust:
    return make_trust(it, TrustSettings(kind="returns", **kw))


def test_gate_pulls_until_the_student_reaches_the_intuition():
    it = shire_dsl.load(RIGHT)
    t = _trust(it)
    steps = t.measure(123, 50_000)
    assert steps == t.probe.steps > 0
    assert t.gate(0, None) == 1.0 and t.gate(1000, 200.0) == 1.0
    assert t.gate(2000, 500.0) == 0.0
    assert t.state.withdrawn["reason"] == "reached the intuition's return"
    assert t.gate(3000, 10.0) == 0.0  # withdrawn for good
    assert t.values().tolist() == [0.0, 0.0]


def test_no_pull_for_an_intuition_no_better_than_random():
    it = shire_dsl.load(SWAPPED)
    t = _trust(it)
    t.measure(7, 50_000)
    assert t.gate(0, None) == 0.0 and t.state.withdrawn["reason"] == "no better than random"


def test_patience_halves_a_pull_that_stopped_paying():
    it = shire_dsl.load(RIGHT)
    t = _trust(it, patience=0.1)
    t.measure(123, 10_000)  # patience: 1000 steps
    assert t.gate(0, 50.0) == 1.0
    assert t.gate(900, 51.0) == 1.0  # no progress yet, within patience
    assert t.gate(1000, 51.0) == 0.5
    assert t.gate(1500, 200.0) == 0.5  # progress: a new best, the clock restarts
    factors = [t.gate(s, 200.0) for s in (2500, 3500, 4500)]
    assert factors == [0.25, 0.125, 0.0] and MIN_FACTOR > 0.0625
    assert t.state.withdrawn["reason"] == "stopped paying (patience)"


def test_state_round_trips_without_measuring_again():
    it = shire_dsl.load(RIGHT)
    t = _trust(it, patience=0.1)
    t.measure(123, 10_000)
    t.gate(0, 50.0)
    u = _trust(it, patience=0.1)
    u.load_state_dict(t.state_dict())
    assert u.measured and u.probe.as_dict() == t.probe.as_dict()
    assert u.state == t.state and u.patience_steps == t.patience_steps
    with pytest.raises(ValueError, match="not 'returns'"):
        u.load_state_dict({"kind": "gated"})


def test_a_run_counts_the_probe_in_its_steps_and_budget(tmp_path):
    from shire_dsl.ppo import PPOConfig, train

    cfg = PPOConfig(env_id="CartPole-v1", total_steps=2048, seed=3, intuition=str(RIGHT),
                    num_envs=4, num_steps=64, batch_size=64, intuition_trust="returns",
                    final_eval_episodes=0)
    out = train(cfg, shire_dsl.load(RIGHT), run_dir=tmp_path / "run")
    res = runlog.read_json(tmp_path / "run" / runlog.RESULT_FILE)
    probe_steps = res["intuition_trust"]["probe"]["steps"]
    assert probe_steps > 0
    assert res["total_steps"] == probe_steps + res["updates"] * cfg.rollout_size <= cfg.steps_run
    first = out.metrics[0]
    assert first["steps"] == probe_steps + cfg.rollout_size
    assert first["intuition_return"] == 500.0 and first["random_return"] < 60
    assert out.config.intuition_trust == "returns"


def test_an_all_wrong_intuition_trains_exactly_as_vanilla(tmp_path):
    from shire_dsl.ppo import PPOConfig, train

    base = dict(env_id="CartPole-v1", total_steps=1536, seed=5, num_envs=4, num_steps=64,
                batch_size=64, final_eval_episodes=0)
    vanilla = train(PPOConfig(**base))
    wrong = train(PPOConfig(**base, intuition=str(SWAPPED), intuition_trust="returns"),
                  shire_dsl.load(SWAPPED))
    keys = ("policy_loss", "value_loss", "entropy", "approx_kl", "ep_return_mean")
    n = len(wrong.metrics)  # the probe's steps came out of the budget
    assert n >= 1 and all(r["intuition_coef"] == 0.0 for r in wrong.metrics)
    assert [[r[k] for k in keys] for r in wrong.metrics] == \
        [[r[k] for k in keys] for r in vanilla.metrics[:n]]


def test_sb3_counts_the_probe_in_num_timesteps():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from shire_dsl.sb3 import IntuitionCallback, IntuitionPolicy

    model = PPO(IntuitionPolicy, "CartPole-v1", n_steps=64, seed=3,
                policy_kwargs={"intuition": str(RIGHT)})
    cb = IntuitionCallback(trust="returns")
    model.learn(1200, callback=cb)  # the budget counts the probe's steps
    steps = cb.trust.report()["probe"]["steps"]
    trained = model.num_timesteps - steps
    assert 0 < steps < 1200 and trained % 64 == 0 and trained > 0
    assert model.num_timesteps - 64 < 1200 <= model.num_timesteps


def test_probe_settings_stop_early_when_decided():
    it = shire_dsl.load(RIGHT)
    p = probe(it, 9, ProbeSettings(min_episodes=2, max_episodes=10))
    assert len(p.teacher.returns) == 2  # 500 against about 20, twice: decided


HALFWRONG = ROOT / "benchmarks" / "controls" / "cartpole_angvel_halfwrong.intuit"


def test_competence_lets_a_teacher_that_solves_the_task_guide_as_before():
    it = shire_dsl.load(RIGHT)
    plain = probe(it, 123, labels=_labels(it))
    bar = probe(it, 123, ProbeSettings(competence=1.0, solved=475.0), labels=_labels(it))
    assert bar.teacher == plain.teacher and bar.random == plain.random  # the same episodes
    assert bar.bar == pytest.approx(475.0) and bar.competent()
    c = bar.as_dict()["competence"]
    assert c["met"] and c["teacher_lower"] == 500.0 and c["share"] == 1.0
    t = _trust(it, competence=1.0)
    t.measure(123, 50_000, solved=475.0)
    assert t.gate(0, None) == 1.0 and t.state.withdrawn is None


def test_a_teacher_short_of_the_bar_gets_no_pull_and_a_shorter_probe():
    it = shire_dsl.load(HALFWRONG)
    # the half-wrong file: better than random, far from solving (its episodes: 9 to 500)
    seeds = [s for s in range(40) if probe(it, s).useful()][:3]
    assert seeds
    for seed in seeds:
        plain = probe(it, seed)
        short = probe(it, seed, ProbeSettings(competence=1.0, solved=475.0))
        if short.competent():
            continue  # a lucky start (every episode 500) passes the bar, as the docs say
        assert short.steps <= plain.steps
        assert short.teacher.returns == plain.teacher.returns[:len(short.teacher.returns)]
        t = _trust(it, competence=1.0)
        t.measure(seed, 50_000, solved=475.0)
        assert t.gate(0, None) == 0.0
        assert t.state.withdrawn["reason"] == "does not solve the task (competence)"
        return
    pytest.fail("no seed where the half-wrong teacher fell short of the bar")


def test_without_a_solved_return_or_a_share_there_is_no_bar():
    it = shire_dsl.load(HALFWRONG)
    seed = next(s for s in range(40) if probe(it, s).useful())
    for settings in (ProbeSettings(competence=1.0, solved=None), ProbeSettings(competence=None,
                                                                               solved=475.0)):
        p = probe(it, seed, settings)
        assert p.bar is None and p.competent() and p.as_dict()["competence"] is None
        assert p.teacher == probe(it, seed).teacher
    t = _trust(it, competence=1.0)
    t.measure(seed, 50_000, solved=None)
    assert t.state.withdrawn is None and t.gate(0, None) == 1.0


def test_the_competence_test_survives_a_checkpoint_and_older_probes_load():
    it = shire_dsl.load(HALFWRONG)
    t = _trust(it, competence=0.5)
    t.measure(3, 50_000, solved=475.0)
    u = _trust(it, competence=0.5)
    u.load_state_dict(t.state_dict())
    assert u.probe.as_dict() == t.probe.as_dict() and u.probe.bar == t.probe.bar
    old = t.state_dict()
    del old["probe"]["competence"]  # a probe saved before the test existed: no bar
    v = _trust(it)
    v.load_state_dict(old)
    assert v.probe.bar is None and v.state == t.state


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_competence_must_be_a_finite_share(bad):
    with pytest.raises(ValueError, match="competence"):
        TrustSettings(kind="returns", competence=bad)


def test_a_run_records_and_explains_the_competence_test(tmp_path):
    from shire_dsl.explain.render import _measured_line
    from shire_dsl.ppo import PPOConfig, train

    out = train(PPOConfig(env_id="CartPole-v1", total_steps=1536, seed=5, num_envs=4,
                          num_steps=64, batch_size=64, final_eval_episodes=0,
                          intuition=str(RIGHT), intuition_trust="returns",
                          intuition_trust_competence=1.0),
                shire_dsl.load(RIGHT), run_dir=tmp_path / "r")
    report = out.result["intuition_trust"]
    assert report["probe"]["competence"]["bar"] == pytest.approx(500.0)  # CartPole's SSR
    assert report["probe"]["competence"]["met"]
    line = _measured_line(report)
    assert "competence bar 500.0 (random + 1 x (solved 500 - random)): met" in line
    cfg = (tmp_path / "r" / "config.toml").read_text()
    assert "intuition_trust_competence = 1.0" in cfg


def test_sb3_reads_the_solved_return_for_the_bar():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from shire_dsl.sb3 import IntuitionCallback, IntuitionPolicy

    reports = {}
    for solved in (None, 1e6):  # None: CartPole's 500 from the project's table
        model = PPO(IntuitionPolicy, "CartPole-v1", n_steps=64, seed=3,
                    policy_kwargs={"intuition": str(RIGHT)})
        cb = IntuitionCallback(trust="returns", solved_reward=solved)
        model.learn(1200, callback=cb)
        reports[solved] = cb.trust.report()
    assert reports[None]["probe"]["competence"]["solved"] == 500.0
    assert reports[None]["probe"]["competence"]["met"]
    assert not reports[1e6]["probe"]["competence"]["met"]
    assert reports[1e6]["withdrawn"]["reason"] == "does not solve the task (competence)"

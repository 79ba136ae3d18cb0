"""The algorithm declares its own state, and the solve protocol is one object with its own."""

from __future__ import annotations

import copy
import math

from shire_dsl.ppo import PPO, resolve_config
from shire_dsl.ppo.evaluate import EvalResult
from shire_dsl.ppo.solve import Solve


def _row(ppo: PPO) -> dict:
    return {k: v for k, v in ppo.iterate().items() if not (isinstance(v, float) and math.isnan(v))}


def test_a_ppo_loaded_from_another_s_state_continues_as_it_would():
    cfg = resolve_config("CartPole-v1", overrides=dict(num_envs=2, num_steps=64, batch_size=32,
                                                      total_steps=1024, final_eval_episodes=0))
    a = PPO(cfg)
    for _ in range(3):
        a.iterate()
    state = copy.deepcopy(a.state_dict())
    b = PPO(cfg)
    b.iterate()  # elsewhere by now: the state decides where it goes on from
    b.load_state_dict(state)
    a.reset_envs()
    b.reset_envs()
    assert (b.update_idx, b.global_step, b.episode_count) == (3, 3 * 128, a.episode_count)
    assert _row(a) == _row(b)
    a.envs.close()
    b.envs.close()


def test_the_solve_protocol_keeps_its_findings_through_its_state(monkeypatch):
    monkeypatch.setattr("shire_dsl.ppo.solve.evaluate", lambda *a, **k: EvalResult(9.0, 0.0, 2, (9.0,) * 2))
    cfg = resolve_config("CartPole-v1", overrides=dict(
        num_envs=2, num_steps=64, batch_size=64, solved_reward=5.0, solve_window=1, stop_on_solve=True))
    ppo = PPO(cfg)
    ppo.iterate()
    solve = Solve(cfg)
    assert "SOLVED" in solve.check(ppo, wall_s=1.5) and solve.stop
    again = Solve(cfg)
    again.load_state_dict(copy.deepcopy(solve.state_dict()))
    assert again.result() == solve.result()
    assert again.result()["steps_to_solve"] == ppo.global_step and again.check(ppo, 2.0) == ""
    ppo.envs.close()

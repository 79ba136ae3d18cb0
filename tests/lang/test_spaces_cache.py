"""The spaces of Gymnasium's own environments are kept between processes: a second
``shire check`` reads them without importing gymnasium; a torn, foreign or stale cache costs
one ``gymnasium.make``, never wrong spaces; other environments are never kept."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium
import pytest

from shire_dsl.lang import envs

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def cache_home(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    envs._cached.cache_clear()
    yield tmp_path
    envs._cached.cache_clear()


def _made(monkeypatch) -> list[str]:
    """Record every env the module makes (the cache's misses)."""
    calls: list[str] = []
    real = envs._spaces

    def spy(env_id, kwargs):
        calls.append(env_id)
        return real(env_id, kwargs)

    monkeypatch.setattr(envs, "_spaces", spy)
    return calls


def test_a_second_process_reads_the_spaces_without_gymnasium(cache_home):
    code = ("import sys; from shire_dsl.lang.envs import env_spaces; "
            "s = env_spaces('CartPole-v1'); print(s.obs_n, s.action_n, 'gymnasium' in sys.modules)")
    env = dict(os.environ, XDG_CACHE_HOME=str(cache_home))
    first = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.split()
    second = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True,
                            text=True, check=True).stdout.split()
    assert first == ["4", "2", "True"]
    assert second == ["4", "2", "False"]


def test_cached_spaces_equal_made_ones_and_kwargs_key_them(cache_home, monkeypatch):
    made = _made(monkeypatch)
    fresh = envs.env_spaces("FrozenLake-v1", {"map_name": "8x8"})
    box = envs.env_spaces("MountainCarContinuous-v0")
    envs._cached.cache_clear()  # a new process, as far as the module can tell
    assert envs.env_spaces("FrozenLake-v1", {"map_name": "8x8"}) == fresh
    assert envs.env_spaces("MountainCarContinuous-v0") == box
    assert box.action_low == (-1.0,) and box.action_high == (1.0,)
    assert made == ["FrozenLake-v1", "MountainCarContinuous-v0"]  # the second round made nothing
    assert envs.env_spaces("FrozenLake-v1").obs_n == 16  # other kwargs: another entry
    assert made[-1] == "FrozenLake-v1"


@pytest.mark.parametrize("content", ["", "{\"a\": ", "[1, 2]", None])
def test_a_torn_or_foreign_cache_is_made_again_and_rewritten(cache_home, monkeypatch, content):
    reference = envs.env_spaces("CartPole-v1")
    path = Path(envs.spaces_cache_file())
    if content is None:  # an entry of another shape under the right key
        data = json.loads(path.read_text())
        data = {k: {"obs_kind": 3} for k in data}
        path.write_text(json.dumps(data))
    else:
        path.write_text(content)
    envs._cached.cache_clear()
    made = _made(monkeypatch)
    assert envs.env_spaces("CartPole-v1") == reference
    assert made == ["CartPole-v1"]
    envs._cached.cache_clear()
    assert envs.env_spaces("CartPole-v1") == reference
    assert made == ["CartPole-v1"]  # the file is good again


def test_another_gymnasium_install_misses(cache_home, monkeypatch):
    envs.env_spaces("CartPole-v1")
    envs._cached.cache_clear()
    made = _made(monkeypatch)
    real_stat = os.stat
    origin = gymnasium.__file__

    def touched(path, *a, **k):
        st = real_stat(path, *a, **k)
        if os.fspath(path) == origin:  # the same file, written a second later
            return os.stat_result((st.st_mode, st.st_ino, st.st_dev, st.st_nlink, st.st_uid,
                                   st.st_gid, st.st_size, st.st_atime, st.st_mtime + 1,
                                   st.st_ctime, st.st_atime_ns, st.st_mtime_ns + 10**9,
                                   st.st_ctime_ns))
        return st

    monkeypatch.setattr(os, "stat", touched)
    assert envs.env_spaces("CartPole-v1").obs_n == 4
    assert made == ["CartPole-v1"]


def test_a_users_environment_is_never_kept(cache_home, monkeypatch):
    gymnasium.register("ShireCacheUser-v0", entry_point=lambda **kw: gymnasium.make("CartPole-v1"))
    try:
        assert not envs._builtin("ShireCacheUser-v0") and envs._builtin("CartPole-v1")
        made = _made(monkeypatch)
        for _ in range(2):
            envs._cached.cache_clear()
            assert envs.env_spaces("ShireCacheUser-v0").obs_n == 4
        assert made == ["ShireCacheUser-v0", "ShireCacheUser-v0"]
        assert not Path(envs.spaces_cache_file()).exists()
    finally:
        del gymnasium.envs.registry["ShireCacheUser-v0"]


def test_an_unwritable_cache_folder_still_answers(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    envs._cached.cache_clear()
    try:
        assert envs.env_spaces("CartPole-v1").action_n == 2
        assert blocker.read_text() == "not a folder"
    finally:
        envs._cached.cache_clear()

import pytest

from tests.ppo.helpers import CartPoleLeanAux, register_test_envs

register_test_envs()


@pytest.fixture
def lean_aux() -> CartPoleLeanAux:
    return CartPoleLeanAux()

"""The shipped intuitions and what the paper says about their environments, in one place.

Per environment: the default intuition, the paper's Solved State Reward, and the rows of
the paper's Table I (with the intuition each row uses). The ``.intuit`` files are read as
package data.

The files live in the repository's top-level ``intuitions/`` folder; ``shire_dsl/intuitions``
points at it in a checkout, and setuptools installs them as package data, so that they are
found through :mod:`importlib.resources` in a checkout, an editable install and a plain
``pip install .`` alike (never by walking up from ``__file__``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

# ``--intuition default``: the shipped intuition for each paper environment.
DEFAULT_INTUITIONS: dict[str, str] = {
    # The angle-only cartpole.intuit is the paper's row, but as a guide it is weak (greedy on
    # it returns ~41); the angular-velocity variant balances the pole and speeds training up.
    "CartPole-v1": "cartpole_angvel.intuit",
    "MountainCar-v0": "mountaincar.intuit",
    "LunarLander-v3": "lunarlander.intuit",
    "Swimmer-v5": "swimmer.intuit",
    "Taxi-v4": "taxi.intuit",
}


# The paper's Solved State Rewards, and its best-baseline rewards for the two unsolved envs.
SOLVED_REWARD: dict[str, float] = {
    "CartPole-v1": 500.0,
    "MountainCar-v0": -110.0,
    "LunarLander-v3": 200.0,
    "Swimmer-v5": 110.0,
    "Taxi-v4": 8.1,
}
# The highest return one episode can earn, where it is known (CartPole: +1 a step up to the
# 500-step limit): a confirmation of the greedy check stops as soon as its mean can no longer
# reach the solved return (ppo/solve.py); elsewhere it plays all its episodes.
MAX_RETURN: dict[str, float] = {"CartPole-v1": 500.0}


@dataclass(frozen=True)
class Row:
    """One row of the paper's Table I: an environment and the intuition SHIRE uses there."""

    label: str
    env_id: str
    intuition: str  # file name under intuitions/
    paper_vanilla_steps: float
    paper_shire_steps: float
    paper_vanilla_minutes: float
    paper_shire_minutes: float
    paper_overhead_us: float
    net_size: int
    # A deliberately wrong intuition (benchmarks/controls/), not a shipped one: its row
    # measures what a wrong intuition costs against the same vanilla seeds.
    control: bool = False


PAPER_ROWS: tuple[Row, ...] = (
    Row("CartPole", "CartPole-v1", "cartpole.intuit", 8192, 5120, 2.07, 2.51, 223, 2),
    Row("CartPole (w angular velocity)", "CartPole-v1", "cartpole_angvel.intuit",
        8192, 5120, 2.07, 2.51, 223, 2),
    Row("MountainCar", "MountainCar-v0", "mountaincar.intuit", 510e3, 110e3, 150.96, 36.29, 215, 2),
    Row("MountainCar (swing back from rest)", "MountainCar-v0", "mountaincar_swing.intuit",
        510e3, 110e3, 150.96, 36.29, 215, 2),
    Row("LunarLander (w/o anti-parallelism)", "LunarLander-v3", "lunarlander.intuit",
        120e3, 90e3, 10.81, 6.83, 254, 5),
    Row("LunarLander (w anti-parallelism)", "LunarLander-v3", "lunarlander_antiparallel.intuit",
        120e3, 70e3, 10.81, 5.3, 257, 6),
    # Ours, not the paper's: an intuition that lands (greedy about +260; the paper's nets
    # score about -110), beside the paper's two. The paper's vanilla numbers are the env's.
    Row("LunarLander (lander: ours)", "LunarLander-v3", "lunarlander_lander.intuit",
        120e3, math.nan, 10.81, math.nan, math.nan, 6),
    Row("Swimmer", "Swimmer-v5", "swimmer.intuit", 3.37e6, 1.395e6, 804, 313.8, 232, 4),
    Row("Taxi", "Taxi-v4", "taxi.intuit", 1.19e6, 845e3, 104.34, 72, 235, 4),
)

# The wrong-intuition controls: the paper's numbers are those of the env's vanilla row.
CONTROL_ROWS: tuple[Row, ...] = (
    Row("CartPole (control: angular velocity, rows swapped)", "CartPole-v1",
        "cartpole_angvel_swapped.intuit", 8192, math.nan, 2.07, math.nan, math.nan, 2, True),
    Row("MountainCar (control: against the velocity)", "MountainCar-v0",
        "mountaincar_against.intuit", 510e3, math.nan, 150.96, math.nan, math.nan, 2, True),
    # Partly wrong: the intuitions people write are right in some rows and wrong in others.
    Row("CartPole (control: angular velocity, two of four rows wrong)", "CartPole-v1",
        "cartpole_angvel_halfwrong.intuit", 8192, math.nan, 2.07, math.nan, math.nan, 3, True),
    Row("MountainCar (control: one row right, one wrong)", "MountainCar-v0",
        "mountaincar_halfwrong.intuit", 510e3, math.nan, 150.96, math.nan, math.nan, 2, True),
)
ALL_ROWS: tuple[Row, ...] = PAPER_ROWS + CONTROL_ROWS


def intuitions_dir() -> Traversable:
    """The folder of shipped ``.intuit`` files (package data)."""
    return resources.files("shire_dsl") / "intuitions"


def shipped() -> list[str]:
    """The file names of every shipped intuition, sorted."""
    return sorted(p.name for p in intuitions_dir().iterdir() if p.name.endswith(".intuit"))


def intuition_path(name: str) -> Path:
    """A shipped intuition as a file path (``shire_dsl.load`` and run configs take paths).

    Package data installed from a wheel is a plain directory, so the path is real; a
    zipped install is not supported (setuptools installs unzipped). The path is resolved:
    in a checkout ``shire_dsl/intuitions`` links to ``intuitions/``, and one file is printed
    under one name, whichever way it was found."""
    path = Path(str(intuitions_dir() / name)).resolve()
    if not path.is_file():
        raise FileNotFoundError(f"no shipped intuition {name!r} (shipped: {', '.join(shipped())})")
    return path


def default_intuition(env_id: str) -> Path | None:
    """The shipped default intuition for ``env_id``, or None if there is none."""
    name = DEFAULT_INTUITIONS.get(env_id)
    return None if name is None else intuition_path(name)


def resolve_intuition(value: str | Path, env_id: str | None = None) -> Path:
    """What every ``--intuition`` takes: a path, a shipped name (``cartpole``,
    ``cartpole.intuit`` or ``intuitions/cartpole.intuit``, found from any directory), or
    ``default`` (the shipped default for ``env_id``). Returns an absolute path; raises
    LookupError with a one-line message saying what to do."""
    text = str(value)
    if text == "default":
        if env_id is None:
            raise LookupError("'default' names the shipped intuition of an environment; "
                              "give the environment (--env) or a file")
        path = default_intuition(env_id)
        if path is None:
            raise LookupError(f"no default intuition for {env_id!r} "
                              f"(there is one for {', '.join(DEFAULT_INTUITIONS)})")
        return path.resolve()
    path = Path(text)
    if path.is_file():
        return path.resolve()
    # A relative name is looked up among the shipped intuitions, so that the examples'
    # "intuitions/x.intuit" and a bare "x" work from anywhere.
    name = path.name if path.suffix == ".intuit" else path.name + ".intuit"
    if not path.is_absolute() and path.parent in (Path("."), Path("intuitions")) \
            and name in shipped():
        return intuition_path(name).resolve()
    raise LookupError(f"{text}: no such file, and not a shipped intuition "
                      f"(shipped: {', '.join(p.removesuffix('.intuit') for p in shipped())}, "
                      "or 'default')")


__all__ = ["ALL_ROWS", "CONTROL_ROWS", "DEFAULT_INTUITIONS", "MAX_RETURN", "PAPER_ROWS",
           "SOLVED_REWARD", "Row",
           "default_intuition", "intuition_path", "intuitions_dir", "resolve_intuition", "shipped"]

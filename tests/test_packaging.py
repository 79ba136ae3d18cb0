"""pyproject.toml tells the truth: one version, a LICENSE, extras built from each other, and
floors that .ci/floors installs (docs/install.md records that run)."""

from __future__ import annotations

import re
import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import pytest

import shire_dsl

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
_REQ = re.compile(r"^([A-Za-z0-9_.-]+)(\[[^\]]*\])?\s*>=\s*([0-9][0-9.]*)")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def test_the_version_is_written_once():
    try:
        installed = version("shire-dsl")
    except PackageNotFoundError:
        installed = None
    assert shire_dsl.__version__ == (installed or PROJECT["version"])
    assert shire_dsl._checkout_version() == PROJECT["version"]
    literal = re.compile(r"""__version__\s*=\s*["']""")
    sources = (ROOT / "shire_dsl").rglob("*.py")
    assert not [p for p in sources if literal.search(p.read_text(encoding="utf-8"))]


def test_the_license_file_is_mit():
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License") and "the shire-dsl authors" in text
    assert PROJECT["license"] == {"text": "MIT"}


def test_dev_is_built_from_the_other_extras():
    extras = PROJECT["optional-dependencies"]
    (combined,) = [r for r in extras["dev"] if r.startswith("shire-dsl[")]
    named = set(combined.removeprefix("shire-dsl[").removesuffix("]").split(","))
    assert named == set(extras) - {"dev", "bench"}
    assert extras["bench"] == ["shire-dsl[sb3,ray]"]


def _floors_script() -> dict[str, str]:
    text = (ROOT / ".ci" / "floors").read_text(encoding="utf-8")
    return {_norm(m.group(1)): m.group(3).removesuffix(".*")
            for m in re.finditer(r'"([A-Za-z0-9_.-]+)(\[[^\]]*\])?==([0-9][0-9.]*(?:\.\*)?)"', text)}


def _floors() -> dict[str, str]:
    extras = PROJECT["optional-dependencies"]
    reqs = [*PROJECT["dependencies"], *(r for k, v in extras.items() if k != "dev" for r in v)]
    reqs += [r for r in extras["dev"] if not r.startswith(("shire-dsl", "ruff"))]
    return {_norm(m.group(1)): m.group(3) for r in reqs if (m := _REQ.match(r))}


@pytest.mark.parametrize("name", sorted(_floors()))
def test_ci_floors_installs_each_floor(name):
    pinned = _floors_script()
    assert name in pinned, f".ci/floors does not pin {name}"
    floor, pin = _floors()[name].split("."), pinned[name].split(".")
    assert pin[: len(floor)] == floor, (
        f"{name}: pyproject says >={_floors()[name]}, .ci/floors installs {pinned[name]}")

"""``shire new``: a skeleton ``.intuit`` for any Gymnasium environment.

The skeleton lists what the author would otherwise read the env's source for: one
``observe`` line per observation component with its bounds (a ``decode`` for a Discrete
observation, with the factors its digits could use), an ``actions`` block that names every
action, and one example state and node with uniform rows, so that it checks, compiles and
rolls out as written and pulls on nothing until the author replaces the example.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any

from shire_dsl.lang import format_source


@dataclass(frozen=True)
class EnvShape:
    """What the skeleton needs of an env: its spaces, with the observation bounds."""

    env_id: str
    obs_kind: str  # "box" | "discrete"
    obs_low: tuple[float, ...]  # box: per component; discrete: ()
    obs_high: tuple[float, ...]
    obs_n: int  # discrete: n; box: number of components
    action_kind: str  # "discrete" | "box"
    action_n: int
    action_low: tuple[float, ...] = ()
    action_high: tuple[float, ...] = ()


class SkeletonError(ValueError):
    """An env the skeleton cannot describe (unknown id, unsupported space)."""


def env_shape(env_id: str, env_kwargs: dict[str, Any] | None = None) -> EnvShape:
    """Make ``env_id`` once (``module:Env-vN`` imports the module) and read its spaces."""
    import gymnasium as gym
    from gymnasium import spaces

    try:
        env = gym.make(env_id, **(env_kwargs or {}))
    except Exception as exc:  # unknown id, missing extra, a bad keyword: all the user's
        raise SkeletonError(f"--env {env_id}: cannot make it ({type(exc).__name__}: {exc})") from None
    try:
        obs, act = env.observation_space, env.action_space
    finally:
        env.close()
    if isinstance(obs, spaces.Discrete):
        o = ("discrete", (), (), int(obs.n))
    elif isinstance(obs, spaces.Box) and len(obs.shape) == 1:
        o = ("box", tuple(map(float, obs.low)), tuple(map(float, obs.high)), int(obs.shape[0]))
    else:
        raise SkeletonError(f"--env {env_id}: observation space {obs} is not a Discrete or 1-D Box")
    if isinstance(act, spaces.Discrete):
        return EnvShape(env_id, *o, "discrete", int(act.n))
    if isinstance(act, spaces.Box) and len(act.shape) == 1:
        return EnvShape(env_id, *o, "box", int(act.shape[0]), tuple(map(float, act.low)),
                        tuple(map(float, act.high)))
    raise SkeletonError(f"--env {env_id}: action space {act} is not a Discrete or 1-D Box")


def _num(x: float) -> str:
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    text = f"{x:.6g}"
    return text if re.search(r"[.e]", text) else text + ".0"


def _factors(n: int) -> list[int]:
    out, p = [], 2
    while p * p <= n:
        while n % p == 0:
            out.append(p)
            n //= p
        p += 1
    return [*out, n] if n > 1 else out


def _name(env_id: str) -> str:
    base = env_id.rpartition(":")[2].rpartition("/")[2]
    base = re.sub(r"-v\d+$", "", base)
    name = re.sub(r"[^A-Za-z0-9]+", "_", re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", base)).strip("_").lower()
    return name if name and not name[0].isdigit() else f"env_{name}"


def _observe(shape: EnvShape) -> tuple[list[str], str, str]:
    """The observe lines, the example state's input and its threshold."""
    if shape.obs_kind == "discrete":
        n = shape.obs_n
        factors = " * ".join(map(str, _factors(n))) or str(n)
        return ([f"# Discrete({n}): one integer. If it packs several quantities (Taxi packs",
                 "# row, column, passenger and destination), name its digits, most",
                 f"# significant first, with radices that multiply to {n} ({n} = {factors}):",
                 "#   observe (a, b, c) = decode(obs, [ra, rb, rc])",
                 f"observe (s) = decode(obs, [{n}])"], "s", _num(n / 2 - 0.5))
    lines = []
    for i, (lo, hi) in enumerate(zip(shape.obs_low, shape.obs_high, strict=True)):
        lines.append(f"observe x{i} = obs[{i}]  # in [{_num(lo)}, {_num(hi)}]")
    lo, hi = shape.obs_low[0], shape.obs_high[0]
    mid = 0.0 if not (math.isfinite(lo) and math.isfinite(hi)) or lo <= 0 <= hi else (lo + hi) / 2
    return lines, "x0", _num(mid)


def _uniform(k: int) -> str:
    return ", ".join([f"1/{k}"] * k) if k > 2 else "0.5, 0.5"


def _net(shape: EnvShape) -> list[str]:
    """The example node(s) and the actions block: uniform rows, every action named."""
    if shape.action_kind == "discrete":
        k = shape.action_n
        states = ", ".join(f"a{i}" for i in range(k))
        nodes = [f"node act {{{states}}} given example {{",
                 f"  low: {_uniform(k)}", f"  high: {_uniform(k)}", "}", ""]
        actions = [f"# Discrete({k}): name the node's states after what each action does.",
                   "actions discrete {", *(f"  {i}: act=a{i}" for i in range(k)), "}"]
        return nodes + actions
    nodes, entries = [], []
    for d in range(shape.action_n):
        bounds = f"[{_num(shape.action_low[d])}, {_num(shape.action_high[d])}]"
        nodes += [f"# the sign of action dimension {d}, in {bounds}",
                  f"node dim{d} {{negative, positive}} given example {{",
                  "  low: 0.5, 0.5", "  high: 0.5, 0.5", "}", ""]
        entries.append(f"  {d}: dim{d}")
    actions = [f"# Box({shape.action_n},): each dimension's sign is a two-state node (or `free`).",
               "actions box {", *entries, "}"]
    return nodes + actions


def _value_text(v: Any) -> str | None:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, int | float) and math.isfinite(v):
        return repr(v)
    return None


def with_clause(env_kwargs: dict[str, Any] | None) -> str | None:
    """`` with k = v, ...`` for the header, or None where a value has no .intuit spelling
    (a list, a table, null, inf): then every command needs ``--env-kwargs``. Held to a parse
    that gives back the same table."""
    from shire_dsl.lang import ShireError, parse
    from shire_dsl.lang.passes.scope import declared_kwargs

    if not env_kwargs:
        return ""
    texts = {k: _value_text(v) for k, v in env_kwargs.items()}
    if any(t is None for t in texts.values()):
        return None
    clause = " with " + ", ".join(f"{k} = {t}" for k, t in texts.items())
    try:
        tree = parse(f'intuition x for "E"{clause} {{ }}')
    except ShireError:
        return None
    return clause if declared_kwargs(tree) == env_kwargs else None


def skeleton_text(shape: EnvShape, env_kwargs: dict[str, Any] | None = None) -> str:
    """The skeleton of ``shape``'s env as canonical (``shire fmt``-clean) ``.intuit`` text;
    its header's ``with`` clause records ``env_kwargs`` where the language can spell them."""
    observe, value, at = _observe(shape)
    kwargs, clause = "", with_clause(env_kwargs)
    if clause is None:
        flag = json.dumps(env_kwargs)
        kwargs = f"\n# Made with env kwargs {flag}: give every command --env-kwargs '{flag}'."
    body = [
        f'description "TODO: what this intuition knows about {shape.env_id}, in one sentence."',
        "", *observe, "",
        "# An example to replace: an abstract state is a discrete variable computed from the",
        "# observation (threshold, bins or cases, optionally soft).",
        f"state example {{low, high}} = threshold({value}, {at})", "",
        "# Uniform rows pull on nothing: write what you know, or `shire fit` them from data.",
        *_net(shape), "",
        "loss hinge margin 0.8 coef 0.1",
    ]
    text = (f"# Skeleton for {shape.env_id}, written by `shire new`.{kwargs}\n"
            f'intuition {_name(shape.env_id)} for "{shape.env_id}"{clause or ""} {{\n'
            + "".join(f"  {line}\n" if line else "\n" for line in body) + "}\n")
    return format_source(text, "<shire new>")

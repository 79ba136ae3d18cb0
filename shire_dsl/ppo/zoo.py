"""RL Baselines3 Zoo hyperparameter files (``hyperparams/ppo.yml``) as shire run configs.

A Zoo file maps an environment id to one entry of Stable-Baselines3 PPO arguments plus the
Zoo's own options (``n_envs``, ``n_timesteps``, ``normalize``, ``policy_kwargs``). An entry
becomes the values of :class:`~shire_dsl.ppo.config.PPOConfig` it stands for; a key that
has no counterpart here is a one-line error naming the key and its ``file:line``, never a
silent drop. A key that is already a config field (``ent_decay_steps``, ``norm_adv``,
``solve_window``) is taken as it is, so that shire's own presets are written in the same
format (``shire_dsl/hyperparams/ppo.yml``).

``policy_kwargs`` and a ``normalize`` written as text (the Zoo evaluates both as Python)
are read as literals only: ``dict(...)``, lists, numbers, and ``nn.Tanh``-style names.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any


class ZooError(ValueError):
    """A Zoo entry that cannot be read or mapped; the message is one line."""


@dataclass(frozen=True)
class ZooEntry:
    """One top-level entry of a Zoo file, with the line of each of its keys (1-based)."""

    file: str
    key: str
    values: dict[str, Any]
    line: int  # the entry's own line
    key_lines: dict[str, int]

    def where(self, key: str) -> str:
        return f"{self.file}:{self.key_lines.get(key, self.line)}"


# ------------------------------------------------------------------ reading YAML


def read_entries(text: str, file: str = "<yaml>") -> dict[str, ZooEntry]:
    """Every top-level entry of a Zoo file's text (anchors and ``<<`` merges resolved)."""
    import yaml

    try:
        data = yaml.safe_load(text)
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f"{file}:{mark.line + 1}" if mark is not None else file
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ZooError(f"{at}: not valid YAML: {problem}") from None
    if not isinstance(data, dict) or not isinstance(root, yaml.MappingNode):
        raise ZooError(f"{file}: expected a mapping of environment ids to hyperparameters")
    lines = {str(k.value): (k.start_mark.line + 1, v) for k, v in root.value}
    entries = {}
    for key, values in data.items():
        line, node = lines.get(str(key), (1, None))
        if not isinstance(values, dict):
            raise ZooError(f"{file}:{line}: {key}: expected a mapping of hyperparameters")
        key_lines = {}
        if isinstance(node, yaml.MappingNode):
            key_lines = {str(k.value): k.start_mark.line + 1 for k, _ in node.value}
        entries[str(key)] = ZooEntry(file, str(key), dict(values), line, key_lines)
    return entries


def read_entry(path: str | Path, key: str) -> ZooEntry:
    """The entry ``key`` of the Zoo file at ``path``."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ZooError(f"{path}: no such hyperparameter file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ZooError(f"{path}: cannot read: {exc}") from None
    entries = read_entries(text, str(path))
    if key not in entries:
        import difflib

        close = difflib.get_close_matches(key, list(entries), n=1)
        hint = f"did you mean {close[0]!r}?" if close else f"entries: {', '.join(entries) or 'none'}"
        raise ZooError(f"{path}: no entry {key!r} ({hint}; pick one with --hyperparams-key)")
    return entries[key]


# ------------------------------------------------------------------ Python-literal text


def parse_literal(text: str) -> Any:
    """Zoo text such as ``dict(net_arch=[64, 64], activation_fn=nn.Tanh)`` as data, without
    evaluating it: literals, ``dict(k=v)`` calls, and dotted names (kept as text)."""
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ValueError(f"not a Python literal ({exc.msg})") from None
    return _literal(tree.body)


def _literal(node: ast.expr) -> Any:
    if isinstance(node, ast.Constant) and isinstance(node.value, int | float | str | bool | type(None)):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        value = _literal(node.operand)
        if isinstance(value, int | float) and not isinstance(value, bool):
            return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, ast.List | ast.Tuple):
        return [_literal(e) for e in node.elts]
    if isinstance(node, ast.Dict) and None not in node.keys:
        return {_literal(k): _literal(v) for k, v in zip(node.keys, node.values, strict=True)}
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict"
            and not node.args and all(k.arg for k in node.keywords)):
        return {k.arg: _literal(k.value) for k in node.keywords}
    if isinstance(node, ast.Attribute | ast.Name):
        return ast.unparse(node)  # nn.Tanh, th.nn.ReLU: a name, resolved by the caller
    raise ValueError(f"{ast.unparse(node)!r} is not a literal")


# ------------------------------------------------------------------ the mapping


def _number(value: Any) -> float:
    # PyYAML reads 1e-3 (no dot) as text, which is why the Zoo writes !!float 1e-3.
    if isinstance(value, bool):
        raise ValueError(f"expected a number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"expected a number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"expected a finite number, got {value!r}")
    return out


def _whole(value: Any) -> int:
    out = _number(value)
    if out != int(out):
        raise ValueError(f"expected a whole number, got {value!r}")
    return int(out)


def _schedule(field: str, anneal: str) -> Callable[[Any], dict[str, Any]]:
    """A number, or the Zoo's ``lin_X`` (X falling linearly to 0 over the run)."""

    def convert(value: Any) -> dict[str, Any]:
        if isinstance(value, str) and value.startswith("lin_"):
            return {field: _number(value.removeprefix("lin_")), anneal: True}
        if isinstance(value, str) and not _is_number(value):
            raise ValueError(f"expected a number or lin_<number>, got {value!r}")
        return {field: _number(value), anneal: False}

    return convert


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _simple(field: str, kind: Callable[[Any], Any]) -> Callable[[Any], dict[str, Any]]:
    return lambda value: {field: kind(value)}


def _bool(value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"expected true or false, got {value!r}")
    return value


# VecNormalize's arguments that have a counterpart here.
_NORMALIZE_KEYS = {"norm_obs": "normalize_obs", "norm_reward": "normalize_reward",
                   "clip_obs": "obs_clip", "clip_reward": "reward_clip"}


def _normalize(value: Any) -> dict[str, Any]:
    """``true``/``false``, or VecNormalize's arguments as a mapping or as its text."""
    if isinstance(value, bool):
        return {"normalize_obs": value, "normalize_reward": value}
    if isinstance(value, str):
        value = parse_literal(value)
    if not isinstance(value, dict):
        raise ValueError(f"expected true, false or a mapping of VecNormalize arguments, got {value!r}")
    out: dict[str, Any] = {"normalize_obs": True, "normalize_reward": True}  # VecNormalize's defaults
    for key, v in value.items():
        if key == "gamma":  # the Zoo sets it to the entry's gamma; ours always is
            continue
        if key not in _NORMALIZE_KEYS:
            raise ValueError(f"VecNormalize argument {key!r} has no counterpart "
                             f"(known: {', '.join(_NORMALIZE_KEYS)})")
        out[_NORMALIZE_KEYS[key]] = _bool(v) if key.startswith("norm_") else _number(v)
    return out


_TANH = {"nn.Tanh", "th.nn.Tanh", "torch.nn.Tanh", "torch.nn.modules.activation.Tanh"}


def _net_arch(value: Any) -> tuple[int, ...]:
    """``[64, 64]``, ``dict(pi=[64, 64], vf=[64, 64])`` or SB3's older ``[dict(pi=.., vf=..)]``."""
    if isinstance(value, list) and len(value) == 1 and isinstance(value[0], dict):
        value = value[0]
    if isinstance(value, dict):
        if set(value) != {"pi", "vf"}:
            raise ValueError(f"net_arch: expected pi and vf, got {sorted(value)}")
        if value["pi"] != value["vf"]:
            raise ValueError(f"net_arch: pi {value['pi']} and vf {value['vf']} differ; shire's actor "
                             "and critic have the same layer sizes")
        value = value["pi"]
    if not isinstance(value, list) or not value or not all(
            isinstance(h, int) and not isinstance(h, bool) for h in value):
        raise ValueError(f"net_arch: expected a list of layer sizes, got {value!r}")
    return tuple(value)


def _policy_kwargs(value: Any) -> dict[str, Any]:
    if isinstance(value, str):
        value = parse_literal(value)
    if not isinstance(value, dict):
        raise ValueError(f"expected dict(...), got {value!r}")
    out: dict[str, Any] = {}
    for key, v in value.items():
        if key == "net_arch":
            out["hidden_sizes"] = _net_arch(v)
        elif key == "activation_fn":
            if v not in _TANH:
                raise ValueError(f"activation_fn={v}: shire's networks use tanh only (nn.Tanh)")
        elif key == "ortho_init":
            if v is not True:
                raise ValueError("ortho_init=False: shire's networks are always orthogonally initialised")
        elif key == "log_std_init":
            out["log_std_init"] = _number(v)
        elif key in ("intuition", "intuition_coef"):  # IntuitionPolicy's own arguments
            out[key] = str(v) if key == "intuition" else _number(v)
        else:
            raise ValueError(f"{key}=...: no counterpart in shire's policy "
                             "(known: net_arch, activation_fn, ortho_init, log_std_init)")
    return out


_POLICIES = ("MlpPolicy", "IntuitionPolicy")
_CALLBACK = "shire_dsl.sb3.IntuitionCallback"


def _policy(value: Any) -> dict[str, Any]:
    if value not in _POLICIES:
        raise ValueError(f"{value!r}: shire trains an MLP policy (write MlpPolicy)")
    return {}


def _callback(value: Any) -> dict[str, Any]:
    items = value if isinstance(value, list) else [value]
    if any(item != _CALLBACK for item in items):
        raise ValueError(f"only {_CALLBACK} has a counterpart (shire's trainer applies the "
                         "intuition's schedule and trust itself)")
    return {}


# Zoo key -> what it becomes: a function from the entry's value to config values.
ZOO_KEYS: dict[str, Callable[[Any], dict[str, Any]]] = {
    "policy": _policy,
    "n_envs": _simple("num_envs", _whole),
    "n_steps": _simple("num_steps", _whole),
    "n_timesteps": _simple("total_steps", _whole),
    "batch_size": _simple("batch_size", _whole),
    "n_epochs": _simple("n_epochs", _whole),
    "gamma": _simple("gamma", _number),
    "gae_lambda": _simple("gae_lambda", _number),
    "ent_coef": _simple("ent_coef", _number),
    "vf_coef": _simple("vf_coef", _number),
    "max_grad_norm": _simple("max_grad_norm", _number),
    "target_kl": _simple("target_kl", _number),
    "clip_range": _schedule("clip_coef", "anneal_clip"),
    "clip_range_vf": _simple("value_clip", _number),
    "learning_rate": _schedule("learning_rate", "anneal_lr"),
    "normalize_advantage": _simple("norm_adv", _bool),
    "normalize": _normalize,
    "policy_kwargs": _policy_kwargs,
    "callback": _callback,
}


def entry_values(entry: ZooEntry, fields: frozenset[str]) -> dict[str, Any]:
    """The config values an entry stands for. Zoo keys are mapped; a key that is one of
    ``fields`` (PPOConfig's) is taken as it is; any other key is a ``ZooError``."""
    out: dict[str, Any] = {}
    for key, value in entry.values.items():
        if key in ZOO_KEYS:
            try:
                out.update(ZOO_KEYS[key](value))
            except ValueError as exc:
                raise ZooError(f"{entry.where(key)}: {entry.key}: {key}: {exc}") from None
        elif key in fields and key != "env_id":
            out[key] = value
        else:
            raise ZooError(f"{entry.where(key)}: {entry.key}: the Zoo key {key!r} has no counterpart "
                           "in shire's PPO (remove it, or see docs/configuration.md)")
    return out


def field_origins(entry: ZooEntry, fields: frozenset[str]) -> dict[str, str]:
    """For each config field an entry sets, the entry's key that set it."""
    out: dict[str, str] = {}
    for key, value in entry.values.items():
        try:
            mapped = ZOO_KEYS[key](value) if key in ZOO_KEYS else {key: value}
        except ValueError:
            continue
        out.update(dict.fromkeys(mapped, key))
    return {f: k for f, k in out.items() if f in fields}

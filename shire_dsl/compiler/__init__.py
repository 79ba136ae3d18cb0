"""The compiler: a checked intuition lowered to a vectorized torch kernel.

    text --lang--> CheckedIntuition --ir.lower--> IntuitionIR --infer--> table q(c | e)
                                                        \\--codegen--> kernel module source

``load(path)`` does all of it (cached by resolved path and content hash) and returns an
:class:`Intuition`: the kernel module, its table, and the auxiliary-loss protocol PPO
trains with (``as_aux_loss()``).
"""

from __future__ import annotations

import hashlib
import re
import threading
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import torch

from shire_dsl.compiler import codegen, infer, runtime
from shire_dsl.compiler.ir import IntuitionIR, lower
from shire_dsl.compiler.runtime import ObservationError
from shire_dsl.lang import CheckedIntuition, check_source
from shire_dsl.lang.check import check_file

__all__ = [
    "AuxLoss",
    "Intuition",
    "ObservationError",
    "compile_checked",
    "compile_source",
    "load",
]


@dataclass(frozen=True)
class AuxLoss:
    """The auxiliary-loss protocol of ``shire_dsl.ppo.aux.AuxiliaryLoss``, for one intuition.

    Once per rollout on the raw observations: ``prepare``, the kernel's loss rows
    [N, LOSS_COLUMNS] (float32, every per-sample constant of the loss), and
    ``prepare_agreement``, the agreement's targets. Per minibatch, ``loss`` on
    ``prepared[idx]`` and the current policy's distribution; ``loss_from_log_probs``
    (Discrete actions) and ``loss_from_normal`` (Box) are the same loss from the policy's
    outputs, unchecked: the hot path PPO takes. ``agreement`` once per update.
    """

    intuition: Intuition = field(repr=False)

    def prepare(self, raw_obs: torch.Tensor) -> torch.Tensor:
        return self.intuition.kernel.aux_rows(raw_obs)

    def prepare_agreement(self, raw_obs: torch.Tensor) -> torch.Tensor:
        return self.intuition.kernel.agreement_rows(raw_obs)

    def loss(self, prepared: torch.Tensor, dist: torch.distributions.Distribution) -> torch.Tensor:
        return self.intuition.kernel.loss_from_rows(prepared, dist)

    def loss_from_log_probs(self, prepared: torch.Tensor, log_probs: torch.Tensor,
                            probs: torch.Tensor | None = None) -> torch.Tensor:
        """``loss`` for ``Categorical(logits=log_probs)``, log_probs normalised [B, n];
        ``probs``, log_probs.exp(), if the caller has it."""
        return self.intuition.kernel.loss_from_log_probs(prepared, log_probs, probs)

    def loss_from_normal(self, prepared: torch.Tensor, loc: torch.Tensor,
                         scale: torch.Tensor) -> torch.Tensor:
        """``loss`` for ``Normal(loc [B, D], scale [B, D] or [D])``."""
        return self.intuition.kernel.loss_from_normal(prepared, loc, scale)

    def agreement(self, prepared: torch.Tensor,
                  dist: torch.distributions.Distribution) -> torch.Tensor:
        return self.intuition.kernel.agreement_from_rows(prepared, dist)

    @property
    def coef(self) -> float:
        return self.intuition.coef

    @property
    def schedule(self) -> str:
        return self.intuition.schedule

    @property
    def schedule_value(self) -> float | None:
        return self.intuition.schedule_value

    @property
    def env_id(self) -> str:
        return self.intuition.env_id

    @property
    def name(self) -> str:
        return self.intuition.name


class Intuition:
    """A compiled intuition: its kernel module, exact table and loss.

    Attributes: ``kernel`` (the generated module), ``table`` (float64 [n_evidence,
    n_configs]), ``source`` (the .intuit text), ``kernel_source`` (the generated code),
    ``checked``, ``ir``, ``env_id``, ``name``, ``coef``, ``schedule``, ``schedule_value``.
    """

    def __init__(self, checked: CheckedIntuition):
        self.checked = checked
        self.ir: IntuitionIR = lower(checked)
        table = infer.exact_table(self.ir)
        self.table: torch.Tensor = torch.from_numpy(table)
        self.kernel_source: str = codegen.generate(self.ir, table)
        module_name = "shire_kernel_" + re.sub(r"\W", "_", checked.name)
        digest = hashlib.sha256(self.kernel_source.encode("utf-8")).hexdigest()[:12]
        self.kernel: ModuleType = runtime.load_kernel(  # a distinct name per source: linecache
            self.kernel_source, module_name, f"<shire kernel {checked.name} {digest}>")
        self.kernel.SOURCE_TEXT = checked.source
        self.kernel.set_table(self.table)

    # ------------------------------------------------------------ what it is
    @property
    def source(self) -> str:
        return self.checked.source

    @property
    def name(self) -> str:
        return self.checked.name

    @property
    def env_id(self) -> str:
        return self.checked.env.env_id

    @property
    def coef(self) -> float:
        return self.checked.loss.coef

    @property
    def schedule(self) -> str:
        return self.checked.loss.schedule

    @property
    def schedule_value(self) -> float | None:
        return self.checked.loss.schedule_value

    @property
    def soft(self) -> bool:
        return self.ir.soft

    def __reduce__(self):
        # The kernel is a module made at run time: pickle the source and recompile (for
        # process pools and Ray, which ship the auxiliary loss to their workers).
        return (compile_source, (self.source, self.checked.file))

    def __repr__(self) -> str:
        return (f"Intuition({self.name!r} for {self.env_id!r}: {self.ir.n_evidence} evidence "
                f"combinations x {self.ir.n_configs} action configurations)")

    # ------------------------------------------------------------ the kernel
    def encode(self, obs: Any, dtype: torch.dtype | None = None) -> torch.Tensor:
        """Evidence indices [B] (int64), or memberships [B, n_evidence] if a state is soft."""
        return self.kernel.encode(obs, dtype)

    def intuition(self, obs: Any, dtype: torch.dtype | None = None) -> torch.Tensor:
        """q [B, n_configs]: the intuitive distribution over action configurations."""
        return self.kernel.intuition(obs, dtype)

    def policy_probs(self, dist: torch.distributions.Distribution) -> torch.Tensor:
        """p [B, n_configs] induced by the policy's distribution (differentiable)."""
        return self.kernel.policy_probs(dist)

    def loss(self, obs: Any, dist: torch.distributions.Distribution) -> torch.Tensor:
        """The intuition loss (a differentiable scalar) for raw observations."""
        return self.kernel.loss(obs, dist)

    def prepare(self, raw_obs: Any) -> torch.Tensor:
        """q [N, n_configs] as float32, once per rollout."""
        return self.kernel.prepare(raw_obs)

    def loss_from_prepared(self, prepared: torch.Tensor,
                           dist: torch.distributions.Distribution) -> torch.Tensor:
        """The intuition loss from ``prepare``'s q and the current policy's distribution."""
        return self.kernel.loss_from_prepared(prepared, dist)

    def agreement(self, prepared: torch.Tensor,
                  dist: torch.distributions.Distribution) -> torch.Tensor:
        """Share of confident rows where the policy's top action is one the intuition prefers."""
        return self.kernel.agreement(prepared, dist)

    def preferred_action(self, obs: Any) -> torch.Tensor:
        """Discrete: env action [B] (int64); Box: signs [B, D] (+1/-1, 0 for free dims)."""
        return self.kernel.preferred_action(obs)

    def as_aux_loss(self) -> AuxLoss:
        """This intuition as PPO's auxiliary loss (prepare / loss / agreement)."""
        return AuxLoss(self)

    def trace(self, obs_row: Any):
        """A step-by-step explanation of one observation (see ``trace.Trace``)."""
        from shire_dsl.compiler.trace import trace

        return trace(self, obs_row)


def compile_checked(checked: CheckedIntuition) -> Intuition:
    """Compile a checked intuition (no caching)."""
    return Intuition(checked)


def compile_source(text: str, file: str = "<input>") -> Intuition:
    """Check and compile ``.intuit`` text (no caching); ``ShireError`` on bad input."""
    return Intuition(check_source(text, file))


_CACHE: dict[tuple[str, str], Intuition] = {}
_LOCK = threading.Lock()


def load(path: str | Path) -> Intuition:
    """Parse, check and compile an ``.intuit`` file, cached by resolved path and content hash."""
    resolved = Path(path).resolve()
    try:
        data = resolved.read_bytes()
    except OSError:
        check_file(path)  # raises the front end's "cannot read file" error
        raise
    key = (str(resolved), hashlib.sha256(data).hexdigest())
    with _LOCK:
        hit = _CACHE.get(key)
    if hit is not None:
        return hit
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        check_file(path)  # raises the front end's "not UTF-8" error
        raise
    # Checked from the very bytes that were hashed, so that the key matches the content.
    result = Intuition(check_source(text, str(path)))
    with _LOCK:
        _CACHE[key] = result
    return result

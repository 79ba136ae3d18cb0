"""The public intuition object, :class:`IntuitionLoss`, and the functions that build it.

``load(path)`` checks and compiles a file (cached by resolved path and content hash) and
returns an :class:`IntuitionLoss`: the kernel module, its table, and the loss PPO trains with
(``prepare`` once per rollout, ``loss`` and ``agreement`` per minibatch).
"""

from __future__ import annotations

import hashlib
import threading
from pathlib import Path
from typing import Any

import torch

from shire_dsl.compiler import runtime
from shire_dsl.compiler.build import CompiledIntuition, compile_checked
from shire_dsl.compiler.ir import IntuitionIR
from shire_dsl.guide import loss as loss_mod
from shire_dsl.guide import preference
from shire_dsl.guide.kinds import make_trust, resolve_settings
from shire_dsl.guide.loss import LossConstants, LossSpec, output_type
from shire_dsl.guide.loss_grad import DiscreteTerm, loss_function
from shire_dsl.guide.policy_output import CategoricalOutput, GaussianOutput, PolicyOutput, from_distribution
from shire_dsl.guide.returns import ReturnsTrust
from shire_dsl.guide.trust import IntuitionTrust
from shire_dsl.lang import check_source
from shire_dsl.lang.check import check_file
from shire_dsl.lang.envs import kwargs_key
from shire_dsl.lang.errors import ShireError

__all__ = ["IntuitionLoss", "compile_source", "load", "spec_of"]


class IntuitionLoss:
    """A compiled intuition and its loss: the one object PPO, SB3 and explain use.

    Once per rollout ``prepare(raw_obs) -> rows``; per minibatch ``loss(rows[idx], output)``
    and ``agreement(rows, output)``, ``output`` being the policy's
    :class:`~shire_dsl.guide.policy_output.CategoricalOutput` (Discrete actions) or
    :class:`~shire_dsl.guide.policy_output.GaussianOutput` (Box). The loss itself is hand-written
    in :mod:`shire_dsl.guide.loss`; the generated ``kernel`` module only encodes.

    Attributes: ``kernel`` (the generated module), ``kernel_source``, ``table`` (float64
    [n_evidence, n_configs]), ``spec`` (the loss's :class:`LossSpec`), ``source`` (the
    .intuit text), ``checked``, ``ir``, ``env_id``, ``name``, ``coef``, ``schedule``,
    ``schedule_value``.
    """

    def __init__(self, compiled: CompiledIntuition):
        self.compiled = compiled
        self.checked = compiled.checked
        self.ir: IntuitionIR = compiled.ir
        self.table: torch.Tensor = compiled.table
        self.kernel_source: str = compiled.kernel_source
        self.kernel = compiled.kernel
        self._kernel_file = compiled.kernel_file
        self.spec = spec_of(self.ir)
        self._constants: dict[tuple[torch.device, torch.dtype], LossConstants] = {}
        self._output_type = output_type(self.spec)
        self._loss = loss_function(self.spec, self.constants)
        self._term: DiscreteTerm | None = None  # head_term's, made on first use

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
    def schedule_window(self) -> int | None:
        """until_reward's window of training episodes (None for other schedules)."""
        return self.checked.loss.schedule_window

    @property
    def soft(self) -> bool:
        return self.ir.soft

    def __reduce__(self):
        # The kernel is a module made at run time: pickle the source and recompile (for
        # process pools and Ray, which ship the auxiliary loss to their workers).
        return (compile_source, (self.source, self.checked.file))

    def __repr__(self) -> str:
        return (f"IntuitionLoss({self.name!r} for {self.env_id!r}: {self.ir.n_evidence} evidence "
                f"combinations x {self.ir.n_configs} action configurations)")

    def constants(self, device: torch.device, dtype: torch.dtype) -> LossConstants:
        """The loss's constant tensors on ``device`` in ``dtype`` (built once, cached)."""
        key = (device, dtype)
        k = self._constants.get(key)
        if k is None:
            k = self._constants[key] = LossConstants(self.spec, self.table, device, dtype)
        return k

    # ------------------------------------------------------------ the intuition
    def encode(self, obs: Any, dtype: torch.dtype | None = None) -> torch.Tensor:
        """Evidence indices [B] (int64), or memberships [B, n_evidence] if a state is soft."""
        return self._encode(obs, dtype)[0]

    def _encode(self, obs: Any, dtype: torch.dtype | None) -> tuple[torch.Tensor, torch.dtype]:
        try:
            return self.kernel.encode.run(obs, dtype)
        except ShireError:
            raise
        except Exception as exc:  # a kernel line failed: say which .intuit line it prints
            line = runtime.traceback_line(exc, self._kernel_file)
            source = None if line is None else self.source_line(line)
            if source is not None:
                exc.add_note(f"in the kernel of {self.checked.file}, line {line}, generated from "
                             f"{self.ir.where(source)}: {self.ir.line_text(source)}")
            raise

    def source_line(self, kernel_line: int) -> int | None:
        """The .intuit line a line of ``kernel_source`` was generated from (its LINE_MAP)."""
        for first, last, line in self.kernel.LINE_MAP:
            if first <= kernel_line <= last:
                return line
        return None

    def _q(self, obs: Any, dtype: torch.dtype | None) -> tuple[torch.Tensor, LossConstants]:
        e, dt = self._encode(obs, dtype)
        k = self.constants(e.device, dt)
        return (e @ k.table if e.is_floating_point() else k.table.index_select(0, e)), k

    def q(self, obs: Any, dtype: torch.dtype | None = None) -> torch.Tensor:
        """q [B, n_configs]: the intuitive distribution over action configurations."""
        return self._q(obs, dtype)[0]

    def preferred_action(self, obs: Any) -> torch.Tensor:
        """Discrete: env action [B] (int64, first on ties); Box: signs [B, D] (+1/-1, 0 for
        free or undecided dimensions)."""
        with torch.no_grad():
            q, k = self._q(obs, None)
            if self.spec.discrete_actions:
                return preference.first_top(preference.action_probs(q, k.config_to_action))
            out = torch.zeros(q.shape[0], self.spec.n_actions, dtype=q.dtype, device=q.device)
            out[:, k.box_dims] = preference.signs(preference.leaning(q, k.q_cols))
            return out

    def policy_probs(self, output: PolicyOutput) -> torch.Tensor:
        """p [B, n_configs] induced by the policy's output (differentiable)."""
        output = self._output(output)
        ref = output.probs if self.spec.discrete_actions else output.loc
        return self.constants(ref.device, ref.dtype).policy_probs(output)

    # ------------------------------------------------------------ the loss
    def prepare(self, raw_obs: Any, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Once per rollout: the rows [N, row_columns] (loss columns, then the agreement's
        targets) of raw observations, no gradient."""
        with torch.no_grad():
            e, dt = self._encode(raw_obs, dtype)
            k = self.constants(e.device, dt)
            if e.is_floating_point():  # soft evidence: memberships mix the table's rows
                return k.rows(e @ k.table)
            return k.row_table.index_select(0, e)

    @property
    def loss_columns(self) -> int:
        """How many leading columns of the rows the loss reads (the rest: agreement)."""
        return self.spec.loss_columns

    def loss(self, rows: torch.Tensor, output: PolicyOutput) -> torch.Tensor:
        """The intuition loss, a differentiable scalar: ``prepare``'s rows of the minibatch's
        samples and the current policy's output for them (same device)."""
        if type(output) is not self._output_type:
            output = self._output(output)
        return self._loss(rows, output)

    def loss_grad(self, rows: torch.Tensor, log_probs: torch.Tensor, probs: torch.Tensor,
                  scale: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """Discrete actions: the loss of ``rows`` under the normalised ``log_probs`` [B, n]
        (``probs`` their exponentials), and the gradient of ``scale`` (a 0-dim tensor) times it
        with respect to ``probs`` and to ``log_probs`` (one of them None), without a graph: for
        a trainer that writes its own backward (our PPO's fused head)."""
        term = self.head_term()
        return term(rows, log_probs, probs, term.factor(scale, rows.shape[0]))

    def head_term(self) -> DiscreteTerm:
        """Discrete actions: :meth:`loss_grad` with what does not read the policy paid
        once (:class:`~shire_dsl.guide.loss_grad.DiscreteTerm`): ``factor(scale, n)`` once per
        update and minibatch size, then ``term(rows, log_probs, probs, factor)`` per
        minibatch."""
        if self._term is None:
            if not self.spec.discrete_actions:
                raise TypeError(f"{self.env_id} has Box actions: loss_grad is for Discrete ones")
            self._term = DiscreteTerm(self.spec, self.constants)
        return self._term

    def agreement(self, rows: torch.Tensor, output: PolicyOutput) -> torch.Tensor:
        """Share of confident rows where the policy's most likely action is one the
        intuition prefers; nan if no row is confident."""
        output = self._output(output)
        ref = output.probs if self.spec.discrete_actions else output.loc
        return loss_mod.agreement(self.spec, rows, output, self.constants(ref.device, ref.dtype))

    def scale_rows(self, rows: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """``rows`` with each sample's loss columns times ``weight`` [N] (>= 0, e.g. the trust
        of its evidence row), once per rollout: every loss form is linear in its rows."""
        n = self.spec.loss_columns
        out = rows.clone()
        out[:, :n] *= weight.to(rows.dtype).unsqueeze(-1)
        return out

    def new_trust(self, kind: str | None = None, prior: float | None = None,
                  rate: float | None = None, memory: float | None = None,
                  ablate: bool | None = None, patience: float | None = None,
                  competence: float | None = None) -> IntuitionTrust | ReturnsTrust | None:
        """A fresh trust for one training run (the kinds: ``guide/kinds.py``), or
        None where the resolved kind is ``off``: the arguments first, then the file's
        ``trust`` loss option, then the default."""
        loss = self.checked.loss
        settings = resolve_settings(kind, prior, rate, loss.trust, loss.trust_prior,
                                    loss.trust_rate, memory, ablate, patience, competence)
        return None if settings is None else make_trust(self, settings)

    def _output(self, output: Any) -> PolicyOutput:
        """``output`` checked against this intuition's action space; a torch Categorical or
        Normal (for callers that hold one) becomes the policy output it stands for."""
        if isinstance(output, torch.distributions.Distribution):
            output = from_distribution(output)
        want = self._output_type
        if type(output) is not want:
            kind = "Discrete" if self.spec.discrete_actions else "Box"
            got = "a torch.distributions.Normal" if isinstance(output, GaussianOutput) else (
                "a torch.distributions.Categorical" if isinstance(output, CategoricalOutput)
                else type(output).__name__)
            raise TypeError(f"{self.env_id} has {kind} actions: the policy output must be a "
                            f"{want.__name__} (a torch.distributions."
                            f"{'Categorical' if self.spec.discrete_actions else 'Normal'}), "
                            f"not {got}")
        ref = output.probs if self.spec.discrete_actions else output.loc
        if ref.dim() != 2 or ref.shape[-1] != self.spec.n_actions:
            raise ValueError(f"{self.env_id}: expected a policy output of shape "
                             f"[B, {self.spec.n_actions}], got {list(ref.shape)}")
        return output


def spec_of(ir: IntuitionIR) -> LossSpec:
    """The loss's view of an intuition."""
    loss = ir.checked.loss
    weights = dict(loss.weights)
    box = ir.is_box_action
    return LossSpec(
        env_id=ir.env_id,
        discrete_actions=not box,
        n_actions=ir.n_actions,
        node_sizes=tuple(len(n.states) for n in ir.action_nodes),
        action_configs=() if box else ir.action_configs,
        box_dims=ir.box_dims if box else (),
        kind=loss.kind,
        margin=float(loss.margin),
        node_weights=tuple(float(weights.get(n.name, 1.0)) for n in ir.action_nodes),
    )


def compile_source(text: str, file: str = "<input>",
                   env_kwargs: dict[str, Any] | None = None) -> IntuitionLoss:
    """Check and compile ``.intuit`` text (no caching); ``ShireError`` on bad input."""
    return IntuitionLoss(compile_checked(check_source(text, file, env_kwargs)))


_CACHE: dict[tuple[str, str, str], IntuitionLoss] = {}
_LOCK = threading.Lock()


def load(path: str | Path, env_kwargs: dict[str, Any] | None = None) -> IntuitionLoss:
    """Parse, check and compile an ``.intuit`` file, cached by resolved path, content hash and
    ``env_kwargs`` (the keyword arguments the checker makes the env with)."""
    resolved = Path(path).resolve()
    try:
        data = resolved.read_bytes()
    except OSError:
        check_file(path)  # raises the front end's "cannot read file" error
        raise
    key = (str(resolved), hashlib.sha256(data).hexdigest(), kwargs_key(env_kwargs))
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
    result = IntuitionLoss(compile_checked(check_source(text, str(path), env_kwargs)))
    with _LOCK:
        _CACHE[key] = result
    return result

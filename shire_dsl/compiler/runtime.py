"""What every generated kernel shares: input coercion, the expression helpers whose
meaning is the same in every intuition (``wrap``, ``select_index``, soft bins and cases),
the slow path of the NaN check, and loading a kernel's source into a module.

The generated module says what one intuition computes; the functions here are written
once, tested directly, and called from it (``_rt.wrap(...)``).
"""

from __future__ import annotations

import functools
import linecache
import math
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from shire_dsl.compiler import names
from shire_dsl.lang.errors import Diagnostic, ShireError, Span


class ObservationError(ShireError, ValueError):
    """Observations the kernel cannot read: NaN or inf, out of range, or mis-shaped.

    ``component`` names the observation component, let or abstract-state input that went
    bad (None for a shape error) and ``batch_index`` the first sample where it did.
    """

    def __init__(self, diagnostic: Diagnostic, component: str | None = None,
                 batch_index: int | None = None):
        super().__init__([diagnostic])
        self.component = component
        self.batch_index = batch_index


def _float_dtype(obs: torch.Tensor, dtype: torch.dtype | None) -> torch.dtype:
    if dtype is not None:
        return dtype
    return obs.dtype if obs.dtype in (torch.float32, torch.float64) else torch.float32


def box_obs(obs: Any, dim: int, env_id: str, dtype: torch.dtype | None):
    """A Box observation batch as a float tensor [B, dim], and the dtype to compute in."""
    if not isinstance(obs, torch.Tensor):
        obs = torch.as_tensor(obs)
    if obs.dim() != 2 or obs.shape[1] != dim:
        raise ObservationError(Diagnostic(
            f"{env_id} observations must be a batch of shape [B, {dim}]; got shape "
            f"{list(obs.shape)}", hint="add the batch dimension with obs.unsqueeze(0)"
            if obs.dim() == 1 else None))
    dt = _float_dtype(obs, dtype)
    return (obs if obs.dtype == dt else obs.to(dt)), dt


def discrete_obs(obs: Any, n: int, env_id: str, dtype: torch.dtype | None):
    """A Discrete observation batch as int64 [B] (from [B] or [B, 1]), range-checked."""
    if not isinstance(obs, torch.Tensor):
        obs = torch.as_tensor(obs)
    if obs.dim() == 2 and obs.shape[1] == 1:
        obs = obs.reshape(-1)
    if obs.dim() != 1:
        raise ObservationError(Diagnostic(
            f"{env_id} observations must be a batch of integers of shape [B] or [B, 1]; got "
            f"shape {list(obs.shape)}"))
    if obs.is_floating_point():
        bad = ~torch.isfinite(obs) | (obs != torch.floor(obs))
        if bool(bad.any()):
            i = int(bad.nonzero()[0, 0])
            raise ObservationError(Diagnostic(
                f"{env_id} observation at batch index {i} is {obs[i].item()!r}, not a whole "
                f"number"), "obs", i)
        obs = obs.long()
    elif obs.dtype != torch.long:
        obs = obs.long()
    if obs.numel():
        lo, hi = torch.aminmax(obs)
        if int(lo) < 0 or int(hi) >= n:
            bad = (obs < 0) | (obs >= n)
            i = int(bad.nonzero()[0, 0])
            raise ObservationError(Diagnostic(
                f"{env_id} observation at batch index {i} is {int(obs[i])}, outside its "
                f"Discrete({n}) space (0 to {n - 1})"), "obs", i)
    dt = dtype if dtype is not None else torch.get_default_dtype()
    return obs, dt


def wrap(x: torch.Tensor) -> torch.Tensor:
    """Angle into [-pi, pi): (x + pi) mod 2 pi - pi, the mod taking the divisor's sign.
    Rounding can land the remainder on 2 pi itself; that case is folded back to -pi."""
    r = torch.remainder(x + math.pi, 2 * math.pi) - math.pi
    return torch.where(r >= math.pi, r - 2 * math.pi, r)


def select_index(i: torch.Tensor, n: int) -> torch.Tensor:
    """round(i) (half to even), clamped to [0, n - 1], as int64; NaN/inf are masked later."""
    return torch.nan_to_num(torch.round(i), nan=0.0).clamp(0, n - 1).long()


def select(x: torch.Tensor, options: tuple, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """``select(x, options...)``: option round(x) (half to even, clamped) of each sample, NaN
    where x is NaN or infinite (``lang.functions.fold``'s meaning)."""
    index = select_index(x, len(options))
    if any(isinstance(o, torch.Tensor) for o in options):
        picked = pick(index, options, device, dtype)
    else:
        picked = constant(options, device, dtype).index_select(0, index)
    return torch.where(torch.isfinite(x), picked, math.nan)


def pick(index: torch.Tensor, options: tuple, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """``select`` among options some of which are tensors: option ``index`` [B] of each
    sample (a constant option becomes a 0-dim tensor of ``dtype``)."""
    tensors = [o if isinstance(o, torch.Tensor) else torch.tensor(o, dtype=dtype, device=device)
               for o in options]
    return torch.stack(torch.broadcast_tensors(*tensors), -1).gather(-1, index.unsqueeze(-1)).squeeze(-1)


def soft_threshold(x: torch.Tensor, at: float, softness: float) -> torch.Tensor:
    """Memberships [B, 2]: (1 - u, u) with u = sigmoid((x - at) / T)."""
    up = torch.sigmoid((x - at) / softness)
    return torch.stack([1 - up, up], -1)


def soft_bins(x: torch.Tensor, edges: torch.Tensor, softness: float) -> torch.Tensor:
    """Memberships [B, len(edges) + 1]: bin i has sigmoid((x - e_(i-1)) / T) -
    sigmoid((x - e_i) / T), the outer edges being -inf and +inf."""
    up = torch.sigmoid((x.unsqueeze(-1) - edges) / softness)
    ones = torch.ones_like(up[:, :1])
    cdf = torch.cat([ones, up, torch.zeros_like(ones)], -1)
    return cdf[:, :-1] - cdf[:, 1:]


def stack_memberships(columns: list, n: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """Per-state memberships stacked into [B, S]; a folded constant fills its column."""
    return torch.stack([c if isinstance(c, torch.Tensor) else
                        torch.full((n,), float(c), dtype=dtype, device=device) for c in columns], -1)


@dataclass(frozen=True)
class Value:
    """One value the kernel's ``values`` computes, for error messages: its identifier in
    the kernel, the .intuit name (``owner#k`` for a comparison operand), what it is, its
    label and span in the source, and whether it is a number (bool lets never go NaN)."""

    ident: str
    name: str
    kind: str  # "observation" | "let" | "input"
    label: str
    span: tuple[int, int, int, int]
    numeric: bool


@functools.cache
def _constant(key: tuple, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    return torch.tensor(key[0], device=device, dtype=dtype)


def constant(values: tuple, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """A kernel's constant tuple (bin edges, select options) as a tensor, built once per
    device and dtype. Keyed by the values' repr too: -0.0 and 0.0 are equal, not the same."""
    return _constant((values, repr(values)), device, dtype)


class Encoder:
    """A kernel module's ``encode``: coerces the batch, runs the module's ``values``,
    ``states`` and ``evidence``, and checks that what it reads is finite.

    ``checked``: the identifiers (besides the observations) in which a NaN or inf is an
    error; ``columns``: the Box components the intuition reads; ``lookup``: a Discrete
    observation is looked up in a table built once per device and dtype over all OBS_N
    values. ``VALUES`` (set by ``shire_dsl.load`` from the IR) names what went bad.
    """

    def __init__(self, kernel: dict, *, box: bool, checked: tuple[str, ...] = (),
                 columns: tuple[int, ...] = (), lookup: bool = False):
        self.kernel, self.box, self.checked, self.lookup = kernel, box, checked, lookup
        self.columns = columns
        lo = columns[0] if columns else 0
        contiguous = list(columns) == list(range(lo, lo + len(columns)))
        self._cols: Any = (columns[0] if len(columns) == 1 else slice(lo, lo + len(columns))
                           if contiguous else list(columns))
        self._lookups: dict[tuple[torch.device, torch.dtype], tuple] = {}

    def __call__(self, obs: Any, dtype: torch.dtype | None = None) -> torch.Tensor:
        """The evidence of a batch: indices [B] (int64), or memberships [B, N_EVIDENCE]."""
        return self.run(obs, dtype)[0]

    def run(self, obs: Any, dtype: torch.dtype | None) -> tuple[torch.Tensor, torch.dtype]:
        """(evidence, the dtype it was computed in)."""
        k = self.kernel
        if self.box:
            obs, dt = box_obs(obs, k["OBS_N"], k["ENV_ID"], dtype)
            return self.direct(obs, dt), dt
        obs, dt = discrete_obs(obs, k["OBS_N"], k["ENV_ID"], dtype)
        if not self.lookup:
            return self.direct(obs, dt), dt
        key = (obs.device, dt)
        if key not in self._lookups:
            every = torch.arange(k["OBS_N"], device=obs.device)
            v = self.values(every, dt)
            bad = non_finite([v[i] for i in self.checked], k["OBS_N"], obs.device)
            self._lookups[key] = (self.evidence(every, dt, v), bad)
        evidence, bad = self._lookups[key]
        if bad is not None and bool(bad[obs].any()):
            self.direct(obs, dt)  # raises the error that names the value and the sample
        return evidence.index_select(0, obs), dt

    def values(self, obs: torch.Tensor, dt: torch.dtype) -> dict[str, Any]:
        """The module's values of a coerced batch, by identifier."""
        return self.kernel["values"](obs, dt)

    def states(self, obs: torch.Tensor, dt: torch.dtype, v: dict[str, Any] | None = None) -> tuple:
        """Per abstract state (declaration order): its index [B] or memberships [B, S]."""
        return self.kernel["states"](**(self.values(obs, dt) if v is None else v))

    def evidence(self, obs: torch.Tensor, dt: torch.dtype, v: dict[str, Any] | None = None):
        return self.kernel["evidence"](obs, dt, *self.states(obs, dt, v))

    def direct(self, obs: torch.Tensor, dt: torch.dtype) -> torch.Tensor:
        """Evidence computed from the observations: values, their check, then the states."""
        v = self.values(obs, dt)
        total = obs[:, self._cols].sum() if self.box and self.columns else 0.0
        for ident in self.checked:
            total = total + v[ident].sum()
        # NaN or inf in an input makes its sum non-finite (an overflow costs the exact check)
        if not math.isfinite(total):
            check_finite(self.kernel, obs, v, self.checked)
        return self.evidence(obs, dt, v)


def non_finite(values: list, n: int, device: torch.device) -> torch.Tensor | None:
    """Over a lookup of all n observations: where any of ``values`` is NaN or inf ([n]
    bool), or None if nowhere."""
    bad = torch.zeros(n, dtype=torch.bool, device=device)
    for x in values:
        bad |= ~torch.isfinite(torch.as_tensor(x, device=device))
    return bad if bool(bad.any()) else None


def _first_bad(x: Any) -> int | None:
    if not isinstance(x, torch.Tensor):
        return None if math.isfinite(float(x)) else 0
    if not x.is_floating_point():
        return None
    bad = ~torch.isfinite(x)
    if x.dim() == 0:
        return 0 if bool(bad) else None
    hits = bad.nonzero()
    return int(hits[0, 0]) if hits.numel() else None


def _describe(x: Any, i: int) -> str:
    v = float(x[i]) if isinstance(x, torch.Tensor) and x.dim() else float(x)
    return "NaN" if math.isnan(v) else ("inf" if v > 0 else "-inf")


_HINTS = {
    "observation": "the environment or a wrapper produced it; the intuition cannot encode it",
    "let": ("sqrt of a negative number, a division by zero or an overflow give NaN or inf; "
            "guard it with where() or clip()"),
    "input": "guard the expression with where() or clip()",
}


def _bad_at(x: Any, row: int) -> bool:
    if isinstance(x, torch.Tensor) and x.dim():
        return _first_bad(x[row:row + 1]) is not None
    return _first_bad(x) is not None


def check_finite(kernel: dict, obs: torch.Tensor, values: dict[str, Any],
                 checked: tuple[str, ...] = ()) -> None:
    """The slow path of the NaN/inf check: find the first bad sample and its origin.

    The kernel calls this only when the sum of its inputs is not finite. It finds the
    first batch index where an observation component or checked input is NaN or inf, then
    names the earliest value (observation, let, state input, in evaluation order) that is
    bad there: that is where the NaN or inf came from. Returns quietly if nothing is (a
    finite sum that overflowed). Without ``VALUES`` (a module imported on its own) the
    values are named by their identifiers.
    """
    meta = kernel.get("VALUES") or tuple(
        Value(i, i, "input", i, (1, 1, 1, 1), True) for i in values
        if i.startswith(f"{names.OBSERVATION}_") or i in checked)
    rows = [r for r in (_first_bad(values[m.ident]) for m in meta
                        if m.kind == "observation" or m.ident in checked) if r is not None]
    if not rows:
        return
    row = min(rows)
    for m in meta:
        x = values[m.ident]
        if not m.numeric or not _bad_at(x, row):
            continue
        what = _describe(x, row) if isinstance(x, torch.Tensor) and x.dim() else _describe(x, 0)
        message = f"{m.label} is {what} at batch index {row}"
        if m.kind == "let":
            message += ", though its inputs are finite"
        shown = m.name if m.kind != "input" else m.name.split("#")[0]
        raise ObservationError(_diagnostic(kernel, message, m.span, _HINTS[m.kind]), shown, row)


def _diagnostic(kernel: dict, message: str, span: tuple[int, int, int, int],
                hint: str | None) -> Diagnostic:
    file = kernel.get("SOURCE_FILE", "<kernel>")
    source = kernel.get("SOURCE_TEXT")
    if source is None:
        try:
            source = Path(file).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            source = None
    return Diagnostic(message, Span(*span), hint, "error", file, source)


def kernel_table(kernel: types.ModuleType) -> torch.Tensor:
    """A kernel module's table q(c | e) (float64): its TABLE, or for one too large to embed,
    the .pt file that ``shire compile`` writes beside the module."""
    if kernel.TABLE is not None:
        return torch.tensor(kernel.TABLE, dtype=torch.float64)
    from shire_dsl.io.artifacts import load_table  # only kernels with a big table

    here = getattr(kernel, "__file__", None)
    if not here:
        raise RuntimeError(f"kernel {kernel.NAME!r} embeds no table and has no file beside it")
    return load_table(Path(here).with_suffix(".pt")).table


def traceback_line(exc: BaseException, filename: str) -> int | None:
    """The innermost line of ``filename`` (a kernel) in ``exc``'s traceback, if any."""
    line, tb = None, exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename == filename:
            line = tb.tb_lineno
        tb = tb.tb_next
    return line


def load_kernel(source: str, name: str, filename: str) -> types.ModuleType:
    """Run generated kernel ``source`` in a fresh module and return the module.

    ``source`` is ours: produced by ``codegen.generate`` from the checked IR, in which user
    text appears only as sanitised identifiers and ``repr`` literals (see codegen's
    docstring). It is registered with ``linecache`` so that tracebacks show its lines.
    """
    module = types.ModuleType(name)
    module.__dict__["__file__"] = None
    linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)
    code = compile(source, filename, "exec")
    exec(code, module.__dict__)  # our generated code: see the docstring
    return module

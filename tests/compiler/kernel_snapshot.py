"""Snapshot of every kernel we can compile, to show that a compiler change keeps them bit-identical.

    python -m tests.compiler.kernel_snapshot dump before.pt   # on the old code
    python -m tests.compiler.kernel_snapshot dump after.pt    # on the new code
    python -m tests.compiler.kernel_snapshot compare before.pt after.pt

The intuitions: every .intuit file under intuitions/, benchmarks/ and tests/ that checks,
and every string literal in a test module that checks as an intuition. For each one it
records the generated source and what ``encode``, ``values`` and ``states`` give on fixed
observations (seeded random batches at several scales, the values the intuition compares
against, every Discrete value), in float32 and float64. An error is recorded as its text.
"""

from __future__ import annotations

import ast as pyast
import hashlib
import math
import re
import sys
from pathlib import Path

import torch

from shire_dsl.compiler import compile_checked
from shire_dsl.lang import ShireError, check_source

ROOT = Path(__file__).resolve().parents[2]


def _sources() -> dict[str, str]:
    """name -> .intuit text, for every candidate intuition."""
    out = {}
    for folder in ("intuitions", "benchmarks", "tests"):
        for path in sorted((ROOT / folder).rglob("*.intuit")):
            out[str(path.relative_to(ROOT))] = path.read_text(encoding="utf-8")
    for path in sorted((ROOT / "tests").rglob("*.py")):
        tree = pyast.parse(path.read_text(encoding="utf-8"))
        for node in pyast.walk(tree):
            if isinstance(node, pyast.Constant) and isinstance(node.value, str) and (
                    "intuition " in node.value and "{" in node.value):
                digest = hashlib.sha256(node.value.encode()).hexdigest()[:10]
                out[f"{path.relative_to(ROOT)}:{digest}"] = node.value  # by content, not line
    return out


def _observations(compiled, dtype: torch.dtype) -> torch.Tensor:
    env = compiled.checked.env
    if env.obs_kind == "discrete":
        return torch.arange(env.obs_n)
    g = torch.Generator().manual_seed(0)
    batches = [torch.randn(256, env.obs_n, generator=g, dtype=torch.float64) * s
               for s in (0.1, 1.0, 3.0, 30.0)]
    # The numbers the intuition is written with (edges, constants), and their neighbours,
    # where a comparison is decided by the last bit.
    pool = sorted({float(x) for s in compiled.checked.states for x in s.edges}
                  | {0.0, -0.0, 1.0, -1.0, math.pi, -math.pi, math.pi / 2, -math.pi / 2})
    pool = torch.tensor(pool + [math.nextafter(x, math.inf) for x in pool]
                        + [math.nextafter(x, -math.inf) for x in pool], dtype=torch.float64)
    picks = torch.randint(0, len(pool), (256, env.obs_n), generator=g)
    batches.append(pool[picks])
    return torch.cat(batches).to(dtype)


def _run(fn):
    try:
        return fn()
    except (ShireError, ValueError, RuntimeError) as exc:
        return f"error: {type(exc).__name__}: {exc}"


def _record(text: str, name: str) -> dict | None:
    try:
        compiled = compile_checked(check_source(text, name))
    except ShireError:
        return None
    except Exception as exc:  # an env the checker cannot make here (a custom id)
        return {"error": f"{type(exc).__name__}: {exc}"}
    rec: dict = {"source": compiled.kernel_source,
                 "line_map": compiled.kernel.LINE_MAP, "values_meta": compiled.kernel.VALUES}
    enc = compiled.kernel.encode
    for dt in (torch.float32, torch.float64):
        obs = _observations(compiled, dt)
        rec[f"encode/{dt}"] = _run(lambda obs=obs, dt=dt: enc(obs, dt))
        # in slices too: a batch whose NaN check fails still has the others' evidence
        rec[f"encode/{dt}/slices"] = [_run(lambda x=x, dt=dt: enc(x, dt)) for x in obs.split(32)]
        coerced = obs if compiled.checked.env.obs_kind == "box" else obs.long()
        v = _run(lambda c=coerced, dt=dt: enc.values(c, dt))
        if isinstance(v, dict):
            rec[f"values/{dt}"] = {k: x for k, x in v.items() if k not in ("obs", "dt")}
            rec[f"states/{dt}"] = _run(lambda c=coerced, dt=dt, v=v: enc.states(c, dt, v))
        else:
            rec[f"values/{dt}"] = v
    return rec


def dump(out: str) -> None:
    records = {}
    for name, text in _sources().items():
        rec = _record(text, name)
        if rec is not None:
            records[name] = rec
    torch.save(records, out)
    kernels = sum("source" in r for r in records.values())
    print(f"{out}: {kernels} kernels ({len(records) - kernels} not compilable here)")


def _same(a, b) -> bool:
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        if not (isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor)):
            return False
        return a.dtype == b.dtype and a.shape == b.shape and bool(
            torch.equal(a, b) or (a.is_floating_point() and torch.equal(a.isnan(), b.isnan()) and
                                  torch.equal(torch.nan_to_num(a), torch.nan_to_num(b)) and
                                  torch.equal(torch.signbit(a), torch.signbit(b))))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def _by_content(records: dict) -> dict:
    """Test strings keyed by file and content (dumps before this keyed them by line too)."""
    return {re.sub(r":\d+:(?=[0-9a-f]{10}$)", ":", k): v for k, v in records.items()}


def compare(before: str, after: str) -> int:
    a, b = (_by_content(torch.load(p, weights_only=False)) for p in (before, after))
    bad = 0
    for name in sorted(a.keys() | b.keys()):
        if name not in a or name not in b:
            print(f"only in {'after' if name in b else 'before'}: {name}")
            bad += 1
            continue
        for key in sorted(a[name].keys() | b[name].keys()):
            if not _same(a[name].get(key), b[name].get(key)):
                print(f"differs: {name} {key}")
                bad += 1
    kernels = sum("source" in r for r in a.values())
    print(f"{kernels} kernels compared, {bad} differences")
    return 1 if bad else 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "dump":
        dump(sys.argv[2])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    else:
        sys.exit(__doc__)

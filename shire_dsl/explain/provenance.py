"""Which intuition a run is scored against, and why; and what the run's own trust says of it.

A SHIRE run is scored against the intuition it trained with; a vanilla run against the
other run's, or the env's shipped default; ``--intuition`` replaces all of them. Only a
run scored against its own intuition has trust to show: trust.csv's rows are that
intuition's rows. And only a per-row trust kind's numbers are a verdict on a row: under
``returns`` trust.csv holds the whole file's gate, under a guide without the hinge nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from shire_dsl.io import runlog

# Below this final trust (trust.csv) a row counts as distrusted: explain says the policy
# overruled the intuition there, and --suggest looks for the split that explains why.
DISTRUSTED = 0.5
# The trust kinds whose trust.csv judges each row (guide/trust.py, guide/critic.py); ``returns``
# judges the whole file by its return, and its per-row numbers are the gate's factor.
ROW_VERDICT_KINDS = ("advantage", "gated", "critic")


class Provenance(Enum):
    """Why a run is scored against the intuition it is; the value is explain's wording
    (``{source}``: the run whose intuition a vanilla run borrows, or the env id)."""

    OWN = "its own"
    OVERRIDE = "--intuition"
    OTHER_RUN = "the one {source} trained with (this run is vanilla)"
    SHIPPED = "the shipped default for {source} (vanilla run)"


@dataclass(frozen=True)
class Scoring:
    """The intuition a run is scored against, and why."""

    path: Path
    provenance: Provenance
    source: str = ""  # what the wording names (OTHER_RUN: the run; SHIPPED: the env id)

    @property
    def why(self) -> str:
        return self.provenance.value.format(source=self.source)


def _same_file(a: Path, b: Path) -> bool:
    a, b = Path(a), Path(b)
    if a.resolve() == b.resolve():
        return True
    try:
        return a.read_bytes() == b.read_bytes()
    except OSError:
        return False


def scoring_intuitions(run_dirs: list[str | Path], override: str | Path | None = None
                       ) -> list[Scoring]:
    """For each run, the intuition to score it against and why (see the module docstring).
    Two SHIRE runs trained on different intuitions, without ``override``, have no common
    table: ValueError naming both."""
    from shire_dsl.ppo.config_sources import load_saved_config
    from shire_dsl.registry import default_intuition

    configs = [load_saved_config(Path(d) / runlog.CONFIG_FILE) for d in run_dirs]
    if override is not None:
        return [Scoring(Path(override), Provenance.OWN if c.intuition and _same_file(
            Path(c.intuition), Path(override)) else Provenance.OVERRIDE) for c in configs]
    trained = [(str(d), Path(c.intuition)) for d, c in zip(run_dirs, configs, strict=True)
               if c.intuition]
    for d, path in trained:
        if not path.is_file():
            raise ValueError(f"{d} trained with {path}, which is no longer there; "
                             "pass --intuition FILE")
    if len(trained) == 2 and not _same_file(trained[0][1], trained[1][1]):
        raise ValueError(f"the runs trained on different intuitions ({trained[0][0]}: "
                         f"{trained[0][1]}; {trained[1][0]}: {trained[1][1]}); "
                         "pass --intuition FILE to score both against one")
    if trained:
        d, path = trained[0]
        return [Scoring(Path(c.intuition), Provenance.OWN) if c.intuition else
                Scoring(path, Provenance.OTHER_RUN, d) for c in configs]
    env_id = configs[0].env_id
    path = default_intuition(env_id)
    if path is None:
        raise ValueError(f"{run_dirs[0]}: a vanilla run of {env_id}, and no shipped "
                         "intuition for it; pass --intuition FILE")
    return [Scoring(path, Provenance.SHIPPED, env_id) for _ in configs]


def row_verdicts(run_dir: str | Path) -> bool:
    """Whether the run's trust judged rows (a kind in :data:`ROW_VERDICT_KINDS`, with the
    hinge pull it gates)."""
    from shire_dsl.guide.mechanisms import resolve_parts
    from shire_dsl.ppo.config_sources import load_saved_config

    config = load_saved_config(Path(run_dir) / runlog.CONFIG_FILE)
    if config.intuition_trust not in ROW_VERDICT_KINDS:
        return False
    return config.guide is None or any(k == "hinge" for k, _ in resolve_parts(config.guide))


def own_trust(run_dir: str | Path, scoring: Scoring, n_evidence: int) -> list[float] | None:
    """The run's final trust in each row of the intuition it is scored against, where that
    is the one it trained with and its trust judged rows (None otherwise, or where it had
    no trust)."""
    if scoring.provenance is not Provenance.OWN or not row_verdicts(run_dir):
        return None
    return runlog.final_trust(run_dir, n_evidence)

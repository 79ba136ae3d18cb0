"""The identifiers of a generated kernel, made in one place (Jinja2's ``temporary_identifier``).

Every name in a kernel is one of these, and no two kinds can meet:

- ``o_<name>``, ``l_<name>``, ``s_<name>``, ``n_<name>``: an observation, let, abstract state
  or node, the user's name sanitised (``user``);
- ``x_<state>``: the input of a threshold or bins state (``state_input``);
- ``h<k>_<owner>``: the k-th comparison operand of a let or cases state, computed into a
  value of its own so that it is named in errors (``operand``);
- ``t<n>_<part>``: the n-th temporary, taken out of the value ``<part>`` (``temporary``);
- ``<o_name>_i``: a decode digit as a whole number (``digit_index``);
- ``c<k>``, ``m<k>``, ``left``: a soft cases state's k-th condition, membership and what
  the earlier cases left (``case_condition``, ``case_membership``, ``LEFT``);
- upper case: the module's constants (``MODULE_NAMES``, ``state_constants``).

User names start with a letter or ``_`` (the grammar), so a prefix of a letter and ``_``,
or a letter and digits, keeps them clear of Python keywords and of each other.
"""

from __future__ import annotations

import keyword
import re

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")

OBSERVATION, LET, STATE, NODE, INPUT = "o", "l", "s", "n", "x"

# The module-level names every kernel defines (and ``shire_dsl.load`` adds).
MODULE_NAMES = frozenset({"NAME", "ENV_ID", "SOURCE_FILE", "SOURCE_TEXT", "OBS_N", "N_EVIDENCE",
                          "TABLE", "VALUES", "LINE_MAP"})

LEFT = "left"  # a soft cases state: the membership no earlier case took
COLUMNS = "cols"  # the observation components the kernel reads, as contiguous rows
MEMBERSHIPS = "m"  # soft evidence, as it is built up state by state


def user(name: str, prefix: str) -> str:
    """A Python identifier for a user name: ``prefix`` + the name with anything unsafe replaced.

    The grammar already limits names to ``[A-Za-z_][A-Za-z0-9_]*``; the prefix keeps them
    clear of Python keywords and of the generated module's own names whatever they are.
    """
    cleaned = re.sub(r"[^A-Za-z0-9_]", "_", name) or "_"
    ident = f"{prefix}_{cleaned}"
    assert _IDENT.match(ident) and not keyword.iskeyword(ident), ident
    return ident


def stem(ident: str) -> str:
    """The user's part of a user name's identifier (``l_bearing`` -> ``bearing``)."""
    return ident[2:]


def state_input(state_ident: str) -> str:
    return f"{INPUT}_{stem(state_ident)}"


def operand(owner_ident: str, k: int) -> str:
    return f"h{k}_{stem(owner_ident)}"


def digit_index(obs_ident: str) -> str:
    return f"{obs_ident}_i"


def case_condition(k: int) -> str:
    return f"c{k}"


def case_membership(k: int) -> str:
    return f"m{k}"


def temporary(n: int, part: str) -> str:
    """The n-th temporary of a kernel, named after the value it is part of."""
    return f"t{n}_{part}"


def is_temporary(ident: str) -> bool:
    return ident.startswith("t")


def part_of(target: str) -> str:
    """What a temporary taken out of ``target`` is named after: the user's name where the
    target is a let, a state or a state's input, else the target itself."""
    return stem(target) if target[:2] in (f"{LET}_", f"{INPUT}_", f"{STATE}_") else target


def state_constants(states) -> dict[str, tuple[str, ...]]:
    """Per abstract state, the module constant naming each of its states (``LEAN_LEFT``),
    and under ``<state>#edges`` the name of a bins state's edges (``TILT_EDGES``)."""
    taken = set(MODULE_NAMES)
    out = {}

    def unique(name: str) -> str:
        while name in taken:
            name += "_"
        taken.add(name)
        return name

    for s in states:
        if s.kind == "bins":
            out[s.name + "#edges"] = (unique(f"{s.name}_EDGES".upper()),)
    for s in states:
        out[s.name] = tuple(unique(f"{s.name}_{value}".upper()) for value in s.states)
    return out

"""Text to typed AST. Syntax errors become ``ShireError`` with a span and a readable message
(worded by :mod:`.syntax`).

Nothing here recurses on the input: lark's LALR parser keeps its own stack, the tree is
turned into the AST by a non-recursive transformer, and the nesting depth of every
expression is measured with an explicit stack and held to ``limits.MAX_NESTING``, so that
the later phases (which walk expressions recursively) only ever see shallow trees.
"""

from __future__ import annotations

import contextvars
import dataclasses
import functools
import hashlib
import os
import re
import sys
from pathlib import Path

from lark import Lark, Token, Transformer_NonRecursive, v_args
from lark.exceptions import UnexpectedInput, VisitError

from shire_dsl.lang import ast
from shire_dsl.lang.cachedir import cache_folder
from shire_dsl.lang.errors import Diagnostic, ShireError, Span
from shire_dsl.lang.limits import BOM, MAX_FILE_BYTES, MAX_NESTING, too_large
from shire_dsl.lang.syntax import syntax_diagnostic

# The comments of the parse in progress, handed over by the lexer (COMMENT is an ignored
# terminal, and lark calls an ignored terminal's callback too); None: nobody is collecting.
_COMMENTS: contextvars.ContextVar[list[Token] | None] = contextvars.ContextVar(
    "shire_comments", default=None)


def _collect_comment(tok: Token) -> Token:
    collected = _COMMENTS.get()
    if collected is not None:
        collected.append(tok)
    return tok


@functools.cache
def _lark() -> Lark:
    return Lark.open(
        "grammar.lark",
        rel_to=__file__,
        start=["start", "guide_text"],
        parser="lalr",
        strict=True,
        propagate_positions=True,
        maybe_placeholders=True,
        lexer_callbacks={"COMMENT": _collect_comment},
        cache=grammar_cache_file(),
    )


def grammar_cache_file() -> str | bool:
    """Where the built parser is kept between processes (False: nowhere writable).

    Building it compares every pair of terminals (the strict check), some 0.5 s of each
    ``shire check``; loading it takes 40 ms. Lark stores a hash of the grammar text, its
    options (strict included) and its version in the file and builds afresh, strictly,
    when one differs or the file is torn, so a stale file costs one build, never a parse.
    The file is the user's own (``$XDG_CACHE_HOME`` or ``~/.cache``), not a shared /tmp
    name, because lark unpickles it."""
    import lark

    grammar = (Path(__file__).parent / "grammar.lark").read_bytes()
    key = hashlib.sha256(grammar + f"{lark.__version__} {sys.version_info[:2]}".encode()).hexdigest()
    folder = cache_folder()
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return False
    return os.path.join(folder, f"grammar-{key[:16]}.lark-cache")


@dataclasses.dataclass(frozen=True)
class Comment:
    """A ``# ...`` comment as the lexer saw it: where it starts, and its text."""

    line: int
    column: int
    text: str


def _tok_span(tok: Token) -> Span:
    return Span.of_token(tok)


def _meta_span(meta) -> Span:
    if getattr(meta, "empty", True):
        return ast.NOWHERE
    return Span(meta.line, meta.column, meta.end_line, meta.end_column)


def _ident(tok: Token) -> ast.Ident:
    return ast.Ident(str(tok), _tok_span(tok))


def _number(tok: Token) -> ast.Number:
    return ast.Number(float(str(tok)), str(tok), _tok_span(tok))


ESCAPES = {"n": "\n", "t": "\t", "\\": "\\", '"': '"'}  # what a backslash may precede in a string


def _unquote(tok: Token) -> str:
    """A STRING token's text; an escape other than ``ESCAPES`` is an error at its column
    (it would be dropped silently otherwise, and fmt would rewrite the string)."""
    body = str(tok)[1:-1]
    for m in re.finditer(r"\\(.)", body):
        if m.group(1) not in ESCAPES:
            column = tok.column + 1 + m.start()
            valid = ", ".join("\\" + e for e in ESCAPES)
            raise ShireError([Diagnostic(
                f"unknown escape '\\{m.group(1)}' in a string", Span(tok.line, column, tok.line, column + 2),
                f"the escapes are {valid}; write \\\\ for a backslash")])
    return re.sub(r"\\(.)", lambda m: ESCAPES[m.group(1)], body)


@v_args(meta=True)
class _ToAst(Transformer_NonRecursive):
    """Rule name -> AST node. Positions come from ``meta`` (rules) or the tokens."""

    def start(self, meta, children):
        return children[0]

    def intuition(self, meta, children):
        name, env, kwargs, *items = children
        end = Span(meta.end_line, meta.end_column - 1, meta.end_line, meta.end_column)
        return ast.IntuitionFile(
            _ident(name), _unquote(env), tuple(items), _meta_span(meta), _tok_span(env), end,
            kwargs or (),
        )

    def env_with(self, meta, children):
        return tuple(children)

    def env_kwarg(self, meta, children):
        name, (kind, text) = children
        return ast.EnvKwarg(_ident(name), kind, text, _meta_span(meta))

    def kwarg_string(self, meta, children):
        return "string", _unquote(children[0])

    def kwarg_number(self, meta, children):
        return "number", str(children[0])

    def kwarg_negative(self, meta, children):
        return "number", "-" + str(children[0])

    def kwarg_name(self, meta, children):
        return "name", str(children[0])

    def description(self, meta, children):
        return ast.Description(_unquote(children[0]), _meta_span(meta))

    def observe_index(self, meta, children):
        return ast.ObserveIndex(tuple(children), _meta_span(meta))

    def obs_binding(self, meta, children):
        name, index = children
        return ast.ObsBinding(_ident(name), _number(index), _meta_span(meta))

    def observe_decode(self, meta, children):
        names = tuple(_ident(t) for t in children if t.type == "NAME")
        radices = tuple(_number(t) for t in children if t.type == "NUMBER")
        return ast.ObserveDecode(names, radices, _meta_span(meta))

    def let_decl(self, meta, children):
        name, value = children
        return ast.Let(_ident(name), value, _meta_span(meta))

    def state_decl(self, meta, children):
        name, states, encoder, softness = children
        return ast.StateDecl(_ident(name), states, encoder, softness, _meta_span(meta))

    def state_names(self, meta, children):
        return tuple(_ident(t) for t in children)

    def threshold(self, meta, children):
        value, at = children
        return ast.Threshold(value, at, _meta_span(meta))

    def bins(self, meta, children):
        value, *edges = children
        return ast.Bins(value, tuple(edges), _meta_span(meta))

    def cases(self, meta, children):
        return ast.Cases(tuple(children), _meta_span(meta))

    def case_if(self, meta, children):
        state, cond = children
        return ast.Case(_ident(state), cond, _meta_span(meta))

    def case_otherwise(self, meta, children):
        return ast.Case(_ident(children[0]), None, _meta_span(meta))

    def softness(self, meta, children):
        return children[0]

    def node_decl(self, meta, children):
        name, states, parents, *rows = children
        return ast.NodeDecl(_ident(name), states, parents or (), tuple(rows), _meta_span(meta))

    def given(self, meta, children):
        return tuple(_ident(t) for t in children)

    def row(self, meta, children):
        (key, is_tuple), *probs = children
        return ast.Row(key, tuple(probs), _meta_span(meta), is_tuple)

    def key_tuple(self, meta, children):
        return tuple(_ident(t) for t in children if t is not None), True

    def key_name(self, meta, children):
        return (_ident(children[0]),), False

    def key_default(self, meta, children):
        return None, True

    def actions_discrete(self, meta, children):
        return ast.ActionsDiscrete(tuple(children), _meta_span(meta))

    def action_entry(self, meta, children):
        index, *assignments = children
        return ast.ActionEntry(_number(index), tuple(assignments), _meta_span(meta))

    def assignment(self, meta, children):
        node, state = children
        return ast.Assignment(_ident(node), _ident(state), _meta_span(meta))

    def actions_box(self, meta, children):
        return ast.ActionsBox(tuple(children), _meta_span(meta))

    def box_node(self, meta, children):
        dim, node = children
        return ast.BoxEntry(_number(dim), _ident(node), _meta_span(meta))

    def box_free(self, meta, children):
        return ast.BoxEntry(_number(children[0]), None, _meta_span(meta))

    def loss_decl(self, meta, children):
        kind, *options = children
        fields: dict[str, object] = {}
        spans: list[tuple[str, ast.Span]] = []
        duplicates: list[tuple[str, ast.Span]] = []
        for key, value, span in options:
            if key in fields:
                duplicates.append((key, span))
                continue
            spans.append((key, span))
            if key == "schedule":
                fields["schedule"], fields["schedule_value"], fields["schedule_window"] = value
            elif key == "trust":
                fields["trust"], fields["trust_settings"] = value
            else:
                fields[key] = value
        if duplicates:
            key, span = duplicates[0]
            raise ShireError([Diagnostic(f"loss option '{key}' is given twice", span,
                                         "give each loss option at most once")])
        return ast.LossDecl(str(kind), span=_meta_span(meta), option_spans=tuple(spans), **fields)

    def margin(self, meta, children):
        return "margin", children[0], _meta_span(meta)

    def weights(self, meta, children):
        return "weights", tuple(children), _meta_span(meta)

    def weight(self, meta, children):
        node, value = children
        return ast.Weight(_ident(node), value, _meta_span(meta))

    def coef(self, meta, children):
        return "coef", children[0], _meta_span(meta)

    def schedule(self, meta, children):
        kind, value, window = children
        return "schedule", (str(kind), value, window), _meta_span(meta)

    def trust(self, meta, children):
        kind, *settings = children
        return "trust", (str(kind), tuple(settings)), _meta_span(meta)

    def trust_prior(self, meta, children):
        return ast.TrustSetting("prior", children[0], _meta_span(meta))

    def trust_rate(self, meta, children):
        return ast.TrustSetting("rate", children[0], _meta_span(meta))

    def guide_decl(self, meta, children):
        return ast.GuideDecl(tuple(children), _meta_span(meta))

    guide_text = guide_decl

    def guide_term(self, meta, children):
        kind, *options = children
        return ast.GuideTerm(_ident(kind), tuple(options), _meta_span(meta))

    def guide_option(self, meta, children):
        name, value = children
        return ast.GuideOption(_ident(name), value, _meta_span(meta))

    def guide_number(self, meta, children):
        return _number(children[0])

    def guide_negative(self, meta, children):
        tok = children[0]
        return ast.Number(-float(str(tok)), f"-{tok}", _meta_span(meta))

    # expressions
    def or_op(self, meta, children):
        return ast.Binary("or", children[0], children[1], _meta_span(meta))

    def and_op(self, meta, children):
        return ast.Binary("and", children[0], children[1], _meta_span(meta))

    def not_op(self, meta, children):
        return ast.Unary("not", children[0], _meta_span(meta))

    def compare(self, meta, children):
        left, op, right = children
        return ast.Binary(str(op), left, right, _meta_span(meta))

    def binary(self, meta, children):
        left, op, right = children
        return ast.Binary(str(op), left, right, _meta_span(meta))

    def neg(self, meta, children):
        return ast.Unary("-", children[0], _meta_span(meta))

    def pos(self, meta, children):
        return ast.Unary("+", children[0], _meta_span(meta))

    def number(self, meta, children):
        return _number(children[0])

    def name(self, meta, children):
        tok = children[0]
        return ast.Name(str(tok), _tok_span(tok))

    def call(self, meta, children):
        func, *args = children
        if args == [None]:
            args = []
        return ast.Call(_ident(func), tuple(args), _meta_span(meta))


# The nodes that nest a level: an operator or a call (a number or a name is a leaf).
_LEVELS = (ast.Unary, ast.Binary, ast.Call)


def _too_deep(tree: ast.IntuitionFile) -> Diagnostic | None:
    """The first expression nested deeper than ``MAX_NESTING``, as an error; else None.

    An explicit stack of (node, depth); depth counts the operators and calls from the
    outermost, so that ``MAX_NESTING`` of them (a 101-term sum, 100 unary minuses) pass."""
    stack: list[tuple[object, int]] = [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, tuple):  # children pushed last-first: the first is found first
            stack += [(child, depth) for child in reversed(node)]
            continue
        if not dataclasses.is_dataclass(node):
            continue
        if isinstance(node, _LEVELS):
            depth += 1
            if depth > MAX_NESTING:
                return _nesting_error(node)
        for f in reversed(dataclasses.fields(node)):
            if f.compare:  # spans are not compared, and hold no expressions
                stack.append((getattr(node, f.name), depth))
    return None


def _nesting_error(node: ast.Expr) -> Diagnostic:
    # At the subexpression one level past the limit: where a run of unary minuses becomes
    # too deep, and where a left-nested chain such as a + b + c starts.
    return Diagnostic(
        f"expression nests more than {MAX_NESTING} levels deep", node.span,
        f"each operator of a chain such as a + b + c, and each unary minus, nests one level "
        f"(parentheses alone do not); the limit is {MAX_NESTING}: split it into let bindings")


def parse_with_comments(text: str, file: str = "<input>"
                        ) -> tuple[ast.IntuitionFile, tuple[Comment, ...]]:
    """``parse``, and the file's comments in source order (for the formatter)."""
    collected: list[Token] = []
    reset = _COMMENTS.set(collected)
    try:
        tree = parse(text, file)
    finally:
        _COMMENTS.reset(reset)
    return tree, tuple(Comment(t.line, t.column, str(t).rstrip()) for t in collected)


def parse_guide(text: str, file: str = "<guide>") -> ast.GuideDecl:
    """Parse the text of a guide clause after the keyword, ``prior beta 2 + rollin``
    (as ``--set guide=...`` gives it); columns in errors count in ``text``."""
    try:
        tree = _lark().parse(text, start="guide_text")
    except UnexpectedInput as exc:
        raise ShireError([syntax_diagnostic(exc, text, _lark().terminals).with_file(file, text)]) from None
    return _ToAst().transform(tree)


def parse(text: str, file: str = "<input>") -> ast.IntuitionFile:
    """Parse ``text``; raise ``ShireError`` (with file, line and column) on any syntax error.

    A leading byte-order mark is ignored; text over ``MAX_FILE_BYTES`` or with expressions
    nested deeper than ``MAX_NESTING`` is an error too."""
    if len(text) > MAX_FILE_BYTES // 4 and len(text.encode("utf-8")) > MAX_FILE_BYTES:
        raise too_large(len(text.encode("utf-8")), file)
    text = text.removeprefix(BOM)
    if not text.strip() or all(
        not ln.strip() or ln.strip().startswith("#") for ln in text.splitlines()
    ):
        raise ShireError([Diagnostic(
            "empty file: nothing to check", Span.point(1, 1),
            'an .intuit file holds one block: intuition NAME for "Env-v1" { ... }',
            file=file, source=text)])
    try:
        tree = _lark().parse(text, start="start")
    except UnexpectedInput as exc:
        raise ShireError([syntax_diagnostic(exc, text, _lark().terminals).with_file(file, text)]) from None
    try:
        result = _ToAst().transform(tree)
    except VisitError as exc:  # errors raised inside the transformer arrive wrapped
        inner = exc.orig_exc
        if isinstance(inner, ShireError):
            raise ShireError([d.with_file(file, text) for d in inner.diagnostics]) from None
        raise
    deep = _too_deep(result)
    if deep is not None:
        raise ShireError([deep.with_file(file, text)])
    return result


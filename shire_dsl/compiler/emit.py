"""Writing a kernel's lines: one call per line, which records the .intuit line it comes from.

Mako's ``pygen`` and Jinja2's ``CodeGenerator.newline(node)`` in one small class: ``line``
writes a line and, where the source line changes, first a comment naming it
(``# cartpole.intuit:12  state lean ...``) and a block of the line map. What must be
written before what it depends on (a function's signature lists what its body read; the
imports follow from what the module used) is written into a ``child`` buffer first and
``splice``d in after, its blocks moved with it.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field

from shire_dsl.compiler.ir import IntuitionIR

WIDTH = 110  # the project's line length (pyproject.toml)


def clean(text: str) -> str:
    """``text`` without control characters, for a comment."""
    return "".join(ch if ch.isprintable() else " " for ch in text)


@dataclass
class Buffer:
    """Lines, and per block of them [first, last, .intuit line] (1-based, in this buffer)."""

    lines: list[str] = field(default_factory=list)
    blocks: list[list[int]] = field(default_factory=list)
    open: list[int] | None = None  # the block being written


class Emitter:
    """The module's lines as they are written, and the .intuit line each block came from."""

    def __init__(self, ir: IntuitionIR):
        self.ir = ir
        self.depth = 0
        self.buf = Buffer()

    def line(self, text: str = "", src: int | None = None) -> None:
        """Write one line. ``src``: the .intuit line it comes from; a line from another
        source line than the block being written opens a block with a comment naming it."""
        buf = self.buf
        if src is None:
            buf.open = None
        elif buf.open is None or buf.open[2] != src:
            self.pointer(src)
        buf.lines.append("    " * self.depth + text if text else "")
        if buf.open is not None:
            buf.open[1] = len(buf.lines)

    def pointer(self, src: int) -> None:
        """``# file.intuit:N  <line N>``, opening the block of source line N."""
        text = f"# {self.ir.where(src)}  {self.ir.line_text(src)}".rstrip()
        room = self.room()
        if len(text) > room:
            text = text[: room - 3].rstrip() + "..."
        buf = self.buf
        buf.lines.append("    " * self.depth + text)
        buf.open = [len(buf.lines), len(buf.lines), src]
        buf.blocks.append(buf.open)

    def packed(self, head: str, pieces: list[str], tail: str, hang: int) -> None:
        """``head`` + the pieces of one statement, each continuation ``hang`` spaces in,
        ``tail`` after the last."""
        for i, piece in enumerate(pieces):
            self.line((head if i == 0 else " " * hang) + piece + (tail if i == len(pieces) - 1 else ""))

    def room(self) -> int:
        return WIDTH - 4 * self.depth

    @contextmanager
    def child(self, indent: int = 0):
        """What the block writes goes into a buffer of its own, ``indent`` levels deeper,
        to be ``splice``d in once what comes before it is known."""
        outer, self.buf = self.buf, Buffer()
        self.depth += indent
        try:
            yield self.buf
        finally:
            self.buf = outer
            self.depth -= indent

    def splice(self, child: Buffer) -> None:
        """Write ``child``'s lines here; its blocks move with them, its open block stays open."""
        buf, offset = self.buf, len(self.buf.lines)
        buf.lines += child.lines
        moved = {id(b): [b[0] + offset, b[1] + offset, b[2]] for b in child.blocks}
        buf.blocks += moved.values()
        buf.open = None if child.open is None else moved[id(child.open)]

    def function(self, name: str, params: list[str], doc: str, body: Buffer) -> None:
        """``def name(params):``, its docstring, and ``body`` (written one level in)."""
        self.line()
        self.line()
        for text in signature(name, params):
            self.line(text)
        self.depth += 1
        self.line(f'"""{doc}"""')
        self.depth -= 1
        self.splice(body)
        self.buf.open = None


def signature(name: str, params: list[str]) -> list[str]:
    """``def name(params):``, the parameters packed under the bracket where they are many."""
    head = f"def {name}("
    pieces = pack(params, WIDTH - len(head) - 2)
    return [(head if i == 0 else " " * len(head)) + piece for i, piece in enumerate(pieces[:-1])] + [
        (head if len(pieces) == 1 else " " * len(head)) + pieces[-1] + "):"]


def pack(items: list[str], width: int, sep: str = ", ") -> list[str]:
    """``items`` joined by ``sep`` into as few pieces of at most ``width`` as they fit in."""
    pieces = [items[0]]
    for item in items[1:]:
        if len(pieces[-1]) + len(sep) + len(item) <= width:
            pieces[-1] += sep + item
        else:
            pieces[-1] += sep.rstrip()
            pieces.append(item)
    return pieces

"""Checking a TOML input file line by line: where each key is, one mistake, a hint.

Shared by the scenario files (``vinjector.scenario``) and the study files
(``vinjector.sweep``), which report every mistake with its line and a suggestion.

``tomllib`` gives values but no positions, and ``scenario check`` must point at the line of
every mistake. ``LineMap`` is a light structural scanner, run only on text that ``tomllib``
has already accepted: it follows table headers (``[a.b]``, ``[[steps]]``), keys (bare,
quoted, dotted), inline tables and arrays, and skips strings and comments. It does not
interpret values.

A path is a tuple of keys and array indices, as in the parsed document:
``("steps", 3, "expect", "Quantity")`` for the ``Quantity`` key of the fourth ``[[steps]]``.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any

Path = tuple


@dataclass
class Mistake:
    """One thing wrong in an input file."""

    path: str
    line: int | None
    message: str
    hint: str = ""

    def __str__(self) -> str:
        where = f"{self.path}:{self.line}" if self.line else self.path
        text = f"{where}: {self.message}"
        if self.hint:
            text += f" (hint: {self.hint})"
        return text


def suggest(word: str, options) -> str:
    """A hint for an unknown ``word``: the closest of ``options``, or all of them if few."""
    options = list(options)
    close = difflib.get_close_matches(str(word), options, n=1, cutoff=0.6)
    if close:
        return f"did you mean {close[0]!r}?"
    if len(options) <= 12:
        return "expected one of: " + ", ".join(options)
    return ""


class LineMap:
    """Line numbers (1-based) of the keys and array elements of one TOML text."""

    def __init__(self, text: str):
        self.lines: dict[Path, int] = {}
        self._text = text
        self._pos = 0
        self._line = 1
        self._aot: dict[Path, int] = {}  # array-of-tables path -> last index
        try:
            self._scan()
        except (IndexError, ValueError, RecursionError):  # pragma: no cover - valid TOML
            pass

    def line_of(self, path: Path) -> int | None:
        """The line of ``path``, or of its nearest ancestor that has one."""
        path = tuple(path)
        while path:
            if path in self.lines:
                return self.lines[path]
            path = path[:-1]
        return None

    # -- scanner -----------------------------------------------------------------------

    def _peek(self, n: int = 1) -> str:
        return self._text[self._pos : self._pos + n]

    def _advance(self, n: int = 1) -> None:
        chunk = self._text[self._pos : self._pos + n]
        self._line += chunk.count("\n")
        self._pos += n

    def _skip_ws(self, newlines: bool) -> None:
        while self._pos < len(self._text):
            c = self._text[self._pos]
            if c in " \t\r" or (newlines and c == "\n"):
                self._advance()
            elif c == "#":
                while self._pos < len(self._text) and self._text[self._pos] != "\n":
                    self._pos += 1
            else:
                return

    def _guard(self) -> None:
        """Stop on text that is not TOML after all (end of text inside a value, or no
        progress): the map keeps what it found so far."""
        if self._pos >= len(self._text) or self._pos == getattr(self, "_last_guard", -1):
            raise ValueError("unexpected text")
        self._last_guard = self._pos

    def _record(self, path: Path, line: int) -> None:
        self.lines.setdefault(path, line)

    def _scan(self) -> None:
        table: Path = ()
        while True:
            self._skip_ws(newlines=True)
            if self._pos >= len(self._text):
                return
            line = self._line
            self._guard()
            if self._peek(2) == "[[":
                self._advance(2)
                key = self._key_path()
                self._skip_ws(False)
                self._advance(2)  # ]]
                base = self._resolve(key[:-1]) + (key[-1],)
                index = self._aot.get(base, -1) + 1
                self._aot[base] = index
                # Nested arrays of tables restart under a new parent element.
                for other in [p for p in self._aot if p[: len(base)] == base and p != base]:
                    del self._aot[other]
                table = base + (index,)
                self._record(base, line)
                self._record(table, line)
            elif self._peek() == "[":
                self._advance()
                key = self._key_path()
                self._skip_ws(False)
                self._advance()  # ]
                table = self._resolve(key)
                self._record(table, line)
            else:
                self._key_value(table)

    def _resolve(self, key: tuple[str, ...]) -> Path:
        """Turn a header's dotted key into a path, with the current index of every array of
        tables it passes through (``[steps.expect]`` -> ``("steps", 3, "expect")``)."""
        path: Path = ()
        for part in key:
            path = path + (part,)
            if path in self._aot:
                path = path + (self._aot[path],)
        return path

    def _key_value(self, table: Path) -> None:
        line = self._line
        key = self._key_path()
        path = table + key
        for i in range(1, len(key) + 1):
            self._record(table + key[:i], line)
        self._skip_ws(False)
        self._advance()  # =
        self._skip_ws(False)
        self._value(path)

    def _key_path(self) -> tuple[str, ...]:
        parts = []
        while True:
            self._skip_ws(False)
            c = self._peek()
            if c == '"' or c == "'":
                parts.append(self._string())
            else:
                start = self._pos
                while self._pos < len(self._text) and (
                    self._text[self._pos].isalnum() or self._text[self._pos] in "_-"
                ):
                    self._pos += 1
                parts.append(self._text[start : self._pos])
            self._skip_ws(False)
            if self._peek() == ".":
                self._advance()
                continue
            return tuple(parts)

    def _string(self) -> str:
        quote = self._peek()
        if self._peek(3) == quote * 3:
            self._advance(3)
            end = self._text.index(quote * 3, self._pos)
            # A closing run may be up to five quotes long; the last three close it.
            while self._text[end + 3 : end + 4] == quote:
                end += 1
            value = self._text[self._pos : end]
            self._advance(end + 3 - self._pos)
            return value
        self._advance()
        out = []
        while True:
            c = self._text[self._pos]
            if quote == '"' and c == "\\":
                out.append(self._text[self._pos : self._pos + 2])
                self._advance(2)
                continue
            self._advance()
            if c == quote:
                return "".join(out)
            out.append(c)

    def _value(self, path: Path) -> None:
        c = self._peek()
        if c == "{":
            self._advance()
            while True:
                self._skip_ws(False)
                self._guard()
                if self._peek() == "}":
                    self._advance()
                    return
                if self._peek() == ",":
                    self._advance()
                    continue
                self._key_value(path)
        elif c == "[":
            self._advance()
            index = 0
            while True:
                self._skip_ws(True)
                self._guard()
                if self._peek() == "]":
                    self._advance()
                    return
                if self._peek() == ",":
                    self._advance()
                    continue
                self._record(path + (index,), self._line)
                self._value(path + (index,))
                index += 1
        elif c in "\"'":
            self._string()
        else:
            while self._pos < len(self._text) and self._text[self._pos] not in ",]}\n#":
                self._pos += 1


def nesting_depth(value: Any, limit: int) -> int:
    """Nesting depth of parsed TOML (tables and arrays), counted no further than
    ``limit + 1`` and without recursion."""
    depth, level = 0, [value]
    while level and depth <= limit:
        nxt = []
        for v in level:
            if isinstance(v, dict):
                nxt.extend(x for x in v.values() if isinstance(x, (dict, list)))
            elif isinstance(v, list):
                nxt.extend(x for x in v if isinstance(x, (dict, list)))
        if nxt:
            depth += 1
        level = nxt
    return depth

"""The one exception type of the configuration layer, and the helpers that word its messages.

Every message is one line: ``"<source>: <dotted key>: expected <what>, got <given>"``, with a
did-you-mean suggestion where a name was mistyped.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["ScenarioError", "suggest", "show", "clip", "num"]


class ScenarioError(ValueError):
    """A scenario (file, TOML text, mapping, typed edit or override) is not valid.

    ``str(err)`` is one line: ``"<source>: <key>: <message>"`` (source and key when known).
    Attributes ``key`` (dotted, e.g. ``"solver.N"``) and ``source`` (file, built-in name,
    ``"--set"``) say where the mistake is.
    """

    def __init__(self, message: str, *, key: str | None = None, source: str | None = None):
        self.message = message
        self.key = key
        self.source = source
        super().__init__(self._text())

    def _text(self) -> str:
        parts = [p for p in (self.source, self.key) if p]
        parts.append(self.message)
        text = ": ".join(parts)
        if not text.isprintable():  # a key or value from a file may hold newlines, escapes, ...
            text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
        return text

    def with_source(self, source: str | None) -> "ScenarioError":
        """The same error, attributed to ``source`` unless it already has one."""
        if self.source or not source:
            return self
        return type(self)(self.message, key=self.key, source=source)

    def __reduce__(self):  # keep pickling (multiprocessing, dask) working
        return (_rebuild_error, (type(self), self.message, self.key, self.source))

    def __str__(self) -> str:
        return self._text()


def _rebuild_error(cls, message, key, source):
    return cls(message, key=key, source=source)


def suggest(word: Any, candidates: Iterable[str]) -> str:
    """``" (did you mean 'x'?)"`` for the closest candidate, or ``""``."""
    close = difflib.get_close_matches(str(word), list(candidates), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def clip(text: str, n: int = 60) -> str:
    """``text`` cut to ``n`` characters."""
    return text if len(text) <= n else text[: n - 3] + "..."


def _fmt_float(v: float) -> str:
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


def show(value: Any) -> str:
    """Short description of a given value for messages (``string 'x'``, ``boolean true``, ...)."""
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {clip(value)!r}"
    if isinstance(value, float):
        return _fmt_float(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, (list, tuple)):
        text = "[" + ", ".join(show(v) if not isinstance(v, str) else repr(v) for v in value) + "]"
        return text if len(text) <= 80 else text[:77] + "...]"
    return f"{type(value).__name__} {value!s}"


def num(v: float) -> str:
    """A bound or value as written in a message: ``0``, ``2.5``, ``1e-06``."""
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else repr(float(v))

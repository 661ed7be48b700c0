"""Progress bars (tqdm) for the long commands, and the package's logger.

Bars go to stderr and only when it is a terminal (``enabled=None``), so pipes, CI logs and
tests stay clean. Messages go through ``logging.getLogger("spacempc")``; the CLI shows INFO and
above on stderr (:func:`configure_logging`).
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Iterable

__all__ = ["progress", "configure_logging", "log"]

log = logging.getLogger("spacempc")


def _is_tty() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # closed or replaced stream
        return False


def progress(iterable: Iterable | None = None, *, desc: str, total: int | None = None,
             unit: str = "it", enabled: bool | None = None):
    """``tqdm(iterable)`` on stderr when ``enabled`` (``None``: when stderr is a terminal);
    otherwise a silent bar with the same methods (``update``, ``set_postfix_str``, ``close``)."""
    from tqdm.auto import tqdm

    disable = not (_is_tty() if enabled is None else enabled)
    return tqdm(iterable, desc=desc, total=total, unit=unit, disable=disable, file=sys.stderr,
                dynamic_ncols=True)


def configure_logging(level: int = logging.INFO) -> None:
    """Show the ``spacempc`` logger's messages (``level`` and above) on stderr, once."""
    if any(getattr(h, "_spacempc", False) for h in log.handlers):
        log.setLevel(level)
        return
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("spacempc: %(message)s"))
    handler._spacempc = True  # type: ignore[attr-defined]
    log.addHandler(handler)
    log.setLevel(level)

"""``torch.compile`` with a way back to eager: what the env step and the PPO trainer share.

``try_compile`` compiles a function, or says in one warning that this torch cannot; ``Fallback``
calls the compiled form until a call fails (the compiler runs at a call: the first one, and at
each new shape), then says so once and runs the eager form from then on. Compilation precedes
what a compiled call computes, so the eager call that follows a failure starts from the same
state. Out-of-memory and interrupts are not the compiler's fault and propagate.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import torch

from spreadlab.common.errors import first_line

RECOMPILE_LIMIT = 64
"""Graphs per compiled function, process-wide (dynamo's default of 8 would send a benchmark over
several sizes, or a sweep of several shapes, back to eager without a word)."""


def try_compile(
    fn: Callable[..., Any], log: logging.Logger, what: str, fullgraph: bool = False
) -> Callable[..., Any] | None:
    """``torch.compile(fn)`` with fixed shapes (``fullgraph``: one graph), or None (and a warning)
    where this torch cannot compile at all. Every call checks dynamo's guards, so a compiled
    function sees whatever it reads change, as its eager form does."""
    try:
        torch._dynamo.config.recompile_limit = max(
            torch._dynamo.config.recompile_limit, RECOMPILE_LIMIT
        )
        return torch.compile(fn, dynamic=False, fullgraph=fullgraph)
    except Exception as err:
        log.warning("torch.compile unavailable (%s); running %s eagerly", first_line(err), what)
        return None


class Fallback:
    """``compiled`` until one of its calls fails, then ``eager`` (same arguments) for good."""

    def __init__(
        self, compiled: Callable[..., Any], eager: Callable[..., Any], log: logging.Logger,
        what: str,
    ) -> None:  # fmt: skip
        self.compiled = True
        """False once a compiled call failed (the eager form runs since)."""
        self._compiled_fn, self._eager, self._log, self._what = compiled, eager, log, what

    def __call__(self, *args: Any) -> Any:
        if not self.compiled:
            return self._eager(*args)
        try:
            return self._compiled_fn(*args)
        except (torch.OutOfMemoryError, MemoryError, KeyboardInterrupt):
            raise  # not the compiler's fault: eager would fail the same way
        except Exception as err:  # the compiler failed (no C++ toolchain, ...): run eagerly
            self._log.warning(
                "torch.compile failed (%s); running %s eagerly", first_line(err), self._what
            )
            self.compiled = False
            return self._eager(*args)


def compiled_or_eager(
    fn: Callable[..., Any],
    log: logging.Logger,
    what: str,
    fullgraph: bool = False,
    eager: Callable[..., Any] | None = None,
) -> Callable[..., Any]:
    """``fn`` compiled with a ``Fallback`` to ``eager`` (``fn`` itself unless given: the form an
    uncompiled run uses, where that is another), or ``eager`` where nothing compiles."""
    uncompiled = fn if eager is None else eager
    compiled = try_compile(fn, log, what, fullgraph)
    return uncompiled if compiled is None else Fallback(compiled, uncompiled, log, what)

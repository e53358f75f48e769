"""``torch.compile`` with a way back to eager: what the env step and the PPO trainer share.

``try_compile`` compiles a function, or says in one warning that this torch cannot; ``Fallback``
calls the compiled form until a call fails (the compiler runs at a call: the first one, and at
each new shape), then says so once and runs the eager form from then on. Compilation precedes
what a compiled call computes, so the eager call that follows a failure starts from the same
state. Out-of-memory and interrupts are not the compiler's fault and propagate.

A compiled call first checks dynamo's guards (is the cached graph still the function of these
arguments?): many checks for the PPO step, which the fast preset calls 40 times an iteration.
``GuardsOnce`` checks them all at the first call of each ``signature`` and, after it, only the
guards that tell cached graphs apart (dynamo's ``skip_guard_eval_unsafe``: the metadata of the
tensors dynamo treats as inputs, the parameters of modules excepted, and every guard that has
failed once in this process). Only for functions compiled whole (``fullgraph``): a call that finds
no graph has then run nothing, and is retried in full.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable, Hashable
from typing import Any

import torch
from torch import nn

from spreadlab.common.errors import first_line

RECOMPILE_LIMIT = 64
"""Graphs per compiled function, process-wide (dynamo's default of 8 would send a benchmark over
several sizes, or a sweep of several shapes, back to eager without a word)."""


NEEDS_A_GRAPH = "Recompilation triggered with skip_guard_eval_unsafe stance"
"""How dynamo's error begins where no cached graph passes the differentiating guards."""

_generation = itertools.count()
_current = next(_generation)


def forget_signatures() -> None:
    """Check every guard again at each ``GuardsOnce``'s next call: after a change to an object a
    compiled function reads that its arguments do not show (``IPPOAgent.set_env_config``)."""
    global _current
    _current = next(_generation)


class _Same:
    """An object in a signature by identity (held, so its id cannot pass to another)."""

    __slots__ = ("obj",)

    def __init__(self, obj: object) -> None:
        self.obj = obj

    def __hash__(self) -> int:
        return id(self.obj)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Same) and other.obj is self.obj


def signature(value: Any) -> Hashable:
    """What of a call's arguments the differentiating guards may leave unchecked: the
    containers' types and lengths, the numbers' and strings' types and values, other objects'
    identity. A tensor stands for itself (the guards that stay check its shape, strides, dtype
    and device), a parameter for those (they are not among the guards that stay)."""
    if isinstance(value, nn.Parameter):
        return (nn.Parameter, value.shape, value.stride(), value.dtype, value.device)
    if isinstance(value, torch.Tensor):
        return torch.Tensor
    if isinstance(value, (list, tuple)):
        return (type(value), *map(signature, value))
    if isinstance(value, dict):
        return (type(value), *((signature(k), signature(v)) for k, v in value.items()))
    if value is None or isinstance(value, (bool, int, float, str, torch.dtype, torch.device)):
        return (type(value), value)
    return (type(value), _Same(value))


class GuardsOnce:
    """A function compiled whole (``fullgraph``) whose calls check every guard at the first
    call of each argument ``signature`` (and after ``forget_signatures``), then only the
    differentiating guards. Sound where the function reads nothing but its arguments and
    objects that do not change (or announce it with ``forget_signatures``: a module's
    parameters replaced, its structure or attributes changed): whatever else a guard would
    catch, the signature or the guards that stay show. Calls from one thread at a time (the
    compiler's stance is the process's)."""

    def __init__(self, compiled: Callable[..., Any]) -> None:
        self._compiled = compiled
        self._seen: set[tuple[int, Hashable]] = set()

    def __call__(self, *args: Any) -> Any:
        key = (_current, signature(args))
        if key in self._seen and _default_stance():
            try:
                with torch.compiler.set_stance("default", skip_guard_eval_unsafe=True):
                    return self._compiled(*args)
            except RuntimeError as err:
                # No cached graph passed (a tensor the signature does not see, a module's
                # buffer, of a new shape). Dynamo says so before the one graph runs; the call
                # below compiles one.
                if not str(err).startswith(NEEDS_A_GRAPH):
                    raise
        out = self._compiled(*args)
        if len(self._seen) >= RECOMPILE_LIMIT:  # an argument that changes at every call
            self._seen.clear()
        self._seen.add(key)
        return out


def _default_stance() -> bool:
    """Whether the compiler's stance is the default one (a stance of the caller's own, say
    ``force_eager`` while debugging, is kept: those calls check every guard)."""
    stance = getattr(torch._dynamo.eval_frame, "_stance", None)
    return stance is not None and stance.stance == "default" and stance.backend is None


def try_compile(
    fn: Callable[..., Any], log: logging.Logger, what: str, fullgraph: bool = False
) -> Callable[..., Any] | None:
    """``torch.compile(fn)`` with fixed shapes (``fullgraph``: one graph, as ``GuardsOnce``), or
    None (and a warning) where this torch cannot compile at all."""
    try:
        torch._dynamo.config.recompile_limit = max(
            torch._dynamo.config.recompile_limit, RECOMPILE_LIMIT
        )
        compiled = torch.compile(fn, dynamic=False, fullgraph=fullgraph)
        return GuardsOnce(compiled) if fullgraph else compiled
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

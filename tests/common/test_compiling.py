"""``torch.compile`` with a way back to eager (``spreadlab.common.compiling``)."""

from __future__ import annotations

import logging

import torch

from spreadlab.common.compiling import compiled_or_eager, try_compile

log = logging.getLogger(__name__)


def test_a_failing_compiled_call_falls_back_to_the_given_eager_form(monkeypatch, caplog):
    """``eager=``: the form an uncompiled run uses, called with the same arguments once the
    compiled one fails, and from then on; without it, the function itself."""

    def broken(fn, **_):
        def call(*args):
            raise RuntimeError("no working C++ compiler found")

        return call

    monkeypatch.setattr(torch, "compile", broken)
    with caplog.at_level("WARNING"):
        twice = compiled_or_eager(lambda x: 2 * x, log, "doubling", eager=lambda x: x + x + 1)
        itself = compiled_or_eager(lambda x: 2 * x, log, "doubling itself")
        assert [twice(3), twice(4), itself(3)] == [7, 9, 6]
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 2 and all("running doubling" in w for w in warnings), warnings


def test_where_nothing_compiles_the_eager_form_is_returned(monkeypatch, caplog):
    def unavailable(fn, **_):
        raise RuntimeError("torch.compile is not supported on this platform")

    monkeypatch.setattr(torch, "compile", unavailable)

    def eager(x):
        return x - 1

    with caplog.at_level("WARNING"):
        assert compiled_or_eager(lambda x: 2 * x, log, "doubling", eager=eager) is eager
    assert "torch.compile unavailable" in caplog.records[0].getMessage()


class Scaled:
    """A compiled method reading an attribute that is not among its arguments."""

    def __init__(self, factor: float) -> None:
        self.factor = factor
        self.call = try_compile(self.times, log, "scaling", fullgraph=True)

    def times(self, x: torch.Tensor, shift: float) -> torch.Tensor:
        return x * self.factor + shift


def test_compiled_calls_run_the_right_graph_for_new_shapes_arguments_and_instances():
    """A new shape, a new float argument, and another instance with another attribute (same
    shapes) each get their own graph, called in any order."""
    two, three = Scaled(2.0), Scaled(3.0)
    x, wide = torch.arange(3.0), torch.arange(5.0)
    for _ in range(3):
        torch.testing.assert_close(two.call(x, 0.0), x * 2)
        torch.testing.assert_close(three.call(x, 0.0), x * 3)
        torch.testing.assert_close(two.call(wide, 0.0), wide * 2)
        torch.testing.assert_close(two.call(x, 1.0), x * 2 + 1)
        torch.testing.assert_close(three.call(wide.double(), 0.5), wide.double() * 3 + 0.5)


def test_a_change_outside_the_arguments_shows_at_once():
    """Every call checks dynamo's guards: an attribute the function reads, changed between
    calls, is seen at the next call, as in the eager form."""
    scaled = Scaled(2.0)
    x = torch.arange(3.0)
    scaled.call(x, 0.0), scaled.call(x, 0.0)
    scaled.factor = 5.0
    torch.testing.assert_close(scaled.call(x, 0.0), x * 5)
    torch.testing.assert_close(scaled.call(x, 0.0), x * 5)


def test_a_stance_of_the_callers_own_is_kept():
    """Under ``force_eager`` every call runs eagerly: an attribute changed in between shows at
    once."""
    torch._dynamo.reset()  # no guard on the factor has failed yet in this process
    scaled = Scaled(2.0)
    x = torch.arange(3.0)
    scaled.call(x, 0.0), scaled.call(x, 0.0)
    with torch.compiler.set_stance("force_eager"):
        scaled.factor = 7.0
        torch.testing.assert_close(scaled.call(x, 0.0), x * 7)

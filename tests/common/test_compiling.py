"""``torch.compile`` with a way back to eager (``spreadlab.common.compiling``)."""

from __future__ import annotations

import logging

import torch

from spreadlab.common.compiling import compiled_or_eager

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

"""benchmarks/profile_iteration.py's floor: the matrix products an iteration runs are recorded
with their shapes and layouts and replayed alone."""

from __future__ import annotations

from types import ModuleType

import torch
from torch import nn

from .benchmark_scripts import load_benchmark


def bench() -> ModuleType:
    return load_benchmark("profile_iteration")


class Steps:
    """A stand-in trainer: each iteration one linear layer's forward and backward."""

    def __init__(self) -> None:
        self.layer = nn.Linear(4, 3)
        self.x = torch.randn(5, 4)
        self.iterations = 0

    def iterate(self) -> None:
        self.layer(self.x).square().sum().backward()
        self.iterations += 1


def test_the_products_of_an_iteration_are_recorded_and_replayed_without_their_bias():
    module = bench()
    log = module.ProductLog()
    trainer = Steps()
    with log:
        trainer.iterate()
    # The forward's addmm (replayed as a product: its bias left out) and the weight gradient's
    # mm; the input needs no gradient, so there is no third product.
    assert [name for name, _ in log.calls] == ["mm", "mm"]
    (_, forward), (_, weight_grad) = log.calls
    assert [(shape, stride) for shape, stride, *_ in forward] == [
        ((5, 4), (4, 1)),
        ((4, 3), (1, 4)),
    ]
    assert sorted(shape for shape, *_ in weight_grad) == [(3, 5), (5, 4)]
    count, ms = module.products_alone(trainer, lambda: None, repeats=2)
    assert count == 2 and trainer.iterations == 2 and ms >= 0.0


def test_a_broadcast_operand_is_replayed_in_its_own_layout():
    """An expanded matrix (a 0 stride) is recorded and replayed as laid out."""

    class Broadcast(Steps):
        def iterate(self) -> None:
            torch.mm(self.x, torch.ones(1, 3).expand(4, 3))
            self.iterations += 1

    module = bench()
    log = module.ProductLog()
    with log:
        Broadcast().iterate()
    ((_, (_, (shape, stride, *_))),) = log.calls
    assert (shape, stride) == ((4, 3), (0, 1))
    count, _ = module.products_alone(Broadcast(), lambda: None, repeats=1)
    assert count == 1

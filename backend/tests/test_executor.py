"""Every executor satisfies the protocol the optimizer is written against (physmotion.physics.executors.local.Executor,
and MultiWindowExecutor for parallel segments)."""

from __future__ import annotations

import inspect

import pytest

from physmotion.body.model import build_body
from physmotion.physics.executors.cluster import RayExecutor
from physmotion.physics.executors.local import Executor, InlineExecutor, LocalExecutor, MultiWindowExecutor
from physmotion.physics.segments import _SegmentExecutor

CLASSES = [InlineExecutor, LocalExecutor, RayExecutor]


def _methods(proto) -> dict:
    return {
        name: value
        for klass in reversed(proto.__mro__)
        if klass.__module__ == "physmotion.physics.executors.local"
        for name, value in vars(klass).items()
        if callable(value) and not name.startswith("_")
    }


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_each_executor_class_has_the_protocols_methods_and_worker_count(cls):
    """By introspection, so that a Ray executor is checked without starting Ray (test_cluster.py checks one
    running)."""
    for name, spec in _methods(MultiWindowExecutor).items():
        method = getattr(cls, name, None)
        assert callable(method), f"{cls.__name__} has no {name}()"
        want = list(inspect.signature(spec).parameters)[1:]
        have = list(inspect.signature(method).parameters)[1:]
        assert len(have) == len(want), f"{cls.__name__}.{name}{tuple(have)}: the protocol has {tuple(want)}"
    assert "n_workers" in cls.__init__.__code__.co_names, f"{cls.__name__}.__init__ sets no n_workers"


def test_a_running_inline_and_local_executor_are_executors():
    body = build_body(height_m=1.75)
    with InlineExecutor(body, None, 0.01) as inline, LocalExecutor(body, None, 0.01, n_workers=1) as local:
        for ex in (inline, local):
            assert isinstance(ex, Executor) and isinstance(ex, MultiWindowExecutor)
        assert inline.n_workers == local.n_workers == 1


def test_a_segments_view_is_a_one_window_executor():
    view = _SegmentExecutor(None, 0, 2)
    assert isinstance(view, Executor) and not isinstance(view, MultiWindowExecutor)
    with pytest.raises(ValueError, match="parallel segments"):
        view.residuals(None)


def test_something_else_is_not_an_executor():
    class Half:
        n_workers = 1

        def evaluate(self, X):
            return X

    assert not isinstance(Half(), Executor)

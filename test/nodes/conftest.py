"""In-process rclpy fixtures: one context per test, the test's own domain (see test/conftest.py)."""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest
import rclpy
import yaml
from rclpy.executors import SingleThreadedExecutor


@pytest.fixture
def ros(tmp_path):
    """``ros(params, node_name)`` inits rclpy with ``params`` as the node's parameter file."""
    started = []

    def init(params: dict | None = None, node: str = "node") -> None:
        args = []
        if params is not None:
            path = tmp_path / f"{node}_params.yaml"
            path.write_text(yaml.safe_dump({f"/**/{node}": {"ros__parameters": params}}))
            args = ["--ros-args", "--params-file", str(path)]
        rclpy.init(args=args)
        started.append(True)

    yield init
    if started:
        rclpy.try_shutdown()


def spin_until(nodes, predicate: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    """Spin ``nodes`` until ``predicate()`` holds; False on timeout."""
    executor = SingleThreadedExecutor()
    for node in nodes:
        executor.add_node(node)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if predicate():
                return True
            executor.spin_once(timeout_sec=0.01)
        return predicate()
    finally:
        for node in nodes:
            executor.remove_node(node)


@pytest.fixture
def spin() -> Callable[..., bool]:
    """:func:`spin_until` as a fixture: test modules cannot import it by name (every test
    directory's ``conftest`` module is called ``conftest``)."""
    return spin_until

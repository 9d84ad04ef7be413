"""Every experiment script's main() runs at a tiny size (DESIGN.md convention 8)."""

import importlib.util
from pathlib import Path

import pytest

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_solver_main_tiny():
    result = load("bench_solver").main(duration=0.5, numpy_duration=0.2, batches=(2,),
                                       memory_duration=1.0)
    assert result["agreement"] < 1e-6  # the NumPy loop integrates the same equations
    assert result["ratio"] > 1.0
    assert result["memory_mb"] > 0

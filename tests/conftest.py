"""Shared fixtures of the test suite.

Layout: tests/<package>/test_*.py mirrors the source packages (geomjax, lmpolicy,
rollout_workers, trainer, narrowpass). There is no ``__init__.py`` under tests/, so pytest's
default "prepend" import mode puts each test file's folder on ``sys.path`` and imports the
file by its basename (basenames are unique across the folders), and this file's folder,
tests/, is put there too: ``import reference`` (the NumPy loop oracle of the JAX kernels,
tests/reference.py) and ``import support`` (the plain helpers shared between test modules,
tests/support.py) work from every subfolder. Test modules never import one another.

Fixtures here:

* ``ref``: the ``reference`` module, for tests that prefer injection (modules that use
  the oracle at import time, in hypothesis strategies, ``import reference as ref``);
* ``sft_files`` / ``grpo_files``: the tiny SFT / GRPO inputs (template, data, and for
  GRPO a tiny random-B "SFT" adapter), built once per test module;
* ``numpy_verify`` / ``verify_bench``: the benchmark modules bench/numpy_verify.py and
  bench/verify_bench.py (bench/ is not a package; ``load_bench`` is the one loader).

Heavy imports (torch, the models) stay inside the fixtures, so collecting a light test
file does not pay for them. The folders under tests/ are named like the packages; pyproject's
``pythonpath = ["."]`` puts the repository root on ``sys.path`` so the real packages (regular
packages) always win over those folders (namespace portions), from any working directory.
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent  # the repository root
BENCH = ROOT / "bench"


def pytest_configure(config: pytest.Config) -> None:
    """One precision answer for the whole suite, whatever CPU runs it: fp32
    (``NARROWPASS_CPU_BF16=0``), unless the caller exports the variable (``=1`` runs the suite
    on the bf16 path). Without it, a test comparing a fresh model with a reloaded one, or an
    adapter's answers, passes on an AVX2 CI machine and fails on an AVX512-BF16 one, where
    ``auto`` picks bf16 for one side only. The decision itself is tested with faked CPU flags
    (tests/lmpolicy/test_precision.py); set here, before any test, subprocesses inherit it."""
    os.environ.setdefault("NARROWPASS_CPU_BF16", "0")


@pytest.fixture(autouse=True)
def _fresh_precision_answer():
    """The CPU's bf16 answer is cached per process: a test that sets NARROWPASS_CPU_BF16
    itself must not leave its answer to the next test."""
    _clear_precision_cache()
    yield
    _clear_precision_cache()


def _clear_precision_cache() -> None:
    module = sys.modules.get("lmpolicy.precision")  # not imported yet: nothing cached
    if module is not None:
        module.cpu_bf16.cache_clear()


def load_bench(name: str) -> ModuleType:
    """bench/<name>.py as a module named ``_<name>_under_test`` (loaded once per session).

    bench/ is a folder of scripts, not a package, so the file is loaded by path. The
    module is registered in ``sys.modules`` before it runs (as an import would do), so
    dataclasses, pickling and repeated loads see one module.
    """
    module_name = f"_{name}_under_test"
    if module_name in sys.modules:
        return sys.modules[module_name]
    spec = importlib.util.spec_from_file_location(module_name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[module_name]
        raise
    return module


@pytest.fixture(scope="session")
def ref() -> ModuleType:
    """The loop reference of the verifier kernels (tests/reference.py)."""
    import reference

    return reference


@pytest.fixture(scope="session")
def numpy_verify() -> ModuleType:
    """bench/numpy_verify.py: the benchmark's vectorised NumPy verifier."""
    return load_bench("numpy_verify")


@pytest.fixture(scope="session")
def verify_bench() -> ModuleType:
    """bench/verify_bench.py: the kernel benchmark (its workloads and input packing)."""
    return load_bench("verify_bench")


@pytest.fixture(scope="module")
def sft_files(tmp_path_factory) -> dict:
    """4 demonstrations of ``support.sft_scene`` and the ``support.SFT_TEMPLATE`` file."""
    from support import SFT_DEMO, SFT_TEMPLATE, sft_scene

    root = tmp_path_factory.mktemp("sft")
    (root / "t.jinja").write_text(SFT_TEMPLATE)
    data = root / "train.jsonl"
    with data.open("w") as handle:
        for i in range(4):
            wps = [[x + 0.01 * i, y, p] for x, y, p in SFT_DEMO]
            handle.write(json.dumps({"scene": sft_scene(i), "waypoints": wps}) + "\n")
    return {"root": root, "template": str(root / "t.jinja"), "data": str(data)}


@pytest.fixture(scope="module")
def grpo_files(tmp_path_factory) -> dict:
    """4 one-opening scenes (demo records and plain scenes mixed), the
    ``support.GRPO_TEMPLATE`` file, and a tiny "SFT" adapter (random LoRA B, so that it
    differs from the base model)."""
    from support import GRPO_TEMPLATE, grpo_scene, save_random_b_adapter, tiny_model_cfg

    root = tmp_path_factory.mktemp("grpo")
    (root / "t.jinja").write_text(GRPO_TEMPLATE)
    data = root / "train.jsonl"
    with data.open("w") as handle:  # demos records and plain scenes mixed: both are read
        for i in range(4):
            handle.write(json.dumps({"scene": grpo_scene(i), "waypoints": [[3.2, 2.0, 0.0]]} if i % 2
                                    else grpo_scene(i)) + "\n")
    save_random_b_adapter(tiny_model_cfg(), root / "sft")
    return {"root": root, "data": str(data), "adapter": str(root / "sft"), "template": str(root / "t.jinja")}

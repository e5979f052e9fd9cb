"""Shared fixtures, Kornia style: ``device`` and ``dtype`` parametrise the tests that ask for them.

Devices: ``--device`` (or ``KSTEREO_TEST_DEVICE``) is ``auto`` (the default: cpu, and cuda
when it is available), ``all`` (the same), or a comma-separated list such as ``cpu`` or
``cpu,cuda``. Dtypes: ``--dtype`` (or ``KSTEREO_TEST_DTYPE``), a comma-separated subset of
``float32,float64`` (both by default). ``torch_optimizer`` is ``torch.compile`` with the
backend of ``--compile-backend`` (or ``KSTEREO_TEST_COMPILE_BACKEND``; ``eager`` by default:
it traces with Dynamo without Inductor's C++ builds, which take seconds per graph on a CPU).
"""

from __future__ import annotations

import functools
import os

import pytest
import torch

DTYPES = {"float32": torch.float32, "float64": torch.float64}


def _available_devices() -> list[str]:
    return ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("kstereo")
    group.addoption(
        "--device",
        default=os.environ.get("KSTEREO_TEST_DEVICE", "auto"),
        help="devices for the `device` fixture: auto/all (cpu, and cuda when available) or a list like cpu,cuda",
    )
    group.addoption(
        "--dtype",
        default=os.environ.get("KSTEREO_TEST_DTYPE", "float32,float64"),
        help="dtypes for the `dtype` fixture: a comma-separated subset of float32,float64",
    )
    group.addoption(
        "--compile-backend",
        default=os.environ.get("KSTEREO_TEST_COMPILE_BACKEND", "eager"),
        help="torch.compile backend of the `torch_optimizer` fixture (eager, aot_eager, inductor)",
    )


def _device_names(config: pytest.Config) -> list[str]:
    raw = config.getoption("--device")
    if raw in ("auto", "all"):
        return _available_devices()
    names = [name.strip() for name in raw.split(",") if name.strip()]
    for name in names:
        if name not in ("cpu", "cuda"):
            raise pytest.UsageError(f"--device: unknown device {name!r} (use cpu, cuda, auto or all)")
        if name == "cuda" and not torch.cuda.is_available():
            raise pytest.UsageError("--device cuda was asked for, but torch.cuda.is_available() is False")
    return names


def _dtype_names(config: pytest.Config) -> list[str]:
    names = [name.strip() for name in config.getoption("--dtype").split(",") if name.strip()]
    for name in names:
        if name not in DTYPES:
            raise pytest.UsageError(f"--dtype: unknown dtype {name!r} (use {', '.join(DTYPES)})")
    return names


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "device_name" in metafunc.fixturenames:
        metafunc.parametrize("device_name", _device_names(metafunc.config))
    if "dtype_name" in metafunc.fixturenames:
        metafunc.parametrize("dtype_name", _dtype_names(metafunc.config))


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture
def device(device_name: str) -> torch.device:
    return torch.device(device_name)


@pytest.fixture
def dtype(dtype_name: str) -> torch.dtype:
    return DTYPES[dtype_name]


@pytest.fixture
def torch_optimizer(request: pytest.FixtureRequest):
    """``torch.compile`` with the configured backend, on a fresh Dynamo cache.

    The reset keeps one test's graphs (and its recompilation budget) from leaking into the
    next, so a compiled call is never silently the eager fallback.
    """
    torch._dynamo.reset()
    yield functools.partial(torch.compile, backend=request.config.getoption("--compile-backend"))
    torch._dynamo.reset()

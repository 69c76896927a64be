"""Fixtures of the Python package's tests: the bundled dataset, the CLI binary they are
compared with, and the records read with h5py.

As in the Rust suite (tests/common/require.rs), what `EPICYCLE_REQUIRE` names must be there:
with `python` in it (scripts/test sets it) a missing extension module or binary fails the
run instead of skipping it."""

import json
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATASET = ROOT / "datasets" / "paper-box"


def _required(what):
    return what in os.environ.get("EPICYCLE_REQUIRE", "").split(",")


def _missing(what, why):
    if _required(what):
        pytest.fail(f"{why} (EPICYCLE_REQUIRE has {what})", pytrace=False)
    pytest.skip(why)


@pytest.fixture(scope="session")
def epicycle():
    try:
        import epicycle as module
        import epicycle._epicycle  # noqa: F401  (the extension itself, not just the folder)
    except ImportError as e:
        _missing("python", f"the epicycle extension is not built: {e}; run scripts/test")
    return module


@pytest.fixture(scope="session")
def cli():
    """Runs the `epicycle` binary; returns its stdout."""
    exe = Path(os.environ.get("EPICYCLE_BIN", ROOT / "target" / "debug" / "epicycle"))
    if not exe.is_file():
        _missing("python", f"no epicycle binary at {exe}: build it with cargo build")

    def run(*args, ok=(0,)):
        done = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True)
        assert done.returncode in ok, f"epicycle {' '.join(map(str, args))}: {done.stderr}"
        return done.stdout

    return run


def json_lines(text):
    return [json.loads(line) for line in text.splitlines() if line.strip()]


@pytest.fixture(scope="session")
def h5py():
    try:
        import h5py as module
    except ImportError:
        _missing("h5py", "h5py is not installed")
    return module


def read_archive(h5py, path):
    with h5py.File(path, "r") as f:
        signal = f["records/signal"]
        return {
            "signals": signal[...],
            "sample_rate": float(signal.attrs["sample_rate_hz"]),
            "rpm": f["records/input_rpm"][...],
            "ids": [s.decode() if isinstance(s, bytes) else s for s in f["records/id"][...]],
            "labels": [
                s.decode() if isinstance(s, bytes) else s for s in f["records/label"][...]
            ],
        }


@pytest.fixture(scope="session")
def fleet(h5py):
    return read_archive(h5py, DATASET / "fleet.h5")


@pytest.fixture(scope="session")
def healthy(h5py):
    return read_archive(h5py, DATASET / "baseline.h5")


@pytest.fixture(scope="session")
def saved_baseline(cli, tmp_path_factory):
    """The dataset's baseline as `epicycle baseline build` saves it."""
    path = tmp_path_factory.mktemp("baseline") / "baseline.json"
    cli("baseline", "build", DATASET / "baseline.h5", "-o", path, "--backend", "cpu")
    return path

"""Bad input raises epicycle's errors (ValueError for input), naming the record and the
reason; a bad record in a batch is an error row."""

import json

import numpy as np
import pytest

from conftest import DATASET


@pytest.fixture(scope="module")
def baseline(epicycle, saved_baseline):
    return epicycle.Baseline.load(saved_baseline)


def diagnose(epicycle, signals, baseline, rpm=913.0, fs=12000.0, **settings):
    return epicycle.diagnose(signals, fs, rpm, baseline, backend="cpu", **settings)


def test_the_classes(epicycle):
    assert issubclass(epicycle.InputError, epicycle.Error)
    assert issubclass(epicycle.InputError, ValueError)
    assert issubclass(epicycle.FileError, OSError)
    assert issubclass(epicycle.BackendError, epicycle.Error)


@pytest.mark.parametrize(
    "signals, expect",
    [
        (np.zeros(4096, np.float32), "1-D array"),
        (np.zeros((2, 4096), np.complex64), "complex64"),
        (np.zeros((2, 4096), np.int32), "int32"),
        (np.zeros((0, 4096), np.float32), "holds no samples"),
        ([[1.0, 2.0]], "list"),
    ],
)
def test_bad_signals(epicycle, baseline, signals, expect):
    with pytest.raises(epicycle.InputError, match="signals") as e:
        diagnose(epicycle, signals, baseline)
    assert expect in str(e.value)


def test_bad_speeds_name_the_record(epicycle, fleet, baseline):
    x = fleet["signals"]
    rpm = np.full(len(x), 913.0)
    rpm[3] = -5.0
    with pytest.raises(ValueError, match="record 3: input speed -5"):
        diagnose(epicycle, x, baseline, rpm=rpm)
    with pytest.raises(ValueError, match="2 speeds given for 11 records"):
        diagnose(epicycle, x, baseline, rpm=[913.0, 913.0])
    with pytest.raises(ValueError, match="sample_rate"):
        diagnose(epicycle, x, baseline, fs=0.0)


def test_bad_settings(epicycle, fleet, baseline):
    x = fleet["signals"][:2]
    with pytest.raises(ValueError, match="backend"):
        epicycle.diagnose(x, 12000.0, 913.0, baseline, backend="tpu")
    with pytest.raises(ValueError, match="order_tracking"):
        diagnose(epicycle, x, baseline, order_tracking="sometimes")
    with pytest.raises(ValueError, match="ids: 1 given for 2 records"):
        diagnose(epicycle, x, baseline, ids=["a"])
    with pytest.raises(TypeError):
        diagnose(epicycle, x, baseline, no_such_setting=1)


def test_records_too_coarse_for_the_baseline(epicycle, fleet, baseline):
    # Half the samples: twice the bin spacing the saved baseline was built for.
    short = fleet["signals"][:, : fleet["signals"].shape[1] // 2]
    with pytest.raises(epicycle.InputError, match="Rebuild it with"):
        diagnose(epicycle, short, baseline)


def test_a_bad_record_is_an_error_row(epicycle, fleet, baseline):
    x = fleet["signals"].copy()
    clean = diagnose(epicycle, x, baseline)
    x[3] = 0.0
    x[5, 100] = np.nan
    rows = diagnose(epicycle, x, baseline)
    assert len(rows) == len(clean)
    for i in (3, 5):
        assert rows[i]["error"].startswith(f"record {i}: "), rows[i]["error"]
        assert rows[i]["record"] == i and "location" not in rows[i]
    for i, (a, b) in enumerate(zip(rows, clean)):
        if i not in (3, 5):
            assert a == b


def test_bad_gearbox(epicycle):
    with pytest.raises(epicycle.InputError, match="geometry"):
        epicycle.Gearbox(ring=100, sun=30, planet=36, planets=4)
    with pytest.raises(ValueError):
        epicycle.model(epicycle.Gearbox(100, 28, 36, 4), -1.0)
    # Counts near u32's limit once overflowed the geometry's sums (a panic in a debug build).
    with pytest.raises(epicycle.InputError, match="at most 10000"):
        epicycle.Gearbox(ring=2**32 - 1, sun=28, planet=36, planets=4)
    with pytest.raises(epicycle.InputError, match="at most 1000"):
        epicycle.model(epicycle.Gearbox(100, 28, 36, 4), 913.0, harmonics=[10**6])


def test_bad_baselines(epicycle, tmp_path, healthy):
    with pytest.raises(epicycle.FileError):
        epicycle.Baseline.load(tmp_path / "missing.json")
    not_one = tmp_path / "other.json"
    not_one.write_text(json.dumps({"a": 1}))
    with pytest.raises(epicycle.InputError, match="not a saved baseline"):
        epicycle.Baseline.load(not_one)
    gearbox = epicycle.Gearbox(100, 28, 36, 4)
    with pytest.raises(epicycle.InputError, match="no usable healthy record.*record 0"):
        epicycle.Baseline.from_records(
            np.zeros((2, 1 << 16), np.float32), 12000.0, 913.0, gearbox, backend="cpu",
            harmonics=[1, 2, 3],
        )
    # One bad healthy record is skipped and said so.
    x = healthy["signals"].copy()
    x[1] = 0.0
    b = epicycle.Baseline.from_records(x, healthy["sample_rate"], healthy["rpm"], gearbox,
                                       backend="cpu")
    assert b.records == 3 and len(b.skipped) == 1 and b.skipped[0].startswith("record 1: ")


def test_bad_inputs_of_diagnose_files(epicycle, tmp_path):
    with pytest.raises(epicycle.FileError, match="matches no file"):
        epicycle.diagnose_files(tmp_path / "none-*.h5", baseline=DATASET / "baseline.h5")
    with pytest.raises(ValueError, match="baseline"):
        epicycle.diagnose_files(DATASET / "fleet.h5")
    with pytest.raises(epicycle.InputError, match="not a saved baseline"):
        bad = tmp_path / "bad.json"
        bad.write_text("{}")
        epicycle.diagnose_files(DATASET / "fleet.h5", baseline=bad, backend="cpu")


def test_what_the_cli_warns_of_is_a_warning(epicycle, tmp_path, healthy, h5py):
    # A healthy archive with one constant record: the baseline skips it, and says so.
    path = tmp_path / "healthy.h5"
    x = healthy["signals"].copy()
    x[2] = 0.0
    with h5py.File(path, "w") as f:
        g = f.create_group("gearbox")
        g.attrs.update(ring_teeth=100, sun_teeth=28, planet_teeth=36, planets=4)
        d = f.create_dataset("records/signal", data=x)
        d.attrs["sample_rate_hz"] = healthy["sample_rate"]
        f["records/input_rpm"] = healthy["rpm"]
    with pytest.warns(epicycle.DiagnosisWarning, match="baseline record skipped.*record 2"):
        rows = epicycle.diagnose_files(DATASET / "fleet.h5", baseline=path, backend="cpu")
    assert len(rows) == 11 and all("error" not in r for r in rows)


def test_an_archive_h5py_holds_open_is_said_to_be_open(epicycle, h5py, saved_baseline):
    """In-process reading of an archive h5py has open (locking on, its default) is refused
    by HDF5; the row says the file is open, not that it is corrupt."""
    path = str(DATASET / "fleet.h5")
    with h5py.File(path, "r"):
        rows = epicycle.diagnose_files(path, baseline=str(saved_baseline), in_process=True)
    errors = [r["error"] for r in rows if r.get("error")]
    assert errors, rows
    assert "already open in this process" in errors[0], errors[0]
    assert "corrupt" not in errors[0].split("(")[0], errors[0]

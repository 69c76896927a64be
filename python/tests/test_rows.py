"""The package's rows are the CLI's: over archives, over arrays, and with baselines built
either way."""

import json
import os
import shutil

import numpy as np
import pytest

from conftest import DATASET, json_lines

FLEET = DATASET / "fleet.h5"
HEALTHY = DATASET / "baseline.h5"


def assert_same_rows(ours, theirs, ignore=()):
    assert len(ours) == len(theirs) > 0
    for i, (a, b) in enumerate(zip(ours, theirs)):
        assert a.keys() == b.keys(), f"row {i}: fields differ"
        for field in a:
            if field not in ignore:
                assert a[field] == b[field], f"row {i}, field {field}: {a[field]!r} != {b[field]!r}"


def test_diagnose_files_gives_the_cli_rows(epicycle, cli):
    theirs = json_lines(
        cli("diagnose", FLEET, "--baseline", HEALTHY, "--format", "json", "--backend", "cpu", "-q")
    )
    ours = epicycle.diagnose_files(str(FLEET), baseline=HEALTHY, backend="cpu")
    assert_same_rows(ours, theirs)
    assert {r["location"] for r in ours} == {"healthy", "ring", "sun", "planet"}
    # A path as bytes is one path (iterated, it was a list of ints).
    as_bytes = epicycle.diagnose_files(
        os.fsencode(FLEET), baseline=os.fsencode(HEALTHY), backend="cpu"
    )
    assert_same_rows(as_bytes, theirs)


def test_a_bad_file_is_an_error_row_as_in_the_cli(epicycle, cli, tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_text("not an archive")
    good = tmp_path / "good.h5"
    shutil.copy(FLEET, good)
    args = [bad, good, "--baseline", HEALTHY, "--format", "json", "--backend", "cpu", "-q"]
    theirs = json_lines(cli("diagnose", *args, ok=(2,)))
    for in_process in (False, True):
        ours = epicycle.diagnose_files(
            [bad, good], baseline=HEALTHY, backend="cpu", in_process=in_process
        )
        assert_same_rows(ours, theirs)
    assert ours[0]["record"] is None and str(bad) in ours[0]["error"]
    assert all("error" not in r for r in ours[1:])


def test_diagnose_on_arrays_gives_the_cli_rows(epicycle, cli, fleet, saved_baseline):
    theirs = json_lines(
        cli("diagnose", FLEET, "--baseline", saved_baseline, "--format", "json", "--backend",
            "cpu", "-q")
    )
    baseline = epicycle.Baseline.load(saved_baseline)
    ours = epicycle.diagnose(
        fleet["signals"], fleet["sample_rate"], fleet["rpm"], baseline,
        ids=fleet["ids"], labels=fleet["labels"], backend="cpu",
    )
    assert all(r["file"] is None for r in ours)
    assert_same_rows(ours, theirs, ignore=("file",))


def test_from_records_is_baseline_build(epicycle, healthy, saved_baseline, tmp_path):
    gearbox = epicycle.Gearbox(ring=100, sun=28, planet=36, planets=4)
    ours = epicycle.Baseline.from_records(
        healthy["signals"], healthy["sample_rate"], healthy["rpm"], gearbox, backend="cpu"
    )
    theirs = json.loads(saved_baseline.read_text())
    mine = json.loads(ours.to_json())
    assert mine.pop("source") == "<records>"
    theirs.pop("source")
    assert mine == theirs
    assert ours.records == 4 and ours.gearbox == gearbox and ours.skipped == []

    # Saved, it is what `diagnose --baseline` reads, and loads back the same.
    path = tmp_path / "mine.json"
    ours.save(path)
    assert epicycle.Baseline.load(path).to_json() == ours.to_json()


def test_saved_baseline_serves_the_cli(epicycle, cli, healthy, fleet, tmp_path):
    gearbox = epicycle.Gearbox(100, 28, 36, 4)
    baseline = epicycle.Baseline.from_records(
        healthy["signals"], healthy["sample_rate"], healthy["rpm"], gearbox, backend="cpu"
    )
    path = tmp_path / "b.json"
    baseline.save(path)
    theirs = json_lines(
        cli("diagnose", FLEET, "--baseline", path, "--format", "json", "--backend", "cpu", "-q")
    )
    ours = epicycle.diagnose(
        fleet["signals"], fleet["sample_rate"], fleet["rpm"], baseline,
        ids=fleet["ids"], labels=fleet["labels"], backend="cpu",
    )
    assert_same_rows(ours, theirs, ignore=("file",))


@pytest.fixture(scope="module")
def reference(epicycle, saved_baseline, fleet):
    baseline = epicycle.Baseline.load(saved_baseline)
    rows = epicycle.diagnose(
        fleet["signals"], fleet["sample_rate"], fleet["rpm"], baseline, backend="cpu"
    )
    return baseline, rows


def test_float64_and_strided_float32_read_as_float32(epicycle, fleet, reference):
    baseline, rows = reference
    x = fleet["signals"]
    for signals in (x.astype(np.float64), np.asfortranarray(x), x.copy()[:, ::1]):
        again = epicycle.diagnose(signals, fleet["sample_rate"], fleet["rpm"], baseline,
                                  backend="cpu")
        assert_same_rows(again, rows)
    # A read-only array is only read.
    frozen = x.copy()
    frozen.flags.writeable = False
    assert_same_rows(
        epicycle.diagnose(frozen, fleet["sample_rate"], fleet["rpm"], baseline, backend="cpu"),
        rows,
    )


def test_int16_counts_read_as_their_values(epicycle, fleet, healthy):
    x, h = fleet["signals"], healthy["signals"]
    # Records and baseline in the same unit (counts), or the level check refuses them.
    scale = 30000 / max(np.abs(x).max(), np.abs(h).max())
    counts = np.round(x * scale).astype(np.int16)
    baseline = epicycle.Baseline.from_records(
        np.round(h * scale).astype(np.float32), healthy["sample_rate"], healthy["rpm"],
        epicycle.Gearbox(100, 28, 36, 4), backend="cpu",
    )
    as_int = epicycle.diagnose(counts, fleet["sample_rate"], fleet["rpm"], baseline,
                               backend="cpu")
    as_float = epicycle.diagnose(counts.astype(np.float32), fleet["sample_rate"], fleet["rpm"],
                                 baseline, backend="cpu")
    assert_same_rows(as_int, as_float)
    assert all("error" not in r for r in as_int)


def test_one_speed_for_all_records(epicycle, fleet, reference):
    baseline, _ = reference
    one = epicycle.diagnose(fleet["signals"], fleet["sample_rate"], 913.0, baseline,
                            backend="cpu")
    each = epicycle.diagnose(fleet["signals"], fleet["sample_rate"],
                             [913.0] * len(fleet["rpm"]), baseline, backend="cpu")
    assert_same_rows(one, each)
    assert all(r["input_rpm"] == 913.0 for r in one)


def test_as_frame(epicycle, fleet, reference):
    pandas = pytest.importorskip("pandas")
    baseline, rows = reference
    frame = epicycle.diagnose(fleet["signals"], fleet["sample_rate"], fleet["rpm"], baseline,
                              backend="cpu", as_frame=True)
    assert isinstance(frame, pandas.DataFrame)
    assert list(frame["location"]) == [r["location"] for r in rows]
    assert list(frame["alr.sun"]) == [r["alr"]["sun"] for r in rows]


def test_model_is_the_cli_model(epicycle, cli):
    theirs = json.loads(cli("model", "--ring", 100, "--sun", 28, "--planet", 36, "--planets", 4,
                            "--input-rpm", 913, "--format", "json"))
    ours = epicycle.model(epicycle.Gearbox(ring=100, sun=28, planet=36, planets=4), 913)
    assert ours == theirs
    assert ours["kinematics"]["mesh_hz"] == pytest.approx(100 * 913 / 60)


def test_the_gpu_backend_decides_as_the_cpu(epicycle, cli):
    """backend="gpu" runs the WGSL kernels (lavapipe without a GPU) and gives the CLI's GPU
    rows; its decisions are the CPU's on the dataset."""
    from conftest import _missing

    try:
        epicycle.backend_name("gpu")
    except epicycle.BackendError as e:
        _missing("gpu", f"no GPU adapter: {e}")
    args = ["--baseline", HEALTHY, "--format", "json", "-q"]
    theirs = json_lines(cli("diagnose", FLEET, *args, "--backend", "gpu"))
    ours = epicycle.diagnose_files(FLEET, baseline=HEALTHY, backend="gpu")
    assert_same_rows(ours, theirs)
    cpu = epicycle.diagnose_files(FLEET, baseline=HEALTHY, backend="cpu")
    for g, c in zip(ours, cpu):
        assert (g["location"], g["severity"]) == (c["location"], c["severity"])


def _write_mat(h5py, archive, mat):
    """`archive` as MATLAB v7.3 writes it: records × samples as HDF5 [samples, records],
    MATLAB_class attributes, and MATLAB's text header in a 512-byte user block."""
    with h5py.File(archive, "r") as f:
        signal = f["records/signal"][...].astype(np.float64)
        fs = float(f["records/signal"].attrs["sample_rate_hz"])
        rpm = f["records/input_rpm"][...]
    with h5py.File(mat, "w", userblock_size=512) as m:
        for name, data in [("vib", signal.T), ("rpm", rpm[None, :]), ("fs", np.array([[fs]]))]:
            d = m.create_dataset(name, data=data)
            d.attrs.create("MATLAB_class", np.bytes_("double"))
    header = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, HDF5 schema 1.00 ."
    block = header.ljust(116, b" ") + bytes(8) + b"\x00\x02IM"
    with open(mat, "r+b") as f:
        f.write(block)


def test_mat_files_are_read_by_variable_name(epicycle, cli, h5py, tmp_path):
    """MATLAB .mat inputs from Python as from the CLI (`--mat-variable` and the rest); the
    variables of a .mat without `mat_variable` are refused by name."""
    mat = tmp_path / "fleet.mat"
    _write_mat(h5py, FLEET, mat)
    gearbox = epicycle.Gearbox(100, 28, 36, 4)
    theirs = json_lines(
        cli("diagnose", FLEET, "--baseline", HEALTHY, "--format", "json", "--backend", "cpu", "-q")
    )
    ours = epicycle.diagnose_files(
        mat, baseline=HEALTHY, backend="cpu", gearbox=gearbox,
        mat_variable="vib", mat_rpm_variable="rpm", mat_fs_variable="fs",
    )
    assert len(ours) == len(theirs)
    for a, b in zip(ours, theirs):
        assert a["alr"] == b["alr"] and a["location"] == b["location"], (a, b)
    with pytest.raises(epicycle.InputError, match="give mat_variable= too"):
        epicycle.diagnose_files(mat, baseline=HEALTHY, mat_rpm_variable="rpm")

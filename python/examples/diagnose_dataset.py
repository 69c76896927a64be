"""Diagnoses the bundled dataset (datasets/paper-box) from Python, two ways:

1. the archives as `epicycle diagnose` reads them (`diagnose_files`);
2. records held in memory as numpy arrays (here read with h5py; any source will do),
   against a baseline measured from healthy arrays and saved as `baseline build` saves it.

Run from the repository root:  python python/examples/diagnose_dataset.py
"""

import sys
import tempfile
from pathlib import Path

import epicycle

DATASET = Path(__file__).resolve().parents[2] / "datasets" / "paper-box"


def show(rows):
    for r in rows:
        if "error" in r:
            print(f"  record {r['record']}: error: {r['error']}")
        else:
            alr = ", ".join(f"{h} {v:.3f}" for h, v in r["alr"].items())
            print(f"  record {r['record']:>2} {r['label'] or '':<16} {r['location']:<8} "
                  f"{r['severity']:<10} ALR {alr}")


print("archives, as `epicycle diagnose` reads them:")
show(epicycle.diagnose_files(DATASET / "fleet.h5", baseline=DATASET / "baseline.h5"))

try:
    import h5py
except ImportError:
    sys.exit("(h5py is not installed: skipping the in-memory part)")


def read(path):
    with h5py.File(path, "r") as f:
        signal = f["records/signal"]
        labels = [s.decode() if isinstance(s, bytes) else s for s in f["records/label"][...]]
        return signal[...], float(signal.attrs["sample_rate_hz"]), f["records/input_rpm"][...], labels


healthy, fs, healthy_rpm, _ = read(DATASET / "baseline.h5")
gearbox = epicycle.Gearbox(ring=100, sun=28, planet=36, planets=4)
baseline = epicycle.Baseline.from_records(healthy, fs, healthy_rpm, gearbox)
print(f"\n{baseline}")
with tempfile.TemporaryDirectory() as tmp:
    baseline.save(Path(tmp) / "baseline.json")  # what `epicycle diagnose --baseline` takes

signals, fs, rpm, labels = read(DATASET / "fleet.h5")
print(f"numpy arrays, {signals.shape[0]} records × {signals.shape[1]} samples of {signals.dtype}:")
show(epicycle.diagnose(signals, fs, rpm, baseline, labels=labels))

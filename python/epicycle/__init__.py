"""epicycle: diagnosis of damaged gear teeth in planetary gearboxes from one ring-mounted
accelerometer (Hong, Qu, Dhupia et al.), on the same engine as the ``epicycle`` command.

Records are 2-D numpy arrays (records x samples) of float32, float64 or int16; the rows that
come back are dicts with the fields of ``epicycle diagnose --format json``.

    >>> import epicycle
    >>> base = epicycle.Baseline.load("baseline.json")
    >>> rows = epicycle.diagnose(signals, 12000.0, 913.0, base)
    >>> rows[0]["location"], rows[0]["severity"]
"""

import os
import sys
import warnings


class Error(Exception):
    """Base class of every error epicycle raises."""


class InputError(Error, ValueError):
    """Input epicycle cannot use: bad arrays, settings, gear sets, archives or baselines. The
    message names the record or file and the reason."""


class FileError(Error, OSError):
    """A file that cannot be read or written, or a path that matches no archive."""


class BackendError(Error, RuntimeError):
    """A compute backend that is unavailable (``backend="gpu"`` without a GPU) or failed."""


class DiagnosisWarning(UserWarning):
    """What ``epicycle diagnose`` warns of on stderr: healthy records the baseline could not
    use, plan warnings, notes on how files and baselines were paired."""


# Defined before the extension is imported: it raises the classes above.
from ._epicycle import Baseline, Gearbox, __version__  # noqa: E402
from ._epicycle import backend_name  # noqa: E402
from . import _epicycle  # noqa: E402

__all__ = [
    "Baseline",
    "BackendError",
    "Error",
    "FileError",
    "Gearbox",
    "InputError",
    "DiagnosisWarning",
    "backend_name",
    "diagnose",
    "diagnose_files",
    "model",
    "__version__",
]


def model(gearbox, input_rpm, harmonics=None):
    """The kinematics and templates of ``gearbox`` at ``input_rpm`` (carrier speed, rpm), as
    ``epicycle model --format json`` prints them: ``{"kinematics": {...}, "templates":
    {"healthy": [...], "ring": [...], "sun": [...], "planet": [...]}}``, each template a list
    of lines ``{"hz", "order", "weight", "harmonic", "comb"}``. ``harmonics``: the mesh
    harmonics to evaluate (default 1, 2, 3)."""
    return _epicycle.model(gearbox, float(input_rpm), harmonics)


def diagnose(signals, sample_rate, rpm, baseline, *, as_frame=False, **settings):
    """Diagnoses records held in memory against ``baseline``.

    ``signals``: a 2-D numpy array, records x samples, of float32 (used in place when
    C-contiguous), float64 or int16 (converted to float32, as the archive reader does).
    ``sample_rate``: Hz. ``rpm``: the approximate input (carrier) speed, one number for every
    record or one per record. ``baseline``: a :class:`Baseline`.

    Settings (keywords, as the CLI's flags): ``backend`` ("auto", "cpu" or "gpu"), ``ids`` and
    ``labels`` (one string per record), ``alarm``, ``moderate``, ``severe``,
    ``order_tracking`` ("auto", "on", "off"), ``config`` (a gearbox TOML file whose settings
    apply).

    Returns one dict per record with the fields of ``epicycle diagnose --format json``
    (``file`` is None); a record that cannot be diagnosed (constant, non-finite) gets a row
    with ``error``. With ``as_frame=True``, a pandas DataFrame (nested fields flattened, as
    ``alr.ring``). Bad arguments raise :class:`InputError` (a ``ValueError``); the GIL is
    released while the records are computed.
    """
    rows = _epicycle.diagnose(signals, float(sample_rate), rpm, baseline, **settings)
    return _as_frame(rows) if as_frame else rows


def diagnose_files(paths, *, baseline=None, baseline_map=None, in_process=False,
                   as_frame=False, **settings):
    """``epicycle diagnose`` over archives: the same rows as its ``--format json`` output.

    ``paths``: files, directories (searched for .h5, .hdf5, .mat) or glob patterns, or one of
    them. ``baseline``: a healthy archive or a saved baseline (.json); ``baseline_map``: a
    TOML or CSV map of input globs to baselines. Each archive is read in a worker process
    (a crash of the HDF5 library costs that file, not the run) unless ``in_process=True``.

    Settings (keywords, as the CLI's flags): ``backend``, ``gearbox`` (a :class:`Gearbox`),
    ``sample_rate``, ``input_rpm``, ``chunk_records``, ``signal_dataset``, ``rpm_dataset``,
    ``mat_variable``, ``mat_rpm_variable``, ``mat_fs_variable`` (MATLAB v7.3 .mat inputs: the
    variables of the records, their speeds and the sample rate), ``alarm``, ``moderate``,
    ``severe``, ``order_tracking``, ``harmonics`` ("auto" or a list), ``config`` (a gearbox
    TOML file).

    A record or file that cannot be diagnosed gets a row with ``error``; a baseline that
    cannot be used raises :class:`InputError`. What the CLI warns of (healthy records the
    baseline skipped, plan warnings) is issued as :class:`DiagnosisWarning`.
    """
    # One path of any kind (bytes too: iterated, they were a list of ints).
    if isinstance(paths, (str, bytes, os.PathLike)):
        paths = [paths]
    isolation = None if in_process else _reader_executable()
    rows, notes = _epicycle.diagnose_files(
        [os.fsdecode(p) for p in paths],
        baseline=None if baseline is None else os.fsdecode(baseline),
        baseline_map=None if baseline_map is None else os.fsdecode(baseline_map),
        isolation=isolation,
        **settings,
    )
    for note in notes:
        warnings.warn(note, DiagnosisWarning, stacklevel=2)
    return _as_frame(rows) if as_frame else rows


def _as_frame(rows):
    try:
        import pandas
    except ImportError as e:
        raise ImportError("as_frame=True needs pandas (pip install pandas)") from e
    return pandas.json_normalize(rows)


_reader = None


def _reader_executable():
    """A small executable that runs this package's reader worker
    (``python -m epicycle._worker``), which the library starts per archive. Without
    site-packages (-S) it starts faster; PYTHONPATH finds this package."""
    global _reader
    if _reader is None:
        # Imported here: the worker imports this package too, and starts once per archive.
        import atexit
        import shutil
        import tempfile

        folder = tempfile.mkdtemp(prefix="epicycle-reader-")
        atexit.register(shutil.rmtree, folder, True)
        path = os.path.join(folder, "epicycle-reader")
        package_parent = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        with open(path, "w") as f:
            f.write(
                "#!/bin/sh\n"
                f"PYTHONPATH={_sh_quote(package_parent)}${{PYTHONPATH:+:$PYTHONPATH}}\n"
                "export PYTHONPATH\n"
                f"exec {_sh_quote(sys.executable)} -S -m epicycle._worker \"$@\"\n"
            )
        os.chmod(path, 0o755)
        _reader = path
    return _reader


def _sh_quote(s):
    return "'" + s.replace("'", "'\\''") + "'"

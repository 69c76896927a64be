"""Type stubs of the epicycle package (the extension module's classes and the wrappers)."""

import os
import pathlib
from typing import Any, Literal, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

__version__: str

Path = Union[str, os.PathLike[str]]
Signals = Union[npt.NDArray[np.float32], npt.NDArray[np.float64], npt.NDArray[np.int16]]
Speeds = Union[float, Sequence[float], npt.NDArray[np.float64]]
BackendName = Literal["auto", "cpu", "gpu"]
Tracking = Literal["auto", "on", "off"]
Harmonics = Union[Literal["auto"], Sequence[int]]
Row = dict[str, Any]

class Error(Exception):
    """Base class of every error epicycle raises."""

class InputError(Error, ValueError):
    """Input epicycle cannot use; the message names the record or file and the reason."""

class FileError(Error, OSError):
    """A file that cannot be read or written, or a path that matches no archive."""

class BackendError(Error, RuntimeError):
    """A compute backend that is unavailable or failed."""

class DiagnosisWarning(UserWarning):
    """What `epicycle diagnose` warns of on stderr, issued by diagnose_files."""

class Gearbox:
    """A planetary gear set: ring, sun and planet teeth, number of planets, and optionally the
    planets' angles in degrees (equally spaced when absent). Raises InputError for a set that
    cannot mesh."""

    def __init__(
        self,
        ring: int,
        sun: int,
        planet: int,
        planets: int,
        planet_angles_deg: Optional[Sequence[float]] = None,
    ) -> None: ...
    @property
    def ring(self) -> int: ...
    @property
    def sun(self) -> int: ...
    @property
    def planet(self) -> int: ...
    @property
    def planets(self) -> int: ...
    @property
    def planet_angles_deg(self) -> Optional[list[float]]: ...

class Baseline:
    """A healthy reference, in the JSON format of `epicycle baseline build`."""

    @staticmethod
    def from_records(
        signals: Signals,
        sample_rate: float,
        rpm: Speeds,
        gearbox: Gearbox,
        *,
        backend: BackendName = "auto",
        harmonics: Optional[Harmonics] = None,
        order_tracking: Tracking = "auto",
        config: Optional[Path] = None,
    ) -> "Baseline":
        """Measures healthy records (records × samples) into a baseline; records that cannot
        be used are listed in `skipped`. Raises InputError when none can be."""
    @staticmethod
    def load(path: Path) -> "Baseline":
        """Reads a saved baseline (.json)."""
    def save(self, path: Path) -> None:
        """Writes it (atomically) as `epicycle baseline build` does."""
    def to_json(self) -> str: ...
    @property
    def records(self) -> int: ...
    @property
    def gearbox(self) -> Gearbox: ...
    @property
    def nominal_rpm(self) -> float: ...
    @property
    def resolution_hz(self) -> float: ...
    @property
    def sample_rate_hz(self) -> float: ...
    @property
    def n_samples(self) -> int: ...
    @property
    def harmonics(self) -> list[int]: ...
    @property
    def skipped(self) -> list[str]: ...
    @property
    def path(self) -> pathlib.Path: ...

def model(
    gearbox: Gearbox, input_rpm: float, harmonics: Optional[Sequence[int]] = None
) -> dict[str, Any]:
    """Kinematics and templates, as `epicycle model --format json` prints them."""

def diagnose(
    signals: Signals,
    sample_rate: float,
    rpm: Speeds,
    baseline: Baseline,
    *,
    as_frame: bool = False,
    backend: BackendName = "auto",
    ids: Optional[Sequence[str]] = None,
    labels: Optional[Sequence[str]] = None,
    alarm: Optional[float] = None,
    moderate: Optional[float] = None,
    severe: Optional[float] = None,
    order_tracking: Tracking = "auto",
    config: Optional[Path] = None,
) -> Any:
    """One row per record (list of dicts, or a pandas DataFrame with as_frame=True)."""

def diagnose_files(
    paths: Union[Path, Sequence[Path]],
    *,
    baseline: Optional[Path] = None,
    baseline_map: Optional[Path] = None,
    in_process: bool = False,
    as_frame: bool = False,
    backend: BackendName = "auto",
    gearbox: Optional[Gearbox] = None,
    sample_rate: Optional[float] = None,
    input_rpm: Optional[float] = None,
    chunk_records: int = 0,
    signal_dataset: Optional[str] = None,
    rpm_dataset: Optional[str] = None,
    mat_variable: Optional[str] = None,
    mat_rpm_variable: Optional[str] = None,
    mat_fs_variable: Optional[str] = None,
    alarm: Optional[float] = None,
    moderate: Optional[float] = None,
    severe: Optional[float] = None,
    order_tracking: Tracking = "auto",
    harmonics: Optional[Harmonics] = None,
    config: Optional[Path] = None,
) -> Any:
    """The rows of `epicycle diagnose --format json` over archives."""

def backend_name(backend: BackendName = "auto") -> str:
    """The backend a choice opens, e.g. 'cpu (rayon, 2 threads)'."""

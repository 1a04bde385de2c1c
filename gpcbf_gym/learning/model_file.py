"""The uncertainty-model file: one ``.npz`` of named arrays, tagged with its format, version and
kind, written atomically and read with every tag checked.

Kinds: ``"interval"`` (:class:`~gpcbf_gym.learning.GPUncertainty`, the paper's two GPs; files
written before kinds existed have no tag and are of this kind) and ``"affine"``
(:class:`~gpcbf_gym.learning.AffineGPUncertainty`).
:func:`~gpcbf_gym.learning.load_uncertainty` (``loading.py``) reads either.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

FILE_FORMAT = "gpcbf-gym-uncertainty"
FILE_VERSION = 1
KINDS = ("interval", "affine")


def write_model_file(
    path: str | Path, kind: str, k_delta: float, arrays: dict[str, NDArray[Any]]
) -> None:
    """Write ``arrays`` with the tags (atomically: beside ``path``, then renamed, so a reader
    never sees a half-written file and a failed write keeps the old one)."""
    tagged: dict[str, Any] = {
        "format": np.array(FILE_FORMAT),
        "version": np.array(FILE_VERSION),
        "kind": np.array(kind),
        "meta": np.array(json.dumps({"k_delta": k_delta})),
        **arrays,
    }
    path = Path(path)
    partial = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        with partial.open("wb") as handle:
            np.savez(handle, **tagged)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


def read_model_file(path: str | Path) -> tuple[str, float, dict[str, NDArray[Any]]]:
    """``(kind, k_delta, arrays)`` of a model file.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is truncated, corrupted, of another format, version or kind.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no uncertainty model file at {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        raise ValueError(f"{path} is not a readable {FILE_FORMAT} file: {error}") from error
    if _text(arrays.get("format")) != FILE_FORMAT:
        raise ValueError(f"{path} is not a {FILE_FORMAT} file")
    version = arrays.get("version")
    if not (
        isinstance(version, np.ndarray)
        and version.shape == ()
        and version.dtype.kind in "iu"
        and int(version) == FILE_VERSION
    ):
        raise ValueError(f"{path} has format version {version!r}, expected {FILE_VERSION}")
    kind = _text(arrays.get("kind", np.array("interval")))
    if kind not in KINDS:
        raise ValueError(f"{path} has kind {kind!r}, expected one of {KINDS}")
    try:
        meta = json.loads(_text(arrays.get("meta")) or "")
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is incomplete or invalid: meta is not JSON: {error}") from error
    k_delta = meta.get("k_delta") if isinstance(meta, dict) else None
    if isinstance(k_delta, bool) or not isinstance(k_delta, int | float):
        raise ValueError(f"{path} is incomplete or invalid: meta k_delta must be a number")
    return kind, float(k_delta), arrays


def _text(value: Any) -> str | None:
    """The string of a 0-d string array, else None."""
    if isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind == "U":
        return str(value)
    return None


def stored_robot(value: Any) -> str:
    """The arm's name stored in a model file (none: the UR3's, the files before other arms).

    Raises:
        ValueError: if the stored value is not one string.
    """
    if value is None:
        return "ur3"
    array = np.asarray(value)
    if array.shape != () or array.dtype.kind != "U":
        raise ValueError(f"robot must be one string, got {value!r}")
    return str(array)


def prefixed(arrays: dict[str, NDArray[Any]], prefix: str) -> dict[str, NDArray[Any]]:
    """The arrays under ``prefix/``, with the prefix removed."""
    return {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith(prefix + "/")}

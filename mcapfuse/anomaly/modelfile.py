"""Model files: JSON that runs no code (see the package's docstring)."""

from __future__ import annotations

import base64
import binascii
import json
import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt

from ..atomic import write_atomic
from ..console import warn
from ..errors import ModelError, StorageError
from ..messages import LidarContribution
from ..storage import Location, location
from .features import split_lidar_feature
from .model import (
    DEFAULT_DEVIATION,
    MAX_SEED,
    MAX_TREES,
    AnomalyModel,
    CameraModels,
    bad_contamination,
)

__all__ = [
    "BLOB_DTYPE",
    "MODEL_FORMAT",
    "MODEL_VERSION",
    "READ_VERSIONS",
    "check_features",
    "check_versions",
    "load_model",
    "save_model",
]

MODEL_FORMAT = "mcapfuse-anomaly-model"
# 2: "d_" features two-sided, the deviation rule, trimmed training rows.
# 3: one normal per camera, frames measured from their drive's own median.
# 4: the forest's rows as a base64 blob of little-endian float64 (`_blob`), a bounded
#    sample of the reference frames (`mcapfuse.reference`). Version 3 is still read.
MODEL_VERSION = 4
READ_VERSIONS = (3, 4)
# The blob's element type, as numpy spells it: little-endian IEEE 754 binary64.
BLOB_DTYPE = "<f8"


def _versions() -> dict[str, str]:
    import sklearn

    from .. import __version__

    return {"mcapfuse": __version__, "scikit-learn": sklearn.__version__, "numpy": np.__version__}


def save_model(models: CameraModels, path: Location) -> None:
    """Write a model file (JSON) atomically: the shared parameters, then per camera
    its normal's median, scale, reference median and forest rows."""
    first = models.first
    doc = {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "feature_set": first.feature_set,
        "features": list(first.features),
        "seed": first.seed,
        "rule": first.rule,
        "contamination": first.contamination,
        "deviation_threshold": first.deviation_threshold,
        "n_estimators": first.n_estimators,
        "cameras": {
            camera: {
                "center": m.center.tolist(),
                "scale": m.scale.tolist(),
                "location": (m.center if m.location is None else m.location).tolist(),
                "training": _blob(m.training),
                "summary": m.summary,
            }
            for camera, m in sorted(models.normals.items())
        },
        "libraries": _versions(),
        "summary": models.summary,
    }
    write_atomic(path, json.dumps(doc, indent=1, sort_keys=True) + "\n")


def _blob(rows: npt.NDArray[np.float64]) -> dict[str, Any]:
    """Return a table (rows, columns) as a model file's blob: dtype, shape, base64 data."""
    data = np.ascontiguousarray(rows, dtype=BLOB_DTYPE).tobytes()
    return {
        "dtype": BLOB_DTYPE,
        "shape": list(rows.shape),
        "base64": base64.b64encode(data).decode("ascii"),
    }


def _from_blob(
    doc: dict[str, Any], key: str, path: Location, where: str
) -> npt.NDArray[np.float64]:
    """Return a version 4 blob's table (rows, columns); raise ModelError for a blob of
    another dtype, a bad shape, corrupt base64 or a length other than the shape's.

    Its columns and values are checked as any table's are (`_numbers`)."""
    name = f"{path}: model field '{where}{key}'"
    blob = doc.get(key)
    if not isinstance(blob, dict) or blob.get("dtype") != BLOB_DTYPE:
        raise ModelError(f"{name} must be a blob of dtype '{BLOB_DTYPE}', shape and base64")
    shape = blob.get("shape")
    if not (
        isinstance(shape, list) and len(shape) == 2 and all(_is_whole(d) and d >= 0 for d in shape)
    ):
        raise ModelError(f"{name}: shape {shape!r} is not [rows, columns]")
    try:
        data = base64.b64decode(str(blob.get("base64")), validate=True)
    except (binascii.Error, ValueError) as err:
        raise ModelError(f"{name}: base64 data is corrupt ({err})") from err
    if len(data) != shape[0] * shape[1] * 8:
        raise ModelError(
            f"{name}: {len(data)} bytes of data, expected {shape[0]} x {shape[1]} x 8 = "
            f"{shape[0] * shape[1] * 8} (shape {shape})"
        )
    return np.frombuffer(data, dtype=BLOB_DTYPE).astype(np.float64).reshape(shape)


def _numbers(
    doc: dict[str, Any], key: str, n: int | None, path: Location, where: str = ""
) -> npt.NDArray[np.float64]:
    try:
        arr = np.asarray(doc[key], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as err:
        raise ModelError(f"{path}: model field '{where}{key}' is missing or not numbers") from err
    if n is not None and arr.shape[-1:] != (n,):
        raise ModelError(
            f"{path}: model field '{where}{key}' has shape {arr.shape}, expected {n} columns"
        )
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{path}: model field '{where}{key}' holds non-finite numbers")
    return arr


def _read_doc(path: Location) -> dict[str, Any]:
    """Return a model file's JSON object of the right format and version."""
    try:
        text = location(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ModelError(f"model file {path} does not exist") from None
    except StorageError as err:
        raise ModelError(f"cannot read model file: {err}") from err
    except (OSError, UnicodeDecodeError) as err:
        raise ModelError(f"cannot read model file {path}: {err}") from err
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise ModelError(
            f"{path} is not a model file of mcapfuse (not JSON, or truncated: {err.msg} at "
            f"line {err.lineno})"
        ) from err
    if not isinstance(doc, dict) or doc.get("format") != MODEL_FORMAT:
        raise ModelError(f"{path} is not a model file of mcapfuse (no format '{MODEL_FORMAT}')")
    if doc.get("version") not in READ_VERSIONS:
        # A version 2 file holds one normal pooled over every camera, of absolute
        # features: applied to each camera it flags a camera unlike the pool on every
        # frame (the grey camera of drive 0052: 10 of 10), so it is not read as one.
        raise ModelError(
            f"{path}: model version {doc.get('version')!r}, this mcapfuse reads 3 and 4 "
            "(one normal per camera; train the model again with this mcapfuse)"
        )
    return doc


def load_model(path: Location, *, strict: bool = False) -> CameraModels:
    """Read a model file; raise ModelError saying what is wrong with a bad one.

    Stored parameters out of their range are refused, and so is a camera entry that
    lacks a field or whose arrays have other shapes than the features. Library
    versions that could give other trees than the model's (see `check_versions`) are a
    warning, or with `strict` a ModelError.
    """
    doc = _read_doc(path)
    features = doc.get("features")
    if (
        not isinstance(features, list)
        or not features
        or not all(isinstance(f, str) for f in features)
    ):
        raise ModelError(f"{path}: model field 'features' must be a list of names")
    contamination = doc.get("contamination")
    if bad_contamination(contamination):
        _out_of_range(path, "contamination", contamination, "null, 'auto' or a number in (0, 0.5]")
    deviation = doc.get("deviation_threshold", DEFAULT_DEVIATION)
    if not (_is_number(deviation) and math.isfinite(deviation) and deviation > 0):
        _out_of_range(path, "deviation_threshold", deviation, "a positive number")
    seed, trees = doc.get("seed", 0), doc.get("n_estimators", 100)
    if not (_is_whole(seed) and 0 <= seed <= MAX_SEED):
        _out_of_range(path, "seed", seed, f"a whole number in 0..{MAX_SEED}")
    if not (_is_whole(trees) and 1 <= trees <= MAX_TREES):
        _out_of_range(path, "n_estimators", trees, f"a whole number in 1..{MAX_TREES}")
    cameras = doc.get("cameras")
    if not isinstance(cameras, dict) or not cameras:
        raise ModelError(f"{path}: model field 'cameras' must map camera names to their normals")
    check_versions(doc.get("libraries"), path, strict=strict)
    base = AnomalyModel(
        feature_set=str(doc.get("feature_set", "custom")),
        features=tuple(features),
        center=np.zeros(len(features)),
        scale=np.ones(len(features)),
        training=np.zeros((2, len(features))),
        seed=seed,
        contamination=contamination,
        deviation_threshold=float(deviation),
        n_estimators=trees,
    )
    blob = doc["version"] >= 4
    normals = {
        str(cam): _camera_normal(entry, str(cam), base, path, blob=blob)
        for cam, entry in cameras.items()
    }
    summary = doc.get("summary")
    return CameraModels(normals, summary if isinstance(summary, dict) else {})


def _camera_normal(
    entry: object, camera: str, base: AnomalyModel, path: Location, *, blob: bool
) -> AnomalyModel:
    """Return one camera's normal from its model file entry, checked against `base`'s
    features; `blob`: its training rows are a blob (version 4), else nested lists."""
    where = f"cameras.{camera}."
    if not isinstance(entry, dict):
        raise ModelError(f"{path}: model field 'cameras.{camera}' must be an object")
    n = len(base.features)
    if blob:
        entry = {**entry, "training": _from_blob(entry, "training", path, where)}
    training = _numbers(entry, "training", n, path, where)
    if training.ndim != 2 or len(training) < 2:
        raise ModelError(f"{path}: model field '{where}training' must hold at least 2 rows")
    center, scale = (
        _numbers(entry, "center", n, path, where),
        _numbers(entry, "scale", n, path, where),
    )
    location = _numbers(entry, "location", n, path, where)
    for key, arr in (("center", center), ("scale", scale), ("location", location)):
        if arr.shape != (n,):
            raise ModelError(
                f"{path}: model field '{where}{key}' has shape {arr.shape}, expected ({n},)"
            )
    if np.any(scale <= 0):
        raise ModelError(f"{path}: model field '{where}scale' must be positive")
    summary = entry.get("summary")
    return replace(
        base,
        center=center,
        scale=scale,
        training=training,
        location=location,
        summary=summary if isinstance(summary, dict) else {},
    )


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _is_whole(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _out_of_range(path: Location, key: str, value: object, expected: str) -> None:
    raise ModelError(f"{path}: stored {key} {value!r} is out of range (expected {expected})")


def check_versions(stored: object, path: Location, *, strict: bool = False) -> None:
    """Warn (raise ModelError when `strict`) when the libraries could build other trees.

    The trees depend on scikit-learn's IsolationForest, which may change in any release,
    so any other scikit-learn version counts; numpy's legacy RandomState, which draws
    them, keeps its stream across releases (NEP 19), so only another major version of
    numpy counts. mcapfuse's own changes to the features are the model version's.
    """
    running = _versions()
    if not isinstance(stored, dict):
        problems = ["unrecorded library versions"]
    else:
        problems = [
            f"{name} {stored.get(name)!r} (running {running[name]})"
            for name, parts in (("scikit-learn", None), ("numpy", 1))
            if not isinstance(stored.get(name), str)
            or stored[name].split(".")[:parts] != running[name].split(".")[:parts]
        ]
    if not problems:
        return
    text = (
        f"{path}: model made with {', '.join(problems)}: its refitted trees, and so its "
        "scores, may differ from those of its training"
    )
    if strict:
        raise ModelError(text + " (--strict; train the model again, or drop --strict)")
    warn(text)


def check_features(model: CameraModels, available: Sequence[str], model_path: Location) -> None:
    """Raise ModelError when the per-frame metrics lack a feature the model needs (a
    per-LiDAR feature needs its field among LidarContribution's; its LiDAR may be
    missing from a recording, whose frames then have 0 for it)."""
    base = {f[2:] if f.startswith("d_") else f for f in model.features}
    contribution = set(LidarContribution.DESCRIPTOR.fields_by_name)
    per_lidar = {f for f in base if split_lidar_feature(f) is not None}
    missing = sorted(base - per_lidar - set(available))
    missing += sorted(
        f for f in per_lidar if (split := split_lidar_feature(f)) and split[1] not in contribution
    )
    if missing:
        raise ModelError(
            f"{model_path}: the model needs features {', '.join(missing)}, which the fused "
            "metrics do not have"
        )

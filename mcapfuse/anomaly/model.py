"""The robust-deviation rule and the Isolation Forest, one normal per camera (see the
package's docstring)."""

from __future__ import annotations

import importlib
import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import ModelError, UsageError
from ..reference import robust_scale
from ..storage import Location
from .features import feature_label

__all__ = [
    "DEFAULT_CONTAMINATION",
    "DEFAULT_DEVIATION",
    "MAX_SEED",
    "MAX_TREES",
    "AnomalyModel",
    "CameraModels",
    "Scores",
    "bad_contamination",
    "finite",
    "fit_model",
    "import_in_background",
]

# No fixed share by default: a quota flags the most unusual 5 % of every drive, clean or
# not (2 false alarms on the 40 clean frames of drive 0052, 2 of 10 dusty frames found).
DEFAULT_CONTAMINATION: float | str | None = None
# The deviation rule's threshold, in robust standard deviations. Measured on drive 0052
# (40 frames, bench/detection.py): its clean frames reach 5.2 (near_return_fraction
# trending at the start), frames degraded at severity 0.5 at least 19 (occlusion), dust,
# fog and glare 35 or more, a black or saturated image or a scan with a third of its
# returns over 120. 10 sits between, with room for longer and more varied drives.
DEFAULT_DEVIATION = 10.0
# Stored forest parameters a model file may hold (numpy's RandomState takes 32-bit seeds).
MAX_TREES = 10_000
MAX_SEED = 2**32 - 1


@dataclass(frozen=True)
class Scores:
    """Scores of a table's rows; `z` are the standardised features (for explanations).

    `deviation` is each row's largest |z|; `rule` says which of `score > threshold`
    ("contamination") or `deviation > deviation_threshold` ("deviation") is `is_anomaly`.
    """

    score: npt.NDArray[np.float64]
    is_anomaly: npt.NDArray[np.bool_]
    threshold: float
    z: npt.NDArray[np.float64]
    deviation: npt.NDArray[np.float64]
    rule: str
    deviation_threshold: float
    # The drive's median against the normal's reference median, in robust SDs (features,),
    # and how many frames that median is taken over; None and 0 when fitted on the drive.
    drive_z: npt.NDArray[np.float64] | None = None
    drive_frames: int = 0

    def reasons(
        self, i: int, features: Sequence[str], values: npt.NDArray[np.float64], top: int = 3
    ) -> list[str]:
        """Return the `top` features of row i furthest from normal, as 'name=value (z=+3.1)'."""
        order = np.argsort(-np.abs(self.z[i]), kind="stable")[:top]
        return [self.reason(i, j, features, values) for j in order]

    def reason(
        self, i: int, j: int, features: Sequence[str], values: npt.NDArray[np.float64]
    ) -> str:
        """Return feature j of row i as 'name=value (z=+3.1)' ('lidar <topic> name=...'
        for a LiDAR's own)."""
        return f"{feature_label(features[j])}={_fmt(values[i, j])} (z={self.z[i, j]:+.1f})"

    @property
    def drive_deviation(self) -> float:
        """Return the drive's largest |z| against the references (0 without them)."""
        return 0.0 if self.drive_z is None else float(np.abs(self.drive_z).max())

    def drive_reasons(
        self, features: Sequence[str], values: npt.NDArray[np.float64], top: int = 3
    ) -> list[str]:
        """Return the `top` features of the drive's median (`values`) furthest from the
        references', as 'name=value (z=+3.1)'; none without references."""
        if self.drive_z is None:
            return []
        order = np.argsort(-np.abs(self.drive_z), kind="stable")[:top]
        return [
            f"{feature_label(features[j])}={_fmt(values[j])} (z={self.drive_z[j]:+.1f})"
            for j in order
        ]


def _fmt(v: float) -> str:
    return f"{v:.0f}" if abs(v) >= 1000 else f"{v:.4g}"


def import_in_background() -> None:
    """Start importing scikit-learn's Isolation Forest in a thread.

    The import takes about a second (scikit-learn, SciPy), which a pass that scores its
    frames at the end can spend on it while its workers fuse; the import lock makes the
    model's own import wait for this one, not repeat it.
    """
    threading.Thread(
        target=importlib.import_module,
        args=("sklearn.ensemble",),
        name="import-sklearn",
        daemon=True,
    ).start()


@dataclass(frozen=True, eq=False)
class AnomalyModel:
    """A fitted Isolation Forest on standardised features, and the rule of its verdict.

    `contamination` None is the deviation rule; a number or "auto" a fixed share.
    """

    feature_set: str
    features: tuple[str, ...]
    center: npt.NDArray[np.float64]  # per-feature median of the training frames
    scale: npt.NDArray[np.float64]  # per-feature robust spread (1.4826 MAD)
    training: npt.NDArray[np.float64]  # standardised rows the forest is fitted on
    seed: int = 0
    contamination: float | str | None = None
    deviation_threshold: float = DEFAULT_DEVIATION
    n_estimators: int = 100
    summary: dict[str, Any] = field(default_factory=dict)
    # Per-feature median of the reference frames themselves (not drive-centred), for
    # `score_drive`'s drive-level figure; None for a model fitted on one drive.
    location: npt.NDArray[np.float64] | None = None

    @property
    def rule(self) -> str:
        """Return "deviation" or "contamination", the rule of the verdict."""
        return "deviation" if self.contamination is None else "contamination"

    def _forest(self) -> Any:
        cached = self.__dict__.get("_cached_forest")
        if cached is None:
            from sklearn.ensemble import IsolationForest

            cached = IsolationForest(
                n_estimators=self.n_estimators,
                contamination="auto" if self.contamination is None else self.contamination,
                random_state=self.seed,
            ).fit(self.training)
            object.__setattr__(self, "_cached_forest", cached)
        return cached

    def score(self, table: npt.NDArray[np.float64]) -> Scores:
        """Score the rows of a feature table built with this model's `features`."""
        if table.ndim != 2 or table.shape[1] != len(self.features):
            raise ModelError(
                f"the model has {len(self.features)} features, the table {table.shape[-1]}"
            )
        z = (table - self.center) / self.scale
        forest = self._forest()
        score = -forest.score_samples(z)
        deviation = np.abs(z).max(axis=1)
        if self.rule == "deviation":
            threshold, flagged = 0.0, deviation > self.deviation_threshold
        else:
            threshold = float(-forest.offset_)
            flagged = score > threshold
        return Scores(score, flagged, threshold, z, deviation, self.rule, self.deviation_threshold)

    def score_drive(self, table: npt.NDArray[np.float64]) -> Scores:
        """Score one drive's frames of a camera (rows in order) against their own median.

        Each row is measured from the per-feature median of `table`'s rows, then
        standardised with this normal (fitted on rows measured the same way), so a
        constant offset of the whole drive (its scene) does not move the verdict. The
        drive's median against `location` is in `drive_z`, beside the verdict.
        """
        own = np.median(table, axis=0)
        scores = self.score(table - own)
        drive_z = None if self.location is None else (own - self.location) / self.scale
        return replace(scores, drive_z=drive_z, drive_frames=len(table))


@dataclass(frozen=True)
class CameraModels:
    """A model file: one normal per camera name, sharing features and rule.

    `normals` maps a camera's name (e.g. "camera_color_left", the name in its fused
    /fusion/<camera>/ channels) to its normal; `summary` is what training says of it.
    """

    normals: Mapping[str, AnomalyModel]
    summary: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.normals:
            raise UsageError("an anomaly model needs the frames of at least one camera")

    @property
    def first(self) -> AnomalyModel:
        """Return the normal of the first camera (by name); its parameters are all's."""
        return self.normals[min(self.normals)]

    @property
    def features(self) -> tuple[str, ...]:
        """Return the feature names every normal uses."""
        return self.first.features

    @property
    def feature_set(self) -> str:
        """Return the feature set's name."""
        return self.first.feature_set

    @property
    def rule(self) -> str:
        """Return the rule of the verdict, "deviation" or "contamination"."""
        return self.first.rule

    def normal(self, camera: str, path: Location) -> AnomalyModel:
        """Return the normal of `camera`; raise ModelError naming the model's cameras."""
        if camera not in self.normals:
            raise ModelError(
                f"{path}: the model has no normal for camera {camera} (it has "
                f"{', '.join(sorted(self.normals))}); train a model on recordings of it, "
                "or fuse without --model to fit on the recording itself"
            )
        return self.normals[camera]


def fit_model(
    table: npt.NDArray[np.float64],
    *,
    feature_set: str,
    features: Sequence[str],
    seed: int = 0,
    contamination: float | str | None = DEFAULT_CONTAMINATION,
    deviation_threshold: float = DEFAULT_DEVIATION,
    summary: dict[str, Any] | None = None,
    standardise: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None,
) -> AnomalyModel:
    """Fit an Isolation Forest on a feature table (rows: frames).

    The features are standardised by `standardise` (centre, scale), by default the
    table's own median and robust scale (given when the table is a sample of the
    frames that define them). With the deviation rule (contamination None) the forest
    learns from the rows whose every feature is within `deviation_threshold` of the
    centre (at least half the rows: the half that deviates least, when more stand
    out), so the frames the rule flags do not teach it what normal is.
    """
    if len(table) < 2:
        raise UsageError(f"an anomaly model needs at least 2 frames, got {len(table)}")
    if bad_contamination(contamination):
        raise UsageError(
            f"--contamination is 'auto' or a number in (0, 0.5], got {contamination!r}"
        )
    if not (math.isfinite(deviation_threshold) and deviation_threshold > 0):
        raise UsageError(f"--deviation is a positive number, got {deviation_threshold!r}")
    # Robust standardisation: one broken frame must not hide another one's z-score (an
    # Isolation Forest itself is indifferent to per-feature scaling; the reasons are not).
    center, scale = robust_scale(table) if standardise is None else standardise
    z = (table - center) / scale
    if contamination is None:
        deviation = np.abs(z).max(axis=1)
        keep = np.sort(np.argsort(deviation, kind="stable")[: max(2, (len(z) + 1) // 2)])
        within = np.flatnonzero(deviation <= deviation_threshold)
        z = z[within if len(within) >= len(keep) else keep]
    return AnomalyModel(
        feature_set=feature_set,
        features=tuple(features),
        center=center,
        scale=scale,
        training=z,
        seed=seed,
        contamination=contamination,
        deviation_threshold=float(deviation_threshold),
        n_estimators=100,
        summary=dict(summary or {}),
    )


def bad_contamination(value: object) -> bool:
    """Return whether `value` is no contamination: None, "auto" or a float in (0, 0.5]."""
    if value is None or value == "auto":
        return False
    return not (isinstance(value, float) and 0 < value <= 0.5)


def finite(x: float) -> float:
    """Return x, or 0 when it is not finite (for messages and JSON)."""
    return x if math.isfinite(x) else 0.0

"""Per-frame features, Isolation Forest anomaly scores, and model files that run no code.

Features are standardised robustly: z = (x - median) / (1.4826 MAD) over the training
frames. Two rules give the verdict:

- "deviation" (the default): a frame is anomalous when one of its features lies more
  than `deviation_threshold` (default 10) robust standard deviations from the training
  frames' median, i.e. max |z| > deviation_threshold. The Isolation Forest is fitted on
  the training frames that the rule calls normal, so its score ranks the rest.
- "contamination" (a fixed share c, or "auto"): the forest is fitted on every training
  frame and a frame is anomalous when score > threshold = -offset_, i.e.
  decision_function(z) < 0: a share c of the training frames (0.5 with "auto").

Either way score = -score_samples(z), in (0, 1], higher is more anomalous.

A model file (`mcapfuse train`, `fleet fuse`) holds one normal per camera, and judges
a frame against its own drive: each drive's frames of a camera are measured from
their own median (x - median of the drive's frames), and the normal is the spread of
those within-drive deviations over the reference drives. A drive of another place,
whose scene moves every feature by a constant, is then judged by how its frames vary,
not by where its scene puts them; how far the drive as a whole lies from the
references is reported beside the verdict (`Scores.drive_z`), not part of it. Fitted
on the recording itself, this is the same rule (the drive's median is its normal's).

With several LiDARs, each LiDAR's own figures are features too (`lidar_features`,
named "lidars[<topic>].<field>"), and a frame to which a LiDAR contributed no points
(`lost_lidars`: no scan within max_sync, or an empty one) is anomalous whatever the
rule says, its reason naming the LiDAR first.

A model file is JSON (format "mcapfuse-anomaly-model", version 4): the feature names,
the rule and the forest's parameters, the library versions that made it, and per
camera name the within-drive median and robust scale, the reference frames' median
(`location`) and the standardised rows the forest is fitted on (at most
`reference.SAMPLE_ROWS`, as a base64 blob of little-endian float64; version 3, which
holds them as JSON lists, is still read). Loading refits each
camera's forest from those rows with the stored seed, which gives the same trees as
long as scikit-learn is the same (a different version is warned about, or refused with
strict), so a model file is data only: nothing in it is executed.
"""

from __future__ import annotations

from .features import (
    DELTA_FRAMES,
    FEATURE_SETS,
    LIDAR_FIELDS,
    feature_label,
    feature_table,
    lidar_feature,
    lidar_features,
    lost_lidars,
    split_lidar_feature,
    with_lidars,
)
from .model import (
    DEFAULT_CONTAMINATION,
    DEFAULT_DEVIATION,
    MAX_SEED,
    MAX_TREES,
    AnomalyModel,
    CameraModels,
    Scores,
    finite,
    fit_model,
    import_in_background,
)
from .modelfile import (
    MODEL_FORMAT,
    MODEL_VERSION,
    READ_VERSIONS,
    check_features,
    check_versions,
    load_model,
    save_model,
)

__all__ = [
    "DEFAULT_CONTAMINATION",
    "DEFAULT_DEVIATION",
    "DELTA_FRAMES",
    "FEATURE_SETS",
    "LIDAR_FIELDS",
    "MAX_SEED",
    "MAX_TREES",
    "MODEL_FORMAT",
    "MODEL_VERSION",
    "READ_VERSIONS",
    "AnomalyModel",
    "CameraModels",
    "Scores",
    "check_features",
    "check_versions",
    "feature_label",
    "feature_table",
    "finite",
    "fit_model",
    "import_in_background",
    "lidar_feature",
    "lidar_features",
    "load_model",
    "lost_lidars",
    "save_model",
    "split_lidar_feature",
    "with_lidars",
]

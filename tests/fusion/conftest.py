"""Shared inputs for the fusion tests: a small pinhole camera and projection builders."""

from __future__ import annotations

import numpy as np
import pytest

from mcapfuse.geometry import Projection
from mcapfuse.types import CameraModel

WIDTH, HEIGHT = 640, 480
K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


@pytest.fixture
def camera() -> CameraModel:
    """Return a 640x480 camera with f = 500 px, centre (320, 240), P = [K | 0]."""
    return CameraModel(
        frame_id="cam", width=WIDTH, height=HEIGHT, K=K, P=np.hstack([K, np.zeros((3, 1))])
    )


def make_projection(uv: list[tuple[float, float]], depth_m: list[float]) -> Projection:
    """Return a Projection of hand-placed pixels and depths (every point valid)."""
    n = len(depth_m)
    return Projection(
        index=np.arange(n, dtype=np.intp),
        front=np.arange(n, dtype=np.intp),
        uv=np.asarray(uv, dtype=np.float64).reshape(n, 2),
        depth_m=np.asarray(depth_m, dtype=np.float64),
    )

"""The fuse pass: pairing, then frames fused by the pool, then their drift window and
metrics messages, in log-time order.

Each camera image is paired with each LiDAR's scan nearest its stamp (within
max_sync_ms) and with the calibration its stamp says, whenever either was logged
(mcapfuse.sync, shared with degrade, says which, when an image is decided and how long
scans and calibrations are kept), then becomes a `FrameTask` fused by the worker pool
(fuse.pool). Results come back in submission order; a camera's frame waits for the
frames after it that complete its drift window (DRIFT_WINDOW, centred), then its metrics
message is made. Everything goes through the engine's ordered output
(mcapfuse.recording.pipeline) keyed by (log time, arrival sequence), released up to the
oldest frame still waiting or in flight, so the output is in log-time order and
identical for any number of workers. Memory holds a few frames, whatever the recording's
length.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from mcap.records import Channel, Message, Schema

from ..errors import CalibrationError, RecordingError
from ..fusion.alignment import DriftEstimate, frame_drift
from ..fusion.frame import FrameResult, FrameTask, LidarScan
from ..fusion.motion import ScanMotion
from ..geometry import TransformTree
from ..lens import check_camera
from ..memory import TRIM_EVERY, release_free_memory
from ..messages import FusionMetrics, LidarContribution
from ..recording.build import timestamp
from ..recording.discover import Discovery
from ..recording.pipeline import (
    Built,
    CalibrationKeys,
    Copied,
    OrderedOutput,
    Serialised,
    calibration_key,
)
from ..recording.sink import Sink
from ..recording.window import TimeWindow
from ..report import message_fields
from ..sync import LAG_LIMIT_NS, Decision, Pairing
from ..types import Boxes, Calibration, CameraModel, Image, PointCloud
from .contract import OUTPUT_TYPES, default_workers, output_topics
from .deskew import Deskew
from .objects import BoxHistory, object_metrics
from .pool import FramePool
from .results import CameraSummary, FusedFrame, FuseOptions, Unscored
from .scoring import load_checked, score_anomalies

__all__ = ["DRIFT_WINDOW", "FusePass"]

# Frames whose edge alignment the drift estimate of a frame sums (centred on it).
DRIFT_WINDOW = 10


def _peak(scores: Any) -> float:
    """Return the recorded extrinsic's alignment over the mean of its rotations (0: none)."""
    mean = float(np.mean(scores))
    return float(scores[0, scores.shape[1] // 2]) / mean if mean > 0 else 0.0


@dataclass
class _PendingImage:
    key: tuple[int, int]
    camera: str
    frame_index: int
    image: Image
    log_time_ns: int


def _lidar_scan(
    topic: str, cloud: PointCloud, T: Any, offset_ns: int, motion: ScanMotion | None
) -> LidarScan:
    """Return a scan of LiDAR `topic` for a frame task, T its extrinsic to the camera,
    motion how it moves to the image's stamp (or None)."""
    return LidarScan(
        topic=topic,
        xyz=np.asarray(cloud.xyz, dtype=np.float32),  # a view; pickling copies it
        intensity=cloud.field("intensity"),
        T_cam_lidar=T,
        sync_offset_ms=offset_ns / 1e6,
        ring=cloud.field("ring"),
        frame_id=cloud.frame_id,
        motion=motion,
    )


def needed_topics(disc: Discovery) -> list[str]:
    """Return the topics the pass itself reads: LiDARs, images, calibrations, transforms,
    boxes."""
    topics = {*disc.lidar_topics, *disc.transform_topics, *disc.box_topics}
    topics |= {c.image_topic for c in disc.cameras}
    topics |= {c.topic for c in disc.channels if c.kind == "calibration"}
    return sorted(topics)


class FusePass:
    """The state of one pass: scans, images waiting for a scan, transforms, outputs."""

    def __init__(
        self,
        disc: Discovery,
        options: FuseOptions,
        writer: Sink,
        *,
        copy_messages: bool,
        load_model: bool = True,
        window: TimeWindow | None = None,
    ) -> None:
        self.disc = disc
        self.options = options
        self.writer = writer
        # Whether every input message goes through this pass to the output (interleaved
        # with the fused ones), rather than being copied as whole chunks by the writer.
        self.copy_messages = copy_messages
        # What of the input the copy keeps: messages logged in `window` (None: all), on
        # the topics `options.topics` names (None: all). The pass reads a little more:
        # the scans just outside the window, for images at its ends.
        self.window = window
        self.keep = None if options.topics is None else frozenset(options.topics)
        self.max_sync_ns = int(options.max_sync_ms * 1e6)
        self.tree = TransformTree()
        # Calibrations paired as (model, the topic it came on).
        self.lidar_topics = disc.lidar_topics
        self.pairing: Pairing[_PendingImage, PointCloud, tuple[CameraModel, str]] = Pairing(
            self.max_sync_ns, self.lidar_topics
        )
        self.out: OrderedOutput[tuple[int, ...]] = OrderedOutput(writer)
        self.seq = 0
        self.image_topics = {c.image_topic: c for c in disc.cameras}
        # Every calibration channel: cameras without one in their namespace are matched to
        # a calibration by frame_id at run time. The pairing core chooses each image's
        # calibration by stamp among those of its key: ("topic", its camera's calibration
        # topic), or ("frame", its frame_id).
        self.calib_topics = {c.topic for c in disc.channels if c.kind == "calibration"}
        self.calibration_keys = CalibrationKeys(
            frozenset(c.calibration_topic for c in disc.cameras if c.calibration_topic is not None),
            any(c.calibration_topic is None for c in disc.cameras),
        )
        # The calibration topics of the cameras fused: one that cannot project is an error
        # as soon as it is read; others (cameras not chosen) are never checked.
        self.fused_calibrations = {
            c.calibration_topic for c in disc.cameras if c.calibration_topic is not None
        }
        # Each camera's next image index on its topic (from the window's start: see
        # `start_frames`).
        self.frame_counter = {c.name: 0 for c in disc.cameras}
        self.previous_coverage: dict[str, float] = {}
        self.fused: dict[str, list[FusedFrame]] = {c.name: [] for c in disc.cameras}
        self.scored: dict[str, list[dict[str, Any]]] = {}
        self.fused_count: dict[str, int] = {}
        self.alignments: dict[str, deque[tuple[int, Any]]] = {}
        self.awaiting: dict[str, deque[tuple[int, _PendingImage, FrameResult]]] = {}
        self.model = None
        if options.model is not None and load_model:  # checked before the pass, not after it
            cameras = [c.name for c in disc.cameras]
            self.model = load_checked(options.model, cameras, strict=options.strict)
        self.summary = {c.name: CameraSummary(c.name, c.image_topic) for c in disc.cameras}
        self.scan_count = 0
        self.bad_messages: dict[str, int] = {}
        self.bad_reasons: dict[str, str] = {}
        self.deskew = Deskew(options.deskew, self.tree)
        self.frames: FramePool[_PendingImage] = FramePool(options.workers or default_workers())
        self.boxes = BoxHistory(disc.box_topics, self.max_sync_ns)

    def close(self) -> None:
        """Stop the workers and remove the shared memory (see FramePool.close)."""
        self.frames.close()

    def _next_key(self, time_ns: int) -> tuple[int, int]:
        self.seq += 1
        return (time_ns, self.seq)

    # -- input

    def read_topics(self) -> Sequence[str] | None:
        """Return every topic when the pass copies the input message by message, else
        those it reads itself."""
        if not self.copy_messages:
            return needed_topics(self.disc)
        return None if self.keep is None else sorted({*needed_topics(self.disc), *self.keep})

    def _kept(self, topic: str, log_time_ns: int) -> bool:
        """Return whether an input message goes into the copy (see `window` and `keep`)."""
        return (self.window is None or log_time_ns in self.window) and (
            self.keep is None or topic in self.keep
        )

    def decoded_topics(self) -> set[str]:
        """Return the topics whose messages `feed` wants decoded."""
        return {*self.lidar_topics, *self.image_topics, *self.disc.transform_topics} | (
            self.calib_topics | set(self.disc.box_topics)
        )

    def feed(self, schema: Schema | None, channel: Channel, message: Message, decoded: Any) -> None:
        """Take one input message; `decoded` is `decode(...)` of it (see decoded_topics)."""
        topic = channel.topic
        self._decided(self.pairing.advance(message.log_time))
        if self.copy_messages and self._kept(topic, message.log_time):
            self.out.push(self._next_key(message.log_time), Copied.of(schema, channel, message))
        if topic in self.lidar_topics:
            cloud = self._decoded(channel, decoded)
            if isinstance(cloud, PointCloud):
                if self.window is None or message.log_time in self.window:
                    self.scan_count += 1
                self._decided(
                    self.pairing.add_scan(cloud, cloud.timestamp_ns, message.log_time, topic)
                )
        elif topic in self.image_topics:
            cam = self.image_topics[topic]
            index = self.frame_counter[cam.name]
            self.frame_counter[cam.name] += 1
            self.summary[cam.name].images += 1
            image = self._decoded(channel, decoded)
            if isinstance(image, Image):
                key = self._next_key(message.log_time)
                p = _PendingImage(key, cam.name, index, image, message.log_time)
                calib_key = calibration_key(cam.calibration_topic, image.frame_id)
                self._decided(
                    self.pairing.add_image(p, image.timestamp_ns, message.log_time, calib_key)
                )
            else:
                self._skip(cam.name, index, self.bad_reasons.get(topic, "not an image"))
        elif topic in self.disc.transform_topics:
            for tf in self._decoded(channel, decoded) or []:
                self.tree.add(tf)
        elif topic in self.boxes.held:
            boxes = self._decoded(channel, decoded)
            if isinstance(boxes, Boxes):
                self.boxes.add(topic, boxes)
        elif topic in self.calib_topics:
            calib = self._decoded(channel, decoded)
            if isinstance(calib, Calibration):
                if topic in self.fused_calibrations:  # a fused camera's own: usable or an error
                    check_camera(calib.model, topic)
                self._decided(
                    self.calibration_keys.add(self.pairing, calib, topic, message.log_time)
                )
        self._collect(block=False)
        self.out.flush(self._watermark())

    def _decoded(self, channel: Channel, decoded: Any) -> Any:
        """Return a decoded message; a malformed one is counted, reported and left out."""
        if isinstance(decoded, RecordingError):
            self.bad_messages[channel.topic] = self.bad_messages.get(channel.topic, 0) + 1
            if channel.topic not in self.bad_reasons:
                self.bad_reasons[channel.topic] = str(decoded)
            return None
        return decoded

    # -- pairing

    def _decided(
        self, decisions: list[Decision[_PendingImage, PointCloud, tuple[CameraModel, str]]]
    ) -> None:
        """Submit the images just paired; count the others."""
        for d in decisions:
            p = d.image
            if d.reason == "":
                self._submit(p, d)
                continue
            s = self.summary[p.camera]
            if d.reason == Pairing.CLOCK:
                s.clock_off += 1
                continue
            s.unpaired += 1
            for offset_ns in d.offsets_ns:
                offset_ms = None if offset_ns is None else offset_ns / 1e6
                if offset_ms is not None and (
                    s.nearest_unpaired_ms is None or abs(offset_ms) < abs(s.nearest_unpaired_ms)
                ):
                    s.nearest_unpaired_ms = offset_ms

    def _submit(
        self, p: _PendingImage, d: Decision[_PendingImage, PointCloud, tuple[CameraModel, str]]
    ) -> None:
        """Fuse an image with the scans it is paired with and its calibration (its model
        and topic). With several LiDARs, one without a scan or a transform is left out
        of the frame (counted per camera); the frame is skipped when none is left."""
        if d.calibration is None:
            self._skip(p.camera, p.frame_index, self._no_calibration(p))
            return
        model, calibration_topic = d.calibration
        # A camera being fused with a calibration it cannot be projected with is an error
        # (exit 2), not a frame skipped: every frame of it would be wrong or missing.
        check_camera(model, calibration_topic)
        camera_frame = p.image.frame_id or model.frame_id
        scans: list[LidarScan] = []
        clouds: list[PointCloud] = []
        missed: list[tuple[str, str]] = []
        for topic, cloud, offset_ns in zip(self.lidar_topics, d.scans, d.offsets_ns, strict=True):
            if cloud is None:
                missed.append((topic, f"no scan within {self.options.max_sync_ms:g} ms"))
                continue
            assert offset_ns is not None
            try:
                T = self.tree.lookup(camera_frame, cloud.frame_id, p.image.timestamp_ns)
            except CalibrationError as err:  # e.g. the first /tf arrives after the first image
                missed.append((topic, str(err)))
                continue
            motion = self.deskew.motion(topic, cloud, p.image.timestamp_ns)
            scans.append(_lidar_scan(topic, cloud, T, offset_ns, motion))
            clouds.append(cloud)
        if not scans:
            self._skip(p.camera, p.frame_index, "; ".join(reason for _, reason in missed))
            return
        for topic, reason in missed:
            self.summary[p.camera].lidar_missed(topic, reason)
        task = FrameTask(
            camera=p.camera,
            frame_index=p.frame_index,
            image=p.image,
            scans=tuple(scans),
            model=model,
            options=self.options.render,
            lidar_topics=self.lidar_topics if len(self.lidar_topics) > 1 else (),
            boxes=(
                self.boxes.for_image(p.image.timestamp_ns, clouds[0].frame_id, self.tree)
                if self.boxes.topics
                else None
            ),
        )
        self.frames.submit(p, task, tuple(clouds))
        while self.frames.full():
            self._collect(block=True, one=True)

    def _no_calibration(self, p: _PendingImage) -> str:
        cam = next(c for c in self.disc.cameras if c.name == p.camera)
        where = (
            f"on {cam.calibration_topic}"
            if cam.calibration_topic is not None
            else f"with frame_id {p.image.frame_id!r}"
        )
        return (
            f"no calibration message {where} before it, nor within "
            f"{LAG_LIMIT_NS / 1e9:g} s after it"
        )

    def _skip(self, camera: str, frame_index: int, reason: str) -> None:
        s = self.summary[camera]
        s.skipped += 1
        if len(s.skip_reasons) < 3:
            s.skip_reasons.append(f"frame {frame_index}: {reason}")

    # -- output

    def _collect(self, *, block: bool, one: bool = False) -> None:
        """Take the frames fused (see FramePool.results)."""
        for p, result in self.frames.results(block=block, one=one):
            if isinstance(result, str):
                self._skip(p.camera, p.frame_index, result)
            else:
                self._emit(p, result)

    def _emit(self, p: _PendingImage, r: FrameResult) -> None:
        """Queue a fused frame until the frames after it complete its drift window."""
        n = self.fused_count.get(r.camera, 0)
        self.fused_count[r.camera] = n + 1
        if self.frames.parallel and (n + 1) % TRIM_EVERY == 0:
            release_free_memory()  # the main process's own share (workers trim theirs)
        self.alignments.setdefault(r.camera, deque(maxlen=2 * DRIFT_WINDOW)).append(
            (n, (r.alignment, r.evidence))
        )
        waiting = self.awaiting.setdefault(r.camera, deque())
        waiting.append((n, p, r))
        while waiting and waiting[0][0] + DRIFT_WINDOW // 2 - 1 <= n:
            self._finalise(*waiting.popleft())

    def _drift(self, camera: str, n: int) -> DriftEstimate:
        """Estimate drift from the window of frames centred on fused frame n of a camera.

        Centred, not trailing, so a drift that starts or stops is seen at the frame where
        it does (a trailing window would lag by half its length at both ends).
        """
        half = DRIFT_WINDOW // 2
        frames = dict(self.alignments[camera])
        window = [a for i, a in frames.items() if n - half <= i < n + half]
        return frame_drift(
            [scores for scores, _ in window],
            frames[n][0],
            min_frames=half + 1,
            evidence=[evidence for _, evidence in window],
        )

    def _finalise(self, n: int, p: _PendingImage, r: FrameResult) -> None:
        topics = output_topics(r.camera)
        stamp = timestamp(r.timestamp_ns)
        delta = r.metrics.coverage_pct - self.previous_coverage.get(
            r.camera, r.metrics.coverage_pct
        )
        drift = self._drift(r.camera, n)
        centre = r.alignment.shape[1] // 2
        self.previous_coverage[r.camera] = r.metrics.coverage_pct
        metrics = FusionMetrics(
            timestamp=stamp,
            frame_index=r.frame_index,
            camera_topic=self.summary[r.camera].image_topic,
            lidar_topic=self.disc.lidar_label,
            sync_offset_ms=r.sync_offset_ms,
            coverage_delta_pct=delta,
            edge_alignment=float(r.alignment[0, centre]),
            edge_alignment_peak=_peak(r.alignment),
            extrinsic_error_deg=drift.extrinsic_error_deg,
            calibration_suspect=drift.suspect,
            extrinsic_confidence=drift.confidence,
            extrinsic_evidence=drift.evidence,
            extrinsic_error_at_limit=drift.at_limit,
            alignment_edge_points=r.evidence.edge_points,
            image_edge_fraction=r.evidence.edge_fraction,
            alignment_scan_lines=r.evidence.scan_lines,
            alignment_line_fraction=r.evidence.line_fraction,
            deskew_applied=r.motion.applied,
            deskew_max_correction_m=r.motion.max_correction_m,
            deskew_sweep_ms=r.motion.sweep_ms,
            **asdict(r.metrics),
            **asdict(r.lidar),
            **asdict(r.quality),
            lidars=[LidarContribution(**asdict(c)) for c in r.contributions],
        )
        views = {
            "overlay": r.overlay,
            "depth": r.depth,
            "panel": r.panel,
            "points": r.points,
            "colored_points": r.colored_points,
        }
        t, seq = p.key
        out: list[Serialised | Built] = [
            Serialised(topics[kind], OUTPUT_TYPES[kind], views[kind], t)
            for kind in self.options.render.views
        ]
        out.append(Built(topics["metrics"], metrics, t))
        if r.objects is not None:
            out.append(Serialised(topics["boxes"], OUTPUT_TYPES["boxes"], r.boxes, t))
            objects = object_metrics(
                r.timestamp_ns,
                r.frame_index,
                self.summary[r.camera].image_topic,
                self.disc.lidar_label,
                ", ".join(self.disc.box_topics),
                r.objects,
            )
            out.append(Built(topics["objects"], objects, t))
        self.fused[r.camera].append(FusedFrame(p.key, message_fields(metrics)))
        for i, item in enumerate(out):
            # Keys just after the image's own: fixed at arrival, whatever the workers do.
            self.out.push((t, seq, i), item)
        self.summary[r.camera].fused += 1

    def _watermark(self) -> tuple[int, ...] | None:
        keys = [p.key for p in self.pairing.waiting()] + [p.key for p in self.frames.tags()]
        keys += [p.key for waiting in self.awaiting.values() for _, p, _ in waiting]
        return min(keys) if keys else None

    def finish(self) -> None:
        self._decided(self.pairing.finish())
        self._collect(block=True)
        for waiting in self.awaiting.values():
            while waiting:
                self._finalise(*waiting.popleft())
        self.out.flush(None)
        # The pass's buffers are free now: give them back before the anomaly model's
        # import (scikit-learn and SciPy, ~85 MiB) would stack its memory on top of them.
        release_free_memory()

    def unscored(self, run: dict[str, str]) -> Unscored:
        """Return what scoring this pass's frames needs (see `write_scores`)."""
        topics = {camera: s.image_topic for camera, s in self.summary.items()}
        return Unscored(self.fused, topics, run, self.deskew.records(self.lidar_topics))

    def score_anomalies(self) -> None:
        """Fit (or apply) the anomaly model per camera and write its verdicts (see write_scores)."""
        self.scored = score_anomalies(
            self.writer, self.unscored({}), self.options, self.model, self.summary
        )

"""The degrade pass: messages grouped into frames of the frame clock, each frame
degraded once the stream has passed it and its images are paired (see degrade.command).

This module is longer than the others (~650 lines) because the pass is one state
machine whose per-message edits (scan, image, transforms, label) read its state (the
transform tree, the frame's pairing, the scan shapes); splitting them off would only
pass that state around.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from mcap.records import Channel, Message, Schema
from mcap_protobuf.schema import build_file_descriptor_set

from ..errors import CalibrationError, RecordingError, UsageError
from ..fuse.contract import default_workers
from ..geometry import TransformTree, matrix_from_transform
from ..imaging import decode_image
from ..lens import check_camera
from ..messages import GROUND_TRUTH_TOPIC, DegradationLabel
from ..recording.build import timestamp
from ..recording.decode import kind_of
from ..recording.pipeline import CalibrationKeys, Copied, OrderedOutput, calibration_key
from ..recording.sink import Sink
from ..sync import LAG_LIMIT_NS, Decision, Pairing
from ..types import Calibration, CameraModel, FloatArray, Image, PointCloud, Transform
from .channels import Channels, DegradeOptions, DegradeSummary
from .codec import (
    check_raw_encoding,
    codec_for,
    edit_transforms,
    set_stamp,
    write_image,
    write_points,
)
from .conditions import ConditionSpec, Draw, Geometry, Params, Scan
from .depth import F32Array, ScanShape, estimate_distance, scan_shape

__all__ = ["DegradePass"]

U8Image = npt.NDArray[np.uint8]
_NO_END = 2**62
_FRAME_REACH_NS = 1_000_000_000  # a message farther than this from every clock message: no frame
_LABEL_SCHEMA = Schema(
    id=0,
    name=DegradationLabel.DESCRIPTOR.full_name,
    encoding="protobuf",
    data=build_file_descriptor_set(DegradationLabel).SerializeToString(),
)

Role = Literal["lidar", "camera", "transforms"]


@dataclass
class _Item:
    key: tuple[int, int, int]
    schema: Schema | None
    channel: Channel
    message: Message
    role: Role
    decoded: Any  # PointCloud, Image or list[Transform]; None when undecodable
    paired: PointCloud | None = None  # images: the scan they pair with
    calibration: tuple[CameraModel, str] | None = None  # images: their stamp's, and its topic
    decided: bool = True  # images: False until paired, or decided unpaired


@dataclass
class _Frame:
    index: int
    clock: _Item
    items: list[_Item] = field(default_factory=list)
    complete: bool = False


@dataclass(frozen=True)
class _Rewrite:
    """A message re-encoded: its output key, bytes and times."""

    key: tuple[int, int, int]
    data: bytes
    log_time: int
    publish_time: int


@dataclass(frozen=True)
class _Result:
    """A sensor message degraded: its rewrite (None: unchanged), whether an image's
    distance estimate had no scan, and the conditions that changed it."""

    rewrite: _Rewrite | None
    unpaired: bool = False
    by: tuple[str, ...] = ()


@dataclass(frozen=True)
class _Active:
    """One condition on one frame: its spec, severity and physical parameters."""

    spec: ConditionSpec
    severity: float
    params: Params


class DegradePass:
    """The state of one pass: frames waiting, the transform tree, the output buffer."""

    def __init__(
        self,
        channels: Channels,
        specs: tuple[ConditionSpec, ...],
        options: DegradeOptions,
        writer: Sink,
        summary: DegradeSummary,
    ) -> None:
        workers = options.workers or min(4, default_workers())
        self.pool = (
            ThreadPoolExecutor(workers, thread_name_prefix="degrade") if workers > 1 else None
        )
        self.ch = channels
        self.specs = specs
        self.options = options
        self.writer = writer
        self.summary = summary
        self.total_frames = channels.counts.get(channels.clock, 0)
        a, b = options.frames
        self.first = 0 if a is None else a
        # An open end is the recording's: only a ramp needs it before the pass (from the
        # summary's message count); otherwise every frame from A on is degraded.
        self.stop = b if b is not None else (self.total_frames if options.ramp else _NO_END)
        self.max_sync_ns = round(options.max_sync_ms * 1e6)
        self.tree = TransformTree()
        self.parent_of: dict[str, str] = {}
        # Each image's calibration is chosen by stamp (mcapfuse.sync) among those of its
        # key: ("topic", its camera's calibration topic) or ("frame", its frame_id); paired
        # as (model, the topic it came on).
        self.calibration_keys = CalibrationKeys(
            frozenset(t for t in channels.calibrations.values() if t is not None),
            any(t is None for t in channels.calibrations.values()),
        )
        # Each image pairs with a scan of every LiDAR; its distance estimate takes the
        # first LiDAR's (in channel order) that has one near enough.
        self.pairing: Pairing[_Item, PointCloud, tuple[CameraModel, str]] = Pairing(
            self.max_sync_ns, channels.lidars or (None,)
        )
        self.shapes: deque[tuple[PointCloud, ScanShape]] = deque(maxlen=4)  # per scan
        self.lidar_frames: dict[str, str] = {}  # LiDAR topic -> its scans' frame_id
        # The LiDARs each condition may change: those its sensor= names, else every one.
        self.scope = {s.name: frozenset(s.lidar_topics or channels.lidars) for s in specs}
        self.static_edges: dict[tuple[str, str], str] = {}  # (parent, child) -> topic
        self.static_drifted = False  # the whole recording's chain, drifted once
        self.frame_drifted = False
        self.tracked: dict[str, Role] = {t: "camera" for t in channels.cameras}
        self.tracked.update({t: "lidar" for t in channels.lidars})
        if any(s.name == "drift" for s in specs):
            self.tracked.update({t: "transforms" for t in channels.transforms})
        # An earlier stamp (desync < 0) moves a message before others already seen: hold
        # the output back by that much. The shift is largest at the spec's own severity.
        self.hold_ns = max([0] + [-s.condition.shift_ns(s.physical(s.severity)) for s in specs])
        self.seq = 0
        self.now = 0
        self.clock_times: deque[tuple[int, int]] = deque(maxlen=2)  # (index, log time)
        self.unassigned: deque[_Item] = deque()
        self.frames: dict[int, _Frame] = {}
        self.next_to_process = 0
        self.out: OrderedOutput[tuple[int, int, int]] = OrderedOutput(writer)
        self.unpaired: dict[str, int] = {}
        self.bad: dict[str, str] = {}

    @property
    def lidar_frame(self) -> str | None:
        """Return the frame of the first LiDAR (in channel order) a scan came from, or
        None: drift's chain, and an unpaired image's distance estimate, start there."""
        return next((self.lidar_frames[t] for t in self.ch.lidars if t in self.lidar_frames), None)

    # -- input

    def close(self) -> None:
        """Stop the threads that degrade a frame's messages."""
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)

    def read_topics(self) -> Sequence[str] | None:
        """Return None: every message goes through the pass (copied, or degraded)."""
        return None

    def decoded_topics(self) -> set[str]:
        """Return the topics `feed` needs decoded: the sensors degraded, the transforms
        and the calibrations."""
        return {*self.tracked, *self.ch.transforms, *self.ch.calibration_topics}

    def _decoded(self, channel: Channel, decoded: Any) -> Any:
        """Return a decoded message; a malformed one is reported once per topic and left
        as is."""
        if isinstance(decoded, RecordingError):
            self.bad.setdefault(channel.topic, str(decoded))
            return None
        return decoded

    def feed(self, schema: Schema | None, channel: Channel, message: Message, decoded: Any) -> None:
        """Take the next message in log-time order (`decoded`: see decoded_topics)."""
        self.seq += 1
        self.now = message.log_time
        self._decided(self.pairing.advance(message.log_time))
        key = (message.log_time, self.seq, 0)
        topic = channel.topic
        role = self.tracked.get(topic)
        if topic in self.ch.transforms:
            decoded = self._decoded(channel, decoded)
            for tf in decoded or ():
                self.tree.add(tf)
                self.parent_of[tf.child_frame_id] = tf.parent_frame_id
                if tf.static:
                    self.static_edges[(tf.parent_frame_id, tf.child_frame_id)] = topic
        elif role is not None:
            decoded = self._decoded(channel, decoded)
        elif schema is not None and kind_of(schema.name) == "calibration":
            calib = self._decoded(channel, decoded)
            if isinstance(calib, Calibration):
                self._decided(
                    self.calibration_keys.add(self.pairing, calib, topic, message.log_time)
                )
        if role is None:
            self._copy(key, schema, channel, message)
        else:
            item = _Item(key, schema, channel, message, role, decoded)
            self._pair(item)
            self.unassigned.append(item)
            if topic == self.ch.clock:
                index = self.summary.frames
                self.summary.frames += 1
                self.clock_times.append((index, message.log_time))
                self.frames[index] = _Frame(index, item)
                if index - 1 in self.frames:
                    self.frames[index - 1].complete = True
        self._assign(end=False)
        self._process_ready(end=False)
        self.out.flush(self._watermark())

    def _pair(self, item: _Item) -> None:
        """Give a scan or an image to the pairing core; mark the images it decides."""
        if isinstance(item.decoded, PointCloud):
            scan = item.decoded
            self.lidar_frames[item.channel.topic] = scan.frame_id
            decisions = self.pairing.add_scan(
                scan, scan.timestamp_ns, item.message.log_time, item.channel.topic
            )
        elif isinstance(item.decoded, Image):
            item.decided = False
            image = item.decoded
            key = calibration_key(self.ch.calibrations.get(item.channel.topic), image.frame_id)
            decisions = self.pairing.add_image(item, image.timestamp_ns, item.message.log_time, key)
        else:
            return
        self._decided(decisions)

    @staticmethod
    def _decided(decisions: list[Decision[_Item, PointCloud, tuple[CameraModel, str]]]) -> None:
        for d in decisions:
            d.image.paired = next((s for s in d.scans if s is not None), None)
            d.image.calibration = d.calibration
            d.image.decided = True

    def finish(self) -> None:
        self._decided(self.pairing.finish())
        self._assign(end=True)
        for frame in self.frames.values():
            frame.complete = True
        self._process_ready(end=True)
        self.out.flush(None)

    # -- frames

    def _frame_of(self, t: int, *, end: bool) -> int | Literal["wait"] | None:
        """Return the frame of a message at log time t: that of the nearest clock message
        (None when it is more than _FRAME_REACH_NS away), or "wait" when a clock message
        still to come may be nearer."""
        reach = _FRAME_REACH_NS
        if not self.clock_times:
            return None if end or self.now - t > reach else "wait"
        last_index, last_t = self.clock_times[-1]
        if t > last_t:
            if not end and self.now - t <= reach:
                return "wait"
            return last_index if t - last_t <= reach else None
        prev_index, prev_t = self.clock_times[0]
        if len(self.clock_times) == 2 and 2 * t < prev_t + last_t:
            return prev_index if abs(t - prev_t) <= reach else None
        return last_index if last_t - t <= reach else None

    def _assign(self, *, end: bool) -> None:
        while self.unassigned:
            item = self.unassigned[0]
            index = self._frame_of(item.key[0], end=end)
            if index == "wait":
                break
            self.unassigned.popleft()
            frame = self.frames.get(index) if index is not None else None
            if frame is None:
                self._copy(item.key, item.schema, item.channel, item.message)
            elif item is not frame.clock:
                frame.items.append(item)
        for frame in self.frames.values():
            # Nothing later than this can be nearer to its clock message than to none.
            if self.now - frame.clock.key[0] > 2 * _FRAME_REACH_NS:
                frame.complete = True

    def _ready(self, frame: _Frame, *, end: bool) -> bool:
        """A frame is ready when complete and every image in it is paired or decided not."""
        if end:
            return True
        return frame.complete and all(i.decided for i in (frame.clock, *frame.items))

    def _process_ready(self, *, end: bool) -> None:
        while self.next_to_process in self.frames:
            frame = self.frames[self.next_to_process]
            if not self._ready(frame, end=end):
                return
            del self.frames[self.next_to_process]
            self.next_to_process += 1
            self._process(frame)

    def _severity(self, spec: ConditionSpec, index: int) -> float:
        if not self.options.ramp:
            return spec.severity
        span = self.stop - 1 - self.first
        return spec.severity if span <= 0 else spec.severity * (index - self.first) / span

    def _process(self, frame: _Frame) -> None:
        items = sorted([frame.clock, *frame.items], key=lambda i: i.key)
        if not self.first <= frame.index < self.stop:
            for item in items:
                self._copy(item.key, item.schema, item.channel, item.message)
            return
        active = []
        for spec in self.specs:
            severity = self._severity(spec, frame.index)
            active.append(_Active(spec, severity, spec.physical(severity)))
        extras: dict[str, dict[str, float]] = {a.spec.name: {} for a in active}
        # The topics each condition changed, re-stamped or dropped in this frame.
        touched: dict[str, set[str]] = {a.spec.name: set() for a in active}
        self.frame_drifted = False
        per_topic: dict[str, int] = {}
        jobs: list[tuple[_Item, Callable[[], _Result]]] = []
        for item in items:
            k = per_topic.get(item.channel.topic, 0)
            per_topic[item.channel.topic] = k + 1
            stream = f"{item.channel.topic}#{k}"
            if item.decoded is None or self._dropped(item, frame, active, stream, extras, touched):
                if item.decoded is None:  # undecodable: left as recorded
                    self._copy(item.key, item.schema, item.channel, item.message)
                continue
            if item.role == "lidar":
                jobs.append((item, partial(self._lidar, item, frame, active, stream)))
            elif item.role == "camera":
                self._prepare_distance(item, active)
                jobs.append((item, partial(self._camera, item, frame, active, stream)))
            else:
                self._transforms(item, frame, active, touched)
        # The sensor messages are independent: degrade them in parallel, then apply the
        # results in message order (the output buffer orders them by key anyway).
        if self.pool is not None and len(jobs) > 1:
            futures = [self.pool.submit(job) for _, job in jobs]
            results = [f.result() for f in futures]
        else:
            results = [job() for _, job in jobs]
        for (item, _), result in zip(jobs, results, strict=True):
            topic = item.channel.topic
            if result.unpaired:
                self.unpaired[topic] = self.unpaired.get(topic, 0) + 1
                self.summary.unpaired_images += 1
            if result.rewrite is None:
                self._copy(item.key, item.schema, item.channel, item.message)
            else:
                self._changed(item, result.rewrite)
                for name in result.by:
                    touched[name].add(topic)
        self._check_drifted(frame, active)
        self._label(frame, active, extras, touched)
        self.summary.degraded_frames += 1

    # -- per message

    def _dropped(
        self,
        item: _Item,
        frame: _Frame,
        active: list[_Active],
        stream: str,
        extras: dict[str, dict[str, float]],
        touched: dict[str, set[str]],
    ) -> bool:
        if item.role == "transforms":
            return False
        topic = item.channel.topic
        sensor: Literal["lidar", "camera"] = "lidar" if item.role == "lidar" else "camera"
        for a in active:
            p = a.spec.condition.drop_probability(a.params, sensor)
            if p <= 0 or (sensor == "lidar" and topic not in self.scope[a.spec.name]):
                continue
            draw = Draw(self.options.seed, frame.index, a.spec.name, stream)
            if draw.rng().random() < p:
                counts = extras[a.spec.name]
                name = "dropped_lidar" if sensor == "lidar" else "dropped_images"
                counts[name] = counts.get(name, 0.0) + 1.0
                touched[a.spec.name].add(topic)
                self.summary.dropped[topic] = self.summary.dropped.get(topic, 0) + 1
                return True
        return False

    def _geometry(self, frame: _Frame, cloud: PointCloud) -> Geometry | None:
        """Return the frame clock camera's model and T_cam_lidar, or None if unknown."""
        image = frame.clock.decoded
        if not isinstance(image, Image):
            return None
        model = frame.clock.calibration[0] if frame.clock.calibration is not None else None
        if model is None or not model.K[0, 0] > 0:
            return None
        try:
            T = self.tree.lookup(image.frame_id, cloud.frame_id, cloud.timestamp_ns)
        except CalibrationError:
            return None
        return Geometry(model, T)

    def _lidar(self, item: _Item, frame: _Frame, active: list[_Active], stream: str) -> _Result:
        """Return the scan message degraded by the conditions whose scope holds its
        LiDAR. Runs on a worker thread."""
        cloud: PointCloud = item.decoded
        original = Scan.of(cloud.data, cloud.fields)
        scan = original
        mine = [a for a in active if item.channel.topic in self.scope[a.spec.name]]
        geometry: Geometry | None = None
        if any(a.spec.condition.needs_geometry(a.params) for a in mine):
            geometry = self._geometry(frame, cloud)
        shift = 0
        by = []
        for a in mine:
            draw = Draw(self.options.seed, frame.index, a.spec.name, stream)
            before = scan
            scan = a.spec.condition.points(scan, a.params, draw, geometry)
            moved = a.spec.condition.shift_ns(a.params)
            shift += moved
            if scan is not before or moved:
                by.append(a.spec.name)
        if scan is original and shift == 0:
            return _Result(None)
        codec = codec_for(self._schema(item), item.channel)
        msg = codec.read(item.message.data)
        if scan is not original:
            write_points(codec, msg, cloud.data, scan)
        if shift:
            set_stamp(codec, msg, max(0, cloud.timestamp_ns + shift))
        log_time = max(0, item.message.log_time + shift)
        publish = max(0, item.message.publish_time + shift)
        rewrite = _Rewrite((log_time, item.key[1], 0), codec.write(msg), log_time, publish)
        return _Result(rewrite, by=tuple(by))

    def _camera_model(self, item: _Item, image: Image, need: str) -> CameraModel:
        """Return the calibration the image's stamp chose; raise when there was none."""
        if item.calibration is None:
            topic = self.ch.calibrations.get(item.channel.topic)
            where = f"on {topic}" if topic is not None else f"with frame_id {image.frame_id!r}"
            raise CalibrationError(
                f"topic {item.channel.topic!r}: {need} needs the camera's calibration, and "
                f"no calibration message {where} came before the image, nor within "
                f"{LAG_LIMIT_NS / 1e9:g} s after it"
            )
        model, topic = item.calibration
        check_camera(model, topic)
        return model

    def _distance_needed(self, active: list[_Active]) -> bool:
        return any(
            a.spec.condition.needs_distance and a.spec.condition.affects_image(a.params)
            for a in active
        )

    def _prepare_distance(self, item: _Item, active: list[_Active]) -> None:
        """Compute the paired scan's ScanShape once, before the cameras' threads need it."""
        scan = item.paired
        if scan is None or not self._distance_needed(active):
            return
        if not any(c is scan for c, _ in self.shapes):
            self.shapes.append((scan, scan_shape(scan.xyz)))

    def _distance(
        self, item: _Item, image: Image, model: CameraModel, need: str, pixels: U8Image
    ) -> tuple[F32Array, bool]:
        """Return the image's distance map, and whether no scan was near enough for it."""
        height, width = pixels.shape[:2]
        if (model.width, model.height) != (width, height):
            raise CalibrationError(
                f"topic {item.channel.topic!r}: the image is {width}x{height} but its "
                f"calibration says {model.width}x{model.height}"
            )
        t = image.timestamp_ns
        scan = item.paired
        lidar_frame = scan.frame_id if scan is not None else self.lidar_frame
        if lidar_frame is None:
            raise RecordingError(
                f"topic {item.channel.topic!r}: {need} needs a LiDAR scan for the camera's "
                "distance estimate, and none came before this image"
            )
        try:
            T = self.tree.lookup(image.frame_id or model.frame_id, lidar_frame, t)
        except CalibrationError as err:
            raise CalibrationError(
                f"topic {item.channel.topic!r}: {need} needs the camera's pose for its "
                f"distance estimate: {err}"
            ) from err
        if scan is None or abs(scan.timestamp_ns - t) > self.max_sync_ns:
            # No scan near enough: the ground plane and the sky alone.
            return estimate_distance(np.zeros((0, 3)), T, model, guide=pixels), True
        shape = next((s for c, s in self.shapes if c is scan), None)
        return estimate_distance(scan.xyz, T, model, shape=shape, guide=pixels), False

    def _camera(self, item: _Item, frame: _Frame, active: list[_Active], stream: str) -> _Result:
        """Return the image message degraded, and whether its distance estimate had no
        scan. Runs on a worker thread."""
        image: Image = item.decoded
        changing = [a for a in active if a.spec.condition.affects_image(a.params)]
        if not changing:
            return _Result(None)
        if not image.compressed:
            check_raw_encoding(item.channel.topic, image.encoding)
        needs_distance = any(a.spec.condition.needs_distance for a in changing)
        need = ", ".join(a.spec.name for a in changing if a.spec.condition.needs_distance)
        model = (
            self._camera_model(item, image, need)
            if needs_distance
            else (item.calibration[0] if item.calibration is not None else None)
        )
        pixels = decode_image(image)
        distance, unpaired = None, False
        if needs_distance:
            assert model is not None
            distance, unpaired = self._distance(item, image, model, need, pixels)
        out = pixels
        by = []
        for a in changing:
            draw = Draw(self.options.seed, frame.index, a.spec.name, stream)
            before = out
            out = a.spec.condition.image(out, a.params, draw, distance_m=distance, camera=model)
            if out is not before:
                by.append(a.spec.name)
        if out is pixels:
            return _Result(None, unpaired)
        codec = codec_for(self._schema(item), item.channel)
        msg = codec.read(item.message.data)
        write_image(codec, msg, image.encoding, out, jpeg_quality=self.options.jpeg_quality)
        message = item.message
        rewrite = _Rewrite(item.key, codec.write(msg), message.log_time, message.publish_time)
        return _Result(rewrite, unpaired, tuple(by))

    def _drift_edge(self, camera: str) -> tuple[str, str, bool]:
        """Return (parent, child, camera is the parent) of the edge next to the camera on
        the transform chain from the LiDAR to the camera."""
        lidar = self.lidar_frame
        if lidar is None:
            raise RecordingError("condition drift: no LiDAR scan came before the transforms")
        if not self.tree.can_transform(camera, lidar):
            known = ", ".join(self.tree.frames) or "none"
            raise CalibrationError(
                f"condition drift: no transform chain from frame {lidar!r} to frame "
                f"{camera!r} (frames known: {known})"
            )
        chain = [lidar]
        while chain[-1] in self.parent_of and len(chain) < 256:
            chain.append(self.parent_of[chain[-1]])
        if camera in chain[1:]:
            return camera, chain[chain.index(camera) - 1], True
        if camera not in self.parent_of:
            raise CalibrationError(
                f"condition drift: frame {camera!r} has no parent transform to drift"
            )
        return self.parent_of[camera], camera, False

    def _transforms(
        self, item: _Item, frame: _Frame, active: list[_Active], touched: dict[str, set[str]]
    ) -> None:
        drift = next((a for a in active if a.spec.name == "drift"), None)
        R = drift.spec.condition.rotation(drift.params) if drift is not None else None
        image = frame.clock.decoded
        if R is None or not isinstance(image, Image):
            self._copy(item.key, item.schema, item.channel, item.message)
            return
        parent, child, camera_is_parent = self._drift_edge(image.frame_id)
        transforms: list[Transform] = item.decoded
        if not any((t.parent_frame_id, t.child_frame_id) == (parent, child) for t in transforms):
            self._copy(item.key, item.schema, item.channel, item.message)
            return
        static = any(t.static for t in transforms)
        if static and not self._whole_recording():
            raise self._static_error(parent, child, item.channel.topic)
        R4 = np.eye(4)
        R4[:3, :3] = R

        def edit(tf: Transform) -> FloatArray | None:
            if (tf.parent_frame_id, tf.child_frame_id) != (parent, child):
                return None
            T = matrix_from_transform(tf)
            # T_cam_lidar' = R T_cam_lidar: T_cam_x' = R T_cam_x, or T_parent_cam' = T R^-1.
            return R4 @ T if camera_is_parent else T @ R4.T

        codec = codec_for(self._schema(item), item.channel)
        msg = codec.read(item.message.data)
        edit_transforms(codec, msg, edit, static=static)
        self.frame_drifted = True
        self.static_drifted |= static
        touched["drift"].add(item.channel.topic)
        message = item.message
        self._changed(
            item, _Rewrite(item.key, codec.write(msg), message.log_time, message.publish_time)
        )

    def _whole_recording(self) -> bool:
        return self.first == 0 and self.stop >= self.total_frames and not self.options.ramp

    def _static_error(self, parent: str, child: str, topic: str) -> UsageError:
        return UsageError(
            f"condition drift: the edge {parent} -> {child} is on {topic}, sent once for "
            f"the whole recording; drifting frames {self.first}:{self.stop} (or ramping) "
            "needs it re-sent on /tf with every frame. Drop --frames and --ramp to drift "
            "the whole recording"
        )

    def _check_drifted(self, frame: _Frame, active: list[_Active]) -> None:
        """Raise when a frame's label would say drifted and no transform of it was."""
        drift = next((a for a in active if a.spec.name == "drift"), None)
        if drift is None or drift.spec.condition.rotation(drift.params) is None:
            return
        if self.frame_drifted or self.static_drifted:
            return
        image = frame.clock.decoded
        assert isinstance(image, Image)  # drift needs a camera: the clock is one
        parent, child, _ = self._drift_edge(image.frame_id)
        topic = self.static_edges.get((parent, child))
        if topic is not None:
            raise self._static_error(parent, child, topic)
        raise RecordingError(
            f"condition drift: frame {frame.index} has no transform message holding the "
            f"edge {parent} -> {child} of the LiDAR-to-camera chain; drift needs that "
            "edge re-sent on /tf with every frame degraded"
        )

    def _label(
        self,
        frame: _Frame,
        active: list[_Active],
        extras: dict[str, dict[str, float]],
        touched: dict[str, set[str]],
    ) -> None:
        clock = frame.clock
        decoded = clock.decoded
        stamp = (
            decoded.timestamp_ns
            if isinstance(decoded, Image | PointCloud)
            else clock.message.log_time
        )
        label = DegradationLabel(timestamp=timestamp(stamp), frame_index=frame.index)
        for a in active:
            c = label.conditions.add(
                name=a.spec.name, severity=a.severity, topics=sorted(touched[a.spec.name])
            )
            for k, v in {**a.params.label(), **extras[a.spec.name]}.items():
                c.parameters[k] = v
        t, seq, _ = clock.key
        data = label.SerializeToString(deterministic=True)  # map order fixed
        self.out.push(
            (t, seq, 1), Copied(GROUND_TRUTH_TOPIC, "protobuf", _LABEL_SCHEMA, data, t, t)
        )

    # -- output

    @staticmethod
    def _schema(item: _Item) -> Schema:
        assert item.schema is not None  # tracked channels have a decodable schema
        return item.schema

    def _copy(
        self, key: tuple[int, int, int], schema: Schema | None, channel: Channel, message: Message
    ) -> None:
        self.summary.copied += 1
        self.out.push(key, Copied.of(schema, channel, message))

    def _changed(self, item: _Item, rewrite: _Rewrite) -> None:
        topic = item.channel.topic
        self.summary.changed[topic] = self.summary.changed.get(topic, 0) + 1
        channel = item.channel
        self.out.push(
            rewrite.key,
            Copied(
                topic,
                channel.message_encoding,
                item.schema,
                rewrite.data,
                rewrite.log_time,
                rewrite.publish_time,
                dict(channel.metadata),
                item.message.sequence,
            ),
        )

    def _watermark(self) -> tuple[int, int, int]:
        """Return the key below which no message can still be written."""
        keys = [self.unassigned[0].key] if self.unassigned else []
        for frame in self.frames.values():
            keys.append(frame.clock.key)
            if frame.items:
                keys.append(frame.items[0].key)
        mark = min(keys) if keys else (self.now, self.seq + 1, 0)
        if self.hold_ns:
            mark = (min(mark[0], self.now) - self.hold_ns, -1, -1)
        return mark

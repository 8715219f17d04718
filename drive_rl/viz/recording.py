"""Episode and training-run recordings as Rerun ``.rrd`` files.

Hot path: :class:`EpisodeRecorder.step` only appends the step's numbers to plain lists. When the
episode ends, :func:`write_episode` turns them into arrays and sends each entity as columns
(``send_columns``), one call per entity, into an explicit ``RecordingStream`` with an in-memory
sink; the bytes go to disk atomically (temporary file, ``os.replace``). So every ``.rrd`` on disk
is complete: a run killed by SIGTERM or Ctrl-C leaves whole episode files and no torn one.

Entities (timelines ``step`` = decisions since reset and ``sim_time``): ``world/road`` (static
lane edges), ``world/ego`` (pose as ``Transform3D``, box coloured by the maneuver that led
to the step), ``world/ego/trajectory`` (growing line in world coordinates), ``world/vehicles``
(boxes, colour and label from ``vehicle_id``), ``ego/speed_mps``, ``ego/time_to_collision_s``
(capped at ``TTC_CAP_S``), ``reward/total``, ``reward/<term>`` (as the scenario weighs it: its
share of the total; ``shield``: the intervention penalty), ``reward/raw/<term>`` (unweighted,
0..1), ``agent/action`` (maneuver name),
``agent/q_values`` or ``agent/probs`` (bar chart), or for a continuous action
``agent/command/acceleration_mps2`` and ``agent/command/lane_change_intent`` (the command
carried out, over time, instead of maneuver bars); lane markings, the ego's lane, velocity
arrows with labels, labelled maneuver bars and a text panel per step (``viz/overlays.py``).
Where the road has them: ``world/route``
(static: the ego's route), ``world/signals`` (a point per signal head at its stop line, coloured
by its state), ``episode/events`` (a text line where an infraction or an emergency brake
happened, and the outcome at the last step). Step 0 is the reset state: world and ego entities
have ``steps + 1`` rows, the per-decision ones (reward, action, extras) ``steps`` rows.
"""

from __future__ import annotations

import contextlib
import math
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

from drive_rl.agents.base import Action
from drive_rl.types import Maneuver, RoadGeometry
from drive_rl.viz.episode import EXTRA_KEYS, EpisodeBuffer
from drive_rl.viz.files import write_atomic

APPLICATION_ID = "drive-rl"
TTC_CAP_S = 10.0
"""Time-to-collision is plotted capped at this value [s]: ``inf`` (nothing closing in) is common."""
TRAJECTORY_MAX_POINTS = 256
"""A step's trajectory strip keeps at most this many points (older ones thinned evenly)."""
BOX_HEIGHT_M = 1.5
MANEUVER_COLORS = {
    Maneuver.LANE_LEFT: (80, 160, 255),
    Maneuver.IDLE: (230, 230, 230),
    Maneuver.LANE_RIGHT: (255, 150, 40),
    Maneuver.FASTER: (60, 220, 90),
    Maneuver.SLOWER: (240, 60, 60),
}
RESET_COLOR = (230, 230, 230)
ROAD_COLOR = (110, 110, 110)
TRAJECTORY_COLOR = (255, 215, 0)
ROUTE_COLOR = (90, 140, 255)
SIGNAL_COLORS = {
    "red": (230, 30, 30),
    "yellow": (250, 200, 0),
    "green": (40, 200, 70),
    "yield": (150, 230, 120),
    "off": (120, 120, 120),
}
SIGNAL_RADIUS_M = 1.2


def vehicle_color(vehicle_id: str) -> tuple[int, int, int]:
    """A stable, muted colour per vehicle id (the same id gets the same colour in every file)."""
    hue = (zlib.crc32(vehicle_id.encode()) % 360) / 360.0
    # HSV with s=0.45, v=0.75: distinct from the saturated maneuver colours of the ego.
    i = int(hue * 6.0) % 6
    f = hue * 6.0 - int(hue * 6.0)
    v, s = 0.75, 0.45
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    rgb = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]
    return (int(rgb[0] * 255), int(rgb[1] * 255), int(rgb[2] * 255))


def road_strips(road: RoadGeometry) -> list[np.ndarray]:
    """Both edges of every lane, as 3D polylines on the ground (z = 0)."""
    strips = []
    for lane in road.lanes:
        centre = np.asarray(lane.points_m, dtype=float)
        if len(centre) < 2:
            continue
        tangent = np.gradient(centre, axis=0)
        norms = np.linalg.norm(tangent, axis=1, keepdims=True)
        normal = np.c_[-tangent[:, 1], tangent[:, 0]] / np.where(norms > 0, norms, 1.0)
        for side in (0.5, -0.5):
            edge = centre + side * lane.width_m * normal
            strips.append(np.c_[edge, np.zeros(len(edge))])
    return strips


def _quaternions(heading_rad: np.ndarray) -> np.ndarray:
    """Rotations about +z as (x, y, z, w) quaternions, Rerun's order."""
    half = 0.5 * heading_rad
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=1)


def _trajectory_strips(xy: np.ndarray) -> list[np.ndarray]:
    """Row k is the line through the first k+1 ego positions, at most TRAJECTORY_MAX_POINTS."""
    xyz = np.c_[xy, np.zeros(len(xy))]
    strips = []
    for k in range(len(xy)):
        if k + 1 <= TRAJECTORY_MAX_POINTS:
            strips.append(xyz[: k + 1])
        else:
            keep = np.unique(np.linspace(0, k, TRAJECTORY_MAX_POINTS).round().astype(int))
            strips.append(xyz[keep])
    return strips


class _ArrowBatch:
    """A ready Arrow array as a component batch (``rr.ComponentColumn`` takes these)."""

    def __init__(self, array: pa.Array) -> None:
        self.array = array

    def as_arrow_array(self) -> pa.Array:
        return self.array


def bar_chart_column(values: np.ndarray) -> rr.ComponentColumn:
    """``BarChart:values`` for many rows at once: row k is the bar chart of ``values[k]``.

    ``rr.BarChart.columns`` refuses 2D data and logging row by row costs ~0.5 ms a row (most of
    an episode's write), so the tensor column is built directly in Arrow, in the layout rerun's
    own converter produces for one float64 tensor (checked against it in the tests)."""
    values = np.asarray(values, dtype=np.float64)  # (rows, bars)
    rows, bars = values.shape
    template = rr.components.TensorDataBatch(
        rr.encodings.TensorData(array=np.zeros(bars))
    ).as_arrow_array()
    union_type = template.type.field("buffer").type
    f64_code = int(template.field("buffer").type_codes[0].as_py())
    children = []
    for i in range(union_type.num_fields):
        child_type = union_type.field(i).type
        if union_type.type_codes[i] == f64_code:
            offsets = pa.array(np.arange(rows + 1, dtype=np.int32) * bars)
            children.append(
                pa.ListArray.from_arrays(offsets, pa.array(values.ravel()), type=child_type)
            )
        else:
            children.append(pa.array([], type=child_type))
    buffer = pa.Array.from_buffers(
        union_type,
        rows,
        [
            None,
            pa.py_buffer(np.full(rows, f64_code, dtype=np.int8).tobytes()),
            pa.py_buffer(np.arange(rows, dtype=np.int32).tobytes()),
        ],
        children=children,
    )
    shape_type = template.type.field("shape").type
    shape = pa.ListArray.from_arrays(
        pa.array(np.arange(rows + 1, dtype=np.int32)),
        pa.array(np.full(rows, bars, dtype=np.uint64)),
        type=shape_type,
    )
    names = pa.nulls(rows, type=template.type.field("names").type)
    array = pa.StructArray.from_arrays([shape, names, buffer], fields=list(template.type))
    return rr.ComponentColumn(rr.BarChart.descriptor_values(), _ArrowBatch(array))


def episode_stream(buffer: EpisodeBuffer, recording_id: str) -> tuple[rr.RecordingStream, Any]:
    """A fresh stream holding the whole episode, and its in-memory sink."""
    from drive_rl.viz.blueprint import episode_blueprint

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    sink = rr.binary_stream(recording=rec)
    try:
        extra = next((name for name in EXTRA_KEYS if name in buffer.extras), None)
        rec.send_blueprint(episode_blueprint(extra))
        send_episode(rec, buffer)
    except BaseException:
        drop_stream(rec, sink)
        raise
    return rec, sink


def drop_stream(rec: rr.RecordingStream, sink: Any) -> None:
    """Drain and close an in-memory stream that will not be written (a signal stopped the
    command): dropped with unread bytes, rerun prints a warning at exit, after the command's
    one line."""
    with contextlib.suppress(Exception):
        sink.read(flush=True)
    rec.disconnect()


def send_episode(rec: rr.RecordingStream, buffer: EpisodeBuffer) -> None:
    """Send a finished episode into ``rec`` entity by entity, as columns."""
    rec.log(
        "/",
        rr.TextDocument(
            f"{buffer.scenario_name}, episode {buffer.episode}, {buffer.steps} decisions"
        ),
        static=True,
    )
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    strips = road_strips(buffer.road)
    if strips:
        rec.log(
            "world/road", rr.LineStrips3D(strips, colors=[ROAD_COLOR], radii=[0.1]), static=True
        )
    if buffer.road.route_m:
        route = np.c_[
            np.asarray(buffer.road.route_m, dtype=float), np.zeros(len(buffer.road.route_m))
        ]
        rec.log(
            "world/route", rr.LineStrips3D([route], colors=[ROUTE_COLOR], radii=[0.25]), static=True
        )
    # The trajectory hangs under world/ego by name but is drawn in world coordinates.
    rec.log("world/ego/trajectory", rr.Transform3D(parent_frame="tf#/world"), static=True)

    n_states = len(buffer.time_s)
    steps = np.arange(n_states)
    state_index = [
        rr.TimeColumn("step", sequence=steps),
        rr.TimeColumn("sim_time", duration=np.asarray(buffer.time_s)),
    ]
    decision_index = [
        rr.TimeColumn("step", sequence=steps[1:]),
        rr.TimeColumn("sim_time", duration=np.asarray(buffer.time_s[1:])),
    ]

    ego = np.asarray(buffer.ego, dtype=float).reshape(n_states, 5)
    xyz = np.c_[ego[:, :2], np.zeros(n_states)]
    colors = np.array(
        [MANEUVER_COLORS[Maneuver(m)] if m >= 0 else RESET_COLOR for m in buffer.maneuver],
        dtype=np.uint8,
    )
    half_sizes = np.c_[ego[:, 3] / 2, ego[:, 4] / 2, np.full(n_states, BOX_HEIGHT_M / 2)]
    rec.send_columns(
        "world/ego",
        indexes=state_index,
        columns=[
            *rr.Transform3D.columns(translation=xyz, quaternion=_quaternions(ego[:, 2])),
            *rr.Boxes3D.columns(half_sizes=half_sizes, colors=colors),
        ],
    )
    rec.log("world/ego", rr.Boxes3D.from_fields(fill_mode="solid"), static=True)
    rec.send_columns(
        "world/ego/trajectory",
        indexes=state_index,
        columns=rr.LineStrips3D.columns(strips=_trajectory_strips(ego[:, :2])),
    )
    rec.log(
        "world/ego/trajectory",
        rr.LineStrips3D.from_fields(colors=[TRAJECTORY_COLOR], radii=[0.35]),
        static=True,
    )

    counts = np.asarray(buffer.vehicle_counts)
    if counts.sum() > 0:
        ids = [v[0] for v in buffer.vehicles]
        others = np.array([v[1:] for v in buffer.vehicles], dtype=float)  # (M, 5)
        palette = {vehicle_id: vehicle_color(vehicle_id) for vehicle_id in set(ids)}
        vehicle_colors = np.array([palette[i] for i in ids], dtype=np.uint8)
        rec.send_columns(
            "world/vehicles",
            indexes=state_index,
            columns=rr.Boxes3D.columns(
                centers=np.c_[others[:, :2], np.zeros(len(others))],
                half_sizes=np.c_[
                    others[:, 3] / 2, others[:, 4] / 2, np.full(len(others), BOX_HEIGHT_M / 2)
                ],
                quaternions=_quaternions(others[:, 2]),
                colors=vehicle_colors,
                labels=ids,
            ).partition(counts),
        )
        rec.log(
            "world/vehicles",
            rr.Boxes3D.from_fields(fill_mode="solid", show_labels=False),
            static=True,
        )

    signal_counts = np.asarray(buffer.signal_counts)
    if signal_counts.sum() > 0:
        heads = np.array([s[:2] for s in buffer.signals], dtype=float)
        head_colors = np.array([SIGNAL_COLORS[s[2]] for s in buffer.signals], dtype=np.uint8)
        rec.send_columns(
            "world/signals",
            indexes=state_index,
            columns=rr.Points3D.columns(
                positions=np.c_[heads, np.full(len(heads), BOX_HEIGHT_M)],
                colors=head_colors,
            ).partition(signal_counts),
        )
        rec.log("world/signals", rr.Points3D.from_fields(radii=[SIGNAL_RADIUS_M]), static=True)

    from drive_rl.viz.overlays import send_annotations

    send_annotations(rec, buffer, state_index, decision_index)
    rec.send_columns(
        "ego/speed_mps",
        indexes=state_index,
        columns=rr.Scalars.columns(scalars=np.asarray(buffer.speed_mps)),
    )
    ttc = np.minimum(np.asarray(buffer.ttc_s), TTC_CAP_S)
    rec.send_columns(
        "ego/time_to_collision_s", indexes=state_index, columns=rr.Scalars.columns(scalars=ttc)
    )
    if buffer.steps == 0:
        return
    rec.send_columns(
        "reward/total",
        indexes=decision_index,
        columns=rr.Scalars.columns(scalars=np.asarray(buffer.reward)),
    )
    for name, values in buffer.terms.items():
        rec.send_columns(
            f"reward/{name}",
            indexes=decision_index,
            columns=rr.Scalars.columns(scalars=np.asarray(values)),
        )
    happened = [k for k, text in enumerate(buffer.events) if text]
    if happened:
        rec.send_columns(
            "episode/events",
            indexes=[
                rr.TimeColumn("step", sequence=steps[1:][happened]),
                rr.TimeColumn("sim_time", duration=np.asarray(buffer.time_s[1:])[happened]),
            ],
            columns=rr.TextLog.columns(
                text=[buffer.events[k] for k in happened],
                level=[
                    "INFO" if buffer.events[k].endswith("(success)") else "WARN" for k in happened
                ],
            ),
        )
    names = [Maneuver(m).name for m in buffer.maneuver[1:]]
    rec.send_columns(
        "agent/action",
        indexes=decision_index,
        columns=rr.TextLog.columns(text=names, level=["INFO"] * buffer.steps),
    )
    if len(buffer.commands) == buffer.steps:  # a continuous command: its two numbers over time
        commands = np.asarray(buffer.commands, dtype=np.float64)  # (steps, 2)
        for column, name in enumerate(("acceleration_mps2", "lane_change_intent")):
            rec.send_columns(
                f"agent/command/{name}",
                indexes=decision_index,
                columns=rr.Scalars.columns(scalars=commands[:, column]),
            )
    for name, rows in buffer.extras.items():
        if len(rows) == buffer.steps:  # an extra must cover every decision to be plotted
            rec.send_columns(
                f"agent/{name}", indexes=decision_index, columns=[bar_chart_column(np.stack(rows))]
            )


def write_episode(path: Path, buffer: EpisodeBuffer, recording_id: str | None = None) -> Path:
    """Write one finished episode to ``path`` (atomically); returns ``path``."""
    rec, sink = episode_stream(buffer, recording_id or path.stem)
    try:
        data = sink.read(flush=True)
    except BaseException:
        drop_stream(rec, sink)
        raise
    rec.disconnect()
    write_atomic(path, data or b"")
    return path


def _free_path(path: Path) -> Path:
    """``path``, or ``name-1.rrd``, ``name-2.rrd`` ... if it exists (a resumed run records an
    episode number again; the first recording stays)."""
    candidate, k = path, 0
    while candidate.exists():
        k += 1
        candidate = path.with_name(f"{path.stem}-{k}{path.suffix}")
    return candidate


class EpisodeRecorder:
    """An ``EpisodeHook`` that saves every ``every``-th episode (by the loop's episode number) as
    ``out_dir/<prefix>-<episode>.rrd``; ``every=1`` keeps all (evaluation), ``every=0`` none."""

    def __init__(self, out_dir: Path, every: int, scenario_name: str, prefix: str) -> None:
        self.out_dir = Path(out_dir)
        self.every = every
        self.scenario_name = scenario_name
        self.prefix = prefix
        self.written: list[Path] = []
        self._buffers: dict[int, EpisodeBuffer] = {}

    def keeps(self, episode: int) -> bool:
        return self.every > 0 and episode % self.every == 0

    def episode_start(self, env_index: int, episode: int, road: RoadGeometry, info: dict) -> None:
        self._buffers.pop(env_index, None)
        if not self.keeps(episode):
            return
        buffer = EpisodeBuffer(self.scenario_name, episode, road)
        buffer.add_state(info, -1)
        self._buffers[env_index] = buffer

    def step(
        self,
        env_index: int,
        action: Action,
        reward: float,
        info: dict,
        extras: dict[str, np.ndarray],
    ) -> None:
        buffer = self._buffers.get(env_index)
        if buffer is not None:
            buffer.add_decision(action, reward, info, extras)

    def episode_end(self, env_index: int, episode: int, summary: dict[str, float]) -> None:
        buffer = self._buffers.pop(env_index, None)
        if buffer is not None:
            self._write(buffer, "")

    def close(self) -> None:
        """Episodes cut short (Ctrl-C, SIGTERM handled by the loop) are saved as ``-partial``."""
        for buffer in self._buffers.values():
            buffer.trim()  # a decision the stop cut short is not one
            if buffer.steps > 0:
                self._write(buffer, "-partial")
        self._buffers.clear()

    def _write(self, buffer: EpisodeBuffer, suffix: str) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        path = _free_path(self.out_dir / f"{self.prefix}-{buffer.episode:06d}{suffix}.rrd")
        self.written.append(write_episode(path, buffer))


class RunRecording:
    """A ``MetricsSink`` for the run-level recording (``train.rrd``): ``train/*`` and ``eval/*``
    curves against decisions. The points stay in memory and the whole file is rewritten
    atomically at most every ``flush_interval_s`` and at :meth:`close`, so a killed run leaves
    the curves of its last rewrite, complete (a run's curves are a few thousand points)."""

    def __init__(self, path: Path, flush_interval_s: float = 5.0) -> None:
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self.recording_id = f"run-{self.path.parent.name}"
        self._series: dict[str, tuple[list[int], list[float]]] = {}
        self._last_flush_s = -math.inf
        self._dirty = False

    def write(self, kind: str, step: int, values: dict[str, float]) -> None:
        group = "eval" if kind == "eval" else "train"
        for name, value in values.items():
            if name in ("episode", "step") or not isinstance(value, int | float):
                continue
            if isinstance(value, bool):
                value = float(value)
            steps, points = self._series.setdefault(f"{group}/{name}", ([], []))
            steps.append(int(step))
            points.append(float(value))
        self._dirty = True
        if time.monotonic() - self._last_flush_s >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        from drive_rl.viz.blueprint import run_blueprint

        rec = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
        sink = rr.binary_stream(recording=rec)
        try:
            rec.send_blueprint(run_blueprint())
            for entity, (steps, points) in sorted(self._series.items()):
                values = np.asarray(points, dtype=float)
                finite = np.isfinite(values)  # inf (e.g. min_ttc_s of a lone ego) is not a point
                rec.send_columns(
                    entity,
                    indexes=[rr.TimeColumn("step", sequence=np.asarray(steps)[finite])],
                    columns=rr.Scalars.columns(scalars=values[finite]),
                )
            data = sink.read(flush=True)
        except BaseException:
            drop_stream(rec, sink)
            raise
        rec.disconnect()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(self.path, data or b"", fsync=True)
        self._last_flush_s = time.monotonic()
        self._dirty = False

    def close(self) -> None:
        if self._dirty or not self.path.exists():
            self.flush()

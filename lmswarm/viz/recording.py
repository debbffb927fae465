"""A run as an MCAP recording that Foxglove opens with nothing to configure.

:class:`Recording` writes one tick at a time (the simulator's result replayed, or the world
process as the run goes); :func:`write_mcap` writes a whole :class:`RunResult`. Foxglove's
well-known schemas (protobuf) wherever one fits, JSON with a JSON Schema elsewhere. The
channels (``i`` an agent id, frame ``scene``: x east, y north, z up, the area's units):

=============================  ====================  =======================================
topic                          schema                what
=============================  ====================  =======================================
/agents/i/pose                 foxglove.PoseInFrame  s_k: position, heading phi as yaw
/agents/i/plan                 foxglove.PosesInFrame the planned path: s_k then the poses the
                                                     plan's T actions reach (eq. 2)
/agents/i/estimate             foxglove.SceneUpdate  the estimate (sphere) and its 95%
                                                     covariance ellipse (line loop); metadata
                                                     tick, x, y, cov_xx, cov_xy, cov_yy
/agents/i/fov                  foxglove.SceneUpdate  the seeker's field of view: a wedge of
                                                     half-angle fov_deg, radius range_max
/agents/i/measurement          lmswarm.Measurement   the quantized outcome (eq. 20): rss and
                                                     bearing cell, or no detection (JSON)
/agents/i/particles            foxglove.PointCloud   x, y, alpha, weight (float32): the last
                                                     tick, or every tick (``particles="every"``)
/scene/area                    foxglove.SceneUpdate  the area [-area, area]^2 (once)
/scene/emitter                 foxglove.SceneUpdate  the true emitter r (once)
/scene/routes                  foxglove.SceneUpdate  every agent's route so far (line strips)
/metrics                       lmswarm.Metrics       per tick: RMSE, entropy, sqrt(CRB) (JSON)
/counters                      lmswarm.Counters      link counters and missed plans (JSON):
                                                     every tick in the swarm, once at the end
                                                     of a simulator run
/log                           foxglove.Log          warnings and status changes (lost,
                                                     rejoined, silent, re-seed, end of run)
=============================  ====================  =======================================

Timestamps: a message of tick k is logged at the tick's time, k * tick_s of simulated time
(simulator) or the wall clock when the world closed the tick (swarm); in a file every
message's MCAP ``sequence`` is its tick (written with the ``mcap`` package's writer), and the
tick is also in every JSON message, every scene entity's metadata and every log line.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.config import Scenario
from lmswarm.sim.record import RunResult

CHI2_2DOF_95 = 5.991464547107979  # the 95% ellipse {d^T Sigma^-1 d = chi2_2(0.95)}
ELLIPSE_POINTS = 48
FOV_POINTS = 24
PARTICLES = ("last", "every")

MEASUREMENT_SCHEMA = {
    "title": "lmswarm.Measurement",
    "description": "One agent's quantized measurement at tick k (eq. 20)",
    "type": "object",
    "properties": {
        "tick": {"type": "integer"},
        "agent": {"type": "integer"},
        "outcome": {"type": "integer", "description": "-1: none taken; L*L: no detection"},
        "detected": {"type": "boolean"},
        "rss_cell": {"type": ["integer", "null"]},
        "bearing_cell": {"type": ["integer", "null"]},
    },
}
METRICS_SCHEMA = {
    "title": "lmswarm.Metrics",
    "description": "The swarm's metrics at the end of tick k (NaN and inf written as null)",
    "type": "object",
    "properties": {
        "tick": {"type": "integer"},
        "t_s": {"type": "number", "description": "simulated (simulator) or wall (swarm) s"},
        "rmse": {"type": ["number", "null"], "description": "RMS position error over agents"},
        "entropy": {"type": ["number", "null"], "description": "mean Gaussian entropy, nat"},
        "entropy_agents": {"type": "array", "items": {"type": ["number", "null"]}},
        "crb_sqrt": {"type": ["number", "null"], "description": "sqrt(CRB) of data so far"},
        "decision_ms": {"type": "array", "items": {"type": ["number", "null"]}},
    },
}
COUNTERS_SCHEMA = {
    "title": "lmswarm.Counters",
    "description": "Link counters (summed over agents) and missed plans per agent so far",
    "type": "object",
    "properties": {
        "tick": {"type": "integer"},
        "links": {"type": "object", "additionalProperties": {"type": "integer"}},
        "missed_plans": {"type": "array", "items": {"type": ["integer", "null"]}},
        "bytes_sent": {"type": ["integer", "null"]},
    },
}
# one color per agent (tab10), RGBA in [0, 1]
_TAB10 = (
    (0.12, 0.47, 0.71),
    (1.00, 0.50, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.50, 0.50, 0.50),
    (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81),
)


class MissingExtra(RuntimeError):
    """An optional dependency is not installed; the message says which extra brings it."""


def _foxglove():
    try:
        import foxglove
    except ImportError:
        raise MissingExtra(
            'MCAP recordings need the Foxglove SDK: pip install "lmswarm[viz]"'
        ) from None
    return foxglove


def _finite(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def ellipse_points(mean: np.ndarray, cov: np.ndarray, level: float = CHI2_2DOF_95) -> np.ndarray:
    """The closed curve {p : (p - mean)^T cov^-1 (p - mean) = level}: ``(ELLIPSE_POINTS, 2)``.

    mean : (2,); cov : (2, 2) symmetric positive semi-definite."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    a = np.linspace(0.0, 2 * np.pi, ELLIPSE_POINTS, endpoint=False)
    circle = np.stack([np.cos(a), np.sin(a)], axis=-1)  # (P, 2)
    return mean + (circle * np.sqrt(level * np.clip(vals, 0.0, None))) @ vecs.T


def fov_points(s: np.ndarray, half_angle: float, radius: float) -> np.ndarray:
    """The seeker's field of view from pose ``s`` (x, y, phi, ...): the wedge outline
    position -> arc phi - half_angle .. phi + half_angle at ``radius`` -> position,
    ``(FOV_POINTS + 2, 2)``; a full circle when the half-angle is pi."""
    a = s[2] + np.linspace(-half_angle, half_angle, FOV_POINTS)
    arc = s[:2] + radius * np.stack([np.cos(a), np.sin(a)], axis=-1)
    if half_angle >= np.pi:
        return arc
    return np.vstack([s[:2], arc, s[:2]])


class _McapFile:
    """The recording's file, written with the ``mcap`` package's writer (not the Foxglove
    SDK's, which numbers each channel's messages itself): every message's ``sequence`` is
    its tick. Chunks of up to 1 MiB, zstd; :meth:`flush` ends the chunk in progress."""

    def __init__(self, path: Path):
        from mcap.writer import CompressionType, Writer

        from lmswarm._version import __version__

        self.f = open(path, "wb")  # noqa: SIM115 (closed by close)
        self.w = Writer(self.f, compression=CompressionType.ZSTD)
        self.w.start(profile="", library=f"lmswarm {__version__}")
        self.schemas: dict[str, int] = {}

    def channel(self, topic: str, schema: Any, message_encoding: str) -> int:
        """A channel of ``schema`` (a ``foxglove.Schema``), registered once per name."""
        sid = self.schemas.get(schema.name)
        if sid is None:
            sid = self.w.register_schema(schema.name, schema.encoding, bytes(schema.data))
            self.schemas[schema.name] = sid
        return self.w.register_channel(topic, message_encoding, sid)

    def write(self, channel: int, t_ns: int, k: int, data: bytes) -> None:
        self.w.add_message(channel, log_time=t_ns, data=data, publish_time=t_ns, sequence=k)

    def flush(self) -> None:
        self.w.flush()

    def close(self) -> None:
        self.w.finish()
        self.f.close()


class _Topic:
    """One channel of the recording: the SDK's (the live server listens on its context),
    or a channel of the file (``out``, id ``cid``), whose messages carry the tick as their
    MCAP sequence."""

    def __init__(self, sdk: Any, out: _McapFile | None = None, cid: int = 0):
        self.sdk, self.out, self.cid = sdk, out, cid

    def log(self, msg: Any, t_ns: int, k: int) -> None:
        """``msg`` (a Foxglove message, or a dict for a JSON channel) of tick k at t_ns."""
        if self.out is None:
            self.sdk.log(msg, log_time=t_ns)
            return
        data = _json(msg) if isinstance(msg, dict) else msg.encode()
        self.out.write(self.cid, t_ns, k, data)


def _scalar(v: Any) -> Any:
    """A numpy scalar as the Python number JSON takes (TypeError for anything else)."""
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"{type(v).__name__} is not JSON")


def _json(msg: Any) -> bytes:
    """Compact JSON (numpy scalars as numbers); a non-finite float is null (JSON has no
    NaN)."""

    def clean(v: Any) -> Any:
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float):
            return v if math.isfinite(v) else None
        if isinstance(v, dict):
            return {k: clean(t) for k, t in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(t) for t in v]
        return v

    try:
        return json.dumps(msg, separators=(",", ":"), allow_nan=False, default=_scalar).encode()
    except ValueError:
        return json.dumps(clean(msg), separators=(",", ":"), allow_nan=False).encode()


class Recording:
    """An MCAP file being written, one tick at a time (:meth:`tick`); a ``live`` one is
    flushed after every tick, so a process killed mid-run leaves every tick before the kill
    readable (by a reader that does not need the file's summary section, e.g.
    ``mcap.reader.NonSeekingReader``).

    sc : the run's scenario; target : r (3,); n : agents; ``particles``: "last" (the final
    cloud only, written by :meth:`close`) or "every" (each tick's clouds given to
    :meth:`tick`); ``live``: flush after every tick (a finished run's replay writes
    larger chunks, which compress better). ``path`` None writes no file: the channels go to
    whatever else listens on the recording's context ``ctx`` (a Foxglove WebSocket server).
    """

    def __init__(
        self,
        path: str | Path | None,
        sc: Scenario,
        target: np.ndarray,
        n: int,
        particles: str = "last",
        t0_ns: int = 0,
        live: bool = False,
    ):
        if particles not in PARTICLES:
            raise ValueError(f"particles must be one of {PARTICLES}, not {particles!r}")
        fg = _foxglove()
        from foxglove import channels as C
        from foxglove import messages as M

        self.M, self.sc, self.n, self.every = M, sc, n, particles == "every"
        self.live = live
        self.target = np.asarray(target, dtype=float)
        self.ctx = fg.Context()
        self.out = None if path is None else _McapFile(Path(path))
        out, ctx = self.out, self.ctx

        def typed(topic: str, channel: Any, message: Any) -> _Topic:
            """A channel of a Foxglove schema (protobuf): ``channel`` the SDK's class for
            the live server, ``message`` the message class for the file."""
            if out is None:
                return _Topic(channel(topic, context=ctx))
            schema = message.get_schema()
            return _Topic(None, out, out.channel(topic, schema, "protobuf"))

        def json_channel(topic: str, schema: dict) -> _Topic:
            s = fg.Schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            if out is None:
                return _Topic(fg.Channel(topic, schema=s, message_encoding="json", context=ctx))
            return _Topic(None, out, out.channel(topic, s, "json"))

        ag = range(n)
        self.pose = [typed(f"/agents/{i}/pose", C.PoseInFrameChannel, M.PoseInFrame) for i in ag]
        self.plan = [typed(f"/agents/{i}/plan", C.PosesInFrameChannel, M.PosesInFrame) for i in ag]
        self.estimate = [
            typed(f"/agents/{i}/estimate", C.SceneUpdateChannel, M.SceneUpdate) for i in ag
        ]
        self.fov = [typed(f"/agents/{i}/fov", C.SceneUpdateChannel, M.SceneUpdate) for i in ag]
        self.measurement = [
            json_channel(f"/agents/{i}/measurement", MEASUREMENT_SCHEMA) for i in ag
        ]
        self.cloud = [
            typed(f"/agents/{i}/particles", C.PointCloudChannel, M.PointCloud) for i in ag
        ]
        self.area = typed("/scene/area", C.SceneUpdateChannel, M.SceneUpdate)
        self.emitter = typed("/scene/emitter", C.SceneUpdateChannel, M.SceneUpdate)
        self.routes = typed("/scene/routes", C.SceneUpdateChannel, M.SceneUpdate)
        self.metrics = json_channel("/metrics", METRICS_SCHEMA)
        self.counters = json_channel("/counters", COUNTERS_SCHEMA)
        self.logs = typed("/log", C.LogChannel, M.Log)
        from lmswarm.model.quantizer import Quantizer

        self.L = Quantizer(sc.quantizer, sc.seeker, sc.prior).L
        self.route: list[list[tuple[float, float]]] = [[] for _ in range(n)]
        self.last_t_ns, self.last_k = t0_ns, 0
        self._scene(t0_ns)

    # -- primitives ---------------------------------------------------------------------------
    def _ts(self, t_ns: int):
        return self.M.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)

    def _color(self, i: int, a: float = 1.0):
        r, g, b = _TAB10[i % len(_TAB10)]
        return self.M.Color(r=r, g=g, b=b, a=a)

    def _pose(self, x: float, y: float, phi: float = 0.0):
        M = self.M
        return M.Pose(
            position=M.Vector3(x=float(x), y=float(y), z=0.0),
            orientation=M.Quaternion(x=0.0, y=0.0, z=math.sin(phi / 2), w=math.cos(phi / 2)),
        )

    def _line(self, P: np.ndarray, color, loop: bool = False, thickness: float = 2.0):
        M = self.M
        kind = M.LinePrimitiveLineType.LineLoop if loop else M.LinePrimitiveLineType.LineStrip
        return M.LinePrimitive(
            type=kind,
            pose=self._pose(0.0, 0.0),
            thickness=thickness,
            scale_invariant=True,
            points=[M.Point3(x=float(x), y=float(y), z=0.0) for x, y in P],
            color=color,
        )

    def _entity(self, t_ns: int, eid: str, k: int, meta: Mapping[str, Any] | None = None, **prims):
        M = self.M
        kv = [M.KeyValuePair(key="tick", value=str(k))] + [
            M.KeyValuePair(key=key, value=repr(float(v)) if isinstance(v, float) else str(v))
            for key, v in dict(meta or {}).items()
        ]
        return M.SceneUpdate(
            entities=[
                M.SceneEntity(
                    timestamp=self._ts(t_ns), frame_id="scene", id=eid, metadata=kv, **prims
                )
            ]
        )

    def _scene(self, t_ns: int) -> None:
        M, a = self.M, self.sc.dynamics.area
        box = np.array([[-a, -a], [a, -a], [a, a], [-a, a]])
        grey = M.Color(r=0.6, g=0.6, b=0.6, a=1.0)
        self.area.log(
            self._entity(t_ns, "area", 0, {"half_width": a}, lines=[self._line(box, grey, True)]),
            t_ns,
            0,
        )
        r = self.target
        size = 0.02 * a
        star = M.SpherePrimitive(
            pose=self._pose(r[0], r[1]),
            size=M.Vector3(x=size, y=size, z=size),
            color=M.Color(r=0.0, g=0.0, b=0.0, a=1.0),
        )
        meta = {"x": float(r[0]), "y": float(r[1]), "alpha": float(r[2])}
        self.emitter.log(self._entity(t_ns, "emitter", 0, meta, spheres=[star]), t_ns, 0)

    # -- one tick ------------------------------------------------------------------------------
    def tick(
        self,
        k: int,
        t_ns: int,
        states: np.ndarray,
        est: np.ndarray,
        cov: np.ndarray,
        outcomes: np.ndarray,
        plans: np.ndarray | None,
        rmse: float,
        entropy: np.ndarray,
        crb_sqrt: float,
        decision_s: np.ndarray | None = None,
        counters: Mapping[str, Any] | None = None,
        clouds: Sequence[tuple[np.ndarray, np.ndarray] | None] | None = None,
    ) -> None:
        """Tick k at ``t_ns``: states (n, 4), est (n, 2), cov (n, 2, 2), outcomes (n,) (-1:
        none), plans (n, T) action indices (-1 padded; None on the report tick), the swarm's
        rmse, entropy (n,), sqrt(CRB), decision_s (n,), ``counters`` (a /counters message),
        ``clouds`` per agent (X (N, 3), W (N,)) or None. An agent with a NaN state this tick
        (not heard) gets no per-agent message."""
        from lmswarm.model.dynamics import rollout

        M, sc, ts = self.M, self.sc, self._ts(t_ns)
        for i in range(self.n):
            s = states[i]
            if not np.isfinite(s[:3]).all():
                continue
            self.route[i].append((float(s[0]), float(s[1])))
            self.pose[i].log(
                M.PoseInFrame(timestamp=ts, frame_id="scene", pose=self._pose(*s[:3])), t_ns, k
            )
            if plans is not None:
                A = plans[i][plans[i] >= 0]
                path = rollout(s, A[None, :], sc.dynamics)[0] if A.size else np.empty((0, 4))
                poses = [self._pose(*p[:3]) for p in (s, *path)]
                self.plan[i].log(
                    M.PosesInFrame(timestamp=ts, frame_id="scene", poses=poses), t_ns, k
                )
            if np.isfinite(est[i]).all() and np.isfinite(cov[i]).all():
                e, c = est[i], cov[i]
                size = 0.01 * sc.dynamics.area
                dot = M.SpherePrimitive(
                    pose=self._pose(e[0], e[1]),
                    size=M.Vector3(x=size, y=size, z=size),
                    color=self._color(i),
                )
                meta = {
                    "x": float(e[0]),
                    "y": float(e[1]),
                    "cov_xx": float(c[0, 0]),
                    "cov_xy": float(c[0, 1]),
                    "cov_yy": float(c[1, 1]),
                }
                ring = self._line(ellipse_points(e, c), self._color(i), loop=True)
                self.estimate[i].log(
                    self._entity(t_ns, f"agent{i}/estimate", k, meta, spheres=[dot], lines=[ring]),
                    t_ns,
                    k,
                )
            wedge = fov_points(s, sc.seeker.fov, sc.seeker.range_max)
            self.fov[i].log(
                self._entity(
                    t_ns, f"agent{i}/fov", k, lines=[self._line(wedge, self._color(i, 0.4))]
                ),
                t_ns,
                k,
            )
            o = int(outcomes[i])
            det = 0 <= o < self.L * self.L
            self.measurement[i].log(
                {
                    "tick": k,
                    "agent": i,
                    "outcome": o,
                    "detected": det,
                    "rss_cell": o // self.L if det else None,
                    "bearing_cell": o % self.L if det else None,
                },
                t_ns,
                k,
            )
            cloud = clouds[i] if clouds is not None else None
            if cloud is not None:
                self._cloud(i, t_ns, k, *cloud)
        lines = [
            self._line(np.array(r), self._color(i), thickness=1.5)
            for i, r in enumerate(self.route)
            if len(r) >= 2
        ]
        self.routes.log(self._entity(t_ns, "routes", k, lines=lines), t_ns, k)
        self.metrics.log(
            {
                "tick": k,
                "t_s": t_ns / 1e9,
                "rmse": _finite(rmse),
                "entropy": _finite(np.nanmean(entropy)) if np.isfinite(entropy).any() else None,
                "entropy_agents": [_finite(v) for v in entropy],
                "crb_sqrt": _finite(crb_sqrt),
                "decision_ms": [_finite(v * 1e3) for v in decision_s]
                if decision_s is not None
                else [],
            },
            t_ns,
            k,
        )
        if counters is not None:
            self.counters.log({"tick": k, **counters}, t_ns, k)
        self.last_t_ns, self.last_k = t_ns, k
        if self.live and self.out is not None:
            self.out.flush()

    def _cloud(self, i: int, t_ns: int, k: int, X: np.ndarray, W: np.ndarray) -> None:
        """Agent i's particles X (N, 3) and weights W (N,) as x, y, alpha, weight float32."""
        M = self.M
        f32 = M.PackedElementFieldNumericType.Float32
        data = np.column_stack([X[:, :3], W]).astype("<f4").tobytes()
        fields = [
            M.PackedElementField(name=name, offset=4 * j, type=f32)
            for j, name in enumerate(("x", "y", "alpha", "weight"))
        ]
        self.cloud[i].log(
            M.PointCloud(
                timestamp=self._ts(t_ns),
                frame_id="scene",
                pose=self._pose(0.0, 0.0),
                point_stride=16,
                fields=fields,
                data=data,
            ),
            t_ns,
            k,
        )

    def log(self, t_ns: int, k: int, message: str, level: str = "info") -> None:
        """A line on /log: ``level`` one of debug, info, warning, error; the tick leads."""
        M = self.M
        lv = {
            "debug": M.LogLevel.Debug,
            "info": M.LogLevel.Info,
            "warning": M.LogLevel.Warning,
            "error": M.LogLevel.Error,
        }[level]
        self.logs.log(
            M.Log(
                timestamp=self._ts(t_ns),
                level=lv,
                message=f"tick {k}: {message}",
                name="lmswarm",
                file="",
                line=0,
            ),
            t_ns,
            k,
        )

    def close(self, clouds: Sequence[tuple[np.ndarray, np.ndarray] | None] | None = None) -> None:
        """With ``particles="last"``, write the final ``clouds`` at the last tick; close."""
        if clouds is not None and not self.every:
            for i, c in enumerate(clouds):
                if c is not None:
                    self._cloud(i, self.last_t_ns, self.last_k, *c)
        if self.out is not None:
            self.out.close()


def final_clouds(res: RunResult) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Each agent's final cloud (X, W) of a result, None where it has none (a Gaussian
    belief, or an agent that never reported its belief)."""
    return [
        (res.particles[i], res.weights[i]) if np.isfinite(res.particles[i]).all() else None
        for i in range(res.particles.shape[0])
    ]


def run_logs(res: RunResult) -> list[tuple[int, str, str]]:
    """The status changes and warnings of a finished run, as (tick, level, message): agents
    lost and rejoined (with their tick), the filter's re-seeds and warnings, the end."""
    K = res.rmse.shape[0] - 1
    c = res.counters
    out: list[tuple[int, str, str]] = []
    for i, v in (c.get("lost_agents") or {}).items():
        out.append((max(int(v["tick"]), 0), "warning", f"agent {i} lost"))
    for i, vs in (c.get("rejoined_agents") or {}).items():
        out += [(int(v["tick"]), "info", f"agent {i} rejoined") for v in vs]
    for i, v in enumerate(c.get("recoveries") or ()):
        if v:
            out.append((K, "warning", f"agent {i}: {v} re-seeds of its belief in the run"))
    out += [(K, level, msg) for level, msg in end_logs(res)]
    return sorted(out, key=lambda e: e[0])


def end_logs(res: RunResult) -> list[tuple[str, str]]:
    """The (level, message) lines of a run's end: its warnings, then its status."""
    s = res.summary()
    level = "info" if res.status == "completed" else "error"
    reason = f" ({res.reason})" if res.reason else ""
    return [("warning", w) for w in s.get("warnings", ())] + [
        (level, f"run {res.status}{reason}: final RMSE {s['rmse']:.4g}")
    ]


def result_counters(res: RunResult) -> dict[str, Any]:
    """The /counters message of a finished run: its link counters and missed plans."""
    c = res.counters
    return {
        "links": {k: int(v) for k, v in (c.get("links") or {}).items()},
        "missed_plans": list(c.get("missed_plans") or []),
        "bytes_sent": c.get("bytes_sent"),
    }


def tick_times_ns(res: RunResult) -> np.ndarray:
    """Each tick's time, ns: the world's tick times (a swarm run, made relative to tick 0)
    or k * tick_s of simulated time: ``(K+1,)`` int."""
    K = res.rmse.shape[0] - 1
    if res.tick_t is not None and np.isfinite(res.tick_t).all():
        return np.round((res.tick_t - res.tick_t[0]) * 1e9).astype(np.int64)
    return np.round(np.arange(K + 1) * res.scenario.timing.tick_s * 1e9).astype(np.int64)


def write_mcap(
    res: RunResult,
    path: str | Path,
    particles: str = "last",
    clouds: Sequence[Sequence[tuple[np.ndarray, np.ndarray] | None]] | None = None,
) -> Path:
    """Write a finished run as MCAP at ``path``; ``clouds[k]`` each agent's cloud at tick k
    when ``particles`` is "every" (else the final cloud only). Returns ``path``."""
    if particles == "every" and clouds is None:
        raise ValueError('particles="every" needs the clouds of every tick')
    K, n = res.rmse.shape[0] - 1, res.states.shape[1]
    t = tick_times_ns(res)
    rec = Recording(path, res.scenario, res.target, n, particles, int(t[0]))
    logs = run_logs(res)
    for k in range(K + 1):
        rec.tick(
            k,
            int(t[k]),
            res.states[k],
            res.est[k],
            res.cov[k],
            res.outcomes[k],
            res.plans[k] if k < K else None,
            float(res.rmse[k]),
            res.entropy[k],
            float(res.crb[k]),
            res.decision_s[k] if k < K else None,
            result_counters(res) if k == K else None,
            clouds[k] if particles == "every" and clouds is not None else None,
        )
        for kk, level, msg in logs:
            if kk == k:
                rec.log(int(t[k]), k, msg, level)
    rec.close(final_clouds(res))
    return Path(path)


def load_run(folder: str | Path, sc: Scenario) -> RunResult:
    """The :class:`RunResult` saved in ``folder`` (``result.npz``, and ``summary.json`` for
    the status) by ``lmswarm simulate --out`` or ``lmswarm swarm``; ``sc`` must be the
    scenario it was made with (ValueError naming both digests otherwise)."""
    folder = Path(folder)
    summary = folder / "summary.json"
    s = json.loads(summary.read_text()) if summary.exists() else {}
    return RunResult.load(
        folder / "result.npz", sc, s.get("status", "completed"), s.get("reason", "")
    )


class CloudLog:
    """Every tick's clouds of a simulator run, for ``particles="every"``: pass
    :meth:`observe` as :func:`lmswarm.sim.simulator.simulate`'s ``observe``; ``clouds[k]``
    is then each agent's (X (N, 3), W (N,)) copy at the end of tick k (None: no cloud)."""

    def __init__(self) -> None:
        self.clouds: list[list[tuple[np.ndarray, np.ndarray] | None]] = []

    def observe(self, k: int, agents: Sequence[Any]) -> None:
        row = []
        for a in agents:
            c = a.belief.particles()
            row.append(None if c is None else (c[0].copy(), c[1].copy()))
        self.clouds.append(row)

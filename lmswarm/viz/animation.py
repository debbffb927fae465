"""An animation of a run for papers and slides: the routes growing, agent 0's particle cloud
shrinking onto the emitter, every agent's estimate (agent 0's with its 95% ellipse), the tick
and the swarm RMSE in the title. ``.gif`` through Pillow, ``.mp4`` through ffmpeg (where it is
installed); one frame every ``every`` ticks, and always the last tick."""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lmswarm.sim.record import RunResult

if TYPE_CHECKING:
    from matplotlib.patches import Ellipse

SUFFIXES = (".gif", ".mp4")
FRAME_MS = 100  # 10 frames per second


def check_animation_path(path: str | Path) -> None:
    """ValueError (one line) for a suffix we cannot write, an .mp4 without ffmpeg, or a
    missing Pillow."""
    import importlib.util

    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"cannot write {suffix or 'a file without a suffix'}: use .gif or .mp4")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise ValueError(".mp4 needs ffmpeg on the PATH (not found): write a .gif instead")
    if suffix == ".gif" and importlib.util.find_spec("PIL") is None:
        raise ValueError('.gif needs Pillow: pip install "lmswarm[viz]"')


def frame_ticks(K: int, every: int) -> list[int]:
    """The ticks drawn: 0, every, 2 every, ... and K."""
    return sorted({*range(0, K + 1, every), K})


class _Frames:
    """One figure whose artists are updated tick by tick (drawn with Agg, no display)."""

    def __init__(self, res: RunResult, clouds, dpi: int):
        from matplotlib.figure import Figure

        from lmswarm.viz.plots import CHI2_2DOF_95, covariance_ellipse

        self.res, self.clouds = res, clouds
        self.level, self.ellipse_of = CHI2_2DOF_95, covariance_ellipse
        a = res.scenario.dynamics.area
        self.fig = Figure(figsize=(4.8, 4.8), dpi=dpi, layout="constrained")
        ax = self.ax = self.fig.subplots()
        ax.set_xlim(-a, a)
        ax.set_ylim(-a, a)
        ax.set_aspect("equal")
        ax.tick_params(labelsize="x-small")
        n = res.states.shape[1]
        colors = [f"C{i % 10}" for i in range(n)]
        self.cloud = ax.scatter([], [], s=4, c=[], cmap="plasma_r", alpha=0.8, linewidths=0)
        self.routes = [ax.plot([], [], "-", lw=1.2, color=c)[0] for c in colors]
        self.heads = [ax.plot([], [], "o", ms=4, color=c)[0] for c in colors]
        self.ests = [ax.plot([], [], "x", ms=6, mew=1.5, color=c)[0] for c in colors]
        r = res.target
        ax.plot([r[0]], [r[1]], "*", ms=12, color="k", label="emitter")
        self.patch: Ellipse | None = None

    def draw(self, k: int) -> np.ndarray:
        """Tick k as an RGB image ``(H, W, 3)`` uint8."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        res = self.res
        S, E = res.states, res.est
        for i, (line, head, est) in enumerate(zip(self.routes, self.heads, self.ests, strict=True)):
            line.set_data(S[: k + 1, i, 0], S[: k + 1, i, 1])
            head.set_data(S[k, i, :1], S[k, i, 1:2])
            est.set_data(E[k, i, :1], E[k, i, 1:2])
        cloud = self._cloud(k)
        if cloud is not None:
            X, W = cloud
            self.cloud.set_offsets(X[:, :2])
            self.cloud.set_array(W)
            self.cloud.set_clim(0.0, max(float(W.max()), 1e-12))
        else:
            self.cloud.set_offsets(np.empty((0, 2)))
        if self.patch is not None:
            self.patch.remove()
            self.patch = None
        if np.isfinite(E[k, 0]).all() and np.isfinite(res.cov[k, 0]).all():
            self.patch = self.ellipse_of(
                E[k, 0], res.cov[k, 0], self.level, fill=False, color="C0", lw=1.0
            )
            self.ax.add_patch(self.patch)
        rm = float(res.rmse[k])
        K = res.rmse.shape[0] - 1
        self.ax.set_title(f"tick {k}/{K}   RMSE {rm:.1f}", fontsize="small")
        canvas = self.fig.canvas
        assert isinstance(canvas, FigureCanvasAgg)  # animate() gives the figure an Agg canvas
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def _cloud(self, k: int):
        """Agent 0's cloud at tick k: from the per-tick clouds, else the final one at K."""
        if self.clouds is not None and k < len(self.clouds) and self.clouds[k][0] is not None:
            return self.clouds[k][0]
        K = self.res.rmse.shape[0] - 1
        if k == K and np.isfinite(self.res.particles[0]).all():
            return self.res.particles[0], self.res.weights[0]
        return None


def animate(
    res: RunResult,
    clouds: Sequence[Sequence[tuple[np.ndarray, np.ndarray] | None]] | None,
    path: str | Path,
    every: int = 1,
    dpi: int = 80,
) -> int:
    """Write the animation of ``res`` to ``path`` (.gif or .mp4); ``clouds[k][i]`` agent i's
    (X (N, 3), W (N,)) at tick k, or None (then the cloud appears on the last frame only).
    Returns the number of frames."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    check_animation_path(path)
    if every < 1:
        raise ValueError("every must be >= 1")
    path = Path(path)
    frames = _Frames(res, clouds, dpi)
    FigureCanvasAgg(frames.fig)
    ticks = frame_ticks(res.rmse.shape[0] - 1, every)
    images = [frames.draw(k) for k in ticks]
    if path.suffix.lower() == ".gif":
        from PIL import Image

        pics = [Image.fromarray(a).quantize(colors=128, dither=Image.Dither.NONE) for a in images]
        pics[0].save(
            path, save_all=True, append_images=pics[1:], duration=FRAME_MS, loop=0, optimize=True
        )
    else:
        _mp4(images, path)
    return len(images)


def _mp4(images: list[np.ndarray], path: Path) -> None:
    """Pipe raw RGB frames to ffmpeg (H.264, yuv420p for players; even sizes)."""
    import subprocess

    h, w = (s - s % 2 for s in images[0].shape[:2])
    cmd = [
        "ffmpeg",
        "-loglevel",
        "error",
        "-y",
        "-f",
        "rawvideo",
        "-pix_fmt",
        "rgb24",
        "-s",
        f"{w}x{h}",
        "-r",
        str(1000 // FRAME_MS),
        "-i",
        "-",
        "-pix_fmt",
        "yuv420p",
        "-vcodec",
        "libx264",
        str(path),
    ]
    data = b"".join(np.ascontiguousarray(a[:h, :w]).tobytes() for a in images)
    subprocess.run(cmd, input=data, check=True)

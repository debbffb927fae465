"""The animation: a GIF with one frame per drawn tick (read by Pillow), mistakes in one line."""

from __future__ import annotations

import shutil

import pytest

Image = pytest.importorskip("PIL.Image")

from lmswarm.cli import main  # noqa: E402

FAST = ["--particles", "60", "--steps", "7", "--agents", "2", "--quiet", "--seed", "1"]


@pytest.mark.parametrize(("every", "frames"), [(1, 8), (3, 4)])  # ticks 0..7; 0, 3, 6, 7
def test_gif_has_one_frame_per_drawn_tick(tmp_path, capsys, every, frames):
    path = tmp_path / "run.gif"
    assert main(["simulate", *FAST, "--animate", str(path), "--animate-every", str(every)]) == 0
    assert f"({frames} frames)" in capsys.readouterr().out
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == frames
        assert im.size[0] > 100 and im.size[1] > 100


@pytest.mark.parametrize(
    ("name", "words"),
    [("run.avi", "cannot write .avi"), ("run", "without a suffix")]
    + ([] if shutil.which("ffmpeg") else [("run.mp4", "needs ffmpeg")]),
)
def test_bad_suffix_is_one_line_exit_2(tmp_path, capsys, name, words):
    assert main(["simulate", *FAST, "--animate", str(tmp_path / name)]) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1
    assert not (tmp_path / name).exists()


def test_animate_every_must_be_positive(tmp_path, capsys):
    assert (
        main(["simulate", *FAST, "--animate", str(tmp_path / "a.gif"), "--animate-every", "0"]) == 2
    )
    assert "--animate-every" in capsys.readouterr().err

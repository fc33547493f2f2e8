"""Tests for nats_jax/render.py: episode GIF / MP4 / PNG output, subsampling, input checks."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
from PIL import Image

from nats_jax import render, world

N1, N2, CELL, FINE = 6, 5, 20.0, 5.0  # factor 4
J, T = 2, 10
HAVE_FFMPEG = shutil.which("ffmpeg") is not None


def _episode(T=T, J=J, seed=0):
    """A small synthetic episode on a 6 x 5 grid: agents walk and sense pyramid fields of view."""
    rng = np.random.default_rng(seed)
    grid = world.make_grid(N1, N2, CELL)
    M = grid.M
    tab = world.fov_table(grid)
    beta = np.zeros(M)
    beta[rng.choice(M, 3, replace=False)] = 1.0
    agent = np.array([t % J for t in range(T)])
    agent[T // 2] = -1  # one empty event
    action_cells = np.full((T, world.Q), M)
    action_pos = np.zeros(T, int)
    mu = np.zeros((T, M))
    est = np.zeros((T, M), bool)
    cur = np.full(M, 0.2)
    for t in range(T):
        if agent[t] >= 0:
            a = int(rng.integers(4 * M))
            action_cells[t], action_pos[t] = tab.cells[a], tab.pos[a]
            c = tab.cells[a][tab.valid[a]]
            cur[c] = 0.5 * cur[c] + 0.5 * beta[c]
        mu[t] = cur
        est[t] = cur > 0.5
    return dict(
        grid=grid,
        beta=beta,
        agent=agent,
        action_cells=action_cells,
        action_pos=action_pos,
        mu=mu,
        est=est,
        J=J,
    )


def _heights(seed=1):
    rng = np.random.default_rng(seed)
    i, j = np.mgrid[0 : N2 * 4, 0 : N1 * 4]
    return 5.0 * np.sin(i / 4.0) + 3.0 * np.cos(j / 5.0) + rng.uniform(0, 0.5, i.shape)


def _check_png(path):
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert os.path.getsize(path) > 5000
    with Image.open(path) as im:
        im.load()
        assert im.size[0] > 300 and im.size[1] > 300


def _check_gif(path, n_frames):
    with open(path, "rb") as f:
        assert f.read(4) == b"GIF8"
    with Image.open(path) as im:
        assert im.n_frames == n_frames
        im.seek(n_frames - 1)
        im.load()


@pytest.mark.parametrize("with_heights", [False, True])
def test_gif_and_png(tmp_path, with_heights):
    ep = _episode()
    kw = dict(heights=_heights(), fine_size=FINE) if with_heights else {}
    prefix = tmp_path / "sub" / "ep"  # the folder is created
    paths = render.render_episode(prefix, fmt="gif", title="test", **ep, **kw)
    assert paths == [f"{prefix}.gif", f"{prefix}.png"]
    _check_gif(paths[0], T)
    _check_png(paths[1])


def test_heights_fine_size_inferred(tmp_path):
    paths = render.render_episode(tmp_path / "ep", fmt="png", heights=_heights(), **_episode())
    assert paths == [f"{tmp_path / 'ep'}.png"]
    _check_png(tmp_path / "ep.png")


def test_frames_differ_and_show_state(tmp_path):
    """The heat map and the overlays change between the first and the last frame."""
    ep = _episode()
    render.render_episode(tmp_path / "ep", fmt="gif", max_frames=T, **ep)
    with Image.open(tmp_path / "ep.gif") as im:
        im.seek(0)
        first = np.asarray(im.convert("RGB"), np.int16)
        im.seek(T - 1)
        last = np.asarray(im.convert("RGB"), np.int16)
    assert np.abs(first - last).sum(axis=-1).astype(bool).mean() > 0.005


def test_subsampling(tmp_path):
    ep = _episode(T=25)
    paths = render.render_episode(tmp_path / "ep", fmt="gif", max_frames=7, **ep)
    _check_gif(paths[0], 7)
    idx = render.frame_indices(25, 7)
    assert len(idx) == 7 and idx[0] == 0 and idx[-1] == 24 and np.all(np.diff(idx) > 0)
    assert render.frame_indices(25, 1).tolist() == [24]
    assert render.frame_indices(5, 120).tolist() == [0, 1, 2, 3, 4]
    for T_, n in [(121, 120), (1000, 120), (11, 10), (3, 2)]:
        idx = render.frame_indices(T_, n)
        assert len(idx) == n and idx[-1] == T_ - 1 and len(set(idx.tolist())) == n
    with pytest.raises(ValueError, match="max_frames"):
        render.frame_indices(5, 0)


def test_auto_picks_gif_without_ffmpeg(tmp_path, monkeypatch):
    monkeypatch.setattr(render.shutil, "which", lambda name: None)
    paths = render.render_episode(tmp_path / "ep", fmt="auto", **_episode())
    assert paths == [f"{tmp_path / 'ep'}.gif", f"{tmp_path / 'ep'}.png"]
    _check_gif(paths[0], T)
    with pytest.raises(RuntimeError, match="ffmpeg"):
        render.render_episode(tmp_path / "ep2", fmt="mp4", **_episode())


@pytest.mark.skipif(HAVE_FFMPEG, reason="ffmpeg is on PATH: fmt='auto' writes MP4")
def test_auto_is_gif_here(tmp_path):
    paths = render.render_episode(tmp_path / "ep", **_episode(T=4))
    assert paths[0].endswith(".gif")


@pytest.mark.skipif(not HAVE_FFMPEG, reason="no ffmpeg executable on PATH")
def test_mp4(tmp_path):
    paths = render.render_episode(
        tmp_path / "ep", fmt="auto", heights=_heights(), fine_size=FINE, **_episode()
    )
    assert paths == [f"{tmp_path / 'ep'}.mp4", f"{tmp_path / 'ep'}.png"]
    with open(paths[0], "rb") as f:
        head = f.read(12)
    assert head[4:8] == b"ftyp"
    assert (tmp_path / "ep.mp4").stat().st_size > 2000
    _check_png(tmp_path / "ep.png")


def _bad(**change):
    ep = _episode(T=4)
    ep.update(change)
    return ep


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(beta=np.zeros(29)), r"beta must have shape \(M,\) = \(30,\).*\(29,\)"),
        (dict(agent=np.zeros((4, 1), int)), r"agent must be 1-D"),
        (
            dict(action_cells=np.zeros((3, 12), int)),
            r"action_cells must have shape \(T, Q\) with T = 4.*\(3, 12\)",
        ),
        (dict(action_cells=np.zeros(4, int)), r"action_cells must be 2-D"),
        (dict(action_pos=np.zeros(5, int)), r"action_pos must have shape \(T,\) = \(4,\).*\(5,\)"),
        (dict(mu=np.zeros((4, 31))), r"mu must have shape \(T, M\) = \(4, 30\).*\(4, 31\)"),
        (dict(est=np.zeros((5, 30), bool)), r"est must have shape \(T, M\) = \(4, 30\).*\(5, 30\)"),
        (dict(agent=np.array([0, 1, 2, 0])), r"agent values must lie in \[-1, J\)"),
        (dict(action_cells=np.full((4, 12), 31)), r"action_cells values must lie in \[0, M\]"),
        (dict(action_pos=np.array([0, 1, 2, 30])), r"action_pos .* must lie in \[0, M\)"),
        (dict(agent=np.array([0.5, 1, 0, 1])), r"agent must hold integers"),
        (dict(J=0), r"J must be >= 1"),
        (
            dict(heights=np.zeros((20, 23))),
            r"heights shape \(20, 23\) does not cover the 6 x 5 grid",
        ),
        (
            dict(heights=np.zeros((20, 24)), fine_size=4.0),
            r"heights shape \(20, 24\) does not cover",
        ),
        (dict(heights=np.zeros(24)), r"heights must be a non-empty 2-D"),
        (
            dict(
                agent=np.zeros(0, int),
                action_cells=np.zeros((0, 12), int),
                action_pos=np.zeros(0, int),
                mu=np.zeros((0, 30)),
                est=np.zeros((0, 30), bool),
            ),
            r"length 0",
        ),
    ],
)
def test_bad_inputs(tmp_path, change, match):
    with pytest.raises(ValueError, match=match):
        render.render_episode(tmp_path / "ep", **_bad(**change))
    assert not list(tmp_path.iterdir())  # nothing written


def test_bad_options(tmp_path):
    with pytest.raises(ValueError, match="fmt must be one of"):
        render.render_episode(tmp_path / "ep", fmt="avi", **_episode(T=4))
    with pytest.raises(ValueError, match="fps must be > 0"):
        render.render_episode(tmp_path / "ep", fps=0, **_episode(T=4))

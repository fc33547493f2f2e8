"""Episode animations: terrain, posterior heat map, agent tracks, fields of view
(matplotlib, headless).

`render_episode` turns the per-measurement record of one episode into an animation
(`{prefix}.gif` through Pillow, or `{prefix}.mp4` through ffmpeg where it is installed)
and a still of the last frame (`{prefix}.png`).

Coordinates follow `world.Grid` and `terrain`: cell m = h*n1 + l has its centre at
(x, y) = (l*cell_size, h*cell_size) metres and covers the square of side cell_size around
it; the field spans x in [-cell_size/2, (n1 - 1/2) cell_size], likewise y. A fine height
map (H, W) covers the same field, row i growing with y (row 0 = southern edge), so both
are drawn with that extent and the y axis pointing up (north).
"""

from __future__ import annotations

import os
import shutil

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import animation, patheffects  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.colors import LightSource, ListedColormap  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

FORMATS = ("auto", "gif", "mp4", "png")
_MAX_LEGEND_AGENTS = 8  # beyond this many agents the legend holds one entry for all


def have_ffmpeg() -> bool:
    """True where an `ffmpeg` executable is on PATH (MP4 output needs it)."""
    return shutil.which("ffmpeg") is not None


# ---------------------------------------------------------------- input checks


def _int_array(name: str, a, ndim: int) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {a.shape}")
    if a.dtype == bool or not np.issubdtype(a.dtype, np.integer):
        if a.size and not (np.issubdtype(a.dtype, np.floating) and np.all(a == np.round(a))):
            raise ValueError(f"{name} must hold integers, got dtype {a.dtype}")
    return a.astype(np.int64)


def _check_inputs(grid, beta, agent, action_cells, action_pos, mu, est, J, heights, fine_size):
    M = int(grid.M)
    xy = np.asarray(grid.xy, np.float64)
    if xy.shape != (M, 2):
        raise ValueError(f"grid.xy must have shape (M, 2) = ({M}, 2), got {xy.shape}")
    beta = np.asarray(beta, np.float64)
    if beta.shape != (M,):
        raise ValueError(
            f"beta must have shape (M,) = ({M},) for the {grid.n1} x {grid.n2} "
            f"grid, got {beta.shape}"
        )
    J = int(J)
    if J < 1:
        raise ValueError(f"J must be >= 1, got {J}")
    agent = _int_array("agent", agent, 1)
    T = agent.shape[0]
    if T == 0:
        raise ValueError("agent has length 0: nothing to render")
    action_cells = _int_array("action_cells", action_cells, 2)
    if action_cells.shape[0] != T:
        raise ValueError(
            f"action_cells must have shape (T, Q) with T = {T} "
            f"(from agent {agent.shape}), got {action_cells.shape}"
        )
    action_pos = _int_array("action_pos", action_pos, 1)
    if action_pos.shape != (T,):
        raise ValueError(
            f"action_pos must have shape (T,) = ({T},) (from agent {agent.shape}), "
            f"got {action_pos.shape}"
        )
    mu = np.asarray(mu, np.float64)
    if mu.shape != (T, M):
        raise ValueError(f"mu must have shape (T, M) = ({T}, {M}), got {mu.shape}")
    est = np.asarray(est)
    if est.shape != (T, M):
        raise ValueError(f"est must have shape (T, M) = ({T}, {M}), got {est.shape}")
    est = est.astype(bool)
    if np.any((agent < -1) | (agent >= J)):
        bad = agent[(agent < -1) | (agent >= J)]
        raise ValueError(f"agent values must lie in [-1, J) = [-1, {J}), got e.g. {int(bad[0])}")
    live = agent >= 0
    if np.any((action_cells < 0) | (action_cells > M)):
        raise ValueError(
            f"action_cells values must lie in [0, M] = [0, {M}] (M = invalid slot), "
            f"got range [{action_cells.min()}, {action_cells.max()}]"
        )
    if np.any(live & ((action_pos < 0) | (action_pos >= M))):
        p = action_pos[live]
        raise ValueError(
            f"action_pos of completed measurements must lie in [0, M) = [0, {M}), "
            f"got range [{p.min()}, {p.max()}]"
        )
    if heights is not None:
        heights = np.asarray(heights, np.float64)
        if heights.ndim != 2 or heights.size == 0:
            raise ValueError(
                f"heights must be a non-empty 2-D (rows, columns) map, got shape {heights.shape}"
            )
        H, W = heights.shape
        cs = float(grid.cell_size)
        fs = cs * grid.n1 / W if fine_size is None else float(fine_size)
        if not (fs > 0):
            raise ValueError(f"fine_size must be > 0, got {fine_size}")
        for side, n_fine, n_cells in (("columns", W, grid.n1), ("rows", H, grid.n2)):
            if abs(n_fine * fs - n_cells * cs) > 1e-6 * n_cells * cs:
                raise ValueError(
                    f"heights shape {heights.shape} does not cover the {grid.n1} x {grid.n2} grid: "
                    f"{n_fine} {side} x fine_size {fs:g} m != {n_cells} cells x cell_size {cs:g} m"
                )
        fine_size = fs
    return beta, agent, action_cells, action_pos, mu, est, J, heights, fine_size


def frame_indices(T: int, max_frames: int) -> np.ndarray:
    """The measurement indices drawn: all of 0..T-1, or max_frames evenly spread ones
    (the first and the last always among them) when T > max_frames."""
    T, max_frames = int(T), int(max_frames)
    if max_frames < 1:
        raise ValueError(f"max_frames must be >= 1, got {max_frames}")
    if T <= max_frames:
        return np.arange(T)
    if max_frames == 1:
        return np.array([T - 1])
    # Spacing (T-1)/(max_frames-1) > 1, so the rounded points are distinct.
    return np.round(np.linspace(0, T - 1, max_frames)).astype(np.int64)


def _agent_colours(J: int) -> np.ndarray:
    if J <= 10:
        return plt.get_cmap("tab10")(np.arange(J))
    if J <= 20:
        return plt.get_cmap("tab20")(np.arange(J))
    return plt.get_cmap("hsv")(np.linspace(0, 1, J, endpoint=False))


def _heat_cmap() -> ListedColormap:
    """Yellow-orange-red whose opacity grows with the value: low posterior mass stays
    see-through."""
    c = plt.get_cmap("YlOrRd")(np.linspace(0.0, 1.0, 256))
    c[:, 3] = np.linspace(0.08, 0.85, 256)
    return ListedColormap(c, name="heat_alpha")


# ---------------------------------------------------------------- rendering


def render_episode(
    prefix,
    *,
    grid,
    beta,
    agent,
    action_cells,
    action_pos,
    mu,
    est,
    J,
    heights=None,
    fine_size=None,
    fmt: str = "auto",
    fps: float = 4,
    max_frames: int = 120,
    title: str = "",
    dpi: int = 100,
    png_dpi: int = 150,
    truth=None,
) -> list[str]:
    """Animate one episode; returns the written paths [animation, still] (still only for fmt="png").

    prefix: output path without extension; its folder is created.
    grid: `world.Grid` (n1 columns, n2 rows, cell_size, xy (M, 2) cell centres in metres).
    beta: (M,) true signal; targets are the cells with beta > 0.
    agent: (T,) int, the agent (0..J-1) that completed measurement t; -1 marks an empty
        event, whose frame repeats the previous state.
    action_cells: (T, Q) int, the cells sensed by measurement t; the value M is an invalid slot.
    action_pos: (T,) int, the cell the agent stood on for measurement t.
    mu: (T, M) posterior mean of the pooled data after measurement t.
    est: (T, M) bool, the declared support after measurement t.
    J: number of agents.
    heights: optional fine height map (H, W) metres (terrain.py conventions: row 0 is the
        southern edge), drawn as a hillshade with contour lines; None: plain background.
    fine_size: metres per fine pixel; None infers it from heights.shape and the grid.
    fmt: "gif" (Pillow), "mp4" (ffmpeg, RuntimeError without it), "auto" (mp4 where
        `ffmpeg` is on PATH, else gif) or "png" (the final frame only).
    fps: animation frames per second.
    max_frames: at most this many frames; a longer episode is subsampled evenly, the
        first and the last measurement always drawn.
    title: first line of every frame's title.
    dpi, png_dpi: resolution of the animation frames and of the still.
    truth: optional (T, M) bool, the targets' cells after measurement t (moving targets,
        model §16): the stars follow them and each frame draws their tracks so far
        (small white dots); None: the targets of beta, still.

    Each frame (state after measurement t) shows: the terrain hillshade (or a plain
    background); mu[t] as a semi-transparent heat map over the cell squares; each agent's
    track (positions of its completed measurements up to t, in order, in its colour)
    with a marker at its current cell; each agent's current field of view (the valid
    cells of its latest measurement, filled and outlined in its colour); the true
    targets (white stars) and the declared cells est[t] (red square outlines); a title
    with t, targets found / k and cells declared (of which wrong); a legend and a
    colour bar. Raises ValueError for inconsistent shapes or values.
    """
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {FORMATS}, got {fmt!r}")
    if not (float(fps) > 0):
        raise ValueError(f"fps must be > 0, got {fps}")
    beta, agent, action_cells, action_pos, mu, est, J, heights, fine_size = _check_inputs(
        grid, beta, agent, action_cells, action_pos, mu, est, J, heights, fine_size
    )
    frames = frame_indices(agent.shape[0], max_frames)
    if fmt == "auto":
        fmt = "mp4" if have_ffmpeg() else "gif"
    if fmt == "mp4" and not have_ffmpeg():
        raise RuntimeError("fmt='mp4' needs an ffmpeg executable on PATH; use fmt='gif' or 'auto'")

    prefix = os.fspath(prefix)
    folder = os.path.dirname(prefix)
    if folder:
        os.makedirs(folder, exist_ok=True)

    if truth is not None:
        truth = np.asarray(truth, bool)
        if truth.shape != (agent.shape[0], int(grid.M)):
            raise ValueError(f"truth must have shape (T, M), got {truth.shape}")
    fig, update, dynamic = _build_figure(
        grid, beta, agent, action_cells, action_pos, mu, est, J, heights, fine_size, title, truth
    )
    written = []
    try:
        if fmt == "gif":
            path = f"{prefix}.gif"
            images = _blit_frames(fig, update, dynamic, frames, dpi)
            # As matplotlib's PillowWriter writes it, from frames drawn by blitting (only
            # the changing artists are redrawn over a cached background).
            images[0].save(
                path,
                save_all=True,
                append_images=images[1:],
                duration=max(1, int(round(1000.0 / float(fps)))),
                loop=0,
            )
            written.append(path)
        elif fmt == "mp4":
            path = f"{prefix}.mp4"
            writer = animation.FFMpegWriter(fps=fps)
            with writer.saving(fig, path, dpi):
                for t in frames:
                    update(int(t))
                    writer.grab_frame()
            written.append(path)
        update(int(frames[-1]))
        png = f"{prefix}.png"
        fig.savefig(png, dpi=png_dpi)
        written.append(png)
    finally:
        plt.close(fig)
    return written


def _blit_frames(fig, update, dynamic, frames, dpi):
    """RGB Pillow images of the frames: the static layers drawn once, the dynamic artists
    (in z-order) redrawn over that background for each frame."""
    from PIL import Image  # Pillow is a matplotlib dependency

    fig.set_dpi(dpi)
    canvas = fig.canvas
    for a in dynamic:
        a.set_animated(True)
    try:
        canvas.draw()
        background = canvas.copy_from_bbox(fig.bbox)
        order = sorted(dynamic, key=lambda a: a.get_zorder())
        spines = list(fig.axes[0].spines.values())  # back on top of the heat map's edge
        rgb = []
        for t in frames:
            update(int(t))
            canvas.restore_region(background)
            for a in order + spines:
                fig.draw_artist(a)
            rgb.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    finally:
        for a in dynamic:
            a.set_animated(False)
    # One palette for every frame (from up to 6 frames spread over the episode),
    # no dithering: steady colours and small inter-frame differences, so a small file.
    picks = sorted(set(np.linspace(0, len(rgb) - 1, min(len(rgb), 6)).round().astype(int).tolist()))
    palette = Image.fromarray(np.concatenate([rgb[i] for i in picks], axis=0), "RGB").quantize(
        colors=255, method=Image.Quantize.FASTOCTREE
    )
    return [
        Image.fromarray(a, "RGB").quantize(palette=palette, dither=Image.Dither.NONE) for a in rgb
    ]


def _layout(n1, n2):
    """The figure and its axes: about 6 inches on the long side, the field's aspect kept;
    room for the colour bar on the right and the legend below. Returns (fig, ax, cax,
    ax_w, ax_h), the axes' size in inches."""
    aspect = n2 / n1
    ax_w, ax_h = (6.0, 6.0 * aspect) if aspect <= 1 else (6.0 / aspect, 6.0)
    ax_w, ax_h = max(ax_w, 1.0), max(ax_h, 1.0)
    content_w = 0.75 + ax_w + 0.2 + 0.18 + 0.8  # tick labels, axes, gap, colour bar, its labels
    fig_w = max(content_w, 7.2)  # wide enough for the title and the legend
    fig_h = ax_h + 1.35 + 0.3 * _LEGEND_ROWS
    fig = plt.figure(figsize=(fig_w, fig_h))
    left, bottom = (0.75 + (fig_w - content_w) / 2) / fig_w, (0.55 + 0.3 * _LEGEND_ROWS) / fig_h
    ax = fig.add_axes((left, bottom, ax_w / fig_w, ax_h / fig_h))
    cax = fig.add_axes((left + (ax_w + 0.2) / fig_w, bottom, 0.18 / fig_w, ax_h / fig_h))
    return fig, ax, cax, ax_w, ax_h


_LEGEND_ROWS = 2


def _draw_background(ax, heights, fine_size, n1, n2, cs, extent):
    """Hillshade of the height map (shaded north-up so the light comes from the north-west
    as seen) with light contour lines, or a plain background; then the cell boundaries
    on small grids."""
    if heights is not None:
        span = max(float(np.ptp(heights)), 1e-9)
        field = min(n1, n2) * cs
        vert_exag = float(np.clip(0.3 * field / span, 1.0, 50.0))  # relief shows on flat-ish fields
        ls = LightSource(azdeg=315, altdeg=45)
        shade = ls.hillshade(heights[::-1], vert_exag=vert_exag, dx=fine_size, dy=fine_size)
        # vmin < 0 keeps the darkest slopes mid-grey, so the heat map stays readable.
        ax.imshow(
            shade,
            cmap="gray",
            vmin=-0.7,
            vmax=1,
            origin="upper",
            extent=extent,
            interpolation="bilinear",
            zorder=0,
        )
        H, W = heights.shape
        xs = (np.arange(W) + 0.5) * fine_size - cs / 2
        ys = (np.arange(H) + 0.5) * fine_size - cs / 2
        if span > 1e-9 and min(H, W) >= 2:
            ax.contour(xs, ys, heights, levels=8, colors="k", linewidths=0.4, alpha=0.35, zorder=1)
    else:
        ax.set_facecolor("#e6e6e6")
    if max(n1, n2) <= 60:
        kw = dict(color="k", linewidth=0.3, alpha=0.25, zorder=2)
        for b in (np.arange(n1 + 1) - 0.5) * cs:
            ax.axvline(b, **kw)
        for b in (np.arange(n2 + 1) - 0.5) * cs:
            ax.axhline(b, **kw)


def _draw_heat(fig, ax, cax, mu, beta, n1, n2, extent):
    """The posterior mean heat map (fixed colour scale over the episode) and its colour bar."""
    vmax = float(max(np.nanmax(mu), np.max(beta), 1e-12))
    vmin = float(min(np.nanmin(mu), 0.0))
    heat = ax.imshow(
        mu[0].reshape(n2, n1),
        cmap=_heat_cmap(),
        vmin=vmin,
        vmax=vmax,
        origin="lower",
        extent=extent,
        interpolation="nearest",
        zorder=3,
    )
    cb = fig.colorbar(heat, cax=cax)
    cb.set_label("posterior mean", fontsize=9)
    cb.ax.tick_params(labelsize=8)
    return heat


def _draw_fields_of_view(ax, colours, J):
    """One (empty) polygon collection per agent for its current field of view."""
    fov = []
    for j in range(J):
        face = colours[j].copy()
        face[3] = 0.28
        pc = PolyCollection(
            [], facecolors=[face], edgecolors=[colours[j]], linewidths=1.6, zorder=4
        )
        ax.add_collection(pc)
        fov.append(pc)
    return fov


def _draw_targets(ax, beta, xy, cell_pt):
    """The declared cells (an empty collection of red outlines) and the true targets
    (white stars). Returns (declared, stars)."""
    halo = patheffects.withStroke(linewidth=3.4, foreground="white")
    declared = PolyCollection(
        [], facecolors="none", edgecolors="red", linewidths=1.8, zorder=6, path_effects=[halo]
    )
    ax.add_collection(declared)
    tgt = np.flatnonzero(beta > 0)
    star_size = float(np.clip((0.75 * cell_pt) ** 2, 25.0, 400.0))
    stars = ax.scatter(
        xy[tgt, 0],
        xy[tgt, 1],
        marker="*",
        s=star_size,
        c="white",
        edgecolors="k",
        linewidths=0.8,
        zorder=7,
    )
    return declared, stars


def _draw_tracks(ax, colours, J, cell_pt):
    """Per agent an (empty) track line and current-position marker. Returns (tracks, heads)."""
    track_ms = float(np.clip(0.2 * cell_pt, 1.5, 4.0))
    cur_ms = float(np.clip(0.5 * cell_pt, 4.0, 11.0))
    tracks, heads = [], []
    for j in range(J):
        (tr,) = ax.plot(
            [],
            [],
            "-",
            color=colours[j],
            linewidth=1.6,
            marker="o",
            markersize=track_ms,
            alpha=0.9,
            zorder=8,
        )
        (hd,) = ax.plot(
            [],
            [],
            "o",
            color=colours[j],
            markersize=cur_ms,
            markeredgecolor="k",
            markeredgewidth=1.2,
            zorder=9,
        )
        tracks.append(tr)
        heads.append(hd)
    return tracks, heads


def _style_axes(ax, extent):
    """Limits, aspect and labels; returns the (empty) title artist that frames update."""
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)", fontsize=9)
    ax.set_ylabel("y (m)", fontsize=9)
    ax.tick_params(labelsize=8)
    return ax.set_title("", fontsize=10)


def _draw_legend(ax, colours, J, ax_h):
    """The legend below the axes: the agents (one entry past _MAX_LEGEND_AGENTS), field
    of view, target, declared."""
    handles = []
    if J <= _MAX_LEGEND_AGENTS:
        handles += [
            Line2D([], [], color=colours[j], marker="o", markeredgecolor="k", label=f"agent {j}")
            for j in range(J)
        ]
    else:
        handles.append(
            Line2D(
                [],
                [],
                color=colours[0],
                marker="o",
                markeredgecolor="k",
                label=f"{J} agents (track, position)",
            )
        )
    handles += [
        Patch(facecolor=(0.5, 0.5, 0.5, 0.3), edgecolor="0.3", label="field of view"),
        Line2D(
            [],
            [],
            linestyle="none",
            marker="*",
            markersize=11,
            markerfacecolor="white",
            markeredgecolor="k",
            label="target",
        ),
        Line2D(
            [],
            [],
            linestyle="none",
            marker="s",
            markersize=10,
            markerfacecolor="none",
            markeredgecolor="red",
            markeredgewidth=1.8,
            label="declared",
        ),
    ]
    ncol = int(np.ceil(len(handles) / _LEGEND_ROWS))
    ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.5 / ax_h - 0.02),
        ncol=ncol,
        fontsize=8,
        frameon=False,
        handlelength=1.5,
        columnspacing=1.0,
    )


def _build_figure(
    grid, beta, agent, action_cells, action_pos, mu, est, J, heights, fine_size, title, moving=None
):
    """The figure with every artist made once, update(t) that sets them to frame t, and
    the artists that update changes (or that lie above one that it changes)."""
    n1, n2, cs, M = int(grid.n1), int(grid.n2), float(grid.cell_size), int(grid.M)
    xy = np.asarray(grid.xy, np.float64)
    T = agent.shape[0]
    extent = (-cs / 2, (n1 - 0.5) * cs, -cs / 2, (n2 - 0.5) * cs)
    colours = _agent_colours(J)

    fig, ax, cax, ax_w, ax_h = _layout(n1, n2)
    _draw_background(ax, heights, fine_size, n1, n2, cs, extent)
    heat = _draw_heat(fig, ax, cax, mu, beta, n1, n2, extent)
    # Squares of every cell: (M, 4, 2) corners, full size and inset.
    corners = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    full_sq = xy[:, None, :] + corners[None] * cs
    inset_sq = xy[:, None, :] + corners[None] * (0.82 * cs)
    fov = _draw_fields_of_view(ax, colours, J)
    cell_pt = 72.0 * ax_w / n1  # one cell's side in points
    declared, stars = _draw_targets(ax, beta, xy, cell_pt)
    tracks, heads = _draw_tracks(ax, colours, J, cell_pt)
    head_title = _style_axes(ax, extent)
    _draw_legend(ax, colours, J, ax_h)

    # Per agent, the measurements it completed, in order.
    done = [np.flatnonzero(agent == j) for j in range(J)]
    truth = beta > 0
    k = int(np.count_nonzero(truth))
    trail = None
    if moving is not None:  # model §16: the targets' tracks, white dots under the stars
        size = float(np.clip((0.25 * cell_pt) ** 2, 9.0, 60.0))
        trail = ax.scatter([], [], s=size, c="white", edgecolors="k", linewidths=0.5, zorder=7)

    def update(t: int):
        nonlocal truth
        if moving is not None:
            truth = moving[t]
            stars.set_offsets(xy[truth])
            trail.set_offsets(xy[np.flatnonzero(moving[: t + 1].any(axis=0))])
        heat.set_data(mu[t].reshape(n2, n1))
        for j in range(J):
            mine = done[j][: np.searchsorted(done[j], t, side="right")]
            if mine.size == 0:
                tracks[j].set_data([], [])
                heads[j].set_data([], [])
                fov[j].set_verts([])
                continue
            p = xy[action_pos[mine]]
            tracks[j].set_data(p[:, 0], p[:, 1])
            heads[j].set_data(p[-1:, 0], p[-1:, 1])
            cells = action_cells[mine[-1]]
            cells = np.unique(cells[cells < M])
            fov[j].set_verts(full_sq[cells])
        dec = np.flatnonzero(est[t])
        declared.set_verts(inset_sq[dec])
        found = int(np.count_nonzero(est[t] & truth))
        who = f"agent {agent[t]}" if agent[t] >= 0 else "empty event"
        line = (
            f"measurement {t + 1}/{T} ({who})   found {found}/{k}   "
            f"declared {dec.size} ({dec.size - found} wrong)"
        )
        head_title.set_text(f"{title}\n{line}" if title else line)

    update(0)
    dynamic = [heat, *fov, declared, stars, *tracks, *heads, head_title]
    if trail is not None:
        dynamic.insert(3, trail)
    return fig, update, dynamic

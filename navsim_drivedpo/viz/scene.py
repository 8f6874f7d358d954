"""Bird's-eye view of one scene, in the current ego frame (x forward = up, y left = left, as NAVSIM draws).

Left panel: map layers (roadblocks, intersections, car parks filled; lanes and lane connectors outlined),
the route centreline, the tracked objects at t = 0 (boxes, heading ticks, faint future tracks), the ego
box, the human trajectory, and optionally the top-k anchors of a vocabulary coloured by the policy
probability pi, a DPO chosen / rejected pair, and the selected trajectory (with its PDM score).
Right panel: the current frame's LiDAR point cloud (x, y coloured by intensity: lane paint bright, kerbs
and objects mid, asphalt dark), when the file has one. Top row: the current frame's cam_l0 | cam_f0 | cam_r0
images side by side, when the file has them. :func:`plot_family_sensors` writes one figure per family of a
suite with the camera frames of the 4 history frames and the LiDAR BEV.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ._mpl import new_figure, save_png

__all__ = ["plot_scene", "agent_outputs", "as_poses", "plot_family_sensors", "front_camera_strip"]

_LAYER_STYLE = {
    "ROADBLOCK": dict(facecolor="#e4e4e4", edgecolor="#c8c8c8", lw=0.6, zorder=1),
    "INTERSECTION": dict(facecolor="#d2d2dc", edgecolor="#b0b0c0", lw=0.6, zorder=1.1),
    "CARPARK_AREA": dict(facecolor="#e8e0cc", edgecolor="#c8b890", lw=0.6, zorder=1.1),
    "LANE": dict(facecolor="none", edgecolor="#7d9ec0", lw=0.5, ls="--", zorder=1.5),
    "LANE_CONNECTOR": dict(facecolor="none", edgecolor="#b08cc0", lw=0.5, ls=":", zorder=1.5),
}
_TYPE_COLOR = {
    "VEHICLE": "#1f77b4",
    "PEDESTRIAN": "#d62728",
    "BICYCLE": "#ff7f0e",
    "TRAFFIC_CONE": "#8c564b",
    "BARRIER": "#7f7f7f",
    "CZONE_SIGN": "#bcbd22",
    "GENERIC_OBJECT": "#17becf",
}


def _to_ego(xy: np.ndarray, origin: np.ndarray) -> np.ndarray:
    c, s = np.cos(origin[2]), np.sin(origin[2])
    d = np.asarray(xy, np.float64)[..., :2] - origin[:2]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def _box(cx: float, cy: float, h: float, length: float, width: float) -> np.ndarray:
    c, s = np.cos(h), np.sin(h)
    local = np.array(
        [[length / 2, width / 2], [length / 2, -width / 2], [-length / 2, -width / 2], [-length / 2, width / 2]]
    )
    return np.stack([cx + c * local[:, 0] - s * local[:, 1], cy + s * local[:, 0] + c * local[:, 1]], -1)


def _uv(p: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Ego (x, y) -> plot (u, v) = (y, x) with the u axis inverted later (left is left, forward is up)."""
    p = np.asarray(p)
    return p[..., 1], p[..., 0]


def as_poses(value: Any, vocabulary: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
    """(T, 3) poses from a Trajectory, an array, or an index into ``vocabulary``."""
    if value is None:
        return None
    if isinstance(value, (int, np.integer)):
        if vocabulary is None:
            raise ValueError("an anchor index needs the vocabulary")
        return np.asarray(vocabulary[int(value)], np.float64)
    if hasattr(value, "poses"):
        value = value.poses
    a = np.asarray(value, np.float64)
    if a.ndim != 2 or a.shape[1] < 2:
        raise ValueError(f"poses: expected (T, 3), got {a.shape}")
    return a


def agent_outputs(agent: Any, record: Any) -> Dict[str, Any]:
    """Run an agent on a scene: ``{"selected": Trajectory, "probabilities": (N,) or None,
    "vocabulary": (N, T, 3) or None}``.

    For agents with a vocabulary, feature builders and ``forward`` (DriveDPOAgent) one
    :func:`~navsim_drivedpo.agent.inference.policy_outputs` call gives the trajectory and the policy
    distribution; other agents go through ``call_agent`` (only the trajectory)."""
    vocab = getattr(agent, "vocabulary", None)
    if (
        vocab is not None
        and hasattr(agent, "get_feature_builders")
        and hasattr(agent, "forward")
        and record.scene is not None
    ):
        from ..agent.inference import policy_outputs

        po = policy_outputs(agent, record.scene.get_agent_input())
        probs = po.probabilities if "probs" in po.predictions else None
        return {
            "selected": po.trajectory,
            "probabilities": probs,
            "vocabulary": np.asarray(vocab, np.float64) if probs is not None else None,
        }
    from ..evaluation.evaluate import call_agent

    return {"selected": call_agent(agent, record), "probabilities": None, "vocabulary": None}


def plot_scene(
    scene: Any,
    out: str,
    *,
    probabilities: Optional[Sequence[float]] = None,
    vocabulary: Optional[np.ndarray] = None,
    top_k: int = 20,
    chosen: Any = None,
    rejected: Any = None,
    selected: Any = None,
    show_lidar: bool = True,
    score: bool = True,
    extent: Tuple[float, float, float, float] = (-20.0, 60.0, -35.0, 35.0),
    title: Optional[str] = None,
    selected_interval: Optional[float] = None,
) -> str:
    """Write the BEV PNG of ``scene`` (a ``*.scene.npz`` path or a SceneRecord) to ``out``; returns ``out``.

    probabilities / vocabulary: pi over the N anchors and the (N, T, 3) vocabulary: the ``top_k`` most
    probable anchors are drawn, coloured by pi. chosen / rejected: a DPO pair (poses, Trajectory or anchor
    index). selected: the driven trajectory (a Trajectory, or poses with ``selected_interval`` [s]; default
    0.5 s for <= 10 poses, else 0.1 s). extent: (x_min, x_max, y_min, y_max) of the view [m], ego frame.
    """
    if isinstance(scene, str):
        from ..scenes.io import load_scene

        scene = load_scene(scene)
    m = scene.metric
    origin = np.asarray(m.ego.rear_axle, np.float64)
    vocab, probs = _checked_anchors(vocabulary, probabilities)
    pc = None
    if show_lidar and scene.scene is not None:
        nh = scene.scene.scene_metadata.num_history_frames
        lid = scene.scene.frames[nh - 1].lidar
        pc = getattr(lid, "lidar_pc", None) if lid is not None else None
    fig, axes = _figure(scene, 2 if pc is not None else 1)
    ax = axes[0]
    _draw_map(ax, m, origin)
    _draw_objects(ax, m, origin)
    ego = _draw_ego(ax)
    if vocab is not None:
        _draw_anchors(fig, ax, vocab, probs, top_k)
    lines = [
        ("human", as_poses(m.human_trajectory)),
        ("DPO chosen", as_poses(chosen, vocab)),
        ("DPO rejected", as_poses(rejected, vocab)),
        ("selected", as_poses(selected, vocab)),
    ]
    sub = _draw_trajectories(ax, m, lines, score, selected, selected_interval)
    ax.set_xlim(extent[3], extent[2])  # inverted: +y (left) on the left
    ax.set_ylim(extent[0], extent[1])
    ax.set_aspect("equal")
    ax.set_xlabel("y [m] (left +)")
    ax.set_ylabel("x [m] (forward)")
    ax.legend(loc="lower left", fontsize=7, framealpha=0.85)
    ax.set_title(title or f"{m.token}  [{m.family or 'scene'}]" + ("\n" + "\n".join(sub) if sub else ""), fontsize=9)
    if pc is not None:
        _draw_lidar(fig, axes[1], pc, extent, ego)
    return save_png(fig, out)


def _checked_anchors(vocabulary, probabilities) -> tuple:
    """``(vocabulary (N, T, 3) float64 or None, probabilities (N,) float64 or None)``, shapes checked."""
    vocab = np.asarray(vocabulary, np.float64) if vocabulary is not None else None
    if probabilities is not None and vocab is None:
        raise ValueError("probabilities need the vocabulary they refer to")
    if vocab is not None and (vocab.ndim != 3 or vocab.shape[-1] < 2):
        raise ValueError(f"vocabulary: expected (N, T, 3), got {vocab.shape}")
    probs = np.asarray(probabilities, np.float64) if probabilities is not None else None
    if probs is not None and (probs.ndim != 1 or len(probs) != len(vocab)):
        raise ValueError(f"probabilities: expected ({len(vocab)},), got {probs.shape}")
    return vocab, probs


def _figure(scene: Any, ncols: int) -> tuple:
    """``(figure, [BEV axes, LiDAR axes])``: ``ncols`` panels, under the front-camera strip when the scene has
    its three front cameras."""
    strip = (
        front_camera_strip(scene.scene.frames[scene.scene.scene_metadata.num_history_frames - 1])
        if scene.scene is not None
        else None
    )
    if strip is None:
        fig, _ = new_figure(7.5 * ncols, 8.0)
        fig.subplots_adjust(wspace=0.3)
        return fig, [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]
    fig, _ = new_figure(7.5 * ncols, 8.0 + 7.5 * ncols * strip.shape[0] / strip.shape[1] + 0.6)
    gs = fig.add_gridspec(
        2, ncols, height_ratios=[7.5 * ncols * strip.shape[0] / strip.shape[1], 8.0], hspace=0.12, wspace=0.3
    )
    axes = [fig.add_subplot(gs[1, i]) for i in range(ncols)]
    cx = fig.add_subplot(gs[0, :])
    cx.imshow(strip, interpolation="nearest")
    cx.set_axis_off()
    cx.set_title("cam_l0 | cam_f0 | cam_r0, current frame (t = 0)", fontsize=9)
    return fig, axes


def _draw_map(ax, m: Any, origin: np.ndarray) -> None:
    """The map polygons (one legend entry per layer) and the route centreline, ego frame."""
    from matplotlib.patches import Polygon as MplPolygon

    seen_layers = set()
    for layer, ring in zip(m.map.layers, m.map.exteriors):
        st = dict(_LAYER_STYLE.get(layer, _LAYER_STYLE["ROADBLOCK"]))
        u, v = _uv(_to_ego(ring, origin))
        label = layer.lower() if layer not in seen_layers else None
        seen_layers.add(layer)
        ax.add_patch(MplPolygon(np.stack([u, v], -1), closed=True, label=label, **st))
    if len(m.centerline):
        u, v = _uv(_to_ego(m.centerline, origin))
        ax.plot(u, v, color="#999999", lw=0.8, ls="-.", zorder=2, label="route centreline")


def _draw_objects(ax, m: Any, origin: np.ndarray) -> None:
    """Each tracked object's box and heading tick at its first observed step (faint when not at t = 0) and, when it
    moves more than 0.5 m, its observed track."""
    from matplotlib.patches import Polygon as MplPolygon

    seen_types = set()
    for i in range(len(m.objects.tokens)):
        steps = np.flatnonzero(m.objects.present[i])
        if not len(steps):
            continue
        typ = m.objects.types[i]
        col = _TYPE_COLOR.get(typ, "k")
        k0 = steps[0]
        p = m.objects.poses[i, k0]
        cxy = _to_ego(p[None, :2], origin)[0]
        h = p[2] - origin[2]
        L, W = m.objects.sizes[i, 0], m.objects.sizes[i, 1]
        corners = _box(cxy[0], cxy[1], h, L, W)
        u, v = _uv(corners)
        ax.add_patch(
            MplPolygon(
                np.stack([u, v], -1),
                closed=True,
                facecolor=col,
                alpha=0.35 if k0 == 0 else 0.12,
                edgecolor=col,
                lw=1.0,
                zorder=4,
                label=typ.lower() if typ not in seen_types else None,
            )
        )
        seen_types.add(typ)
        tip = cxy + 0.5 * L * np.array([np.cos(h), np.sin(h)])
        u, v = _uv(np.stack([cxy, tip]))
        ax.plot(u, v, color=col, lw=1.2, zorder=4.5)
        if len(steps) > 1 and np.ptp(m.objects.poses[i, steps, :2], axis=0).max() > 0.5:
            u, v = _uv(_to_ego(m.objects.poses[i, steps, :2], origin))
            ax.plot(u, v, color=col, lw=0.7, alpha=0.5, zorder=3.5)


def _draw_ego(ax) -> np.ndarray:
    """The ego's Pacifica box at the origin; returns its (4, 2) corners [m], ego frame."""
    from matplotlib.patches import Polygon as MplPolygon

    from ..common.vehicle import PACIFICA_LENGTH, PACIFICA_WIDTH, REAR_AXLE_TO_CENTER

    ego = _box(REAR_AXLE_TO_CENTER, 0.0, 0.0, PACIFICA_LENGTH, PACIFICA_WIDTH)
    u, v = _uv(ego)
    ax.add_patch(
        MplPolygon(
            np.stack([u, v], -1),
            closed=True,
            facecolor="#2ca02c",
            edgecolor="k",
            lw=1.0,
            alpha=0.8,
            zorder=6,
            label="ego",
        )
    )
    return ego


def _draw_anchors(fig, ax, vocab: np.ndarray, probs: Optional[np.ndarray], top_k: int) -> None:
    """The ``top_k`` most probable anchors coloured and widened by pi (with a colour bar), or without
    ``probs`` the first ``top_k`` anchors in grey."""
    import matplotlib

    k = len(vocab) if probs is None else min(int(top_k), len(vocab))
    order = np.argsort(-probs)[:k] if probs is not None else np.arange(min(int(top_k), len(vocab)))
    if probs is None:
        for j in order:
            u, v = _uv(vocab[j])
            ax.plot(u, v, color="#aaaaaa", lw=0.5, zorder=7)
        return
    vmax = float(probs[order].max()) or 1.0
    vmin = float(probs[order].min())
    norm = matplotlib.colors.Normalize(vmin=vmin if vmin < vmax else 0.0, vmax=vmax)
    cmap = matplotlib.colormaps["viridis"]
    for j in order[::-1]:
        u, v = _uv(vocab[j])
        ax.plot(u, v, color=cmap(norm(probs[j])), lw=0.6 + 2.0 * norm(probs[j]), alpha=0.9, zorder=7)
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, fraction=0.035, pad=0.02).set_label(f"π (top {k} of {len(vocab)} anchors)", fontsize=8)


_TRAJECTORY_STYLE = {
    "human": dict(color="#2ca02c", lw=2.2, marker="o", ms=3),
    "DPO chosen": dict(color="#1f77b4", lw=2.0, marker="^", ms=3),
    "DPO rejected": dict(color="#d62728", lw=2.0, ls="--", marker="x", ms=4),
    "selected": dict(color="#ff7f0e", lw=2.6, marker="s", ms=3),
}


def _draw_trajectories(ax, m, lines, score: bool, selected, selected_interval) -> List[str]:
    """The human, DPO chosen / rejected and selected trajectories (``(name, (T, 2 or 3) poses or None)``, ego
    frame); the human and selected ones scored into their labels when ``score``. Returns the sub-score lines of
    the title."""
    sub = []
    for name, poses in lines:
        if poses is None:
            continue
        u, v = _uv(np.concatenate([np.zeros((1, 2)), poses[:, :2]]))
        label = name
        if score and name in ("human", "selected") and poses.shape[1] == 3:
            try:
                from ..scoring import score_candidates

                interval = 0.5 if name == "human" else (selected_interval or _guess_interval(selected, poses))
                s = score_candidates(m, poses[None], interval)
                label += f" (PDMS {float(s.score[0]):.2f})"
                sub.append(
                    f"{name}: NC {s.nc[0]:.1f} DAC {s.dac[0]:.0f} EP {s.ep[0]:.2f} TTC {s.ttc[0]:.0f} C {s.c[0]:.0f}"
                )
            except Exception as e:  # a plot must not fail on scoring
                label += f" (unscored: {type(e).__name__})"
        ax.plot(u, v, zorder=8, label=label, **_TRAJECTORY_STYLE[name])
    return sub


def _draw_lidar(fig, lx, pc, extent, ego: np.ndarray) -> None:
    """The current frame's LiDAR points in view, from above, coloured by intensity, with the ego's outline."""
    from matplotlib.patches import Polygon as MplPolygon

    pts = np.asarray(pc)
    keep = (pts[0] >= extent[0]) & (pts[0] <= extent[1]) & (pts[1] >= extent[2]) & (pts[1] <= extent[3])
    pts = pts[:, keep]
    sc = lx.scatter(pts[1], pts[0], c=pts[3], s=0.6, cmap="viridis", vmin=0.0, vmax=0.8, linewidths=0, rasterized=True)
    fig.colorbar(sc, ax=lx, fraction=0.035, pad=0.02, label="intensity")
    u, v = _uv(ego)
    lx.add_patch(MplPolygon(np.stack([u, v], -1), closed=True, facecolor="none", edgecolor="#2ca02c", lw=1.2))
    lx.set_xlim(extent[3], extent[2])
    lx.set_ylim(extent[0], extent[1])
    lx.set_aspect("equal")
    lx.set_xlabel("y [m]")
    lx.set_title(f"LiDAR, current frame ({pts.shape[1]} of {np.asarray(pc).shape[1]} points in view)", fontsize=9)


def front_camera_strip(frame: Any) -> Optional[np.ndarray]:
    """(H, 3W, 3) uint8: a frame's cam_l0 | cam_f0 | cam_r0 images side by side (uncropped), or None if one is
    missing."""
    cams = getattr(frame, "cameras", None)
    imgs = [getattr(getattr(cams, n, None), "image", None) for n in ("cam_l0", "cam_f0", "cam_r0")]
    if any(i is None for i in imgs) or len({np.shape(i) for i in imgs}) != 1:
        return None
    return np.concatenate([np.asarray(i, np.uint8) for i in imgs], axis=1)


def plot_family_sensors(scenes_dir: str, out_dir: str, index: int = 0) -> Dict[str, str]:
    """One PNG per family of the suite in ``scenes_dir`` (``out_dir/sensors_<family>.png``): for the family's
    ``index``-th scene (manifest order), the cam_l0 | cam_f0 | cam_r0 images of the 4 history frames
    (t = -1.5, -1.0, -0.5, 0 s, top to bottom) and the LiDAR of t = 0 seen from above (ego frame, x forward =
    up, coloured by intensity; raised kerb points ringed). Returns {family: path}."""
    import json
    import os

    from ..scenes.io import MANIFEST_NAME, load_scene

    man_path = os.path.join(scenes_dir, MANIFEST_NAME)
    if not os.path.exists(man_path):
        raise FileNotFoundError(f"{scenes_dir}: no {MANIFEST_NAME} (generate a suite with 'drivedpo scenes generate')")
    with open(man_path) as fh:
        entries = json.load(fh)["scenes"]
    by_family: Dict[str, List[Dict[str, Any]]] = {}
    for e in entries:
        by_family.setdefault(e["family"], []).append(e)
    os.makedirs(out_dir, exist_ok=True)
    out = {}
    for fam, es in sorted(by_family.items()):
        e = es[min(index, len(es) - 1)]
        rec = load_scene(os.path.join(scenes_dir, e["file"]))
        frames = rec.scene.frames[: rec.scene.scene_metadata.num_history_frames]
        strips = [front_camera_strip(f) for f in frames]
        if any(s is None for s in strips):
            raise ValueError(f"{e['file']}: history frames without rendered cameras (regenerate the suite)")
        h, w = strips[0].shape[:2]
        fig, _ = new_figure(19.0, 4 * 14.0 * h / w + 1.0)
        gs = fig.add_gridspec(4, 2, width_ratios=[14.0, 5.0], wspace=0.05, hspace=0.08)
        for k, st in enumerate(strips):
            ax = fig.add_subplot(gs[k, 0])
            ax.imshow(st, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_ylabel(f"t = {(k - len(strips) + 1) * 0.5:+.1f} s", fontsize=9)
            if k == 0:
                ax.set_title(f"{fam}  {e['token']}  cam_l0 | cam_f0 | cam_r0 ({w // 3}x{h} each)", fontsize=10)
        lx = fig.add_subplot(gs[:, 1])
        pc = np.asarray(frames[-1].lidar.lidar_pc)
        keep = (pc[0] > -20) & (pc[0] < 50) & (np.abs(pc[1]) < 25)
        p = pc[:, keep]
        sc = lx.scatter(p[1], p[0], c=p[3], s=1.2, cmap="viridis", vmin=0.0, vmax=0.8, linewidths=0, rasterized=True)
        kerb = np.abs(p[2] - 0.15) < 1e-3
        lx.scatter(
            p[1, kerb],
            p[0, kerb],
            s=6,
            facecolors="none",
            edgecolors="#ff7f0e",
            linewidths=0.5,
            label="kerb (z = 0.15 m)",
        )
        lx.set_xlim(25, -25)
        lx.set_ylim(-20, 50)
        lx.set_aspect("equal")
        lx.set_xlabel("y [m] (left +)")
        lx.set_ylabel("x [m] (forward)")
        lx.legend(loc="lower left", fontsize=7)
        lx.set_title("LiDAR t = 0, colour = intensity", fontsize=9)
        fig.colorbar(sc, ax=lx, fraction=0.04, pad=0.02)
        out[fam] = save_png(fig, os.path.join(out_dir, f"sensors_{fam}.png"))
    return out


def _guess_interval(selected: Any, poses: np.ndarray) -> float:
    samp = getattr(selected, "trajectory_sampling", None)
    if samp is not None:
        return float(samp.interval_length)
    return 0.5 if len(poses) <= 10 else 0.1

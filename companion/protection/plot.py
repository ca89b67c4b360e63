"""The paper's Fig. 4 for a head-on encounter: tracks with and without self-protection."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from companion.errors import SelfProtectError
from companion.protection.config import ProtectionConfig
from companion.protection.sim import Track, fly_closed_loop

# The default head-on encounter (NED, metres and m/s): the robot flies north at 10 m altitude,
# the obstacle comes south at it from 40 m, slightly offset so the encounter is not degenerate.
ROBOT_START_NED_M = (0.0, 0.0, -10.0)
ROBOT_V_NED_M_S = (5.0, 0.0, 0.0)
OBSTACLE_START_NED_M = (40.0, 0.3, -10.4)
OBSTACLE_V_NED_M_S = (-3.0, 0.0, 0.0)
OBSTACLE_RADIUS_M = 0.5
DURATION_S = 9.0


def head_on_tracks(config: ProtectionConfig) -> tuple[Track, Track]:
    """(without, with) self-protection, decided every 50 ms with the bounded acceleration."""
    runs = []
    for protect in (False, True):
        runs.append(
            fly_closed_loop(
                ROBOT_START_NED_M,
                ROBOT_V_NED_M_S,
                [OBSTACLE_START_NED_M],
                [OBSTACLE_V_NED_M_S],
                OBSTACLE_RADIUS_M,
                config,
                DURATION_S,
                protect=protect,
            )
        )
    return runs[0], runs[1]


def png_path(path: str | Path) -> Path:
    """The file matplotlib's ``savefig`` writes for ``path``: a name without an extension gets
    ``.png`` (``/tmp`` is written as ``/tmp.png``), so that is the name to print."""
    text = str(path)
    return Path(text if os.path.splitext(text)[1] else f"{text}.png")


def draw_fig4(path: str | Path, config: ProtectionConfig | None = None) -> tuple[float, float]:
    """Write the PNG; returns the smallest robot-obstacle distance (m) without and with."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = config if config is not None else ProtectionConfig()
    without, with_ = head_on_tracks(cfg)
    contact = OBSTACLE_RADIUS_M + cfg.robot_radius_m
    safety = contact + cfg.margin_m
    fig = plt.figure(figsize=(13, 9.5))
    panels = [
        (without, "(a) without self-protection", 18, -25),
        (without, "(b) without, seen from above", 90, -90),
        (with_, "(c) with self-protection", 18, -25),
        (with_, "(d) with, seen from above", 90, -90),
    ]
    every = 4  # one sphere per 0.2 s, as the paper's strings of spheres
    for i, (tr, title, elev, azim) in enumerate(panels):
        ax = fig.add_subplot(2, 3, (1, 2, 4, 5)[i], projection="3d")
        r = tr.robot_ned_m[::every]
        o = tr.obstacles_ned_m[::every, 0]
        # east, north, up so the picture reads like a map
        ax.scatter(r[:, 1], r[:, 0], -r[:, 2], s=12, c="tab:blue", depthshade=False, label="robot")
        ax.scatter(
            o[:, 1],
            o[:, 0],
            -o[:, 2],
            s=90,
            c="tab:red",
            alpha=0.55,
            depthshade=False,
            label="obstacle",
        )
        hot = tr.threat[::every]
        if hot.any():
            ax.scatter(
                r[hot, 1],
                r[hot, 0],
                -r[hot, 2],
                s=22,
                facecolors="none",
                edgecolors="k",
                linewidths=0.8,
                label="avoiding",
            )
        ax.set_title(f"{title}\nclosest {tr.min_distance_m[0]:.2f} m", fontsize=10)
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_zlabel("" if elev == 90 else "up (m)")
        if elev == 90:
            ax.set_zticks([])
        ax.set_xlim(-3, 3)
        ax.set_ylim(-2, 42)
        ax.set_zlim(6, 14)
        ax.view_init(elev=elev, azim=azim)
        if i == 2:
            ax.legend(loc="upper left", fontsize=8)
    for row, (tr, name) in enumerate(((without, "without"), (with_, "with"))):
        ax2 = fig.add_subplot(2, 3, 3 + 3 * row)
        dist = np.linalg.norm(tr.obstacles_ned_m[:, 0] - tr.robot_ned_m, axis=1)
        ax2.plot(tr.time_s, dist, c="tab:blue", label=f"distance, {name}")
        ax2.axhline(contact, c="tab:red", ls="--", lw=1, label=f"contact {contact:.1f} m")
        ax2.axhline(safety, c="tab:orange", ls=":", lw=1, label=f"safety {safety:.1f} m")
        ax2.set_ylim(0, 12)
        ax2.set_xlabel("time (s)")
        ax2.set_ylabel("robot-obstacle distance (m)")
        ax2.set_title(f"({'ef'[row]}) distance {name} self-protection", fontsize=10)
        ax2.legend(fontsize=8)
        ax2.grid(alpha=0.3)
    fig.suptitle(
        "Fig. 4 reproduced: head-on encounter, robot 5 m/s north, obstacle 3 m/s south\n"
        f"(mode {cfg.mode}, accel ≤ {cfg.accel_max_m_s2:g} m/s², decided every 50 ms; "
        "after the danger the robot keeps its new course)",
        fontsize=12,
    )
    fig.tight_layout()
    out = png_path(path)
    try:
        fig.savefig(out, dpi=110)
    except OSError as exc:
        raise SelfProtectError(f"cannot write the plot to {out}: {exc.strerror}") from exc
    except ValueError as exc:  # an extension matplotlib has no writer for
        raise SelfProtectError(f"cannot write the plot to {out}: {exc}") from exc
    finally:
        plt.close(fig)
    return float(without.min_distance_m[0]), float(with_.min_distance_m[0])

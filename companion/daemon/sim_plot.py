"""The paper's Fig. 4 view of a simulated flight: robot and obstacle tracks in 3D, with and
without self-protection (matplotlib, Agg backend, PNG)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from companion.daemon.sim_summary import SimOutcome
from companion.errors import RecordingError
from companion.protection.plot import png_path


def _path(samples: list[dict[str, Any]], key: str) -> np.ndarray:
    pts = [s[key] for s in samples if s.get(key) is not None and None not in s[key]]
    return np.asarray(pts, dtype=np.float64).reshape(-1, 3)


def plot_outcomes(outcomes: list[SimOutcome], path: str | Path, *, title: str = "") -> Path:
    """Draw every outcome's vehicle track and the obstacles' tracks; returns the PNG path.

    Axes are north, east and up (NED's down flipped) in metres, as the paper's figure.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not outcomes:
        raise RecordingError("nothing to plot: no flight outcome")
    fig = plt.figure(figsize=(15, 6))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax2 = fig.add_subplot(1, 3, 2)
    axs = fig.add_subplot(1, 3, 3)
    colours = {True: "tab:blue", False: "tab:red"}
    drawn_obstacles = False
    for o in outcomes:
        truth = o.truth
        veh = _path(truth.get("vehicle_path", []), "position_ned_m")
        label = f"robot, self-protection {'on' if o.protect else 'off'}"
        sep = o.min_separation_m
        if sep is not None:
            label += f" (min sep {sep:.2f} m{', COLLISION' if o.collision else ''})"
        style = "-" if o.protect else "--"
        c = colours[o.protect]
        if veh.size:
            ax3.plot(veh[:, 0], veh[:, 1], -veh[:, 2], style, color=c, lw=2, label=label)
            ax2.plot(veh[:, 1], veh[:, 0], style, color=c, lw=2, label=label)
            axs.plot(veh[:, 0], -veh[:, 2], style, color=c, lw=2, label=label)
            ax3.scatter(*veh[0, :2], -veh[0, 2], color=c, marker="o", s=25)
        if not drawn_obstacles:
            drawn_obstacles = True
            for name, samples in truth.get("obstacle_paths", {}).items():
                obs = _path(samples, "center_ned_m")
                if not obs.size:
                    continue
                # On top (zorder): a head-on ball flies along the unprotected robot's line, and
                # drawn below it, its track was hidden in both 2D views.
                style_obs: dict[str, Any] = {"color": "0.15", "lw": 1.5, "zorder": 4}
                label_obs = f"obstacle {name}"
                ax3.plot(obs[:, 0], obs[:, 1], -obs[:, 2], ":", label=label_obs, **style_obs)
                ax2.plot(obs[:, 1], obs[:, 0], ":", label=label_obs, **style_obs)
                axs.plot(obs[:, 0], -obs[:, 2], ":", label=label_obs, **style_obs)
                ax3.scatter(*obs[0, :2], -obs[0, 2], color="0.15", marker="s", s=20)
        t_min = truth.get("min_separation_time_s")
        if t_min is not None and veh.size:
            ts = np.array([s["t"] for s in truth.get("vehicle_path", [])], dtype=float)
            k = int(np.argmin(np.abs(ts - float(t_min)))) if ts.size else 0
            ax3.scatter(veh[k, 0], veh[k, 1], -veh[k, 2], color=c, marker="x", s=60)
            ax2.scatter(veh[k, 1], veh[k, 0], color=c, marker="x", s=60)
            axs.scatter(veh[k, 0], -veh[k, 2], color=c, marker="x", s=60)
            # Where the nearest obstacle was at that instant (an open circle of the flight's
            # colour): the "x" alone does not show what it passed.
            near = truth.get("obstacle_paths", {}).get(truth.get("min_separation_obstacle"), [])
            if near:
                ot = np.array([s["t"] for s in near], dtype=float)
                q = near[int(np.argmin(np.abs(ot - float(t_min))))]["center_ned_m"]
                ring: dict[str, Any] = {"facecolors": "none", "edgecolors": c, "s": 80, "zorder": 5}
                ax3.scatter(q[0], q[1], -q[2], marker="o", **ring)
                ax2.scatter(q[1], q[0], marker="o", **ring)
                axs.scatter(
                    q[0],
                    -q[2],
                    marker="o",
                    label=f"{truth.get('min_separation_obstacle')}"
                    f" at the closest approach ({'on' if o.protect else 'off'})",
                    **ring,
                )
    ax3.set_xlabel("north [m]")
    ax3.set_ylabel("east [m]")
    ax3.set_zlabel("up [m]")
    ax3.set_title("tracks in 3D (x: closest approach)")
    ax2.set_xlabel("east [m]")
    ax2.set_ylabel("north [m]")
    ax2.set_title("seen from above")
    ax2.grid(True, alpha=0.3)
    axs.set_xlabel("north [m]")
    axs.set_ylabel("up [m]")
    axs.set_title("seen from the side")
    axs.grid(True, alpha=0.3)
    axs.legend(loc="best", fontsize=8)
    first = outcomes[0]
    fig.suptitle(title or f"{first.scenario} ({first.autopilot}): self-protection on and off")
    fig.tight_layout()
    # tight_layout does not see the 3D axes' z label, which then ran into the top view's
    # "north [m]": more room between the panels.
    fig.subplots_adjust(wspace=0.32)
    return save_figure(plt, fig, Path(path))


def save_figure(plt: Any, fig: Any, path: Path) -> Path:
    """Write ``fig`` (a pyplot figure) to ``path`` and close it; returns the file written
    (:func:`~companion.protection.plot.png_path`). An unwritable path is a RecordingError
    naming it, not a traceback."""
    out = png_path(path)
    try:
        fig.savefig(out, dpi=110)
    except OSError as exc:
        raise RecordingError(f"cannot write the plot {out}: {exc.strerror or exc}") from exc
    except ValueError as exc:  # an extension matplotlib has no writer for
        raise RecordingError(f"cannot write the plot {out}: {exc}") from exc
    finally:
        plt.close(fig)
    return out

"""Figures like the paper's, drawn from a flight log (never inside the maths):
top view (Figs. 11, 15, 17), side view (Figs. 12, 16, 18), and heading /
vertical-rate reference vs actual with airspeed (Fig. 14)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rectangle(box: dict[str, Any]) -> np.ndarray:
    (e, n), (length, width), yaw = box["center"], box["size"], math.radians(box["yaw_deg"])
    ring = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * 0.5 * np.array([length, width])
    c, s = math.cos(yaw), math.sin(yaw)
    return np.column_stack((e + c * ring[:, 0] - s * ring[:, 1], n + s * ring[:, 0] + c * ring[:, 1]))


def draw_figures(columns: dict[str, np.ndarray], true_boxes: list[dict[str, Any]], goals: list[list[float]],
                 out_dir: str | Path, title: str = "") -> list[Path]:
    plt = _pyplot()
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        from panelnav.errors import UserError

        raise UserError(f"cannot write figures to {out}: {exc.strerror}") from None
    paths = []
    e, n, u = columns["east_m"], columns["north_m"], columns["up_m"]

    fig, ax = plt.subplots(figsize=(6, 7))
    for box in true_boxes:
        xy = _rectangle(box)
        ax.fill(xy[:, 0], xy[:, 1], color="0.75", edgecolor="0.3")
        ax.annotate(f"{box['height']:.0f} m", xy.mean(axis=0)[:2], ha="center", fontsize=7)
    ax.plot(e, n, "r-", lw=1.2, label="UAV path")
    ax.plot(e[0], n[0], "ko", label="start")
    for g in goals:
        ax.plot(g[0], g[1], "k*", ms=10, label="goal")
    ax.set(xlabel="East [m]", ylabel="North [m]", title=f"{title} top view", aspect="equal")
    ax.legend(loc="best", fontsize=8)
    paths.append(out / "top.png")
    fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4))
    for box in true_boxes:
        xy = _rectangle(box)
        ax.fill_between([xy[:, 1].min(), xy[:, 1].max()], 0, box["height"], color="0.8", edgecolor="0.4")
    ax.plot(n, u, "r-", lw=1.2, label="UAV altitude")
    for g in goals:
        ax.plot(g[1], g[2], "k*", ms=10)
    ax.set(xlabel="North [m]", ylabel="Up [m]", title=f"{title} side view", ylim=(0, max(u.max() * 1.3, 100)))
    paths.append(out / "side.png")
    fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    t = columns["t_s"]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    axes[0].plot(t, columns["airspeed_mps"], "r-", lw=1)
    axes[0].set(ylabel="airspeed [m/s]")
    axes[1].plot(t, columns["ref_heading_deg"], "k--", lw=1, label="reference")
    axes[1].plot(t, columns["heading_deg"], "r-", lw=1, label="actual")
    axes[1].set(ylabel="heading [deg]")
    axes[1].legend(fontsize=8)
    axes[2].plot(t, columns["ref_vrate_mps"], "k--", lw=1)
    axes[2].plot(t, columns["vrate_mps"], "r-", lw=1)
    axes[2].set(ylabel="vertical rate [m/s]", xlabel="time [s]")
    fig.suptitle(f"{title} references vs actual")
    paths.append(out / "references.png")
    fig.savefig(paths[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)
    return paths

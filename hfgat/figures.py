"""Figures (PNG) written beside the JSON results."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def trajectory_figure(npz: Path, res: dict, out: Path) -> None:
    """Top view of every UAV's path: start (circle), goal (cross), collisions (red)."""
    if not Path(npz).exists():
        return
    plt = pyplot()
    d = np.load(npz)
    pos = d["positions"]
    fig, ax = plt.subplots(figsize=(7, 7))
    for b in d["boxes"]:
        ax.add_patch(plt.Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], color="0.8", zorder=0))
    collided = {u["id"] for u in res["uavs"] if u["collided"]}
    for i in range(pos.shape[1]):
        ax.plot(pos[:, i, 0], pos[:, i, 1], lw=0.8, color="tab:red" if i in collided else "tab:blue", alpha=0.8)
    ax.scatter(d["starts"][:, 0], d["starts"][:, 1], s=10, facecolors="none", edgecolors="k", label="start")
    ax.scatter(d["goals"][:, 0], d["goals"][:, 1], s=12, marker="x", c="k", label="goal")
    for e in res["collision"]["events"]:
        tick = min(int(round(e["t"] / float(d["dt_decision"]))), len(pos) - 1)
        p = pos[tick, e["uav"]]
        ax.scatter([p[0]], [p[1]], s=40, marker="*", c="red")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{res['scenario']}, {res['n_uavs']} UAVs: collision rate {res['collision_rate']:.3f}, "
                 f"success {res['success_rate']:.3f}")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def federated_figure(res: dict, out: Path) -> None:
    """Model accuracy (balanced accuracy of the layer-1 risk at 0.8, per 10 s) and each
    region's threat score over time."""
    fl = res.get("federated")
    if not fl:
        return
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    acc = (res.get("risk_accuracy") or {}).get("over_time") or []
    if acc:
        ax[0].plot([a["t"] for a in acc], [a["balanced_accuracy"] for a in acc], "o-", label="balanced accuracy")
        ax[0].plot([a["t"] for a in acc], [a["auc"] for a in acc], "s--", label="AUC")
    ax[0].set(xlabel="simulated time (s)", ylabel="layer-1 risk vs ground truth", title="model accuracy over time",
              ylim=(0, 1.02))
    ax[0].legend(fontsize=8)
    for r in fl["regions"]:
        th = r["threat"]
        ax[1].plot([x["t"] for x in th], [x["theta"] for x in th], label=f"region {r['region']}")
    ax[1].set(xlabel="wall time of the server (s)", ylabel="threat score (eq. 4)", title="threat over time", ylim=(0, 1))
    ax[1].legend(fontsize=8)
    fig.suptitle(f"{fl['aggregation']}, dp {fl['dp']}, {len(fl['byzantine_uavs'])} Byzantine ({fl['attack']})", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)

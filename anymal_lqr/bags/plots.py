"""The inspector's figures of a recorded run, after the paper's (Xin et al., RA-L 2021) Figs. 4, 5, 7, 8 and 9.

Each ``fig*`` function draws one PNG from a ``BagRun`` and returns its path; ``plot_all`` writes the five.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from anymal_lqr.bags.data import BagRun, touchdowns
from anymal_lqr.model import LEGS

LEG_COLORS = ("C0", "C1", "C2", "C3")
STATE_LABELS = ("x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz", "wx", "wy", "wz")
FORCE_LABELS = (
    "base x",
    "base y",
    "base z",
    "base wx",
    "base wy",
    "base wz",
    *(f"{leg.name} {j}" for leg in LEGS for j in ("HAA", "HFE", "KFE")),
)
PUSH_WINDOW_S = 0.1
"""Shaded span after each push: the emulator's default push_duration_s."""


def _plt():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3, "font.family": "serif"})
    return plt


def _save(fig, path: Path) -> Path:  # type: ignore[no-untyped-def]
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def fig4_velocity_tracking(run: BagRun, path: Path) -> Path:
    """Fig. 4: velocity command against the measured base velocity (heading frame), vx, vy and yaw rate."""
    plt = _plt()
    t = run.states.time_s
    measured = run.states.heading_velocity()
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for k, (ax, label) in enumerate(
        zip(axes, ("$v_x$ [m/s]", "$v_y$ [m/s]", "yaw rate [rad/s]"), strict=True)
    ):
        ax.plot(t, measured[:, k], "k", lw=0.8, label="measured (/odom)")
        if len(run.command_time_s):
            ax.plot(run.command_time_s, run.command[:, k], "C3--", lw=1.5, label="command used by the MPC")
        if len(run.cmd_vel_time_s):
            ax.step(run.cmd_vel_time_s, run.cmd_vel[:, k], "C0:", where="post", lw=1, label="/cmd_vel")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7, loc="lower right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Velocity tracking (cf. paper Fig. 4)")
    return _save(fig, path)


def fig5_top_view(run: BagRun, path: Path) -> Path:
    """Fig. 5: top view of footholds (Eq. 10), current and planned ZMPs (Eqs. 5-9) and swing trajectories."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 5))
    base = run.states.base_position_world
    ax.plot(base[:, 0], base[:, 1], "k", lw=1, label="base")
    if len(run.current_zmp_world):
        ax.plot(
            run.current_zmp_world[:, 0],
            run.current_zmp_world[:, 1],
            ".",
            color="0.5",
            ms=1.5,
            label="current ZMP $p_0$",
        )
    # The plan of the first cycle of each step (every touchdown), so the figure stays readable.
    plans_drawn = False
    if len(run.zmp_time_s):
        starts = {round(t * 1e9) for _, t, _ in touchdowns(run)}
        for t, plan in zip(run.zmp_time_s, run.zmp_plans_world, strict=True):
            if round(t * 1e9) in starts and len(plan):
                ax.plot(
                    plan[:, 0],
                    plan[:, 1],
                    "x-",
                    color="C4",
                    ms=4,
                    lw=0.5,
                    label=None if plans_drawn else "planned ZMPs $p_1..p_N$ (at touchdown)",
                )
                plans_drawn = True
    for leg in LEGS:
        sel = run.swing_leg == int(leg)
        if np.any(sel):
            pts = run.swing_position_world[sel]
            ax.plot(pts[:, 0], pts[:, 1], ".", ms=0.8, color=LEG_COLORS[leg], alpha=0.6)
        holds = np.array([p for k, _, p in touchdowns(run) if k == int(leg)]).reshape(-1, 3)
        ax.plot(
            holds[:, 0],
            holds[:, 1],
            "o",
            mfc="none",
            color=LEG_COLORS[leg],
            ms=6,
            label=f"{leg.name} footholds (dots: swing)",
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (odom) [m]")
    ax.set_ylabel("y (odom) [m]")
    ax.legend(fontsize=7, loc="upper left", ncol=2)
    ax.set_title("Footholds, ZMPs and swing trajectories, top view (cf. paper Fig. 5)")
    return _save(fig, path)


def fig7_push_response(run: BagRun, path: Path) -> Path:
    """Fig. 7: base state during pushes: heading-frame velocity, roll/pitch/yaw and height, pushes shaded."""
    plt = _plt()
    s = run.states
    t = s.time_s
    vel = s.heading_velocity()
    rpy = s.rpy()
    fig, axes = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for k, name in enumerate(("$v_x$", "$v_y$", "yaw rate")):
        axes[0].plot(t, vel[:, k], lw=0.8, label=name)
    axes[0].set_ylabel("velocity [m/s], [rad/s]")
    for k, name in enumerate(("roll", "pitch", "yaw")):
        axes[1].plot(t, rpy[:, k], lw=0.8, label=name)
    axes[1].set_ylabel("orientation [rad]")
    axes[2].plot(t, s.base_position_world[:, 2], "k", lw=0.8, label="base height")
    axes[2].set_ylabel("z [m]")
    for ax in axes:
        for tp in run.push_time_s:
            ax.axvspan(tp, tp + PUSH_WINDOW_S, color="C3", alpha=0.25)
        ax.legend(fontsize=7, loc="upper right", ncol=3)
    for tp, force in zip(run.push_time_s, run.push_force_world_n, strict=True):
        low, high = axes[0].get_ylim()
        axes[0].annotate(
            f"push {np.linalg.norm(force):.0f} N ",
            (tp, low + 0.9 * (high - low)),
            fontsize=7,
            color="C3",
            va="top",
            ha="right",
        )
    axes[-1].set_xlabel("time [s]")
    pushes = len(run.push_time_s)
    fig.suptitle(
        f"Base state during pushes (cf. paper Fig. 7): {pushes} push(es) on /emulator/push"
        if pushes
        else "Base state (cf. paper Fig. 7): no push on /emulator/push in this bag"
    )
    return _save(fig, path)


def fig8_gain_heatmap(run: BagRun, path: Path) -> Path:
    """Fig. 8: the LQR gain K (18x12, Eq. 23) of the last /controller/lqr_gain message."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 7))
    if run.last_gain is None:
        ax.set_axis_off()
        ax.text(0.5, 0.5, "no /controller/lqr_gain in this bag", ha="center")
    else:
        limit = float(np.abs(run.last_gain).max()) or 1.0
        image = ax.imshow(run.last_gain, cmap="RdBu_r", vmin=-limit, vmax=limit, aspect="auto")
        fig.colorbar(image, ax=ax, label="gain")
        ax.set_xticks(range(12), STATE_LABELS, rotation=90)
        ax.set_yticks(range(18), FORCE_LABELS)
        ax.grid(False)
        ax.set_xlabel("base state error")
        ax.set_ylabel("generalized force")
        ax.set_title(f"LQR gain K at t = {run.gain_time_s[-1]:.3f} s (cf. paper Fig. 8)")
    return _save(fig, path)


def fig9_contact_forces(run: BagRun, path: Path) -> Path:
    """Fig. 9: planned stance forces against the friction cones: |f_t| against mu f_n per leg, and f_n."""
    plt = _plt()
    fig, axes = plt.subplots(4, 1, figsize=(7, 8), sharex=True)
    mu = run.friction_coefficient
    f = run.contact_forces_world_n
    t = run.force_time_s
    worst = 0.0
    for leg, ax in zip(LEGS, axes, strict=True):
        if len(t):
            tangential = np.linalg.norm(f[:, leg, :2], axis=1)
            normal = f[:, leg, 2]
            ax.plot(t, normal, color="0.6", lw=0.8, label="$f_n$")
            ax.plot(t, mu * normal, "C3--", lw=1.0, label=r"cone $\mu f_n$")
            ax.plot(t, tangential, color=LEG_COLORS[leg], lw=0.8, label=r"$|f_t|$")
            with np.errstate(invalid="ignore", divide="ignore"):
                ratio = tangential / (mu * normal)
            if np.any(np.isfinite(ratio)):
                worst = max(worst, float(np.nanmax(ratio)))
        ax.set_ylabel(f"{leg.name} [N]")
        ax.legend(fontsize=7, loc="upper right", ncol=3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(
        f"Planned contact forces and friction cones (cf. paper Fig. 9)\n"
        f"mu = {mu:.2f}, max |f_t| / (mu f_n) = {worst:.3f}"
    )
    return _save(fig, path)


@dataclass(frozen=True)
class Figures:
    velocity_tracking: Path
    top_view: Path
    push_response: Path
    gain_heatmap: Path
    contact_forces: Path

    def paths(self) -> list[Path]:
        return [
            self.velocity_tracking,
            self.top_view,
            self.push_response,
            self.gain_heatmap,
            self.contact_forces,
        ]


def plot_all(run: BagRun, out_dir: str | Path) -> Figures:
    out = Path(out_dir)
    return Figures(
        velocity_tracking=fig4_velocity_tracking(run, out / "fig4_velocity_tracking.png"),
        top_view=fig5_top_view(run, out / "fig5_top_view.png"),
        push_response=fig7_push_response(run, out / "fig7_push_response.png"),
        gain_heatmap=fig8_gain_heatmap(run, out / "fig8_gain_heatmap.png"),
        contact_forces=fig9_contact_forces(run, out / "fig9_contact_forces.png"),
    )

"""Plan figure with the paper's four panels (its Fig. 5): path with soil and orientation, m_p and Φ, v_b and u_l, ω_b and u_r."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .variables import PlanInput, PlanState


def plot_plan(plan, path: str | Path) -> None:
    """Write the four-panel PNG of ``plan`` (a :class:`~wlctl.planning.planner.Plan`) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, x, u, profile = plan.t, plan.x, plan.u, plan.scenario.profile
    x_b, z_b, tilt = x[:, PlanState.X_B], x[:, PlanState.Z_B], x[:, PlanState.TILT]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), dpi=120)
    ax = axes[0, 0]
    xs = np.linspace(min(0.0, x_b.min()) - 0.05, x_b.max() + 0.15, 100)
    ax.fill_between(xs, profile.height(xs), min(0.0, z_b.min()) - 0.05, color="#e8d9b5", label="pile")
    ax.plot(x_b, z_b, "k.-", lw=1.5, ms=3, label="tip path")
    for k in range(0, len(t), 5):  # orientation markers: the bucket floor direction T at the tilt Φ
        ax.plot([x_b[k], x_b[k] - 0.06 * np.cos(tilt[k])], [z_b[k], z_b[k] - 0.06 * np.sin(tilt[k])], "r-", lw=1.5)
    ax.set(xlabel="x_b [m]", ylabel="z_b [m]", title="(a) tip path, soil profile, bucket orientation", aspect="equal")
    ax.legend(loc="upper left", fontsize=8)
    for ax, (left, right, left_label, right_label, title) in zip(
        (axes[0, 1], axes[1, 0], axes[1, 1]),
        ((x[:, PlanState.M_P], tilt, "m_p [kg]", "Φ [rad]", "(b) payload and tilt"),
         (x[:, PlanState.V_B], u[:, PlanInput.U_L], "v_b [m/s]", "u_l [m/s²]", "(c) tip speed and its input"),
         (x[:, PlanState.OMEGA_B], u[:, PlanInput.U_R], "ω_b [rad/s]", "u_r [rad/s²]",
          "(d) angular speed and its input")),
    ):
        ax.plot(t, left, "b-", lw=1.8)
        ax.set(xlabel="t [s]", title=title)
        ax.set_ylabel(left_label, color="b")
        twin = ax.twinx()
        if len(right) == len(t):
            twin.plot(t, right, "r-", lw=1.5)
        else:
            twin.step(t[:-1], right, "r-", where="post", lw=1.5)
        twin.set_ylabel(right_label, color="r")
        ax.grid(alpha=0.3)
    status = "optimal" if plan.success else "FALLBACK"
    fig.suptitle(f"{status} plan ({plan.solver}): {plan.energy.energy_J:.0f} J, {plan.energy.payload_kg:.1f} kg, "
                 f"{plan.energy.energy_per_kg:.2f} J/kg, solve {1e3 * plan.solve_time_s:.1f} ms")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

"""Plots for `legnet budget --plot` and `legnet timing --plot` (matplotlib, no display needed)."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

_COLOURS = {"sync": "#4c72b0", "slot": "#55a868", "mgmt": "#c44e52"}


def _timeline(ax, budget: dict, y: float = 0.0, height: float = 0.6) -> None:
    period_us = budget["period_ns"] / 1e3
    for f in budget["frames"]:
        kind = "slot" if f["name"].startswith("slot") else f["name"]
        start, end = f["start_ns"] / 1e3, f["end_ns"] / 1e3
        ax.broken_barh([(start, end - start)], (y, height), color=_COLOURS[kind], edgecolor="black", linewidth=0.5)
        ax.text((start + end) / 2, y + height / 2, f["name"].replace("slot ", "S"), ha="center", va="center", fontsize=7, color="white")
        g = f["guard_after_ns"] / 1e3
        ax.broken_barh([(end, g)], (y, height), color="#dddddd", edgecolor="none")
    used = budget["used_ns"] / 1e3
    ax.broken_barh([(used, period_us - used)], (y, height), color="#fff3b0", edgecolor="#c9a400", hatch="//")
    ax.text((used + period_us) / 2, y + height / 2, f"slack {100 * budget['slack_fraction']:.1f} %", ha="center", va="center", fontsize=8)
    ax.axvline(budget["latch_offset_ns"] / 1e3, color="black", linestyle=":", linewidth=1)


def budget_plot(budget: dict, path: str) -> None:
    p = budget["params"]
    fig, ax = plt.subplots(figsize=(11, 2.6))
    _timeline(ax, budget)
    for s in budget["per_slave"]:
        lo, hi = (x / 1e3 for x in s["window_ns"])
        ax.plot([lo, hi], [-0.15, -0.15], color="black", linewidth=2)
    ax.set_xlim(0, budget["period_ns"] / 1e3)
    ax.set_ylim(-0.4, 0.9)
    ax.set_yticks([])
    ax.set_xlabel("time from cycle start T_k (us)   (dotted: sampling instant; black bars: reply acceptance windows; grey: guards)")
    ax.set_title(f"LegNet cycle: {p['n_slaves']} slaves at {p['cycle_hz']:g} Hz, {p['baud']} baud, {p['sample_bits']}-bit "
                 f"- {budget['verdict'].upper()}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


MAX_SCATTER = 20_000  # distinct frame starts drawn per slot (evenly decimated beyond: the histograms count every frame)


def _values_and_weights(v):
    """(values, weights or None) of a sequence of values or a Counter of them (value -> how many)."""
    import numpy as np

    if isinstance(v, dict):
        keys = sorted(v)
        return np.array(keys, dtype=float), np.array([v[k] for k in keys], dtype=float)
    return np.asarray(v, dtype=float), None


def timing_plot(timing: dict, budget: dict, measured: dict, lateness_ns, path: str) -> None:
    """Top: the budgeted timeline with the measured frame starts over it; bottom: histograms. ``measured``: per slot
    the frame starts from their sync (ns): a sequence, or a Counter of them (value -> frames: StreamingTiming.starts,
    so memory grows with the spread of the values, not with the file); ``lateness_ns``: every cycle's lateness, or a
    Counter of them (StreamingTiming.lateness)."""
    import numpy as np

    fig = plt.figure(figsize=(11, 7))
    ax = fig.add_subplot(2, 1, 1)
    _timeline(ax, budget, y=0.0)
    rows = sorted(measured)
    for i, key in enumerate(rows):
        xs = _values_and_weights(measured[key])[0] / 1e3
        xs = xs[::-(-xs.size // MAX_SCATTER)] if xs.size > MAX_SCATTER else xs
        ax.scatter(xs, np.full(xs.size, 1.0 + 0.12 * i), s=4, alpha=0.3, label=key)
    ax.set_xlim(0, budget["period_ns"] / 1e3)
    ax.set_yticks([])
    ax.set_xlabel("time from the cycle's sync start (us): budget (bars) and measured frame starts (dots)")
    ax.set_title(f"measured against budget: {timing['violation_count']} violations - {timing['verdict'].upper()}", fontsize=10)
    ax2 = fig.add_subplot(2, 2, 3)
    values, weights = _values_and_weights(lateness_ns)
    values = values / 1e3
    if not values.size:
        values, weights = np.zeros(1), None
    ax2.hist(values, bins=60, weights=weights, log=True, color="#4c72b0")
    ax2.set_xlabel("cycle-start lateness (us)")
    ax2.set_ylabel("cycles")
    ax3 = fig.add_subplot(2, 2, 4)
    for key in rows:
        w, weights = _values_and_weights(measured[key])
        if w.size:
            ax3.hist((w - w.min()) / 1e3, bins=40, weights=weights, histtype="step", label=key)
    ax3.set_xlabel("reply start spread within its slot (us)")
    ax3.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sysid_plot(data, results: dict, path: str, mu: float = 0.5) -> None:
    """Seed Figure 4 for each leg on the bench: the toe positions (all samples, and the physically relevant ones), l and
    delta against strain with the chosen fit."""
    import numpy as np

    from host.sysid import physically_relevant

    legs = sorted(results)
    fig, axes = plt.subplots(len(legs), 3, figsize=(13, 3.2 * len(legs)), squeeze=False)
    for row, leg in enumerate(legs):
        d = data.for_leg(leg)
        keep = physically_relevant(d.force_normal_n, d.force_shear_n, mu)
        x, z = -d.length_m * np.sin(d.deflection_rad), -d.length_m * np.cos(d.deflection_rad)
        ax = axes[row][0]
        ax.scatter(1e3 * x[~keep], 1e3 * z[~keep], s=1, color="#cccccc", label="removed")
        ax.scatter(1e3 * x[keep], 1e3 * z[keep], s=1, color="#4c72b0", label="physically relevant")
        ax.set_xlabel("toe x in clamp frame (mm)")
        ax.set_ylabel("toe z (mm)")
        ax.set_title(f"leg {leg}: toe locus")
        ax.legend(fontsize=7, markerscale=5)
        r = results[leg]
        s = np.linspace(r.resampled.strain_ue.min(), r.resampled.strain_ue.max(), 200)
        l_fit, d_fit = r.model.predict(s)
        for ax, y, fit, label, scale in ((axes[row][1], r.resampled.length_m, l_fit, "l (mm)", 1e3),
                                         (axes[row][2], r.resampled.deflection_rad, d_fit, "delta (deg)", 180 / np.pi)):
            ax.scatter(r.resampled.strain_ue, y * scale, s=3, color="#4c72b0")
            ax.plot(s, fit * scale, color="#c44e52", label=f"order {r.chosen_order} fit")
            ax.set_xlabel("strain (microstrain)")
            ax.set_ylabel(label)
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)

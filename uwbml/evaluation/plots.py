"""Report figures (matplotlib, imported lazily; object-oriented figures: the backend is left alone)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..reporting import subplots

__all__ = ["demo_figures"]


def demo_figures(frames: dict, cals: dict, mixed, fig_dir: Path) -> list[str]:
    """Error distributions, error vs distance, example CIRs; returns file names."""
    from ..devices import get_device

    fig_dir = Path(fig_dir)
    files = []
    devices = list(cals)
    conds = list(frames)
    # 1. error distributions per device and condition
    fig, axes = subplots(1, len(devices), figsize=(4 * len(devices), 4), sharey=True)
    for ax, dev in zip(np.atleast_1d(axes), devices, strict=True):
        data = []
        for c in conds:
            sub = frames[c][frames[c]["device"] == dev]
            data.append(cals[dev].transform(sub["measured_distance_m"].to_numpy()) - sub["true_distance_m"].to_numpy())
        ax.boxplot(data, tick_labels=conds, showfliers=False)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_title(dev)
        ax.set_xlabel("condition")
    np.atleast_1d(axes)[0].set_ylabel("ranging error after P2 calibration (m)")
    fig.suptitle("Simulated ranging error per device and obstruction (P2 line, 1-10 m)")
    fig.tight_layout()
    files.append(_save(fig, fig_dir / "error_distributions.png"))
    # 2. error vs distance
    fig, axes = subplots(1, len(conds), figsize=(4 * len(conds), 3.6), sharey=False)
    for ax, c in zip(np.atleast_1d(axes), conds, strict=True):
        for dev in devices:
            sub = frames[c][frames[c]["device"] == dev]
            e = cals[dev].transform(sub["measured_distance_m"].to_numpy()) - sub["true_distance_m"].to_numpy()
            d = np.round(sub["true_distance_m"].to_numpy())
            u = np.unique(d)
            ax.plot(u, [np.median(e[d == x]) for x in u], marker="o", label=dev)
        ax.set_title(c)
        ax.set_xlabel("true distance (m)")
    np.atleast_1d(axes)[0].set_ylabel("median error (m)")
    np.atleast_1d(axes)[0].legend(fontsize=8)
    fig.tight_layout()
    files.append(_save(fig, fig_dir / "error_vs_distance.png"))
    # 3. example CIRs per device (LOS and human at ~5 m), aligned to the detected TOA
    fig, axes = subplots(len(devices), 1, figsize=(8, 2.4 * len(devices)))
    for ax, dev in zip(np.atleast_1d(axes), devices, strict=True):
        prof = get_device(dev)
        for c, col in (("los", "C0"), ("human", "C3")):
            sub = frames[c][(frames[c]["device"] == dev) & (np.round(frames[c]["true_distance_m"]) == 5)]
            if sub.empty:
                continue
            row = sub.iloc[0]
            re = np.asarray(row["cir_re"])
            a = np.abs(re + 1j * np.asarray(row["cir_im"])) if prof.cir_complex else np.abs(re)
            t = (np.arange(len(a)) - float(row["fp_index"])) * prof.cir_period_ns
            keep = (t > -20) & (t < 80)
            ax.plot(t[keep], a[keep] / a.max(), color=col, lw=0.9, label=f"{c}, raw error {row['measured_distance_m'] - row['true_distance_m']:+.2f} m")
        ax.axvline(0, color="k", lw=0.5, ls=":")
        ax.set_title(f"{prof.name}: |CIR| ({prof.cir_kind}, {prof.cir_period_ns:g} ns, {prof.cir_taps} taps)", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("time from detected first path (ns)")
    fig.tight_layout()
    files.append(_save(fig, fig_dir / "example_cirs.png"))
    return files


def _save(fig, path: Path) -> str:
    fig.savefig(path, dpi=110)
    return path.name

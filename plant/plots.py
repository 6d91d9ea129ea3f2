"""Figures of runs: the four corner displacements, heave/roll/pitch and the road (`figure_run`);
what the occupants feel and what it costs (`figure_ride`: ISO 2631-1 weighted acceleration
spectra, valve command, suspension travel, tyre load).

Uses `matplotlib.figure.Figure` directly (no pyplot state, no GUI backend), so it works headless
and from threads. Several controllers' runs can share the axes through `overlays`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from . import comfort
from .model import X_WD
from .params import CORNERS, ConfigError

#: Table labels and units of the comfort metrics (defined with their keys in plant.comfort).
COMFORT_LABELS = comfort.COMFORT_LABELS

# Panel layout as seen from above, front at the top: (row, column) of each corner.
_CORNER_PANEL = {0: (0, 0), 1: (0, 1), 3: (1, 0), 2: (1, 1)}


def _runs(result, overlays, label: str) -> list[tuple[str, object]]:
    runs = [(label, result)]
    if overlays is None:
        return runs
    if isinstance(overlays, Mapping):
        items = list(overlays.items())
    elif isinstance(overlays, Sequence) and not isinstance(overlays, (str, bytes)):
        items = list(overlays)
    else:
        raise ConfigError("plot overlays must be a mapping label -> SimResult or a list of (label, SimResult)")
    for item in items:
        if not (isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str) and hasattr(item[1], "Z")):
            raise ConfigError(f"plot overlay {item!r} must be a (label, SimResult) pair")
        runs.append(item)
    return runs


def figure_run(result, title: str | None = None, overlays=None, *, label: str = "run") -> Figure:
    """The figure `plot_run` saves. Overlays: {label: SimResult} or [(label, SimResult), ...]."""
    runs = _runs(result, overlays, label)
    fig = Figure(figsize=(11.0, 11.0), layout="constrained")
    axes = fig.subplots(4, 2, sharex=True)
    for name, run in runs:
        t = run.t
        for j, (r, c) in _CORNER_PANEL.items():
            axes[r, c].plot(t, 1e3 * run.Z[:, j], lw=1.0, label=name)
        axes[2, 0].plot(t, 1e3 * run.x[:, 0], lw=1.0, label=name)
        axes[3, 0].plot(t, np.degrees(run.x[:, 1]), lw=1.0, label=name)
        axes[3, 1].plot(t, np.degrees(run.x[:, 2]), lw=1.0, label=name)
    for j, (r, c) in _CORNER_PANEL.items():
        axes[r, c].set_ylabel(f"Z{j + 1} {CORNERS[j]} [mm]")
    axes[2, 0].set_ylabel("heave Zc [mm]")
    axes[3, 0].set_ylabel("roll [deg] (+: right up)")
    axes[3, 1].set_ylabel("pitch [deg] (+: nose up)")
    road_ax = axes[2, 1]
    for j in range(4):
        # Rear wheels dashed: on a shared track they retrace the front line, delayed.
        road_ax.plot(result.t, 1e3 * result.road_m[:, j], lw=1.0, ls="--" if j in (2, 3) else "-", label=CORNERS[j])
    road_ax.set_ylabel(f"road under wheels ({label}) [mm]")
    road_ax.legend(loc="upper right", fontsize="small", ncol=2)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    for ax in axes[3]:
        ax.set_xlabel("t [s]")
    if len(runs) > 1:
        axes[0, 0].legend(loc="upper right", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


def plot_run(result, path, title: str | None = None, overlays=None, *, label: str = "run") -> Path:
    """Save the run figure to `path` (format from the suffix: .png, .pdf, .svg); returns the path."""
    return save_figure(figure_run(result, title, overlays, label=label), path, dpi=120)


def save_figure(fig: Figure, path, dpi: int) -> Path:
    """Write `fig` to `path` (format from the suffix) through a temporary sibling, so that an
    interrupt or a failing write never leaves a half-written figure; ConfigError naming the path."""
    from afsmc_common.outputs import atomic_write

    path = Path(path)
    try:
        return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi), what="plot")
    except ConfigError:
        raise  # atomic_write's own (a folder in the way), already naming the plot
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot write plot '{path}': {exc}") from None


def _psd(sig: np.ndarray, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    import scipy.signal

    # ~4 s segments (0.24 Hz bins, enough to separate heave/pitch ~1-1.5 Hz from wheel hop ~10 Hz)
    n = min(sig.shape[0], 4096)
    return scipy.signal.welch(sig, fs=fs_hz, nperseg=n, detrend="constant")


def figure_ride(runs, vehicle, title: str | None = None, *, bound_labels=(), window_s=None,
                corner: int = 0) -> Figure:
    """What matters for the ride, runs overlaid ([(label, SimResult), ...], the first the
    reference, drawn black): top, the power spectral densities (Welch) of the ISO 2631-1
    weighted body accelerations (heave Wk; roll and pitch We times their multiplying factors,
    so all three are m/s^2 and the area under each curve is the squared RMS in the legend);
    bottom, over `window_s` = (t0, t1) (default: 2 s in the middle of the run), the valve command,
    the suspension travel and the dynamic tyre load of corner `corner` (the command: its 0.3 s
    centre, at the corner whose command chatters most in the first run that has one). Runs named in
    `bound_labels` (an ideal force actuator: no valve) are dashed and left out of the valve panel;
    so are runs whose command is all zero (passive)."""
    runs = list(runs)
    if not runs:
        raise ConfigError("figure_ride needs at least one run")
    if not 0 <= corner < 4:
        raise ConfigError(f"corner {corner!r} must be in 0..3")
    fig = Figure(figsize=(16.0, 11.0), layout="constrained")
    axes = fig.subplots(2, 3)
    n_colour = 0
    peaks = ([], [], [])
    cmd_corner = None
    for i, (name, run) in enumerate(runs):
        fs = 1.0 / run.dt_s
        bound = name in bound_labels
        if i == 0:
            kw = dict(color="k", lw=1.8, zorder=10)
        else:
            kw = dict(color="0.45" if bound else f"C{n_colour}", lw=1.2 if bound else 1.0,
                      ls="--" if bound else "-", zorder=9 if bound else 5)
            n_colour += 0 if bound else 1
        sigs = (
            comfort.weighted(run.Zc_dd, "Wk", fs),
            comfort.ROLL_FACTOR_M_PER_RAD * comfort.weighted(run.roll_dd, "We", fs),
            comfort.PITCH_FACTOR_M_PER_RAD * comfort.weighted(run.pitch_dd, "We", fs),
        )
        for ax, sig, top in zip(axes[0], sigs, peaks):
            f, pxx = _psd(sig, fs)
            keep = (f >= 0.3) & (f <= 60.0)
            ax.loglog(f[keep], pxx[keep], label=f"{name}: RMS {comfort.rms(sig):.3f}", **kw)
            top.append(float(pxx[keep].max()) if keep.any() else 0.0)
        t = run.t
        t0, t1 = window_s if window_s is not None else (max(0.0, t[-1] / 2 - 1.0), min(t[-1], t[-1] / 2 + 1.0))
        w = (t >= t0) & (t <= t1)
        # The command in a short zoom: 1 ms chatter is invisible at the 2 s scale of the others.
        tc = 0.5 * (t0 + t1)
        wc = (t >= tc - 0.15) & (t <= tc + 0.15)
        tyre = comfort.dynamic_tyre_loads_n(run.W, run.x[:, X_WD:X_WD + 4], run.road_m, run.road_rate_mps, vehicle)
        if not bound and np.any(run.u != 0.0):
            if cmd_corner is None:
                # The corner whose command chatters most in the first active run: FL alone can
                # look smooth while another corner's power is mostly above 50 Hz.
                cmd_corner = int(np.argmax([comfort.hf_power_fraction(run.u[:, j], fs) for j in range(4)]))
            hf = comfort.hf_power_fraction(run.u[:, cmd_corner], fs)
            axes[1, 0].plot(t[wc], run.u[wc, cmd_corner], label=f"{name}: {100 * hf:.1f} % of power > 50 Hz",
                            **{**kw, "lw": 0.9})
        axes[1, 1].plot(t[w], 1e3 * (run.Z[w, corner] - run.W[w, corner]), label=name, **{**kw, "lw": 0.9})
        axes[1, 2].plot(t[w], tyre[w, corner], label=name, **{**kw, "lw": 0.9})
    names = ("heave acceleration, Wk-weighted", "roll acceleration, We-weighted x 0.63 m/rad",
             "pitch acceleration, We-weighted x 0.40 m/rad")
    for ax, name, top in zip(axes[0], names, peaks):
        if max(top) > 0.0:
            # Five decades below the highest peak: the tail beyond holds no visible share of the RMS.
            ax.set_ylim(max(top) * 1e-5, max(top) * 3.0)
        ax.set_title(f"{name} (log axes: compare the RMS)", fontsize="medium")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("PSD [(m/s^2)^2/Hz]")
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(fontsize="x-small", loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2,
                  title="RMS in m/s^2", title_fontsize="x-small")
    c = CORNERS[corner]
    cc = CORNERS[cmd_corner] if cmd_corner is not None else c
    axes[1, 0].set_title(f"valve command, corner {cc} (the most chattering), 0.3 s zoom", fontsize="medium")
    axes[1, 0].set_ylabel("u [V]")
    axes[1, 1].set_title(f"suspension travel Z - W, corner {c}", fontsize="medium")
    axes[1, 1].set_ylabel("travel [mm]")
    axes[1, 2].set_title(f"dynamic tyre load, corner {c}", fontsize="medium")
    axes[1, 2].set_ylabel("Kt (W - r) + Ct (W' - r') [N]")
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
        ax.grid(True, alpha=0.3)
    if axes[1, 0].lines:
        axes[1, 0].legend(fontsize="x-small", loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2,
                          title=f"share of corner {cc}'s command power over the whole run (ideal actuator: no valve)",
                          title_fontsize="x-small")
    if title:
        fig.suptitle(title)
    return fig


def plot_ride(runs, vehicle, path, title: str | None = None, **kw) -> Path:
    """Save `figure_ride` to `path`; returns the path."""
    return save_figure(figure_ride(runs, vehicle, title, **kw), path, dpi=110)

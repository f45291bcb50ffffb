"""PNG plots of a run: success over training steps (as the paper's Fig. 8) and the chosen grasp."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` previous values (shorter at the start)."""
    x = np.asarray(x, dtype=float)
    c = np.cumsum(np.r_[0.0, x])
    n = np.arange(1, len(x) + 1)
    lo = np.maximum(0, n - window)
    return (c[n] - c[lo]) / (n - lo)


def _save_rate_plot(fig, ax, ylabel: str, title: str, path: str | Path) -> None:
    """Axes of a success-rate-over-steps plot (rates in [0, 1]), then write it and free the figure."""
    ax.set_xlabel("training step")
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")  # the curves rise from the lower left
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_success(records: list[dict], path: str | Path, window: int = 100, title: str = "") -> None:
    """Grasp and throw success rates (trailing mean) over training steps."""
    steps = np.array([r["step"] for r in records])
    grasp = np.array([r["grasp_success"] for r in records], dtype=float)
    throw = np.array([r["throw_success"] for r in records], dtype=float)
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=120)
    ax.plot(steps, moving_average(grasp, window), label="grasp success")
    ax.plot(steps, moving_average(throw, window), label="throw success")
    _save_rate_plot(fig, ax, f"success rate (trailing {window})", title, path)


def plot_grasp(color: np.ndarray, grasp_prob: np.ndarray, rotation: int, row: int, col: int, theta: float,
               path: str | Path, step: int | None = None) -> None:
    """The colour heightmap, the grasp affordance of the chosen rotation, and the chosen grasp (the line
    shows the fingers' closing axis)."""
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.4), dpi=120)
    axes[0].imshow(color, origin="lower")
    axes[0].set_title("heightmap (rows: +y, cols: +x)")
    axes[1].imshow(grasp_prob[rotation], origin="lower", vmin=0, vmax=1, cmap="viridis")
    axes[1].set_title(f"grasp affordance, rotation {rotation}" + ("" if step is None else f" (step {step})"))
    for ax in axes:
        ax.plot([col], [row], "r+", ms=12)
        L = 8
        ax.plot([col - L * np.cos(theta), col + L * np.cos(theta)], [row - L * np.sin(theta), row + L * np.sin(theta)],
                "r-", lw=1.5)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def paper_success_rate(x: np.ndarray, j: int = 1000) -> np.ndarray:
    """The paper's Fig. 8 measure: successes over the last ``j`` attempts divided by ``j`` (so a rate at an
    early step i < j is weighted by i / j, as the paper does)."""
    c = np.cumsum(np.r_[0.0, np.asarray(x, dtype=float)])
    n = np.arange(1, len(x) + 1)
    return (c[n] - c[np.maximum(0, n - j)]) / j


def fig8_curve(records: list[dict], j: int = 1000, key: str = "throw_success") -> tuple[np.ndarray, np.ndarray,
                                                                                     np.ndarray]:
    """One run's Fig. 8 curve: (steps, rate, full). A log that begins at step 0 gives ``paper_success_rate``
    throughout (full everywhere). A log that begins later (a run continued from exported weights, whose earlier
    attempts are not in its log) would ramp up from 0 over its first ``j`` attempts for want of them, not from
    learning; there the rate is that of the attempts logged so far (``moving_average``) and ``full`` is False until
    the window holds ``j`` of them."""
    steps = np.array([r["step"] for r in records])
    x = np.array([r[key] for r in records], dtype=float)
    if len(steps) and steps[0] == 0:
        return steps, paper_success_rate(x, j), np.ones(len(x), dtype=bool)
    return steps, moving_average(x, j), np.arange(1, len(x) + 1) >= j


def window_curve(windows: list[dict], key: str = "throw_success") -> tuple[np.ndarray, np.ndarray]:
    """A run's success per window of steps, from ``tossingbot progress`` windows: (the step after each window's
    last, the share of the window's steps with ``key``, exploration included). The same quantity as the Fig. 8
    measure once its window is full, over the window's steps instead of the last ``j`` attempts. Windows without
    the figure (None) are left out."""
    kept = [w for w in windows if w.get(key) is not None]
    return (np.array([w["last"] + 1 for w in kept], dtype=int), np.array([w[key] for w in kept], dtype=float))


def plot_compare(runs: dict[str, list[dict]], path: str | Path, j: int = 1000, key: str = "throw_success",
                 title: str = "", windowed: dict[str, list[dict]] | None = None) -> None:
    """Fig. 8-style curves: ``key`` ("throw_success" or "grasp_success") over training steps, one line per
    run (label -> its step records), measured as ``paper_success_rate`` over the last ``j`` attempts. A run whose
    log begins after step 0 (continued) is drawn dashed until its window is full (``fig8_curve``), from its
    ``j // 10``-th attempt on. ``windowed``: runs known only by their progress windows (label -> windows,
    ``progress.read_progress_windows``), drawn with a marker per window (``window_curve``)."""
    fig, ax = plt.subplots(figsize=(6, 3.8), dpi=120)
    for label, wins in (windowed or {}).items():
        steps, rate = window_curve(wins, key)
        counts = Counter(int(w["steps"]) for w in wins)
        sizes = sorted(n for n, c in counts.items() if c > 1) or sorted(counts)  # a file's last window may be short
        ax.plot(steps, rate, ".-", lw=1, ms=4, label=f"{label} ({'/'.join(map(str, sizes))}-step windows)")
    for label, records in runs.items():
        steps, rate, full = fig8_curve(records, j, key)
        if not full.all():
            label = f"{label} (log from step {steps[0]})"
            part = ~full & (np.arange(len(full)) >= j // 10)  # not the first few attempts' noise
            part[np.argmax(full) if full.any() else len(full) - 1] = True  # join the dashed part to the solid one
            (line,) = ax.plot(steps[part], rate[part], "--", lw=1)
            ax.plot(steps[full], rate[full], color=line.get_color(), label=label)
        else:
            ax.plot(steps, rate, label=label)
    measure = f"last {j} attempts" if runs else "per step, over each window"
    _save_rate_plot(fig, ax, f"{key.replace('_', ' ')} ({measure})", title, path)

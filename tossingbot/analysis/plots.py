"""PNG plots of a run: success over training steps (as the paper's Fig. 8) and the chosen grasp."""

from __future__ import annotations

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


def plot_compare(runs: dict[str, list[dict]], path: str | Path, j: int = 1000, key: str = "throw_success",
                 title: str = "") -> None:
    """Fig. 8-style curves: ``key`` ("throw_success" or "grasp_success") over training steps, one line per
    run (label -> its step records), measured as ``paper_success_rate`` over the last ``j`` attempts."""
    fig, ax = plt.subplots(figsize=(6, 3.8), dpi=120)
    for label, records in runs.items():
        steps = np.array([r["step"] for r in records])
        ax.plot(steps, paper_success_rate(np.array([r[key] for r in records], dtype=float), j), label=label)
    _save_rate_plot(fig, ax, f"{key.replace('_', ' ')} (last {j} attempts)", title, path)

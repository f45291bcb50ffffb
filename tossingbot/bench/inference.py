"""``tossingbot bench inference``: one forward pass of f(I, p) over 16 rotations, batched vs. a Python loop.

For each device (CPU, and CUDA when present) and width multiplier (the CPU default and the paper's
1.0), in eval mode under ``torch.inference_mode()`` on a random 140 x 180 heightmap:

- ``batched``: ``model(heightmap, v_hat)`` (all 16 rotations as one batch of 16 canvases), and
- ``loop``: 16 calls of ``model.forward_rotation(heightmap, v_hat, r)`` (one rotation each),

each timed end to end (rotation to the canvas, network, rotation back, softmax; CUDA synchronised)
``repeats`` times after ``warmup`` untimed calls (a full pass for ``batched`` on CUDA, where kernel
selection depends on the batch; one rotation otherwise); a measurement stops early, after at least
``min_repeats`` passes, once its timed passes have used ``budget_s`` seconds. Optionally at several
CPU thread counts and in bfloat16 autocast (channels-last; AMX where the CPU has it). Reported:
median and p90 (s), the repeats actually run, parameter counts, FLOPs of one 16-rotation pass
(counted on the meta device), torch version and threads, CPU model and the load average before and
after (the machine may be shared: compare figures only from the same run). ``--rotations 8`` times the pass
of a new model (8 rotations over 180 deg, ``tossingbot.learning.model``, "Symmetry"). The paper reports 220 ms
for inference (Sec. VII, "Pick-and-Place Efficiency"; trained and run on an NVIDIA Titan X, Sec. VI).
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import time
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from tossingbot.bench import check_count, check_length
from tossingbot.learning.model import CPU_DEFAULT_WIDTH, PAPER_WIDTH, TossingNet, build_model, parameter_count

PAPER_INFERENCE_S = 0.220  # Sec. VII "Pick-and-Place Efficiency": "220ms for inference" (their GPU: a Titan X, Sec. VI)


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def forward_flops(width: float, height: int = 140, width_px: int = 180, rotations: int = 16) -> int:
    """FLOPs (multiply and add counted separately) of one forward pass over ``rotations``, on the meta device."""
    model = build_model(device="meta", width=width, num_rotations=rotations).eval()  # the angles cost nothing
    x = torch.empty(model.config.in_channels, height, width_px, device="meta")
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(x, 3.0, rotations)
    return int(counter.get_total_flops())


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time(fn: Callable[[], None], warm: Callable[[], None], device: torch.device, repeats: int, warmup: int,
          min_repeats: int, budget_s: float) -> dict:
    """Wall-clock seconds of ``fn()``: median, p90, min over the timed repeats, after ``warmup`` calls of ``warm``."""
    for _ in range(warmup):
        warm()
    _sync(device)
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < repeats:
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t0)
        if len(times) >= min_repeats and time.perf_counter() - start > budget_s:
            break
    a = np.asarray(times)
    return {"median_s": float(np.median(a)), "p90_s": float(np.percentile(a, 90)), "min_s": float(a.min()),
            "repeats": len(times), "times_s": [float(t) for t in times]}


def _bench_one(model: TossingNet, device: torch.device, rotations: int, repeats: int, warmup: int,
               min_repeats: int, budget_s: float, seed: int, precision: str) -> dict:
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(model.config.in_channels, 140, 180, generator=gen).to(device)
    v_hat = 3.0  # m/s, a typical physics release speed; the value does not change the cost
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")

    def batched() -> None:
        with autocast:
            model(x, v_hat, rotations)

    def loop() -> None:
        with autocast:
            for r in range(rotations):
                model.forward_rotation(x, v_hat, r)

    def one_rotation() -> None:  # the loop's warm-up: every call in it has the same shapes
        with autocast:
            model.forward_rotation(x, v_hat, 0)

    with torch.inference_mode():  # on CPU one rotation warms up as well as a full pass, at 1/16 of the cost
        warm_batched = batched if device.type == "cuda" else one_rotation
        return {"batched": _time(batched, warm_batched, device, repeats, warmup, min_repeats, budget_s),
                "loop": _time(loop, one_rotation, device, repeats, warmup, min_repeats, budget_s)}


def bench_inference(widths: Sequence[float] = (CPU_DEFAULT_WIDTH, PAPER_WIDTH),
                    devices: Sequence[str] | None = None, repeats: int = 5, warmup: int = 1,
                    min_repeats: int = 2, budget_s: float = 10.0, rotations: int = 16, seed: int = 0,
                    threads: Sequence[int] | None = None, precisions: Sequence[str] = ("fp32",)) -> dict:
    """Time one forward pass over ``rotations`` at each width, device, CPU thread count and precision.

    devices: default ``("cpu", "cuda")`` where CUDA is available, else ``("cpu",)``. threads: torch
    intra-op thread counts to measure the CPU at (default: the current ``torch.get_num_threads()``;
    restored afterwards). precisions: ``"fp32"``, and/or ``"bf16"`` (``torch.autocast`` to bfloat16,
    model in channels-last; uses AMX on CPUs that have it). Returns a JSON-ready dict:
    ``{"bench": "inference", ..., "results": [{"device", "width", "threads", "precision", "parameters",
    "gflop", "batched": {"median_s", "p90_s", ...}, "loop": {...}, "speedup_batched_vs_loop"}, ...]}``.
    """
    if devices is None:
        devices = ("cpu", "cuda") if torch.cuda.is_available() else ("cpu",)
    for d in devices:
        if not (d == "cpu" or re.fullmatch(r"cuda(:\d+)?", str(d))):
            raise ValueError(f"--devices {d!r}: use cpu, cuda or cuda:N")
        if d != "cpu" and not torch.cuda.is_available():
            raise ValueError(f"--devices {d}: this machine's torch sees no CUDA device")
    check_count("--repeats", repeats)
    check_count("--rotations", rotations)
    for w in widths:
        check_length("--widths", w, positive=True)
    for t in threads or ():
        check_count("--threads", t)
    for p in precisions:
        if p not in ("fp32", "bf16"):
            raise ValueError(f"precision {p!r}: use 'fp32' or 'bf16'")
    initial_threads = torch.get_num_threads()
    thread_counts = tuple(threads) if threads else (initial_threads,)
    load_before = os.getloadavg() if hasattr(os, "getloadavg") else None
    results = []
    try:
        for dev_name in devices:
            device = torch.device(dev_name)
            for w in widths:
                gflop = forward_flops(w, rotations=rotations) / 1e9
                for precision in precisions:
                    model = build_model(device=device, width=w, seed=seed, num_rotations=rotations).eval()
                    if precision == "bf16":
                        model = model.to(memory_format=torch.channels_last)
                    for nt in thread_counts if device.type == "cpu" else (initial_threads,):
                        torch.set_num_threads(nt)
                        timing = _bench_one(model, device, rotations, repeats, warmup, min_repeats, budget_s,
                                            seed, precision)
                        results.append({
                            "device": str(device),
                            "device_name": (torch.cuda.get_device_name(device) if device.type == "cuda"
                                            else _cpu_model()),
                            "width": w, "threads": nt, "precision": precision,
                            "parameters": parameter_count(model), "gflop": gflop,
                            **timing,
                            "speedup_batched_vs_loop": timing["loop"]["median_s"] / timing["batched"]["median_s"],
                        })
                    del model
                    if device.type == "cuda":
                        torch.cuda.empty_cache()
    finally:
        torch.set_num_threads(initial_threads)
    return {
        "bench": "inference",
        "rotations": rotations,
        "input": [4, 140, 180],
        "repeats": repeats, "warmup": warmup, "min_repeats": min_repeats, "budget_s": budget_s, "seed": seed,
        "paper_s": PAPER_INFERENCE_S,
        "torch": torch.__version__,
        "threads": {"torch": initial_threads, "interop": torch.get_num_interop_threads(),
                    "cpu_count": os.cpu_count(), "measured": list(thread_counts)},
        "machine": {"platform": platform.platform(), "cpu": _cpu_model(), "python": platform.python_version(),
                    "load_average_before": load_before,
                    "load_average_after": os.getloadavg() if hasattr(os, "getloadavg") else None},
        "results": results,
    }


def print_report(report: dict) -> None:
    """Print the figures of ``bench_inference`` as a table."""
    th = report["threads"]
    print(f"inference: one forward pass over {report['rotations']} rotations of a "
          f"{report['input'][1]} x {report['input'][2]} heightmap (paper: {report['paper_s'] * 1e3:.0f} ms, Titan X)")
    print(f"  torch {report['torch']}, {th['torch']} threads (interop {th['interop']}, {th['cpu_count']} CPUs), "
          f"{report['machine']['cpu']}; load average before {_load(report['machine']['load_average_before'])}, "
          f"after {_load(report['machine']['load_average_after'])}")
    print(f"  {'device':<6} {'width':>5} {'thr':>3} {'prec':>4} {'params':>10} {'GFLOP':>7}   "
          f"{'batched median / p90':>22}         {'loop median / p90':>22}         {'loop/batched':>12}")
    for r in report["results"]:
        b, lp = r["batched"], r["loop"]
        print(f"  {r['device']:<6} {r['width']:>5.2f} {r['threads']:>3d} {r['precision']:>4} {r['parameters']:>10,d} "
              f"{r['gflop']:>7.1f}   {_ms(b['median_s']):>10} / {_ms(b['p90_s']):<9} (n={b['repeats']})   "
              f"{_ms(lp['median_s']):>10} / {_ms(lp['p90_s']):<9} (n={lp['repeats']})   "
              f"{r['speedup_batched_vs_loop']:>11.2f}x")


def _ms(s: float) -> str:
    return f"{s * 1e3:.0f} ms" if s < 10 else f"{s:.1f} s"


def _load(load: Sequence[float] | None) -> str:
    return "n/a" if load is None else "/".join(f"{x:.2f}" for x in load)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--widths", nargs="+", type=float, help="width multipliers (default: the CPU default and 1.0)")
    p.add_argument("--devices", nargs="+", help="cpu and/or cuda (default: cpu, plus cuda when available)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", help="comma-separated torch thread counts to compare, e.g. 1,2")
    p.add_argument("--bf16", action="store_true", help="also measure bf16 autocast (channels-last)")
    p.add_argument("--rotations", type=int, default=16,
                   help="rotations per pass (default 16, the paper's and the shipped weights'; new models run 8)")


def run_from_args(args: argparse.Namespace) -> dict:
    widths = tuple(args.widths) if args.widths else (CPU_DEFAULT_WIDTH, PAPER_WIDTH)
    try:
        threads = tuple(int(t) for t in args.threads.split(",")) if args.threads else None
    except ValueError:
        raise ValueError(f"--threads {args.threads!r} must be comma-separated integers, e.g. 1,2") from None
    return bench_inference(widths=widths, devices=tuple(args.devices) if args.devices else None,
                           repeats=args.repeats, threads=threads, rotations=args.rotations,
                           precisions=("fp32", "bf16") if args.bf16 else ("fp32",))

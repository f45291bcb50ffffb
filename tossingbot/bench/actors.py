"""``tossingbot bench actors``: training throughput against the number of simulated cells (``run --actors N``).

For each N of ``--actors`` (in the order given, in this one process): a fresh run of ``--steps`` steps with N
actors (N = 1: the loop in this process, ``run``'s fastest form; N > 1: ``tossingbot.loop.actors``, or Ray with
``--ray``) from the same start (the shipped weights, a checkpoint, or ``--from-scratch``), the same seed and the
same ``--updates-per-step``. Reported per N: wall time and steps per hour (after ``--warmup`` logged steps: the
actors' start-up, each importing torch and building its simulator, is left out), SGD updates per step (the
checkpoint's), the mean staleness of the samples (updates between the weights an actor decided with and the
learner's when its step was logged), and the CPU time of this process and of its children (the learner and the
actors) per step.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

from tossingbot.bench import check_count
from tossingbot.bench.loop import _machine

DEFAULT_ACTORS = (1, 2)


def _times() -> tuple[float, float]:
    t = os.times()
    return t.user + t.system, t.children_user + t.children_system


def _one(settings, n: int, steps: int, warmup: int, out: Path, checkpoint: str | None, ray: str | None) -> dict:
    from tossingbot.learning.checkpoint_file import load_checkpoint
    from tossingbot.loop.actors import summarize_actors
    from tossingbot.loop.log import read_log
    from tossingbot.loop.run import run

    stamps: list[float] = []
    log = out / "steps.jsonl"
    self0, kids0 = _times()
    t0 = time.perf_counter()
    # the wall clock of each logged line, from the log file's growth
    stop = threading.Event()

    def watch() -> None:
        seen = 0
        while not stop.is_set():
            n_lines = sum(1 for _ in open(log, encoding="utf-8")) if log.exists() else 0
            stamps.extend([time.perf_counter()] * (n_lines - seen))
            seen = n_lines
            time.sleep(0.05)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        run(settings, steps, out, checkpoint=checkpoint, quiet=True, actors=n if n > 1 or ray else None,
            ray_address=ray)
    finally:
        stop.set()
        watcher.join()
    wall = time.perf_counter() - t0
    self1, kids1 = _times()
    records = read_log(out)
    ck = load_checkpoint(out / "checkpoint.pt")
    trained = int(ck["train_steps"]) - (int(load_checkpoint(checkpoint)["train_steps"]) if checkpoint else 0)
    measured = stamps[warmup:] if len(stamps) > warmup + 1 else stamps
    rate = (len(measured) - 1) / (measured[-1] - measured[0]) * 3600 if len(measured) > 1 else None
    per_actor = summarize_actors(records)
    stale = [a["mean_staleness_updates"] for a in per_actor.values() if a["mean_staleness_updates"] is not None]
    return {"actors": n, "steps": len(records), "wall_s": wall, "steps_per_hour": rate,
            "steps_per_hour_with_startup": len(records) / wall * 3600 if wall else None,
            "updates_per_step": trained / max(len(records), 1),
            "mean_staleness_updates": sum(stale) / len(stale) if stale else None, "per_actor": per_actor,
            "cpu_s_per_step": {"this_process": (self1 - self0) / max(len(records), 1),
                               "children": (kids1 - kids0) / max(len(records), 1)},
            "grasp_success": sum(r["grasp_success"] for r in records) / max(len(records), 1)}


def bench_actors(args: argparse.Namespace) -> dict:
    from tossingbot.learning.pretrained import weights_to_load
    from tossingbot.loop.settings import RunSettings

    check_count("--steps", args.steps)
    check_count("--warmup", args.warmup, 0)
    for n in args.actors:
        check_count("--actors", n)
    settings = RunSettings(objects=args.objects, seed=args.seed, cell=args.cell,
                           updates_per_step=args.updates_per_step, **({"width": args.width} if args.width else {}))
    checkpoint = weights_to_load(settings.method, args.checkpoint, args.from_scratch)
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="bench-actors-"))
    rows = []
    load0 = os.getloadavg()
    for n in args.actors:
        out = work / f"actors-{n}"
        rows.append(_one(replace(settings), n, args.steps, args.warmup, out, checkpoint, args.ray))
    base = rows[0]["steps_per_hour"] or 0.0
    for r in rows:
        r["speedup"] = r["steps_per_hour"] / base if base and r["steps_per_hour"] else None
    return {"bench": "actors", "machine": _machine(), "load_average_at_start": load0, "steps": args.steps,
            "warmup": args.warmup, "updates_per_step_setting": args.updates_per_step, "ray": args.ray,
            "start": checkpoint or "from scratch", "rows": rows, "work": str(work)}


def _f(x, fmt: str = ".2f") -> str:
    return "-" if x is None else format(x, fmt)


def print_report(rep: dict) -> None:
    print(f"bench actors: {rep['steps']} steps per actor count ({rep['warmup']} left out of the rate), "
          f"--updates-per-step {rep['updates_per_step_setting']}, start {rep['start']}"
          f"{', Ray ' + rep['ray'] if rep['ray'] else ''}; {rep['machine']['cpus']} CPUs, load "
          f"{rep['load_average_at_start'][0]:.1f}")
    print(f"  {'actors':>6} {'steps/h':>8} {'x':>5} {'w/ start':>8} {'upd/step':>8} {'stale':>6} "
          f"{'CPU s/step here':>15} {'children':>8}")
    for r in rep["rows"]:
        print(f"  {r['actors']:>6} {_f(r['steps_per_hour'], '.0f'):>8} {_f(r['speedup']):>5} "
              f"{_f(r['steps_per_hour_with_startup'], '.0f'):>8} {_f(r['updates_per_step']):>8} "
              f"{_f(r['mean_staleness_updates'], '.1f'):>6} {_f(r['cpu_s_per_step']['this_process']):>15} "
              f"{_f(r['cpu_s_per_step']['children']):>8}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--actors", type=int, nargs="+", default=list(DEFAULT_ACTORS),
                   help="the actor counts measured, in this order (default 1 2)")
    p.add_argument("--steps", type=int, default=40, help="steps per actor count (default 40)")
    p.add_argument("--warmup", type=int, default=4,
                   help="logged steps left out of the rate at the start of each (default 4: the actors' start-up)")
    p.add_argument("--updates-per-step", type=int, default=3, dest="updates_per_step",
                   help="SGD updates per stored step, the same for every count (default 3)")
    p.add_argument("--objects", nargs="+", default=["seen"], help="object sets or URDF paths (default seen)")
    p.add_argument("--checkpoint", help="start from this checkpoint (default: the shipped weights)")
    p.add_argument("--from-scratch", dest="from_scratch", action="store_true",
                   help="start from a freshly initialised network, not the shipped weights")
    p.add_argument("--width", type=float, help="network width (default: the checkpoint's, or the device's)")
    p.add_argument("--ray", metavar="ADDRESS", help="run the actors on this Ray cluster (auto, HOST:PORT, local)")
    p.add_argument("--work", metavar="DIR", help="where the run directories go (default: a temporary directory)")


def run_from_args(args: argparse.Namespace) -> dict:
    bad = [n for n in args.actors if n < 1]
    if bad or args.steps < 2 or args.warmup < 0:
        raise ValueError(f"need --actors >= 1, --steps >= 2 and --warmup >= 0, got {args.actors}, {args.steps}, "
                         f"{args.warmup}")
    rep = bench_actors(args)
    json.dumps(rep)  # JSON-ready
    return rep

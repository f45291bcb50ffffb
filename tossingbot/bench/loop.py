"""``tossingbot bench loop``: the training loop's wall time per step and where it goes, against a baseline in
the same run.

Runs ``tossingbot run`` (``tossingbot.loop.run.run``, the shipped weights or ``--from-scratch``) for ``--steps``
steps in a configuration (``--config``, default: today's defaults) and as many in a baseline (``--compare``), in
this process, in alternating blocks of ``--block`` steps (A B, B A, A B, ...: both see the machine's load alike).
Each configuration has its own run directory under ``--work`` (a temporary one by default); a block resumes it
from its last checkpoint (``--resume``), so each trains on as one run would, and starts its cell, learner and
learner process afresh. A block runs ``--warmup`` steps more at its start and one more at its end, all left out
of the figures: the first steps warm up a fresh process, the last one ends a run (it tracks its own landing and
writes the final checkpoint), which a long run does once. Checkpoints every ``checkpoint_every`` steps (10 by
default, as ``--block``) fall inside the measured steps, as in a run.

A configuration is ``NAME[,KEY=VALUE,...]``: NAME a preset (``PRESETS``) or a TOML file with ``[run]``
(``RunSettings`` fields) and ``[sim]`` (the cell file's ``[sim]`` keys) tables; each KEY=VALUE (``run.FIELD``,
``sim.KEY``, or a bare ``RunSettings`` field; VALUE in TOML syntax, else a string) overrides it. ``[sim]`` keys
are written into a copy of the cell file (``--cell``).

Reported per configuration: wall time per step (mean, median, p90; steps with a throw and the others apart),
steps per hour, SGD updates per step, the robot time per step, the CPU time of this process and of the learner
process per step, and per step the wall and CPU time of each phase the loop and the simulator time
(``drivers.profile``: decide's refill / capture / infer / choose, the motions, the physics, renders, the contact
query, planning, landing waits and tracking, the model owner's store / stats / checkpoint, IO), each phase's own
time less what is timed inside it; the control overhead is the motions' own time (the streaming loop, servo
commands, gripper IO) less the physics, contacts and renders inside them. Then the ratios to the baseline.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import sys
import tempfile
import time
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np
import tomllib

from tossingbot.bench import check_count
from tossingbot.cell.config import load_cell

# Configurations by name. "before-2026-12-18": the loop as it ran before the fast-loop settings (and the learner
# process, and 8 rotations for a fresh model) became the defaults: the speed-relevant settings, with their values then.
PRESETS: dict[str, dict[str, dict]] = {
    "defaults": {"run": {}, "sim": {}},
    "before-2026-12-18": {
        "run": {"learner": "thread", "updates_per_step": 0, "landing": "wait", "fall_frames": "read", "decide": "home",
                "grasp_symmetry": "none"},
        "sim": {"object_sleeping": False},
    },
}


CONCURRENT = ("infer_ahead",)  # sections timed in another thread than the loop's, at the same time as its own


def _value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_config(spec: str) -> dict:
    """``NAME[,KEY=VALUE,...]`` (see the module docstring) as {"name": spec, "run": {...}, "sim": {...}}."""
    from tossingbot.loop.settings import RunSettings

    base, *overrides = [p.strip() for p in spec.split(",")]
    if base in PRESETS:
        cfg = {k: dict(v) for k, v in PRESETS[base].items()}
    elif base.endswith(".toml") and Path(base).is_file():
        data = tomllib.loads(Path(base).read_text())
        unknown = set(data) - {"run", "sim"}
        if unknown:
            raise ValueError(f"{base}: unknown tables {sorted(unknown)} (a configuration has [run] and [sim])")
        cfg = {"run": dict(data.get("run", {})), "sim": dict(data.get("sim", {}))}
    else:
        raise ValueError(f"configuration {base!r}: neither a preset ({', '.join(PRESETS)}) nor a TOML file")
    names = {f.name for f in fields(RunSettings)}
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep:
            raise ValueError(f"configuration {spec!r}: {item!r} is not KEY=VALUE")
        table, dot, name = key.strip().rpartition(".")
        table = table if dot else "run"
        if table not in ("run", "sim"):
            raise ValueError(f"configuration {spec!r}: {key!r} is neither run.FIELD nor sim.KEY")
        cfg[table][name] = _value(text.strip())
    bad = set(cfg["run"]) - names
    if bad:
        raise ValueError(f"configuration {spec!r}: {sorted(bad)} are not RunSettings fields")
    return {"name": spec, **cfg}


def _cell_with_sim(base: Path, sim: dict, out: Path) -> Path:
    """A copy of the cell file ``base`` at ``out`` whose ``[sim]`` table is the base's updated with ``sim``."""
    merged = {**load_cell(base).sim, **sim}
    text = re.sub(r"^\[sim\]\n(?:(?!\[).*\n)*", "", base.read_text(), flags=re.MULTILINE)

    def toml(v) -> str:
        return ("true" if v else "false") if isinstance(v, bool) else repr(v)

    out.write_text(text.rstrip("\n") + "\n\n[sim]\n" + "".join(f"{k} = {toml(v)}\n" for k, v in merged.items()))
    load_cell(out)  # validates the keys
    return out


def _settings(cfg: dict, args: argparse.Namespace, work: Path, tag: str):
    from tossingbot.loop.settings import RunSettings

    cell = Path(args.cell)
    if cfg["sim"]:
        cell = _cell_with_sim(cell, cfg["sim"], work / f"{tag}-cell.toml")
    run = {"objects": list(args.objects), "seed": args.seed, "cell": str(cell), **cfg["run"]}
    return RunSettings(**run)


def _trained(path: Path | str | None) -> int:
    """The SGD updates a checkpoint holds (0 without one)."""
    from tossingbot.learning.checkpoint_file import load_checkpoint

    return int(load_checkpoint(path).get("train_steps", 0)) if path and Path(path).exists() else 0


def _block(settings, out: Path, steps: int, checkpoint: str | None, first: bool) -> dict:
    """One block: ``steps`` steps of ``run`` (fresh, or resumed), profiled."""
    from drivers.profile import Profile, profiling
    from tossingbot.loop.run import run

    prof = Profile()
    trained0 = _trained(checkpoint if first else out / "checkpoint.pt")
    t0, times0 = time.perf_counter(), os.times()
    with profiling(prof):
        run(settings, steps, out, checkpoint=checkpoint if first else None, resume=not first, quiet=True)
    times1 = os.times()
    return {"profile": prof, "wall_s": time.perf_counter() - t0, "steps": steps,
            "trained": _trained(out / "checkpoint.pt") - trained0,
            "cpu_self_s": (times1.user - times0.user) + (times1.system - times0.system),
            "cpu_children_s": (times1.children_user - times0.children_user)
            + (times1.children_system - times0.children_system)}


def _stats(x) -> dict | None:
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return None
    return {"mean": float(a.mean()), "median": float(np.median(a)), "p90": float(np.percentile(a, 90)),
            "min": float(a.min()), "max": float(a.max()), "n": int(a.size)}


def _sub(a: dict, b: dict | None) -> dict:
    """Table ``a`` less table ``b`` ({key: [wall, cpu, count]})."""
    return {k: [v[i] - (b.get(k, [0, 0, 0])[i] if b else 0) for i in range(3)] for k, v in a.items()}


def summarize(blocks: list[dict], warmup: int) -> dict:
    """The figures of one configuration's blocks (see the module docstring)."""
    steps, totals = [], {"sections": {}, "components": {}, "inside": {}}
    n_iter, cpu_children, n_all, updates, n_updates = 0, 0.0, 0, 0, 0
    checkpointed = sum(b["trained"] for b in blocks) / max(sum(b["steps"] for b in blocks), 1)
    for b_index, b in enumerate(blocks):
        prof = b["profile"]
        iters = [s for s in prof.steps if s["kind"] == "iteration"]
        recs = {s["step"]: s for s in prof.steps if s["kind"] == "record"}
        measured = iters[warmup:len(iters) - 1]  # the warm-up and the run's last step left out
        if not measured:
            continue
        base = prof.marks[warmup - 1] if warmup > 0 else None
        end = prof.marks[warmup + len(measured) - 1]
        for table in totals:
            for k, v in _sub(end[table], base[table] if base else None).items():
                t = totals[table].setdefault(k, [0.0, 0.0, 0])
                for i in range(3):
                    t[i] += v[i]
        for it in measured:
            r = recs.get(it["step"], {})
            steps.append({"block": b_index, "step": it["step"], "wall_s": it["wall_s"], "cpu_s": it["cpu_s"],
                          "grasp": r.get("grasp"), "throw": r.get("throw"),
                          "robot_s": (r.get("robot_time") or {}).get("total"),
                          "perception_wall_s": (r.get("robot_time") or {}).get("perception_wall")})
        n_iter += len(measured)
        n_all += len(iters)
        cpu_children += b["cpu_children_s"]
        trained = [recs[k]["train_steps"] for k in sorted(recs) if recs[k].get("train_steps") is not None]
        if len(trained) > 1:
            updates += trained[-1] - trained[0]
            n_updates += len(trained) - 1
    per = max(n_iter, 1)

    def rows(table: dict) -> dict:
        return {k: {"wall_s": v[0] / per, "cpu_s": v[1] / per, "count": v[2] / per} for k, v in sorted(table.items())}

    sections, components = rows(totals["sections"]), rows(totals["components"])
    inside: dict[str, dict] = {}
    for key, v in totals["inside"].items():
        sec, name = key
        inside.setdefault(sec, {})[name] = {"wall_s": v[0] / per, "cpu_s": v[1] / per, "count": v[2] / per}
    for sec, row in sections.items():
        row["own_wall_s"] = row["wall_s"] - sum(c["wall_s"] for c in inside.get(sec, {}).values())
        row["inside"] = inside.get(sec, {})
    control = sections.get("motion", {}).get("own_wall_s")  # the motions less the physics, contacts, renders in them
    # what the loop's thread timed once: the sections not inside another, and the components outside every section
    # (less those of the thread that infers ahead, beside the motion: CONCURRENT)
    outside = {c: components[c]["wall_s"] - sum(inside[s].get(c, {}).get("wall_s", 0.0) for s in inside)
               for c in components}
    nested = sum(v["wall_s"] for s in inside for name, v in inside[s].items() if name in sections)
    timed = sum(r["wall_s"] for k, r in sections.items() if k not in CONCURRENT) - nested + sum(outside.values())
    wall = [s["wall_s"] for s in steps]
    throw = [s["wall_s"] for s in steps if s["throw"]]
    other = [s["wall_s"] for s in steps if not s["throw"]]
    robot = [s["robot_s"] for s in steps if s["robot_s"] is not None]
    robot_throw = [s["robot_s"] for s in steps if s["robot_s"] is not None and s["throw"]]
    mean = float(np.mean(wall)) if wall else float("nan")
    return {
        "steps_measured": n_iter, "steps_run": n_all, "blocks": len(blocks),
        "wall_s_per_step": _stats(wall), "wall_s_per_throw_step": _stats(throw),
        "wall_s_per_step_without_throw": _stats(other), "steps_per_hour": 3600.0 / mean if wall else None,
        "updates_per_step": updates / n_updates if n_updates else None,  # seen by the measured steps
        "updates_per_step_checkpointed": checkpointed,  # the blocks' checkpoints: what a run trains per step
        "robot_s_per_step": _stats(robot), "robot_s_per_throw_step": _stats(robot_throw),
        "cpu_s_per_step": {"this_process": _stats([s["cpu_s"] for s in steps]),
                           "learner_process": cpu_children / max(n_all, 1)},
        "sections": sections, "components": components,
        "components_outside_sections_wall_s": outside,
        "control_overhead_wall_s": control,
        "unaccounted_wall_s": mean - timed if wall else None,
        "grasps": sum(bool(s["grasp"]) for s in steps), "throws": sum(bool(s["throw"]) for s in steps),
        "block_wall_s": [b["wall_s"] for b in blocks],
        "per_step": steps,
    }


def _machine() -> dict:
    from tossingbot.bench.inference import _cpu_model

    return {"cpu": _cpu_model(), "cpus": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version()}


def bench_loop(args: argparse.Namespace) -> dict:
    import torch

    from tossingbot.learning.pretrained import weights_to_load

    check_count("--steps", args.steps)
    check_count("--block", args.block)
    check_count("--warmup", args.warmup, 0)
    configs = [parse_config(args.config)] + ([parse_config(args.compare)] if args.compare else [])
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="tossingbot-bench-loop-"))
    work.mkdir(parents=True, exist_ok=True)
    tags = ["A", "B"][:len(configs)]
    settings = [_settings(c, args, work, t) for c, t in zip(configs, tags, strict=True)]
    checkpoints = [weights_to_load(s.method, args.checkpoint, args.from_scratch) for s in settings]
    n_blocks = -(-args.steps // args.block)
    blocks: list[list[dict]] = [[] for _ in configs]
    load_before = os.getloadavg()
    torch_threads = torch.get_num_threads()
    t0 = time.perf_counter()
    for b in range(n_blocks):
        n = min(args.block, args.steps - b * args.block) + args.warmup + 1
        order = list(range(len(configs)))
        if b % 2:
            order.reverse()
        for c in order:
            blocks[c].append(_block(settings[c], work / tags[c], n, checkpoints[c], first=b == 0))
            torch.set_num_threads(torch_threads)  # run() sets it for its training threads
            print(f"\rbench loop: block {b + 1}/{n_blocks} of {tags[c]} done ({time.perf_counter() - t0:.0f} s)",
                  end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    out = {"bench": "loop", "steps": args.steps, "block": args.block, "warmup": args.warmup,
           "objects": list(args.objects), "seed": args.seed, "work": str(work),
           "machine": {**_machine(), "load_average_before": load_before, "load_average_after": os.getloadavg()},
           "wall_s": time.perf_counter() - t0, "configs": {}}
    for tag, cfg, s, ck, bl in zip(tags, configs, settings, checkpoints, blocks, strict=True):
        rep = summarize(bl, args.warmup)
        out["configs"][tag] = {"config": cfg, "settings": asdict(s), "checkpoint": ck,
                               "cell_sim": load_cell(s.cell).sim, **rep}
    if len(configs) == 2:
        a, b = out["configs"]["A"], out["configs"]["B"]

        def ratio(key: str, stat: str = "median") -> float | None:
            x, y = a.get(key), b.get(key)
            return None if not x or not y else y[stat] / x[stat]

        out["baseline_over_config"] = {
            "wall_median": ratio("wall_s_per_step"), "wall_mean": ratio("wall_s_per_step", "mean"),
            "throw_step_wall_median": ratio("wall_s_per_throw_step"),
            "step_without_throw_wall_median": ratio("wall_s_per_step_without_throw"),
            "robot_throw_step_median": ratio("robot_s_per_throw_step"),
        }
    return out


def _s(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def print_report(rep: dict) -> None:
    m = rep["machine"]
    print(f"bench loop: {rep['steps']} steps per configuration in blocks of {rep['block']} (first {rep['warmup']} "
          f"of each left out), objects {' '.join(rep['objects'])}, seed {rep['seed']}; {m['cpu']}, {m['cpus']} CPUs, "
          f"load average {'/'.join(f'{x:.1f}' for x in m['load_average_before'])} before, "
          f"{'/'.join(f'{x:.1f}' for x in m['load_average_after'])} after; {rep['wall_s']:.0f} s")
    for tag, c in rep["configs"].items():
        w, wt, wo = c["wall_s_per_step"], c["wall_s_per_throw_step"], c["wall_s_per_step_without_throw"]
        print(f"{tag}: {c['config']['name']}  (run {c['config']['run']}, sim {c['cell_sim']})")
        if w is None:
            print("  no steps measured")
            continue
        print(f"  wall per step: median {w['median']:.2f} s, mean {w['mean']:.2f} s, p90 {w['p90']:.2f} s "
              f"(n {w['n']}); with a throw {_s(wt and wt['median'])} s (n {wt['n'] if wt else 0}), without "
              f"{_s(wo and wo['median'])} s; {c['steps_per_hour']:.0f} steps/h")
        r, rt = c["robot_s_per_step"], c["robot_s_per_throw_step"]
        print(f"  updates per step {_s(c['updates_per_step'])} (checkpointed "
              f"{_s(c['updates_per_step_checkpointed'])}); "
              f"robot time per step median {_s(r and r['median'])} s, "
              f"with a throw {_s(rt and rt['median'])} s; CPU per step: this process "
              f"{_s(c['cpu_s_per_step']['this_process']['mean'])} s, learner process "
              f"{_s(c['cpu_s_per_step']['learner_process'])} s")
        parts = sorted(c["sections"].items(), key=lambda kv: -kv[1]["wall_s"])
        print("  per step (wall / own / CPU s): " + ", ".join(
            f"{k} {v['wall_s']:.2f}/{v['own_wall_s']:.2f}/{v['cpu_s']:.2f}" for k, v in parts if v["wall_s"] >= 0.005))
        print("  components (wall / CPU s, calls): " + ", ".join(
            f"{k} {v['wall_s']:.2f}/{v['cpu_s']:.2f} ({v['count']:.0f})" for k, v in c["components"].items())
            + f"; control overhead {_s(c['control_overhead_wall_s'])} s; untimed {_s(c['unaccounted_wall_s'])} s")
    if "baseline_over_config" in rep:
        r = rep["baseline_over_config"]
        print(f"baseline / config: wall per step median {_s(r['wall_median'])}x, mean {_s(r['wall_mean'])}x; "
              f"throw steps {_s(r['throw_step_wall_median'])}x, others {_s(r['step_without_throw_wall_median'])}x; "
              f"robot time of a throw step {_s(r['robot_throw_step_median'])}x")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=20, help="measured steps per configuration (default 20)")
    p.add_argument("--block", type=int, default=10,
                   help="measured steps per block (default 10: the checkpoint interval)")
    p.add_argument("--warmup", type=int, default=1,
                   help="steps run and left out at the start of each block (default 1; one more ends it)")
    p.add_argument("--config", default="defaults", metavar="SETTINGS",
                   help=f"the configuration measured: a preset ({', '.join(PRESETS)}) or a TOML file, then "
                        f",KEY=VALUE overrides (default: defaults)")
    p.add_argument("--compare", metavar="BASELINE_SETTINGS",
                   help="the baseline measured beside it, alternating (same syntax), e.g. before-2026-12-18")
    p.add_argument("--objects", nargs="+", default=["seen"], help="object sets or URDF paths (default seen)")
    p.add_argument("--checkpoint", help="start from this checkpoint (default: the shipped weights for the method)")
    p.add_argument("--from-scratch", dest="from_scratch", action="store_true",
                   help="start from a freshly initialised network, not the shipped weights")
    p.add_argument("--work", metavar="DIR", help="where the run directories go (default: a temporary directory)")


def run_from_args(args: argparse.Namespace) -> dict:
    if args.steps < 1 or args.block < 1 or args.warmup < 0:
        raise ValueError(f"need --steps >= 1, --block >= 1 and --warmup >= 0, got {args.steps}, {args.block}, "
                         f"{args.warmup}")
    return bench_loop(args)


"""``tossingbot run`` and ``tossingbot eval``: build the cell, the model owner and the loop, then run it.

A run directory holds ``run.json`` (the settings), ``steps.jsonl`` (one line per step), ``checkpoint.pt``
(model, optimiser and loop state, written atomically), ``replay/`` (the prioritised replay buffer, on disk)
and ``plots/``. ``--resume DIR`` continues from the last checkpoint after any stop, ``kill -9`` included:
the replay keeps every completed step; log lines after the checkpoint are dropped and re-run.
``--continue-from WEIGHTS`` (``continue_run``) continues a run whose directory is lost from its checkpoint or
exported weights, in a new directory: the settings, the network, the optimiser (where the file has it) and the
step count (so the epsilon schedule goes on) come from the file; the replay buffer starts empty; the new
directory's ``continued_from.json`` says so.
"""

from __future__ import annotations

import functools
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import torch

from tossingbot.cell.config import load_cell
from tossingbot.cell.drivers import build_cell_io, cell_io_driver
from tossingbot.cell.io import CellIO
from tossingbot.learning.checkpoint_file import load_checkpoint, save_checkpoint
from tossingbot.learning.exploration import NO_EXPLORATION, Exploration
from tossingbot.learning.learner import Learner
from tossingbot.learning.learner_process import build_owner
from tossingbot.learning.methods import Method, get_method
from tossingbot.learning.model import build_model, parameter_count
from tossingbot.learning.pretrained import model_of_checkpoint, run_steps_of
from tossingbot.learning.replay import ReplayBuffer
from tossingbot.loop.config import LoopConfig
from tossingbot.loop.log import read_log, truncate_log
from tossingbot.loop.pick_and_throw import PickAndThrow, capture_heightmap
from tossingbot.loop.run_loop import run_loop
from tossingbot.loop.settings import (
    RUN_FORMAT_VERSION,
    RunSettings,
    fresh_model_config,
    load_settings,
    save_settings,
    trainer_config,
)
from tossingbot.loop.snapshots import check_snapshot_every
from tossingbot.perception.heightmap import HeightmapSpec, HeightmapStats, normalise
from tossingbot.perception.landing import LandingTracker


def _progress(total: int, t0: float):
    seen = {"n": 0, "g": 0, "t": 0}

    def show(rec) -> None:
        rec = rec if isinstance(rec, dict) else asdict(rec)  # an actor's records arrive as dicts
        seen["n"] += 1
        seen["g"] += rec["grasp_success"]
        seen["t"] += rec["throw_success"]
        n = seen["n"]
        bar = "#" * int(30 * n / total)
        loss = rec["learner"].get("loss")
        ls = f" loss {loss:.3f}" if loss is not None else ""
        print(f"\r[{bar:<30}] {n}/{total} grasp {seen['g'] / n:.0%} throw {seen['t'] / n:.0%}"
              f" ({time.perf_counter() - t0:.0f} s){ls}   ", end="", file=sys.stderr, flush=True)
        if n == total:
            print(file=sys.stderr)

    return show


def build_io(s: RunSettings, cell, seed: int) -> CellIO:
    """The cell IO ``s.driver`` names (``tossingbot.cell.drivers.CELL_IO_DRIVERS``), connected."""
    return build_cell_io(s.driver, cell, seed=seed, objects=s.objects, n_objects=s.n_objects, noise=s.noise,
                         drag_coefficient=s.drag, calibration=s.calibration)


def _held_run(out_dir: Path) -> str:
    """What of a run ``out_dir`` holds ('12 logged steps, checkpoint.pt, replay/'), or '' if none of it."""
    found = []
    log = out_dir / "steps.jsonl"
    if log.exists() and log.stat().st_size:
        found.append(f"{sum(1 for x in log.read_text(encoding='utf-8').splitlines() if x.strip())} logged steps")
    if (out_dir / "checkpoint.pt").exists():
        found.append("checkpoint.pt")
    if (out_dir / "replay").is_dir() and any((out_dir / "replay").iterdir()):
        found.append("replay/")
    return ", ".join(found)


def run(settings: RunSettings, steps: int, out_dir: Path, checkpoint: str | None = None, resume: bool = False,
        quiet: bool = False, video: str | None = None, continue_run: bool = False, actors: int | None = None,
        ray_address: str | None = None, changed_settings: dict | None = None, snapshot_every: int = 0) -> list:
    """Run ``steps`` steps of the loop into ``out_dir``: fresh (from ``checkpoint``'s weights, or a fresh network
    without one), ``resume`` (from ``out_dir``'s own checkpoint and settings) or ``continue_run`` (from the
    checkpoint or exported weights ``checkpoint`` of a run whose directory is lost: its step count and optimiser,
    a fresh replay; ``settings`` should be that run's, ``settings_of_checkpoint``). ``actors``: N > 1 simulated
    cells in their own processes feeding the one learner (``tossingbot.loop.actors``); None: 1, or on resume as
    many as the run had; ``ray_address``: the actors and the learner on that Ray cluster
    (``tossingbot.loop.ray_actors``); ``changed_settings``: {name: [recorded, new]} of a continued run's settings
    changed on its command line, for continued_from.json; ``snapshot_every`` N > 0: the weights exported to
    ``out_dir/snapshots/`` every N steps (``tossingbot.loop.snapshots``). Returns the step records
    (``StepRecord``s; dicts with actors)."""
    out_dir = Path(out_dir)
    if settings.test_learning != "none" and (settings.train or settings.learner != "thread" or actors or ray_address):
        raise ValueError(f"test_learning {settings.test_learning!r} is test mode's (eval, bench mpph: no background "
                         f"training, the learner in a thread, one cell); this run has train {settings.train}, learner "
                         f"{settings.learner!r}, actors {actors}, ray {ray_address}")
    if actors is not None and (isinstance(actors, bool) or not isinstance(actors, int) or actors < 1):
        raise ValueError(f"actors must be an integer >= 1, got {actors!r}")
    check_snapshot_every(snapshot_every)
    if continue_run and (resume or not checkpoint):
        raise ValueError("continue_run needs the weights to continue from (checkpoint) and excludes resume")
    held = _held_run(out_dir)
    if continue_run and held:
        raise ValueError(f"{out_dir} already holds a run ({held}); continue into a new directory")
    if not resume and not continue_run and held:
        raise ValueError(f"{out_dir} already holds a run ({held}): --resume it, or choose another --out; nothing "
                         f"was written")
    if resume:
        settings = load_settings(out_dir)
        checkpoint = str(out_dir / "checkpoint.pt") if (out_dir / "checkpoint.pt").exists() else None
        if checkpoint is None and held:
            raise ValueError(f"{out_dir} holds a run ({held}) but no checkpoint.pt to resume it from: nothing was "
                             f"changed; start it again into a new directory (or --continue-from its exported "
                             f"weights)")
    if video and not cell_io_driver(settings.driver).simulated:
        raise ValueError(f"--video {video}: videos are rendered by the simulator (driver 'sim'), "
                         f"not with driver {settings.driver!r}")
    cell = load_cell(settings.cell)
    stats_path = Path(settings.stats)
    if not stats_path.exists():
        raise FileNotFoundError(f"heightmap statistics {stats_path} not found; record them with "
                                f"`tossingbot record-heightmap-stats --json {stats_path}`")
    stats = HeightmapStats.load(stats_path)
    torch.set_num_threads(settings.threads)
    torch.manual_seed(settings.seed)
    ck = load_checkpoint(checkpoint, settings.device) if checkpoint else None
    if ck is not None:  # the network is rebuilt as the checkpoint's was trained
        model = model_of_checkpoint(ck, str(checkpoint), settings.device, seed=settings.seed)
        if settings.width is not None and settings.width != model.config.width:
            raise ValueError(f"--width {settings.width} differs from the checkpoint {checkpoint}'s width "
                             f"{model.config.width}")
    else:  # a fresh model: its rotations, canvas padding and heads' conditioning from the settings
        model = build_model(settings.device, settings.width, seed=settings.seed,
                            **fresh_model_config(settings, stats, cell))
    learner = Learner(model, functools.partial(normalise, stats=stats),  # picklable: the learner process gets it
                      trainer_config(settings), settings.device)
    start, state, begun = 0, None, {}
    if resume and ck is not None and "run_state" not in ck:
        raise ValueError(f"{checkpoint} has no run state (exported weights, not a run's checkpoint): it cannot be "
                         f"resumed; nothing was changed (--continue-from it into a new directory)")
    if ck is not None:
        learner.load_state_dict(ck)
    if not resume:  # every input has loaded: only now is the directory written
        out_dir.mkdir(parents=True, exist_ok=True)
        save_settings(settings, out_dir)
    if ck is not None:
        if not quiet:
            print(f"starting from {checkpoint} ({run_steps_of(ck)} steps, width {model.config.width})", file=sys.stderr)
        state = ck.get("run_state") if resume else None
        if state is not None and state.get("begun"):  # the checkpoint the run began with: no step since it
            begun, state = state, None  # (the steps logged after it are run again)
        start = (state["logged"] if "actors" in state else state["step"]) if state else int(begun.get("step", 0))
        if continue_run:
            start = run_steps_of(ck)  # an actors run's checkpoint counts its logged lines
            (out_dir / "continued_from.json").write_text(json.dumps({
                "weights": str(checkpoint), "run_steps": start, "train_steps": int(ck["train_steps"]),
                "optimizer": "optimizer" in ck, "replay": "fresh", "settings_changed": changed_settings or {}},
                indent=1))
    saved_actors = (state or begun).get("n_actors")
    n_actors = actors if actors is not None else (saved_actors or 1)
    multi = n_actors > 1 or saved_actors is not None or ray_address is not None
    if multi:
        if video:
            raise ValueError(f"--video {video} records one cell: run it with one actor")
        if settings.learner != "process":
            raise ValueError(f"--actors {n_actors} needs the learner in its own process (--learner process), "
                             f"not {settings.learner!r}")
        from tossingbot.loop.actors import actors_state

        multi_state = actors_state(state, n_actors, logged_if_fresh=start)
        start = multi_state["logged"]
    if resume:
        truncate_log(out_dir / "steps.jsonl", start)
    pretraining = None
    method = get_method(settings.method)
    pretrains = method.pretrains and ck is None  # a fresh model of a method that pre-trains (Regression-PoP)
    cell_io = build_io(settings, cell, seed=settings.seed + start) if pretrains or not multi else None
    try:
        if pretrains:
            pretraining = pretrain(method, learner, cell_io, cell, settings, quiet)
            (out_dir / "pretraining.json").write_text(json.dumps(pretraining, indent=1))
    except BaseException:
        cell_io.close()
        raise
    if multi and cell_io is not None:  # the actors have cells of their own
        cell_io.close()
    replay = ReplayBuffer(out_dir / "replay", alpha=learner.cfg.replay_alpha, seed=settings.seed)
    extra = {"settings": asdict(settings), "run_format_version": RUN_FORMAT_VERSION, "width": model.config.width,
             "precision": learner.precision, "model_config": asdict(model.config),
             "parameters": parameter_count(model)}
    if pretraining is not None or (ck is not None and "physics_pretraining" in ck):
        extra["physics_pretraining"] = pretraining if pretraining is not None else ck["physics_pretraining"]
    if not resume:  # a run's directory holds a checkpoint from its start: killed before its first, it resumes
        begun = {"step": start, "begun": True, **({"n_actors": n_actors} if multi else {})}
        save_checkpoint(out_dir / "checkpoint.pt", {**learner.state_dict(), "run_state": begun, **extra})
    progress = None if quiet else _progress(steps, time.perf_counter())
    if ray_address is not None:
        from tossingbot.loop.ray_actors import run_ray

        records = run_ray(settings, learner, replay, out_dir, steps, n_actors, multi_state, extra, ray_address,
                          progress, snapshot_every=snapshot_every)
        write_plots(out_dir)
        return records
    owner = build_owner(settings.learner, learner, replay, train=settings.train, infer_threads=settings.infer_threads,
                        train_threads=settings.threads, updates_per_step=settings.updates_per_step,
                        publish_every=settings.publish_every, nice=settings.learner_nice)
    if multi:
        from tossingbot.loop.actors import run_actors

        try:
            records = run_actors(settings, learner, owner, out_dir, steps, n_actors, multi_state, extra, progress,
                                 snapshot_every=snapshot_every)
        finally:
            owner.close()
        write_plots(out_dir)
        return records
    recorder = None
    if video:
        from tossingbot.analysis.video import VideoRecorder
        from tossingbot.cell.sim_io import sim_cell_of

        recorder = VideoRecorder(sim_cell_of(cell_io, f"--video {video}"), video)
    loop = build_loop(settings, cell, cell_io, owner, learner, seed=settings.seed + start)
    if state:
        restore_loop_state(loop, state)
    learn_online = settings.test_learning == "online"
    if learn_online:
        loop.on_refill = owner.restore  # each bin fill is tested from the weights as loaded
    try:
        records = run_loop(loop, steps, start, out_dir, settings.checkpoint_every, progress=progress, run_extra=extra,
                           learn_online=learn_online, snapshot_every=snapshot_every)
    finally:
        owner.close()
        if recorder is not None:
            recorder.close()
        cell_io.close()
    write_plots(out_dir)
    return records


def loop_config(settings: RunSettings) -> LoopConfig:
    """The ``LoopConfig`` of a run's settings."""
    expl = Exploration(anneal_steps=settings.anneal_steps) if settings.explore else NO_EXPLORATION
    return LoopConfig(method=settings.method, grasp_label=settings.grasp_label,
                      explored_miss_label=settings.explored_miss_label, exploration=expl,
                      throw_exploration=settings.throw_exploration,
                      landing_estimate=settings.landing_estimate, off_box_label=settings.off_box_label,
                      grasp_condition=settings.grasp_condition, train=settings.train, landing=settings.landing,
                      fall_frames=settings.fall_frames, decide=settings.decide, grasp_wrist=settings.grasp_wrist,
                      reset_below_probability=settings.reset_below_probability, bin_reset=settings.bin_reset,
                      min_grasp_height=settings.min_grasp_height, finger_landing=settings.finger_landing,
                      still_scene=settings.still_scene, failed_grasps=settings.failed_grasps)


def build_loop(settings: RunSettings, cell, cell_io: CellIO, owner, learner: Learner, seed: int) -> PickAndThrow:
    """The loop of a run on ``cell_io``, with the model owner ``owner`` and the rotations of ``learner``'s model."""
    cfg = learner.model.config
    return PickAndThrow(cell_io, cell, owner, LandingTracker.from_cell(cell, cell_io.overhead), loop_config(settings),
                        seed=seed, theta_of_rotation=cfg.angle, n_rotations=cfg.num_rotations,
                        paired_rotations=learner.cfg.pair_rotations)


def restore_loop_state(loop: PickAndThrow, state: dict) -> None:
    """Put back the loop state a checkpoint recorded (``PickAndThrow.resume_state``)."""
    loop.box_counts = list(state["box_counts"])
    loop.failures_in_a_row = int(state.get("failures_in_a_row", 0))
    loop.hopeless_in_a_row = int(state.get("hopeless_in_a_row", 0))  # recorded since 2026-12-22
    loop.rng.bit_generator.state = state["rng"]


def pretrain(method: Method, learner: Learner, cell_io: CellIO, cell, settings: RunSettings,
             quiet: bool = False) -> dict | None:
    """``method.pretrain`` of a fresh model (Regression-PoP's: tossingbot.learning.pretraining) on bin fills of
    the cell's side camera, with ``settings.infer_threads`` torch threads; the bin is refilled between the
    fills, so the run starts on a fresh one. Returns the method's summary (None: it has no pre-training)."""
    spec = HeightmapSpec.from_workspace(cell.workspace)

    def scenes(n: int) -> list:
        heightmaps = []
        for k in range(n):
            if k:
                cell_io.reset_if_empty(force=True)
            heightmaps.append(capture_heightmap(cell_io, spec))
        return heightmaps

    def show(k: int, n: int, loss: float) -> None:
        if not quiet and (k % 10 == 0 or k == n):
            print(f"\r{method.title} pre-training: {k}/{n} loss {loss:.4f}", end="", file=sys.stderr)
            if k == n:
                print(file=sys.stderr)

    threads = torch.get_num_threads()
    torch.set_num_threads(settings.infer_threads)  # the robot waits: every core trains
    try:
        return method.pretrain(learner, scenes, cell, settings, progress=show)
    finally:
        torch.set_num_threads(threads)


def write_plots(out_dir: Path) -> None:
    from tossingbot.analysis.plots import plot_success

    records = read_log(out_dir)
    if records:
        (out_dir / "plots").mkdir(exist_ok=True)
        plot_success(records, out_dir / "plots" / "success.png", window=min(100, max(5, len(records) // 5)),
                     title=f"{records[0]['method']}: {len(records)} steps")



"""Whether more SGD updates would make a run's residual grasp-dependent: the run's checkpoint trained on, in memory,
on a copy of its own replay (prioritised sampling, the run's optimiser and learning rates; the run's directory is not
touched), and after every ``every`` updates the throwing head's output at its greedy throws' executed pixels and at
their targets' conditions (the residual a greedy decision would now add), binned by where the fingers held the object
(the simulator's ``truth.grasp_in_object``), beside the labels the run stored for those throws.

The question it answers: the residual of a run at N steps and 3 updates per step is less grasp-dependent than its
labels (docs/RESULTS.md, "What the labels allow"); if the same network on the same data reaches the labels' spread
with a few thousand more updates, the run was short of updates (``--updates-per-step``), not of data or capacity.
The throws measured are in the replay the network trains on, so this measures fitting, not generalisation.
"""

from __future__ import annotations

import functools
import itertools
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from tossingbot.analysis.throw_labels import GRASP_BIN_EDGES, grasp_bin, object_centre_of_mass
from tossingbot.learning.checkpoint_file import load_checkpoint
from tossingbot.learning.learner import Learner
from tossingbot.learning.pretrained import model_of_checkpoint
from tossingbot.learning.replay import ReplayBuffer
from tossingbot.loop.log import read_log
from tossingbot.loop.settings import load_settings, trainer_config
from tossingbot.perception.heightmap import HeightmapStats, normalise


def _greedy_throw(r: dict) -> bool:
    return bool(r.get("throw")) and not r["throw"].get("explored") and not (r.get("grasp") or {}).get("explored")


def _step_grasp_bin(r: dict, edges) -> int | None:
    """``throw_labels.grasp_bin`` of a step's grasp (``truth.grasp_in_object``), or None where the log has no such
    truth."""
    truth = r.get("truth") or {}
    gi, com = truth.get("grasp_in_object"), object_centre_of_mass(truth.get("object"))
    return None if gi is None or com is None else grasp_bin(gi, com, edges)


def refit(run_dir: str | Path, updates: int, every: int, grasps_from: int = 0, edges=GRASP_BIN_EDGES,
          threads: int = 1) -> dict:
    """Train ``run_dir``'s checkpoint ``updates`` more SGD updates on a copy of its replay, measuring after every
    ``every`` (and before the first). The greedy throws measured: those of steps >= ``grasps_from`` whose sample is in
    the replay and whose grasp the simulator placed on an object.

    Returns {"run", "train_steps" (the checkpoint's), "throws", "edges", "points": [{"updates" (more than the
    checkpoint's), "bins": [{"low", "high", "n", "output_mean", "n_labels", "label_mean"}], "far_minus_near"}]}:
    output_mean the mean residual (m/s) the head now gives at the bin's greedy throws, label_mean the mean stored
    label of those that have one; far_minus_near the output of grasps 6-10 cm from the centre of mass minus that of
    grasps within 3 cm (with the default bins; None if either is empty), the learning issue's measure."""
    for name, v, lo in (("updates", updates, 0), ("every", every, 1), ("threads", threads, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} = {v!r} must be an integer >= {lo}")
    run_dir = Path(run_dir)
    if not (run_dir / "replay").is_dir() or not (run_dir / "checkpoint.pt").is_file():
        raise ValueError(f"{run_dir} holds no replay/ and checkpoint.pt (not a run directory, or one from before its "
                         f"first checkpoint)")
    settings = load_settings(run_dir)
    records = {r["step"]: r for r in read_log(run_dir)}
    ck = load_checkpoint(run_dir / "checkpoint.pt")
    model = model_of_checkpoint(ck, str(run_dir / "checkpoint.pt"))
    learner = Learner(model, functools.partial(normalise, stats=HeightmapStats.load(settings.stats)),
                      trainer_config(settings))
    learner.load_state_dict(ck)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _refit(run_dir, learner, model, ck, settings, records, updates, every, grasps_from, edges)
    finally:
        torch.set_num_threads(before)


def _refit(run_dir: Path, learner: Learner, model, ck: dict, settings, records: dict, updates: int, every: int,
           grasps_from: int, edges) -> dict:
    with tempfile.TemporaryDirectory(prefix="tossingbot-refit-") as tmp:
        shutil.copytree(run_dir / "replay", Path(tmp) / "replay")  # the priorities it appends stay in the copy
        replay = ReplayBuffer(Path(tmp) / "replay", alpha=learner.cfg.replay_alpha, seed=settings.seed)
        measured = []  # (bin, input tensor, rotation, row, col, condition, label)
        for sid in replay.ids:
            rec = replay.record(sid)
            r = records.get((rec.get("meta") or {}).get("step"))
            if r is None or r["step"] < grasps_from or not _greedy_throw(r):
                continue
            k = _step_grasp_bin(r, edges)
            if k is None:
                continue
            s = replay.get(sid)
            measured.append((k, learner._input(s.color, s.height), s.rotation, s.row, s.col, float(s.condition),
                             s.throw_label))
        if not measured:
            raise ValueError(f"{run_dir}: no greedy throw from step {grasps_from} on has its sample in the replay and "
                             f"a grasp on an object in the log")

        def measure(done: int) -> dict:
            model.eval()  # inference's batch norm: the running statistics
            out = []
            with torch.no_grad():
                for k, x, rot, row, col, cond, label in measured:
                    m = model.forward_maps(x, cond, [rot], cond)
                    out.append((k, float(m.throw.float()[0, row, col]), label))
            bins = []
            for k in range(len(edges) - 1):
                v = [o for kk, o, _ in out if kk == k]
                lab = [la for kk, _, la in out if kk == k and la is not None]
                bins.append({"low": float(edges[k]), "high": float(edges[k + 1]), "n": len(v),
                             "output_mean": float(np.mean(v)) if v else None, "n_labels": len(lab),
                             "label_mean": float(np.mean(lab)) if lab else None})
            near, far = bins[0]["output_mean"], bins[2]["output_mean"] if len(bins) > 2 else None
            return {"updates": done, "bins": bins,
                    "far_minus_near": None if near is None or far is None else far - near}

        points = [measure(0)]
        for u in range(1, updates + 1):
            s = replay.sample()
            replay.update_priority(s.id, learner.train_step(s)["priority"])
            if u % every == 0 or u == updates:
                points.append(measure(u))
    return {"run": str(run_dir), "train_steps": int(ck["train_steps"]), "throws": len(measured),
            "grasps_from": grasps_from, "edges": [float(e) for e in edges], "points": points}


def format_refit(name: str, r: dict) -> str:
    """A plain-text table of ``refit``'s result."""
    edges = r["edges"]
    spans = [f"{100 * lo:.0f}-{'' if hi == float('inf') else f'{100 * hi:.0f}'} cm"
             for lo, hi in itertools.pairwise(edges)]
    lines = [f"{name}: {r['throws']} greedy throws from step {r['grasps_from']} on; the checkpoint's "
             f"{r['train_steps']} updates plus those below, on a copy of the run's replay",
             "  more updates   " + "   ".join(f"{s:>14s}" for s in spans) + "   far - near (m/s)"]
    for p in r["points"]:
        cells = [f"{'-':>14s}" if b["output_mean"] is None else f"{b['output_mean']:+.3f} ({b['n']:3d})".rjust(14)
                 for b in p["bins"]]
        fmn = p["far_minus_near"]
        lines.append(f"  {p['updates']:12d}   " + "   ".join(cells) + f"   {'-' if fmn is None else f'{fmn:+.3f}'}")
    labels = [f"{'-':>14s}" if b["label_mean"] is None else f"{b['label_mean']:+.3f} ({b['n_labels']:3d})".rjust(14)
              for b in r["points"][0]["bins"]]
    lines.append("  stored labels  " + "   ".join(labels) + "   (mean, count)")
    return "\n".join(lines)

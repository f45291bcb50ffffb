"""Shipped model weights: export a run's checkpoint for shipping, and find the default one.

A run's ``checkpoint.pt`` holds the model, the optimiser's state, the loop's state and the run settings
(tens of MB with the optimiser's momentum). ``export_weights`` keeps what a new run or an evaluation
needs: the weights, the model config, the training steps, the settings and the step count, and drops the
optimiser (a run that starts from shipped weights starts a fresh optimiser, as after any ``--checkpoint``).

``average_weights`` writes the mean of several snapshots of one run (Polyak averaging of its SGD iterates,
as stochastic weight averaging does: Izmailov et al., 2018): single-sample updates at a constant learning rate
leave each snapshot a noisy point around where the run is going, and the mean of a few lies nearer its centre.

``default_weights(method)`` is the shipped file ``tossingbot/learning/checkpoints/<method>-seen.pt`` when it
exists, else None. ``tossingbot run`` and ``eval`` start from it unless ``--checkpoint`` or
``--from-scratch`` is given.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import torch

from tossingbot.learning.checkpoint_file import CHECKPOINT_VERSION, load_checkpoint, save_checkpoint
from tossingbot.learning.methods import get_method
from tossingbot.learning.model import MODEL_CONFIG_ADDED, ModelConfig, TossingNet, build_model

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"


def default_weights(method: str) -> Path | None:
    """The shipped weights for the registered method named ``method`` trained on the seen objects, or None if
    none ship; ValueError naming the registered methods for a name that is not one."""
    path = CHECKPOINT_DIR / f"{get_method(method).name}-seen.pt"
    return path if path.is_file() else None


def weights_to_load(method: str, checkpoint: str | None = None, from_scratch: bool = False,
                    resume: bool = False) -> str | None:
    """What a run or test of ``method`` starts from: ``checkpoint`` (--checkpoint), else the shipped weights
    (``default_weights``) unless ``from_scratch`` or ``resume`` (the run's own checkpoint); None: a fresh network.
    ``ValueError`` for a checkpoint with ``from_scratch``."""
    if checkpoint:
        if from_scratch:
            raise ValueError("--checkpoint and --from-scratch exclude each other")
        return str(checkpoint)
    if from_scratch or resume:
        return None
    path = default_weights(method)
    return str(path) if path else None


def model_config_of(state: dict, source: str = "checkpoint") -> ModelConfig:
    """The ``ModelConfig`` a checkpoint was trained with; raises ``ValueError`` naming what is wrong. A field the
    checkpoint does not record takes the value it was trained with (``MODEL_CONFIG_ADDED``: 16 rotations over
    360 deg, zero padding after normalisation), not today's default."""
    cfg = state.get("model_config")
    if cfg is None:
        if "width" not in state:
            raise ValueError(f"{source}: no 'model_config' or 'width' recorded; cannot rebuild its network")
        cfg = {"width": float(state["width"])}
    known = set(asdict(ModelConfig()))
    unknown = set(cfg) - known
    if unknown:
        raise ValueError(f"{source}: model_config has fields this code does not know: {sorted(unknown)}")
    cfg = {**{k: v for k, v in MODEL_CONFIG_ADDED.items() if k not in cfg}, **cfg}
    return ModelConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()})


def model_of_checkpoint(state: dict, source: str = "checkpoint", device: str = "cpu",
                        seed: int | None = None) -> TossingNet:
    """A fresh network built as checkpoint ``state``'s was trained (``model_config_of``), on ``device``, seeded if
    ``seed`` is given; its weights are the caller's to load (``Learner.load_state_dict``)."""
    cfg = model_config_of(state, source)
    model = build_model(device, cfg.width, seed=seed, **{k: v for k, v in asdict(cfg).items() if k != "width"})
    weights = state.get("model")
    if not isinstance(weights, dict):
        raise ValueError(f"{source} has no 'model' weights (a dict of tensors), got {type(weights).__name__}")
    for name, t in weights.items():
        if torch.is_tensor(t) and t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise ValueError(f"{source}: weight {name!r} has {int((~torch.isfinite(t)).sum())} non-finite values "
                             f"(NaN or inf) of {t.numel()}: a diverged or damaged checkpoint")
    missing, unexpected = [], []
    try:
        model.load_state_dict(weights)  # only to check they fit: the caller loads them (Learner.load_state_dict)
    except RuntimeError:
        own = model.state_dict()
        missing = [k for k in own if k not in weights]
        unexpected = [k for k in weights if k not in own]
        shapes = [k for k in own if k in weights and tuple(own[k].shape) != tuple(weights[k].shape)]
        raise ValueError(f"{source}: its weights do not fit the network its config describes ("
                         f"{len(missing)} missing, e.g. {missing[:3]}; {len(unexpected)} unexpected, e.g. "
                         f"{unexpected[:3]}; {len(shapes)} of another shape, e.g. {shapes[:3]})") from None
    return model


def run_steps_of(state: dict) -> int:
    """The run steps a checkpoint or weights file was saved at: a run's checkpoint has them in its run state
    (``step``; an actors run's ``logged`` lines), exported weights as ``run_steps``; 0 when neither says."""
    run_state = state.get("run_state") or {}
    if "actors" in run_state:
        return int(run_state.get("logged", 0))
    return int(run_state.get("step", state.get("run_steps", 0)))


def _load_versioned(path: str | Path) -> dict:
    """The checkpoint or weights file at ``path``; ``ValueError`` for another layout version."""
    state = load_checkpoint(path)
    if state.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"checkpoint {path}: version {state.get('version')} != {CHECKPOINT_VERSION}")
    return state


def _shippable(state: dict, cfg: ModelConfig) -> dict:
    """What a weights file keeps of ``state`` (a checkpoint or weights), trained with ``cfg``: no optimiser."""
    return {"version": CHECKPOINT_VERSION, "model": state["model"], "train_steps": int(state["train_steps"]),
            "trainer_config": state.get("trainer_config", {}), "model_config": asdict(cfg), "width": cfg.width,
            "settings": state.get("settings", {}), "run_steps": run_steps_of(state),
            "parameters": state.get("parameters"),
            **({"averaged_from": state["averaged_from"]} if "averaged_from" in state else {}),
            **({"run_format_version": state["run_format_version"]} if "run_format_version" in state else {})}


def export_weights(checkpoint: str | Path, out: str | Path, with_optimizer: bool = False) -> dict:
    """Write the shippable part of a run's ``checkpoint`` to ``out`` (atomically); returns what was written
    (without the weights) for the caller to report. ``with_optimizer`` keeps the optimiser's state too (SGD's
    momentum: as large again as the weights), so that ``run --continue-from`` the file restores it."""
    if Path(out).resolve() == Path(checkpoint).resolve():
        raise ValueError(f"export-weights: --out {out} is the checkpoint itself: the run's optimiser and run state "
                         f"would be lost; write the weights elsewhere")
    state = _load_versioned(checkpoint)
    slim = _shippable(state, model_config_of(state, str(checkpoint)))
    if with_optimizer:
        if "optimizer" not in state:
            raise ValueError(f"checkpoint {checkpoint} holds no optimiser state (exported without it?): "
                             f"--with-optimizer needs a run's checkpoint.pt or weights exported with it")
        slim["optimizer"] = state["optimizer"]
    save_checkpoint(out, slim)
    return {k: v for k, v in slim.items() if k not in ("model", "optimizer")} | {
        "path": str(out), "bytes": Path(out).stat().st_size, "optimizer": "optimizer" in slim}


def average_weights(checkpoints: Sequence[str | Path], out: str | Path) -> dict:
    """Write to ``out`` (atomically) the mean of the weights of ``checkpoints``, two or more snapshots of one run
    (its ``checkpoint.pt`` or exported weights at several step counts); returns what was written (without the
    weights) for the caller to report. Floating-point tensors (weights and batch norm's running statistics) are
    averaged in float64 and stored in their own type; counters (batch norm's tracked-batch counts) and everything
    else (settings, model config, step counts) are the newest snapshot's (the most run steps), and
    ``averaged_from`` lists every snapshot with its step counts, oldest first. No optimiser state is kept: the mean
    of momentum buffers belongs to no run (``run --continue-from`` the file starts a fresh optimiser).

    ``ValueError`` naming the file and what differs when the snapshots cannot be averaged: fewer than two, the
    same file twice, another method or network (model config), other tensor names or shapes, or non-finite
    weights. Whether they are one run's is the caller's to know: the mean of two runs trained apart is no model."""
    paths = [Path(c) for c in checkpoints]
    if len(paths) < 2:
        raise ValueError(f"average-weights: {len(paths)} checkpoint(s) given; averaging needs two or more")
    resolved = [p.resolve() for p in paths]
    if len(set(resolved)) != len(resolved):
        raise ValueError(f"average-weights: a checkpoint is given twice: {[str(p) for p in paths]}")
    if Path(out).resolve() in resolved:
        raise ValueError(f"average-weights: --out {out} is one of the checkpoints averaged; write elsewhere")
    snaps = []
    for p in paths:
        state = _load_versioned(p)
        model_of_checkpoint(state, str(p))  # its weights fit the network its config rebuilds, and are finite
        snaps.append((run_steps_of(state), int(state.get("train_steps", 0)), p, state))
    snaps.sort(key=lambda s: (s[0], s[1]))
    newest = snaps[-1][3]
    cfg, method = model_config_of(newest), (newest.get("settings") or {}).get("method")
    for _, _, p, state in snaps[:-1]:
        # one config and weights that fit it: the same tensor names and shapes as the newest's
        other = model_config_of(state, str(p))
        if other != cfg:
            diff = sorted(k for k, v in asdict(cfg).items() if v != asdict(other)[k])
            raise ValueError(f"average-weights: {p} is another network than {snaps[-1][2]} (model config differs "
                             f"in {diff}): only snapshots of one run can be averaged")
        if (state.get("settings") or {}).get("method") != method:
            raise ValueError(f"average-weights: {p} was trained as method "
                             f"{(state.get('settings') or {}).get('method')!r}, {snaps[-1][2]} as {method!r}")
    model = {}
    for k, t in newest["model"].items():
        if torch.is_tensor(t) and t.is_floating_point():
            model[k] = (sum(s[3]["model"][k].double() for s in snaps) / len(snaps)).to(t.dtype)
        else:
            model[k] = t
    avg = {**_shippable(newest, cfg), "model": model,
           "averaged_from": [{"path": str(p), "run_steps": rs, "train_steps": ts} for rs, ts, p, _ in snaps]}
    save_checkpoint(out, avg)
    return {k: v for k, v in avg.items() if k != "model"} | {"path": str(out), "bytes": Path(out).stat().st_size,
                                                             "optimizer": False}

"""Building the command line: options from a dataclass's fields, subcommands whose options are added when first
used, and the ``--json PATH`` option every reporting command shares."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from dataclasses import MISSING, Field, fields
from pathlib import Path


def _default_of(f: Field):
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return None


def add_dataclass_options(parser: argparse.ArgumentParser, cls: type,
                          where: Callable[[Field], bool] | None = None) -> None:
    """One option for each field of the dataclass ``cls`` whose metadata names a ``flag`` (and that ``where``, if
    given, keeps).

    Field metadata: ``flag`` (the option, e.g. ``"--grasp-label"``; its dest is the field's name), and optionally
    ``help`` (``{default}`` in it is replaced by the field's default, with ``str.format``), ``choices``, ``metavar``
    and ``type`` (what parses the value; default: the type of the field's default, ``str`` where that is None).
    A ``bool`` field is a switch (``store_true``; its default must be False), a ``list`` field takes one or more
    values. The options have no argparse default: one left out is absent from the parsed namespace, so that
    ``dataclass_from_args`` leaves the field to the dataclass's own default.
    """
    for f in fields(cls):
        meta = f.metadata
        if "flag" not in meta or (where is not None and not where(f)):
            continue
        default = _default_of(f)
        help_text = meta.get("help")
        kw = {"dest": f.name, "default": argparse.SUPPRESS, "help": help_text and help_text.format(default=default)}
        if isinstance(default, bool):
            if default:
                raise ValueError(f"{cls.__name__}.{f.name}: a switch ({meta['flag']}, store_true) needs the default "
                                 f"False, not {default!r}")
            kw["action"] = "store_true"
        else:
            value = default
            if isinstance(default, list):
                kw["nargs"] = "+"
                value = default[0] if default else None
            kw["type"] = meta.get("type", str if value is None else type(value))
            kw.update({k: meta[k] for k in ("choices", "metavar") if k in meta})
        parser.add_argument(meta["flag"], **kw)


def dataclass_from_args(cls: type, args: argparse.Namespace):
    """``cls`` from the options of ``add_dataclass_options`` given on the command line; the other fields take
    the dataclass's defaults (and its own validation applies)."""
    return cls(**{f.name: getattr(args, f.name) for f in fields(cls)
                  if "flag" in f.metadata and hasattr(args, f.name)})


class CommandParser(argparse.ArgumentParser):
    """A subcommand's parser whose options may be added when it is first used, to parse or to show its help:
    ``options(parser)`` given at construction. Building the whole command line then imports none of what
    those options need (the run options import the learner and torch, a bench its own module)."""

    def __init__(self, *args, options: Callable[[argparse.ArgumentParser], None] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self._options_to_add = options

    def _add_options(self) -> None:
        if self._options_to_add is not None:
            add, self._options_to_add = self._options_to_add, None
            add(self)

    def parse_known_args(self, args=None, namespace=None):
        self._add_options()
        return super().parse_known_args(args, namespace)

    def format_usage(self) -> str:
        self._add_options()
        return super().format_usage()

    def format_help(self) -> str:
        self._add_options()
        return super().format_help()


def _integer(text: str, lo: int, what: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer ({what})") from None
    if v < lo:
        raise argparse.ArgumentTypeError(f"{v} is below {lo} ({what})")
    return v


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (a count, a window), the error naming the value and the limit."""
    return _integer(text, 1, "a count: at least 1")


def non_negative_int(text: str) -> int:
    """An argparse type: an integer >= 0 (warm-up steps, say)."""
    return _integer(text, 0, "at least 0")


def _real(text: str, lo: float, strict: bool, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number ({what})") from None
    if not (math.isfinite(v) and (v > lo if strict else v >= lo)):
        raise argparse.ArgumentTypeError(f"{v} is not {what}")
    return v


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    return _real(text, 0.0, True, "a finite number > 0")


def non_negative_float(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    return _real(text, 0.0, False, "a finite number >= 0")


def seed_int(text: str) -> int:
    """An argparse type: a random seed, an integer >= 0 (numpy's generators take no negative seed)."""
    return _integer(text, 0, "a seed: an integer >= 0")


def add_json_option(parser: argparse.ArgumentParser) -> None:
    """``--json PATH``: where ``write_json`` writes the command's report."""
    parser.add_argument("--json", metavar="PATH")


#: the files of a run directory (``tossingbot run``) that a report must never replace
RUN_FILES = ("steps.jsonl", "run.json", "checkpoint.pt", "continued_from.json", "pretraining.json")


def check_output_file(path: str | None, option: str = "--json") -> None:
    """Refuse (``ValueError`` naming the option and the path) a report's output that is a directory, or one of the
    files of a run directory (``RUN_FILES``, where the directory holds a ``steps.jsonl`` or ``run.json``): a
    report written there would replace the run's own data. Called before the command runs."""
    if not path:
        return
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option} {path} is a directory; give a file path")
    if p.name in RUN_FILES and ((p.parent / "steps.jsonl").exists() or (p.parent / "run.json").exists()):
        raise ValueError(f"{option} {path} is a run's own {p.name}: the report would replace it; write it elsewhere")


def write_json(path: str | None, data: dict) -> None:
    """Write ``data`` to ``path`` (the ``--json`` option) atomically, if given, and say so (its directory is made
    if missing; ``tossingbot.cli.main`` has refused a directory or a run's own file with ``check_output_file``)."""
    if path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(p.suffix + ".tmp")
        tmp.write_text(json.dumps(data, indent=1))
        tmp.replace(p)
        print(f"wrote {p}")


def percent(x: float | None) -> str:
    """A fraction (0..1) as a percentage with one decimal, for the CLI's tables; "-" for None."""
    return "-" if x is None else f"{100 * x:.1f}"

"""What ``--overwrite`` may replace: a folder that playful made, or an empty one; never an input.

``play shard``, ``play train`` and ``play demo`` each describe the folder they write as
an ``Output``: the names of its top-level entries, and the record inside it that says
playful wrote it (a shard set's manifest.json, a run's config.json, a demo's demo.json).

    SHARD_SET = Output("a playful shard set", ("train-*.tar", ..., "manifest.json"), _not_a_shard_set)
    check_inputs(out, {"the catalog it reads": catalog})  # always: OUT is not, and holds not, an input
    check_not_working_folder(out)                         # OUT is renamed or removed as a whole
    check_replaceable(out, SHARD_SET)                     # before deleting anything in OUT

A refusal names the folder, why it is not playful's, and a few of its entries.
"""

from __future__ import annotations

import fnmatch
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Output", "check_inputs", "check_not_working_folder", "check_replaceable", "json_record"]

SHOWN = 5  # entries named in a refusal


@dataclass(frozen=True)
class Output:
    """The folder one command writes.

    ``entries``: fnmatch patterns of every top-level name it may hold (temporary names
    included). ``reason_not_ours(folder)``: None when the folder's own record says playful
    wrote it, else why not (e.g. "no readable manifest.json").
    """

    what: str
    entries: tuple[str, ...]
    reason_not_ours: Callable[[Path], str | None]

    def owns(self, name: str) -> bool:
        return any(fnmatch.fnmatchcase(name, p) for p in self.entries)


def _listing(names: list[str], shown: int = SHOWN) -> str:
    """'a, b/, c and 4 more'."""
    names = sorted(names)
    head = ", ".join(names[:shown])
    return head + (f" and {len(names) - shown} more" if len(names) > shown else "")


def _names(folder: Path) -> list[str]:
    return [p.name + ("/" if p.is_dir() else "") for p in folder.iterdir()]


def _foreign(folder: Path, output: Output) -> list[str]:
    """Top-level entries of ``folder`` that ``output`` never writes (folders end in '/')."""
    return [n for n in _names(folder) if not output.owns(n.rstrip("/"))]


def json_record(path: Path) -> tuple[dict | None, str]:
    """(the JSON object in ``path``, "") or (None, why it is not one) — for ``reason_not_ours``."""
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        return None, f"no {path.name}"
    except (OSError, ValueError) as err:
        return None, f"no readable {path.name} ({err})"
    if not isinstance(record, dict):
        return None, f"no readable {path.name} (it holds a {type(record).__name__}, not an object)"
    return record, ""


def check_inputs(folder: Path, inputs: Mapping[str, Path], flag: str = "--out") -> None:
    """ValueError when ``folder`` is one of ``inputs`` (description -> path) or holds one."""
    here = Path(folder).resolve()
    for what, path in inputs.items():
        path = Path(path).resolve()
        if path == here or here in path.parents:
            where = "is" if path == here else f"holds ({path.relative_to(here)})"
            raise ValueError(f"{flag} {folder} {where} {what}, {path}; playful never writes over its input: "
                             f"choose another {flag}")


def check_not_working_folder(folder: Path, flag: str = "--out") -> None:
    """ValueError when ``folder`` is the current folder or one above it: the output is swapped into place
    (renamed, or removed and made again), which the folder a process runs in cannot be."""
    here, cwd = Path(folder).resolve(), Path.cwd().resolve()
    if here == cwd or here in cwd.parents:
        which = "the current folder" if here == cwd else "a folder above the current one"
        raise ValueError(f"{flag} {folder} is {which} ({here}); name a new or playful-made folder, "
                         f"e.g. {flag} {Path(folder) / 'out'}")


def check_replaceable(folder: Path, output: Output, flag: str = "--out") -> None:
    """ValueError unless ``folder`` may be deleted: missing, empty, or ``output`` with nothing foreign in it."""
    folder = Path(folder)
    if not folder.exists():
        return
    if not folder.is_dir():
        raise ValueError(f"{flag} {folder} exists and is not a folder; playful replaces only {output.what}")
    names = _names(folder)
    if not names:
        return
    reason = output.reason_not_ours(folder)
    foreign = _foreign(folder, output)
    if reason is None and not foreign:
        return
    if reason:
        found = f"is not {output.what} ({reason}); it holds {_listing(names)}"
    else:
        found = f"holds {output.what} and also {_listing(foreign)}, which playful did not write there"
    raise ValueError(f"{flag} {folder} {found}. playful replaces only {output.what} or an empty folder: "
                     f"choose another {flag}, or move those files yourself")

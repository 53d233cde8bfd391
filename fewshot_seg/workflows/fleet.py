"""A fleet's logs: ``fewshot map`` and ``fewshot select`` of many logs, through the launcher.

Robots bring back many logs a day. Given several logs (a list, or glob patterns that the
command expands itself when the shell did not), each log is one :class:`~launch.Task` run by
the launcher ``fewshot experiment`` uses (``workflows.launch``): here, ``--jobs`` at a time in
worker processes, or one submitit job per log (``--launcher submitit``: SLURM, or submitit's
local cluster). The output::

    OUT/
      fleet.yaml            # the command, its logs (name -> path) and options
      <log name>/           # one output per log (a map folder, a selection folder),
                            # written atomically: complete or absent
      status/<log name>.json  # queued / running / done / failed (with its last error line)
      submitit/             # the jobs' logs (submitit)

Resumable: a log whose output is complete is skipped when the command is run again, a
failed or killed one runs again. ``--status OUT`` prints each log's state.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from fewshot_seg.core.atomic import atomic_write_text
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.workflows.launch import (
    CellStatus,
    LaunchOptions,
    Task,
    run_tasks_locally,
    submit_tasks,
)

#: The file whose presence says a log's output is complete, per command.
COMPLETE = {"map": "map.yaml", "select": "selection.csv"}


def expand_logs(patterns: list[Path]) -> dict[str, Path]:
    """The logs named by ``patterns`` (paths or glob patterns), as log name -> folder.

    Raises:
        FewshotError: a pattern matches nothing, a path is not a folder, or two logs share
            a folder name (their outputs would collide).
    """
    logs: dict[str, Path] = {}
    for pattern in patterns:
        text = str(pattern)
        matches = sorted(glob.glob(text)) if glob.has_magic(text) else [text]
        if not matches:
            raise FewshotError(pattern, "matches no log folder")
        for match in matches:
            path = Path(match)
            if not path.is_dir():
                raise FewshotError(path, "not a folder (a log folder was expected)")
            name = path.name or path.resolve().name  # the name given (a link's own)
            if name in logs and logs[name].resolve() != path.resolve():
                raise FewshotError(path, f"another log is also named {name!r} ({logs[name]})")
            logs[name] = path
    return logs


def is_fleet(patterns: list[Path], launch: LaunchOptions) -> bool:
    """Whether a command's inputs are a fleet (several logs, a glob, or a launcher asked for)."""
    return (
        len(patterns) > 1
        or any(glob.has_magic(str(p)) for p in patterns)
        or launch.launcher != "local"
        or launch.jobs > 1
    )


def run_fleet(
    command: str,
    logs: dict[str, Path],
    out: Path,
    *,
    function: Callable[..., Any],
    args: tuple[Any, ...],
    launch: LaunchOptions,
    step: Callable[[str], None],
    overwrite: bool = False,
    record: dict[str, Any] | None = None,
) -> list[tuple[str, str]]:
    """Run ``function(log, OUT/<name>, *args)`` for every log whose output is not complete.

    Args:
        command: ``map`` or ``select`` (what ``fleet.yaml`` and ``--status`` say).
        logs: log name -> folder (:func:`expand_logs`).
        out: the fleet's folder (created).
        function: module-level, picklable: writes one log's output atomically.
        args: its further arguments (picklable).
        launch: the launcher and its options.
        step: a line of progress.
        overwrite: run every log again, replacing its output.
        record: options written into ``fleet.yaml``.

    Returns:
        (log name, last error line) of every log that failed.
    """
    launch.check()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        out / "fleet.yaml",
        yaml.safe_dump(
            {
                "command": command,
                "logs": {n: str(p.resolve()) for n, p in logs.items()},
                "options": record or {},
            },
            sort_keys=False,
        ),
    )
    todo = []
    for name, log in logs.items():
        if not overwrite and (out / name / COMPLETE[command]).is_file():
            step(f"{name}: done before, kept")
            continue
        todo.append(Task(name, _one_log, (function, str(log), str(out), name, overwrite, args)))
    if not todo:
        return []
    step(f"{len(todo)} of {len(logs)} logs to run ({launch.launcher})")
    if launch.launcher == "submitit":
        return submit_tasks(todo, out, options=launch, step=step, job_name=f"fewshot_{command}")
    return run_tasks_locally(todo, launch.jobs, step)


def _one_log(
    function: Callable[..., Any],
    log: str,
    out: str,
    name: str,
    overwrite: bool,  # noqa: FBT001 - a Task's arguments are positional
    args: tuple[Any, ...],
) -> None:
    """One log of a fleet under its status (and lock): ``function(log, OUT/name, *args)``."""
    with CellStatus(Path(out), name).running():
        function(Path(log), Path(out) / name, *args, overwrite=overwrite)


def fleet_status(out: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Each log of the fleet in ``out``: its state (``done``, ``running``, ``failed``...).

    Raises:
        FewshotError: ``out`` has no ``fleet.yaml``.
    """
    out = Path(out)
    path = out / "fleet.yaml"
    if not path.is_file():
        raise FewshotError(out, "not a fleet folder (no fleet.yaml)")
    meta = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    complete = COMPLETE.get(meta.get("command", ""), "")
    rows = []
    for name in meta.get("logs", {}):
        status = CellStatus(out, name).read()
        if complete and (out / name / complete).is_file() and status["state"] != "running":
            status["state"] = "done"
        elif status["state"] == "done":
            status["state"] = "failed"
            status["error"] = f"{name}/{complete} is missing"
        rows.append(status)
    return rows


def status_line(row: dict[str, Any]) -> str:
    """One line of ``--status``: the log, its state, then where it runs or its last error."""
    text = f"{row['run']}: {row['state']}"
    if row["state"] == "running" and row.get("host"):
        text += f" (on {row['host']}, pid {row.get('pid')})"
    if row["state"] == "failed" and row.get("error"):
        text += f": {row['error']}"
    return text


def select_log(
    log: Path, out: Path, checkpoint: Path, options: Any, settings: Any, *, overwrite: bool
) -> None:
    """``fewshot select`` of one log of a fleet (``select_frames``'s arguments reordered)."""
    from fewshot_seg.select.selection import select_frames

    select_frames(log, checkpoint, out, options=options, config=settings, overwrite=overwrite)

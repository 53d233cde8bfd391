"""Running the cells of a ``fewshot experiment`` grid, and any other list of tasks.

One after another in this process (``--launcher local``) or as cluster jobs through submitit
(``--launcher submitit``, SLURM, or submitit's ``local`` cluster of subprocesses), with a status
file per cell. :class:`Task`, :func:`run_tasks_locally` and :func:`submit_tasks` are the same
launcher for other work: a fleet's logs (``fewshot map`` / ``fewshot select`` of many logs,
``workflows.fleet``).

A cell trains with ``resume`` (a run folder left by a killed or pre-empted job continues
from its last state, one with no state starts again) and then evaluates. Its status is
``OUT/status/<run>.json`` (``queued``, ``running``, ``stopped``, ``failed`` with the last error
line, ``done``) beside a lock file that the running process holds: a ``running`` status
whose lock nobody holds belongs to a process that was killed.

Pre-emption of a submitit job: submitit's own handler of its signal (SIGUSR2 by default) is
called by the training loop after it has written its mid-epoch state; submitit then requeues
the job (:meth:`TaskJob.checkpoint` resubmits the same call) and the requeued job resumes.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fewshot_seg.core.atomic import atomic_write_text
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.locks import is_locked, try_lock
from fewshot_seg.formats.eval_report import metrics_path, read_eval_metrics
from fewshot_seg.workflows.experiment_cell import checkpoint_of, train_cell
from fewshot_seg.workflows.experiment_config import Experiment, RunSpec, eval_options

StepCallback = Callable[[str], None]
LAUNCHERS = ("local", "submitit")


@dataclass(frozen=True)
class LaunchOptions:
    """Where the cells of a grid run.

    Attributes:
        launcher: ``local`` (this process, one cell after another) or ``submitit``.
        cluster: submitit's cluster: None (SLURM when ``sbatch`` is on the PATH, else
            submitit's local subprocesses), ``slurm`` or ``local``.
        partition: the SLURM partition (``--slurm-partition``).
        gpus_per_run: GPUs of each run's job; with more than 1 the job runs one task per
            GPU and the run trains with DistributedDataParallel over them.
        cpus_per_run: CPU cores of each run's job.
        time_min: each job's time limit in minutes (a pre-empted or timed-out job is
            requeued and resumes).
        array_parallelism: at most this many of the grid's jobs run at once (SLURM array).
        jobs: ``local``: this many cells at once, each in a process of its own with an even
            share of the cores as torch threads (1: one after another, here).
    """

    launcher: str = "local"
    cluster: str | None = None
    partition: str | None = None
    gpus_per_run: int = 1
    cpus_per_run: int = 8
    time_min: int = 240
    array_parallelism: int = 16
    jobs: int = 1

    def check(self) -> None:
        """Refuse an unknown launcher or cluster and counts below their minimum (exit 2)."""
        if self.launcher not in LAUNCHERS:
            raise FewshotError("--launcher", f"expected one of {', '.join(LAUNCHERS)}")
        if self.cluster not in (None, "slurm", "local"):
            raise FewshotError("--submitit-cluster", "expected slurm or local")
        for name, value in (
            ("--gpus-per-run", self.gpus_per_run),
            ("--time-min", self.time_min),
            ("--array-parallelism", self.array_parallelism),
            ("--jobs", self.jobs),
        ):
            if value < (0 if name == "--gpus-per-run" else 1):
                raise FewshotError(name, f"{value} is too small")


# ----------------------------------------------------------------------------- status


class CellStatus:
    """``OUT/status/<run>.json`` and the lock its running process holds."""

    def __init__(self, out: Path, name: str) -> None:
        self.name = name
        self.path = Path(out) / "status" / f"{name}.json"
        self.lock = self.path.with_suffix(".lock")
        self.job = self.path.with_suffix(".job")  # the id of its last submitted job

    def write(self, state: str, **fields: Any) -> None:
        """Write the cell's ``state`` (and extra ``fields``) atomically, with the time."""
        document = {"run": self.name, "state": state, "time": time.time(), **fields}
        atomic_write_text(self.path, json.dumps(document) + "\n")

    def read(self) -> dict[str, Any]:
        """The cell's status; a ``running`` one whose process is gone reads ``failed``."""
        if not self.path.is_file():
            return {"run": self.name, "state": "pending"}
        try:
            document = json.loads(self.path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            return {"run": self.name, "state": "unknown"}
        if document.get("state") == "running" and not self.held():
            document["state"] = "failed"
            document["error"] = "the process stopped without an error (killed?)"
        if not document.get("job") and self.job.is_file():
            document["job"] = self.job.read_text(encoding="utf-8").strip()
        return document

    def held(self) -> bool:
        """Whether a live process holds the cell's lock (it is running now)."""
        return is_locked(self.lock)

    @contextlib.contextmanager
    def running(self) -> Iterator[None]:
        """Hold the cell's lock and record running, then done, stopped or failed."""
        from fewshot_seg.core.errors import Terminated
        from fewshot_seg.train.preemption import Preempted

        self.lock.parent.mkdir(parents=True, exist_ok=True)
        handle = try_lock(self.lock)
        if handle is None:
            raise FewshotError(self.path, "this run is being run by another process")
        try:
            job = os.environ.get("SLURM_JOB_ID") or os.environ.get("SUBMITIT_LOCAL_JOB_ID")
            self.write("running", pid=os.getpid(), host=socket.gethostname(), job=job)
            try:
                yield
            except (Preempted, Terminated, SystemExit, KeyboardInterrupt) as exc:
                self.write("stopped", error=_last_line(exc))
                raise
            except BaseException as exc:
                self.write("failed", error=_last_line(exc))
                raise
            self.write("done")
        finally:
            handle.close()


def _last_line(exc: BaseException) -> str:
    if isinstance(exc, FewshotError):
        return f"error: {exc}"
    if isinstance(exc, SystemExit):
        return "stopped (requeued by the scheduler)" if exc.code == -1 else f"exit {exc.code}"
    lines = traceback.format_exception_only(type(exc), exc)
    return (lines[-1] if lines else type(exc).__name__).strip()


def grid_status(experiment: Experiment, out: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The status of every cell of a grid, in grid order (``done`` also gives its mIoU)."""
    out = Path(out)
    rows = []
    for spec in experiment.runs():
        status = CellStatus(out, spec.name).read()
        report = out / "runs" / spec.name / "eval"
        if metrics_path(report).is_file():
            status["state"] = "done"
            status["miou"] = read_eval_metrics(report)["miou"]
        elif status["state"] == "done":
            status["state"] = "failed"
            status["error"] = "eval/metrics.json is missing"
        rows.append(status)
    return rows


# ----------------------------------------------------------------------------- one cell


def run_cell(experiment: Experiment, spec: RunSpec, out: Path, *, step: StepCallback) -> None:
    """Train (resuming whatever a killed attempt left) and evaluate one cell of the grid."""
    from fewshot_seg.evaluate.evaluate import evaluate_dataset

    run = out / "runs" / spec.name
    if not _is_main_process():  # another task of a multi-GPU job: rank 0 keeps the status
        train_cell(experiment, spec, run, step=step)
        return
    with CellStatus(out, spec.name).running():
        started = time.perf_counter()
        train_cell(experiment, spec, run, step=step)
        trained = time.perf_counter()
        test = experiment.datasets[spec.setting.test]
        checkpoint = checkpoint_of(run, experiment.checkpoint)
        options = eval_options(experiment, checkpoint)
        evaluate_dataset(test, run / "eval", checkpoint, options=options)
        seconds = {"train": trained - started, "eval": time.perf_counter() - trained}
        atomic_write_text(run / "seconds.json", json.dumps(seconds))


def _local_job(job: tuple[Experiment, str, str, int]) -> str:
    """One cell in a worker process of :func:`run_cells_locally` (its name back)."""
    import torch

    experiment, name, out, threads = job
    torch.set_num_threads(threads)
    spec = next(s for s in experiment.runs() if s.name == name)
    run_cell(experiment, spec, Path(out), step=lambda text: None)
    return name


def run_cells_locally(
    experiment: Experiment, specs: list[RunSpec], out: Path, *, jobs: int, step: StepCallback
) -> None:
    """Run ``specs`` here, ``jobs`` at a time in worker processes, in grid order.

    Each worker trains with ``cores // jobs`` torch threads (at least one): on a small CPU
    two one-thread trainings of a small model beat one two-thread training, whose OpenMP
    threads spend their time waiting for each other (docs/training.md). A stop signal kills
    the workers (:mod:`fewshot_seg.core.parallel`); their runs resume when the command is
    run again.
    """
    from fewshot_seg.core.parallel import parallel_map, threads_per_worker

    if jobs <= 1 or len(specs) <= 1:
        for spec in specs:
            run_cell(experiment, spec, out, step=step)
        return
    workers = min(jobs, len(specs))
    threads = threads_per_worker(workers)
    step(f"{len(specs)} runs, {workers} at a time ({threads} torch thread(s) each)")
    work = [(experiment, spec.name, str(out), threads) for spec in specs]
    for name in parallel_map(_local_job, work, workers=workers):
        step(f"{name}: done")


def _is_main_process() -> bool:
    return int(os.environ.get("RANK", "0")) == 0


@dataclass(frozen=True)
class Task:
    """One job of a launch: ``function(*args)``, its status kept as ``OUT/status/<name>.json``.

    ``function`` (a module-level, picklable callable) keeps its own status with
    :class:`CellStatus` (a grid cell's, a log's map): the launchers only start it.
    """

    name: str
    function: Callable[..., Any]
    args: tuple[Any, ...]


class TaskJob:
    """The callable a submitit job runs: one :class:`Task`'s ``function(*args)``.

    ``checkpoint`` makes it requeueable (submitit calls it on pre-emption or time-out and
    resubmits the same call).
    """

    def __call__(self, function: Callable[..., Any], *args: Any) -> Any:
        """Run ``function(*args)``; a job of several tasks (one per GPU) exports DDP's setup."""
        import submitit

        environment = submitit.JobEnvironment()
        if environment.num_tasks > 1:  # one task per GPU: DDP over the job's tasks
            submitit.helpers.TorchDistributedEnvironment().export(set_cuda_visible_devices=False)
        return function(*args)

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        """Submitit's requeue hook: the same call again (the task resumes from its state)."""
        import submitit

        return submitit.helpers.DelayedSubmission(self, *args, **kwargs)


def _grid_cell(experiment: Experiment, name: str, out: str) -> str:
    """The cell ``name`` of ``experiment`` into ``out`` (a submitted job); its name back."""
    spec = next(s for s in experiment.runs() if s.name == name)
    run_cell(experiment, spec, Path(out), step=lambda text: print(text, flush=True))
    return name


def _call_task(task: Task) -> tuple[str, str | None]:
    """A task in a worker of :func:`run_tasks_locally`: (name, last error line or None)."""
    try:
        task.function(*task.args)
    except Exception as exc:  # recorded in its status; the other tasks go on
        return task.name, _last_line(exc)
    return task.name, None


def run_tasks_locally(tasks: list[Task], jobs: int, step: StepCallback) -> list[tuple[str, str]]:
    """Run ``tasks`` here, ``jobs`` at a time in worker processes; one failing stops no other.

    Returns:
        (name, last error line) of every task that failed.
    """
    from fewshot_seg.core.parallel import parallel_map

    failures = []
    for name, error in parallel_map(_call_task, tasks, workers=max(1, min(jobs, len(tasks)))):
        step(f"{name}: done" if error is None else f"{name}: failed: {error}")
        if error is not None:
            failures.append((name, error))
    return failures


def submit_cells(
    experiment: Experiment,
    specs: list[RunSpec],
    out: Path,
    *,
    options: LaunchOptions,
    step: StepCallback,
) -> list[tuple[str, str]]:
    """Send each cell to the cluster as a job of one array, wait for all of them.

    Returns:
        (run, last error line) of every job that did not finish.
    """
    tasks = [Task(s.name, _grid_cell, (experiment, s.name, str(out))) for s in specs]
    return submit_tasks(
        tasks, out, options=options, step=step, job_name=f"fewshot_{experiment.name}"
    )


def submit_tasks(
    tasks: list[Task], out: Path, *, options: LaunchOptions, step: StepCallback, job_name: str
) -> list[tuple[str, str]]:
    """Send each task to the cluster as a job of one array (SLURM or submitit's local), wait.

    Statuses are ``OUT/status/<task>.json`` (``queued`` before submitting), the jobs' logs
    ``OUT/submitit/<job id>/``.

    Returns:
        (task, last error line) of every job that did not finish.
    """
    try:
        import submitit
    except ImportError:
        raise FewshotError(
            "--launcher", "submitit is not installed: pip install 'fewshot-seg[slurm]'"
        ) from None
    cluster = options.cluster
    if cluster is None and shutil.which("sbatch") is None:
        cluster = "local"
    executor = submitit.AutoExecutor(folder=out / "submitit" / "%j", cluster=cluster)
    per_node = max(1, options.gpus_per_run)
    parameters: dict[str, Any] = {
        "name": job_name,
        "timeout_min": options.time_min,
        "tasks_per_node": per_node,
        "cpus_per_task": max(1, options.cpus_per_run // per_node),
        "slurm_array_parallelism": options.array_parallelism,
    }
    if options.gpus_per_run:
        parameters["gpus_per_node"] = options.gpus_per_run
    if options.partition:
        parameters["slurm_partition"] = options.partition
    executor.update_parameters(**parameters)
    for task in tasks:  # before submitting: a job that starts at once then says running
        CellStatus(out, task.name).write("queued")
    with executor.batch():
        jobs = [executor.submit(TaskJob(), t.function, *t.args) for t in tasks]
    for task, job in zip(tasks, jobs, strict=True):
        atomic_write_text(CellStatus(out, task.name).job, f"{job.job_id}\n")
        step(f"{task.name}: job {job.job_id}")
    failures = []
    for task, job in zip(tasks, jobs, strict=True):
        try:
            job.result()
            step(f"{task.name}: done")
        except Exception as exc:  # the job's own error, or the scheduler's
            status = CellStatus(out, task.name).read()
            line = status.get("error") or _last_line(exc).splitlines()[-1]
            if status["state"] in ("queued", "running"):
                CellStatus(out, task.name).write("failed", error=line, job=str(job.job_id))
            failures.append((task.name, line))
            step(f"{task.name}: failed: {line}")
    return failures

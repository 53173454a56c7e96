"""Running the stages: finished-stage markers, one stage, and many at once with ``--jobs`` or as Ray tasks."""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import signal
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from crl.config import ReproduceConfig, differences, to_dict, without_roles
from crl.errors import DiskFullError, UserError, disk_full_is_user_error
from crl.files import atomic_write_text
from crl.jsonio import read_record, strict_dumps
from crl.locks import writing_for
from crl.orphans import exit_with_parent
from crl.pool import ray_session
from crl.progress import duration as _duration
from crl.progress import logging_level, setup_logging
from crl.reproduce.stages import Stage
from crl.reproduce.time_model import critical_paths, startable
from crl.run_files import STAGES_DIR


@dataclass
class ReproduceResult:
    out: Path
    report: Path | None
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    estimate_s: float = 0.0
    notes: dict[str, str] = field(default_factory=dict)
    """How a stage ran when not plainly: resumed (and from what), or redone because its outputs were damaged."""
    wall_s: float = 0.0
    """Wall-clock time of the stages this call ran (with --jobs > 1 less than their sum)."""
    span_s: float = 0.0
    """Wall-clock time of every finished stage, across calls (``stage_span``)."""

    def summary(self) -> str:
        if self.report is None:
            return f"dry run: {len(self.ran) + len(self.skipped)} stages, estimated {_duration(self.estimate_s)}"
        return (f"{self.out}: ran {len(self.ran)} stage(s) in {_duration(self.wall_s)}, skipped {len(self.skipped)} "
                f"finished before; report {self.report}")


STUDY_KEPT = "the finished stages are kept: free some space and run the same crl reproduce command again to go on"


@contextlib.contextmanager
def disk_full_in_study(where, kept: str):
    """A full disk as one line naming ``where`` (or the file a stage named) and what ``kept`` says: a stage's own
    advice (``--resume``) is replaced, since in a study the same reproduce command goes on."""
    try:
        with disk_full_is_user_error(where, kept):
            yield
    except DiskFullError as error:
        raise DiskFullError(error.where, error.reason, kept) from None


# ---------------------------------------------------------------- markers


def _marker(out: Path, stage: Stage) -> Path:
    return out / STAGES_DIR / f"{stage.id}.json"


def _started(out: Path, stage: Stage) -> Path:
    """What a started stage was made from, written before it runs: a run killed mid-way is resumed only on those."""
    return out / STAGES_DIR / f"{stage.id}.started.json"


def inputs_of(stage: Stage, by_id: dict[str, Stage], digests: dict[str, str]) -> dict[str, str]:
    """Per stage it needs, the digest of what it reads of that stage (``StageKind.output_digest``). ``digests``
    keeps each one taken: a finished stage's outputs no longer change, and an evaluation needs every run."""
    for need in stage.needs:
        if need not in digests:
            digests[need] = by_id[need].protocol.output_digest(by_id[need].config)
    return {need: digests[need] for need in stage.needs}


def recorded_inputs(out: Path, stage: Stage) -> dict | None:
    """The inputs its marker (else its started record) says it was made from; None where neither says (a stage
    never started, or finished by a crl from before inputs were recorded)."""
    if _marker(out, stage).is_file():
        return read_marker(out, stage).get("inputs")
    if _started(out, stage).is_file():
        return read_record(_started(out, stage), f"stage {stage.id}'s start record", "delete it to run the stage "
                           "afresh", keys=("inputs",))["inputs"]
    return None


def stale_needs(out: Path, stages: list[Stage], done: set[str]) -> dict[str, str]:
    """Which finished stages must run again because what they were made from will change or has: a stage they need
    runs again, or its outputs differ from those recorded in their marker. Per such stage, why."""
    by_id = {s.id: s for s in stages}
    why: dict[str, str] = {}
    digests: dict[str, str] = {}  # only of stages that stay done
    for stage in stages:  # in the plan's order: every stage after the ones it needs
        if stage.id not in done:
            continue
        again = [need for need in stage.needs if need not in done]
        recorded = recorded_inputs(out, stage)
        changed = []
        if not again and recorded is not None:  # a marker from before inputs were recorded is trusted
            changed = [need for need, digest in inputs_of(stage, by_id, digests).items()
                       if recorded.get(need) != digest]
        if again or changed:
            done.discard(stage.id)
            why[stage.id] = (f"made from {again[0]}, which runs again: kept if that gives the same output" if again
                             else f"runs again: the output of {changed[0]}, which it was made from, has changed")
    return why


def prepare_stage(out: Path, stage: Stage, inputs: dict[str, str]) -> tuple[bool, str | None]:
    """Just before a stage runs, what it needs having finished (``inputs``: their digests now): an earlier finished
    run made from the same inputs is kept (nothing runs), one made from other inputs (or from unrecorded ones) is
    set aside so that it is not resumed; then the inputs it starts from are recorded. Returns whether the earlier
    run is kept, and a note for REPORT.md."""
    recorded = recorded_inputs(out, stage)
    marker = _marker(out, stage)
    if marker.is_file() and recorded == inputs and outputs_problem(stage) is None:
        return True, "kept: what it was made from is unchanged"
    note = None
    if recorded != inputs and (recorded is not None or marker.is_file()):
        moved = stage.protocol.set_aside(stage.config)
        marker.unlink(missing_ok=True)
        if moved is not None:
            note = f"started afresh: the run made from other inputs was moved to {moved.name}"
    started = _started(out, stage)
    started.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(started, strict_dumps({"id": stage.id, "inputs": inputs}, indent=1))
    return False, note


def read_marker(out: Path, stage: Stage) -> dict:
    """A finished stage's marker; a damaged one is one line that says how to run the stage again."""
    path = _marker(out, stage)
    return read_record(path, f"stage {stage.id}'s marker", "delete it to run the stage again",
                       keys=("seconds", "finished_at", "config"))


def stage_span(out: Path, stages: list[Stage]) -> float:
    """First start to last finish over the finished stages' markers: the study's wall clock, whichever calls ran
    them (the gaps between calls included)."""
    spans = []
    for stage in stages:
        if _marker(out, stage).is_file():
            marker = read_marker(out, stage)
            end = time.mktime(time.strptime(str(marker["finished_at"]), "%Y-%m-%d %H:%M:%S"))
            spans.append((end - marker["seconds"], end))
    return max(end for _, end in spans) - min(start for start, _ in spans) if spans else 0.0


def _relative(settings: dict, out: str) -> dict:
    """The settings with the run folder's path written as ``<out>``, so that a moved folder still matches."""
    return json.loads(json.dumps(settings).replace(json.dumps(str(out))[1:-1], "<out>"))


def _unmachined(settings: dict, stage: Stage) -> dict:
    """A rerun on another machine (its device, workers) finds the stage finished."""
    return without_roles(settings, type(stage.config), ("machine",))


def finished(out: Path, stage: Stage) -> bool:
    """Whether the stage finished before with this very config; a marker with another config is an error."""
    marker = _marker(out, stage)
    if not marker.is_file():
        return False
    recorded = read_marker(out, stage)
    now = _relative(_unmachined(to_dict(stage.config), stage), str(out))
    before = _relative(_unmachined(recorded["config"], stage), recorded.get("out", str(out)))
    before = stage.protocol.recorded_settings(before, now)
    differs = sorted(differences(before, now, cls=type(stage.config)))
    if differs:
        raise UserError(
            f"stage {stage.id} in {str(out)!r} finished with other settings (differs in {', '.join(differs[:5])}); "
            f"choose another --out, or delete {str(marker)!r} to run it again")
    return True


def _mark(out: Path, stage: Stage, seconds: float, summary: str, inputs: dict[str, str]) -> None:
    """The finished stage's marker: its settings, and the digests of the inputs it was made from."""
    marker = _marker(out, stage)
    with disk_full_in_study(marker, f"stage {stage.id} finished but has no marker, so it runs again; {STUDY_KEPT}"):
        marker.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(marker, strict_dumps({"id": stage.id, "seconds": seconds,
                                              "finished_at": time.strftime("%Y-%m-%d %H:%M:%S"),
                                              "summary": summary, "out": str(out), "config": to_dict(stage.config),
                                              "inputs": inputs}, indent=1))
        _started(out, stage).unlink(missing_ok=True)


def outputs_problem(stage: Stage) -> str | None:
    """Why a finished stage's outputs can't be used (missing or damaged), else None; its kind's cheap checks."""
    return stage.protocol.outputs_problem(stage.config)


def run_stage(stage: Stage, show_progress: bool) -> tuple[str, str | None]:
    """Call the stage function; an interrupted pretrain or finetune continues from its last checkpoint.

    Returns the stage's summary and, when it resumed, how.
    """
    with disk_full_in_study(stage.config.out, f"stage {stage.id} did not finish and resumes from what it kept; "
                                              f"{STUDY_KEPT}"), \
            writing_for(stage.study) if stage.study else contextlib.nullcontext():
        return stage.protocol.run(stage.config, show_progress)


class StageFailed(RuntimeError):
    """A stage ended without finishing (an error, or its process was killed); its marker was not written."""


def stage_failed(failures: list[str]) -> StageFailed:
    return StageFailed(f"stage(s) {', '.join(failures)} did not finish; the finished ones are kept, run the same "
                       "command again to redo the rest")


@contextlib.contextmanager
def torch_threads(count: int):
    """torch on ``count`` CPU threads (0: leave torch's choice) while a stage runs, restored afterwards."""
    import torch

    before = torch.get_num_threads()
    if count:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def run_stage_alone(stage: Stage, threads: int, log_level: int | None) -> tuple[str, str | None]:
    """A stage in a process of its own (``--jobs`` > 1): its own torch threads, no progress bars, the caller's
    logging (a spawned process starts without it, so Lightning's tips would come back)."""
    if log_level is not None:
        setup_logging(log_level)
    with torch_threads(threads):
        return run_stage(stage, show_progress=False)


def run_stages(cfg: ReproduceConfig, stages: list[Stage], done: set[str], result: ReproduceResult,  # noqa: C901
               show_progress: bool, echo) -> None:
    """Run the stages not done: one after another in this process (``jobs`` 1), or up to ``jobs`` cores' worth at
    once, each in a fresh process, as soon as what it needs has finished (``backend`` ray: each a Ray task,
    ``run_on_ray``). Only a stage that returned gets its marker, so a stage killed mid-way runs again on the next
    call (pretrain and finetune from their checkpoint)."""
    out = Path(cfg.out)
    number = {s.id: i for i, s in enumerate(stages, 1)}
    by_id = {s.id: s for s in stages}
    digests: dict[str, str] = {}  # of the stages finished, taken once each
    begun: dict[str, dict[str, str]] = {}  # per stage under way, the inputs it started from: its marker's
    total = len(stages)

    def note(stage: Stage, text: str | None) -> None:
        if text:
            result.notes[stage.id] = f"{result.notes[stage.id]}; {text}" if stage.id in result.notes else text

    def started(stage: Stage) -> float | None:
        """Its start time; None where its earlier run is kept (it is then marked finished without running)."""
        echo(f"[{number[stage.id]}/{total}] {stage.id}: {stage.describe} (estimated {_duration(stage.estimate_s)})")
        inputs = inputs_of(stage, by_id, digests)
        kept, how = prepare_stage(out, stage, inputs)
        if kept:  # its marker stands as it was written
            result.notes[stage.id] = str(how)  # in place of the plan's "kept if ..."
            result.skipped.append(stage.id)
            result.seconds[stage.id] = read_marker(out, stage)["seconds"]
            echo(f"[{number[stage.id]}/{total}] {stage.id}: {how}")
            return None
        begun[stage.id] = inputs
        note(stage, how)
        if stage.id in result.notes:  # redone: its outputs were damaged, or what it was made from changed
            echo(f"[{number[stage.id]}/{total}] {stage.id}: {result.notes[stage.id]}")
        return time.perf_counter()

    def finish(stage: Stage, start: float, outcome: tuple[str, str | None], seconds: float | None = None) -> None:
        summary, how = outcome  # how it resumed, for REPORT.md
        note(stage, how)
        seconds = time.perf_counter() - start if seconds is None else seconds
        _mark(out, stage, seconds, summary, begun.pop(stage.id))
        result.ran.append(stage.id)
        result.seconds[stage.id] = seconds
        echo(f"[{number[stage.id]}/{total}] {stage.id}: done in {_duration(seconds)}")

    waiting = [s for s in stages if s.id not in done]
    log_level = logging_level()
    if cfg.backend == "ray":
        return run_on_ray(cfg, stages, waiting, set(done), started, finish, echo, log_level)
    if cfg.jobs == 1:
        for stage in waiting:
            start = started(stage)
            if start is None:
                continue
            with torch_threads(cfg.torch_threads):
                outcome = run_stage(stage, show_progress)
            finish(stage, start, outcome)
        return
    finished_ids = set(done)
    paths = critical_paths(stages)
    running: dict[Future, tuple[Stage, ProcessPoolExecutor, float]] = {}
    failures: list[str] = []
    context = multiprocessing.get_context("spawn")  # PyBullet and torch state must not be forked
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        while waiting or running:
            kept_one = False
            if not failures:
                for stage in startable(waiting, [s for s, _, _ in running.values()], finished_ids, cfg.jobs, paths):
                    waiting.remove(stage)
                    start = started(stage)
                    if start is None:  # kept: what waited on it may start now
                        finished_ids.add(stage.id)
                        kept_one = True
                        continue
                    # Its process ends with this one, even on kill -9 (crl.orphans), as collect's workers do.
                    executor = ProcessPoolExecutor(1, mp_context=context, initializer=exit_with_parent)
                    running[executor.submit(run_stage_alone, stage,
                                            cfg.torch_threads, log_level)] = (stage, executor, start)
            if kept_one:
                continue
            if not running:
                break
            ended, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in ended:
                stage, executor, start = running.pop(future)
                executor.shutdown()
                try:
                    outcome = future.result()
                except UserError:
                    raise
                except Exception as error:  # noqa: BLE001 - reported below, after the others finish
                    cause = "its process was killed" if isinstance(error, BrokenProcessPool) else repr(error)
                    failures.append(f"{stage.id} ({cause})")
                    echo(f"[{number[stage.id]}/{total}] {stage.id}: did not finish: {cause}")
                    continue
                finish(stage, start, outcome)
                finished_ids.add(stage.id)
    finally:
        signal.signal(signal.SIGTERM, previous)
        for _, executor, _ in running.values():
            executor.shutdown(wait=False, cancel_futures=True)
        for child in multiprocessing.active_children():  # a stage still running (an error, Ctrl-C, SIGTERM) ends too:
            child.kill()  # Lightning catches SIGTERM, and an orphan would keep writing into the run folder
    if failures:
        raise stage_failed(failures)


def _exit_on_sigterm(signum, frame):
    raise SystemExit(128 + signum)


# ---------------------------------------------------------------- Ray

def timed_stage(stage: Stage, threads: int, log_level: int | None) -> tuple[tuple[str, str | None], float]:
    """``run_stage_alone`` and its own seconds: a Ray task may wait for resources before it starts."""
    start = time.perf_counter()
    outcome = run_stage_alone(stage, threads, log_level)
    return outcome, time.perf_counter() - start


def run_on_ray(cfg: ReproduceConfig, stages: list[Stage], waiting: list[Stage], finished_ids: set[str], started,
               finish, echo, log_level: int | None) -> None:
    """Each stage a Ray task, submitted once what it needs has finished (longest critical path first); Ray starts it
    where its resources are free. The markers, skipping and resuming are ``--jobs``'s: this process writes a marker
    when a task returns. Without ``ray_address`` (or ``RAY_ADDRESS``) a local Ray of ``jobs`` CPUs is started and
    shut down again; on a cluster, ``out`` must be on storage every node sees."""
    with ray_session(cfg.ray_address, cfg.jobs) as ray:
        cluster = ray.cluster_resources()
        if cfg.device.startswith("cuda") and not cluster.get("GPU"):
            raise UserError(f"device {cfg.device!r} but the Ray cluster has no GPU; give --device cpu or a cluster "
                            "with GPUs")
        # A node that dies takes its task with it: Ray runs it again, and pretrain and finetune resume from their
        # last checkpoint there (run_stage); a stage that raises is not retried.
        remote = ray.remote(max_retries=2)(timed_stage)
        paths = critical_paths(stages)
        running: dict = {}
        failures: list[str] = []
        previous = signal.signal(signal.SIGTERM, _exit_on_sigterm)  # so that the tasks are cancelled below
        try:
            while waiting or running:
                ready = [] if failures else [s for s in waiting if all(n in finished_ids for n in s.needs)]
                kept_one = False
                for stage in sorted(ready, key=lambda s: -paths[s.id]):
                    waiting.remove(stage)
                    start = started(stage)
                    if start is None:  # kept: what waited on it may start now
                        finished_ids.add(stage.id)
                        kept_one = True
                        continue
                    options = stage.protocol.resources(stage.cores, cfg.device, cluster.get("CPU", 1))
                    running[remote.options(**options).remote(stage, cfg.torch_threads, log_level)] = (stage, start)
                if kept_one:
                    continue
                if not running:
                    break
                ended, _ = ray.wait(list(running), num_returns=1, timeout=1.0)  # a timeout: Ctrl-C is seen here
                if not ended:
                    continue
                stage, start = running.pop(ended[0])
                try:
                    outcome, seconds = ray.get(ended[0])
                except ray.exceptions.RayTaskError as error:
                    if isinstance(error.cause, UserError):
                        raise error.cause from None
                    cause = repr(error.cause)
                except ray.exceptions.RayError as error:  # its worker or node died, retries spent
                    cause = type(error).__name__
                else:
                    finish(stage, start, outcome, seconds)
                    finished_ids.add(stage.id)
                    continue
                failures.append(f"{stage.id} ({cause})")
                echo(f"{stage.id}: did not finish: {cause}")
        finally:
            signal.signal(signal.SIGTERM, previous)
            for reference in running:  # an error or Ctrl-C here: no task keeps writing into the run folder
                ray.cancel(reference, force=True)
    if failures:
        raise stage_failed(failures)


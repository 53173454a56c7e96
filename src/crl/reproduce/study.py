"""``reproduce(cfg)``: the plan printed, the stages run, ``REPORT.md`` written."""

from __future__ import annotations

import contextlib
import json
import shlex
import sys
import time
from pathlib import Path

from crl.config import ReproduceConfig, dump_yaml
from crl.config.engine import build, load_yaml
from crl.config.worlds import describe_world, world_id
from crl.errors import UserError
from crl.evaluate import between_runs
from crl.files import atomic_write_text
from crl.finetune.algorithms import get_algorithm
from crl.progress import duration as _duration
from crl.reproduce.plan import plan, reductions
from crl.reproduce.report import write_report
from crl.reproduce.report_designs import pilot_lines
from crl.reproduce.report_study import study_statistics
from crl.reproduce.running import (
    ReproduceResult,
    finished,
    outputs_problem,
    read_marker,
    run_stages,
    stage_span,
    stale_needs,
)
from crl.reproduce.stages import Stage
from crl.reproduce.time_model import confirm_long_run, design_seconds, makespan, pilot_costs, plan_cores
from crl.run_files import CONFIGS_DIR, PILOT_MD, REPRODUCE_YAML, locked_run_folder

# ---------------------------------------------------------------- the plan, printed


def format_plan(cfg: ReproduceConfig, stages: list[Stage], done: set[str]) -> str:
    lines = [f"crl reproduce --preset {cfg.preset} --out {cfg.out}: {len(stages)} stages", world_line(stages),
             design_line(cfg, stages)]
    width = max(len(s.id) for s in stages)
    for i, stage in enumerate(stages, 1):
        status = "done" if stage.id in done else f"~{_duration(stage.estimate_s)}"
        lines.append(f"  {i:2d}. {stage.id:<{width}}  {status:>9}  {stage.describe}")
    remaining = sum(s.estimate_s for s in stages if s.id not in done)
    wall = makespan(stages, cfg.jobs, done)
    gpu_note = ", with GPU rates assumed, not measured, for the stages on CUDA" if cfg.device.startswith("cuda") else ""
    lines.append(f"estimated time left: {_duration(wall)} with --jobs {cfg.jobs} "
                 f"({_duration(remaining)} of stage time) "
                 f"on a free machine of {plan_cores()} cores (a model of CPU costs per unit of work measured on 2 "
                 f"cores{gpu_note}, torch on {cfg.torch_threads or 'all'} thread(s) per stage, collection and "
                 f"evaluation in {cfg.workers} worker(s); not a measurement of this run)")
    if any(s.protocol.unmodelled_gpu_work(s.config) and s.id not in done for s in stages):
        lines.append("  (SAC on images, the online-crl and scratch stages, is modelled at CPU speed: it wants a GPU, "
                     "and its time there is not modelled)")
    rows = reductions(cfg, stages)
    if rows:
        lines.append(f"reduced against the paper's scale ({len(rows)} settings):")
        lines += [f"  {name}: paper {paper!r} -> {ours!r}" for name, paper, ours in rows]
    else:
        lines.append("the paper's scale: nothing reduced")
    return "\n".join(lines)


def design_line(cfg: ReproduceConfig, stages: list[Stage]) -> str:
    """The study's design as the report will state it: runs per arm, the protocol, the anchors' runs, layouts."""
    finetunes = [s.config for s in stages if s.kind == "finetune"]
    protocols = sorted({get_algorithm(c.algorithm).label for c in finetunes})
    return (f"design: {len(cfg.pretrain_seeds)} pretrain x {len(cfg.finetune_seeds)} finetune seeds = "
            f"{len(cfg.pretrain_seeds) * len(cfg.finetune_seeds)} runs per arm ({', '.join(cfg.objectives)}), "
            f"trained by {' / '.join(protocols) or 'nothing'}; "
            + (f"the positive control and the random encoder {cfg.anchor_runs} run(s) each; " if cfg.anchors else "")
            + f"{cfg.eval_episodes * cfg.eval_seeds} shared test layouts per scene")


def world_line(stages: list[Stage]) -> str:
    """Where every stage runs: the world's name, what makes it and its fingerprint (one world, or each)."""
    sims = {world_id(s.config.sim): s.config.sim for s in stages if hasattr(s.config, "sim")}
    described = [describe_world(sim) for sim in sims.values()]
    return ("world: " if len(described) == 1 else "worlds (the stages differ!): ") + "; ".join(described)


def reproduce(cfg: ReproduceConfig, show_progress: bool = True, echo=print, confirmed: bool = False) -> ReproduceResult:
    """Run (or with ``dry_run`` only print) the plan; a plan above ``LONG_RUN_S`` needs ``confirmed``."""
    stages = plan(cfg)
    out = Path(cfg.out)
    with contextlib.ExitStack() as held:  # the study folder's writer lock, from its first write on
        return _reproduce(cfg, stages, out, show_progress, echo, confirmed,
                          lambda: held.enter_context(locked_run_folder(out, "study")))


def _reproduce(cfg: ReproduceConfig, stages: list[Stage], out: Path, show_progress: bool, echo,
               confirmed: bool, lock_out) -> ReproduceResult:
    pilot = read_pilot(cfg.pilot)  # a bad pilot file fails now, not after the study
    beside = read_beside(cfg.beside)
    done = {s.id for s in stages if finished(out, s)}
    notes = {}
    for stage in stages:  # a marker says a stage finished; its outputs must say so too
        problem = outputs_problem(stage) if stage.id in done else None
        if problem is not None:
            done.discard(stage.id)
            notes[stage.id] = f"redone: its outputs were damaged ({problem})"
    notes.update(stale_needs(out, stages, done))
    echo(format_plan(cfg, stages, done))
    result = ReproduceResult(out, None, estimate_s=makespan(stages, cfg.jobs, done), notes=notes)
    if cfg.dry_run:
        result.ran = [s.id for s in stages if s.id not in done]
        result.skipped = sorted(done)
        return result
    confirm_long_run(f"crl reproduce --preset {cfg.preset} --out {cfg.out}", result.estimate_s, confirmed)
    lock_out()
    out.mkdir(parents=True, exist_ok=True)
    dump_yaml(cfg, out / REPRODUCE_YAML)
    (out / CONFIGS_DIR).mkdir(exist_ok=True)
    for stage in stages:
        dump_yaml(stage.config, out / CONFIGS_DIR / f"{stage.id}.yaml")
    for stage in stages:
        if stage.id in done:
            result.skipped.append(stage.id)
            result.seconds[stage.id] = read_marker(out, stage)["seconds"]
    if result.skipped:
        echo(f"skipped {len(result.skipped)} stage(s) finished before: {', '.join(result.skipped)}")
    wall = time.perf_counter()
    run_stages(cfg, stages, done, result, show_progress, echo)
    result.wall_s = time.perf_counter() - wall
    result.span_s = stage_span(out, stages)
    plan = size_next_study(cfg, stages, out)
    result.report = write_report(cfg, stages, result, reductions(cfg, stages), command_lines(cfg),
                                 pilot=pilot, designs=plan and plan["designs"],
                                 budget_s=plan and plan["budget_s"], beside=beside)
    return result


def read_pilot(path: str) -> dict | None:
    """The variance parts of a pilot's study.json (its selected policies), or None without one."""
    if not path:
        return None
    try:
        document = json.loads(Path(path).read_text())
        return between_runs.components_of(document.get("best") or document[next(iter(document))])
    except (OSError, ValueError, KeyError, StopIteration, TypeError, AttributeError) as error:
        raise UserError(f"pilot {path!r} is not a study.json that crl reproduce wrote ({error})") from None


def read_beside(path: str) -> tuple[ReproduceConfig, list[Stage], dict[str, dict]] | None:
    """A finished study trained under another protocol: its config, its stages (re-planned from its own
    reproduce.yaml into its folder) and its study recomputed from its trials.csv; None without one."""
    if not path:
        return None
    folder = Path(path)
    try:
        saved = load_yaml(folder / REPRODUCE_YAML)
        cfg = build(ReproduceConfig, str(saved.get("preset", "paper")), folder / REPRODUCE_YAML, out=str(folder),
                    check=False)
        stages = plan(cfg)
    except UserError as error:
        raise UserError(f"beside {path!r} is not a folder that crl reproduce wrote ({error})") from None
    statistics = study_statistics(stages, cfg.selection)
    if not statistics:
        raise UserError(f"beside {path!r} holds no study evaluation (the {between_runs.STUDY_SUITE} suite's trials "
                        "of a rae arm); point it at a finished crl reproduce folder")
    return cfg, stages, statistics


def size_next_study(cfg: ReproduceConfig, stages: list[Stage], out: Path) -> dict | None:
    """With >= 2 pretrain and >= 2 finetune seeds a study is its own pilot: from its variance parts, the design
    that minimises the main effect's half-width within ``budget_h`` (``PILOT.md``). Stages are timed by the time
    model (a free machine), not by this call's wall clock, which other work may have slowed."""
    statistics = study_statistics(stages, cfg.selection).get(cfg.selection)
    if not statistics or len(cfg.pretrain_seeds) < 2 or len(cfg.finetune_seeds) < 2:
        return None
    costs = pilot_costs(stages, {}, between_runs.STUDY_SUITE)
    plan = between_runs.plan_from_pilot(
        statistics, lambda d: design_seconds(d.pretrain_seeds, d.finetune_seeds, d.layouts, jobs=cfg.jobs, **costs),
        budget_s=cfg.budget_h * 3600)
    atomic_write_text(out / PILOT_MD, "\n".join(pilot_lines(statistics, plan)))
    return plan


def command_lines(cfg: ReproduceConfig) -> str:
    """The command as typed (when it came from the CLI) and its exact equivalent from the saved config."""
    exact = f"crl reproduce --preset {cfg.preset} --config {shlex.quote(str(Path(cfg.out) / REPRODUCE_YAML))}"
    if Path(sys.argv[0]).name in ("crl", "__main__.py") and "reproduce" in sys.argv[1:2]:
        return "crl " + " ".join(shlex.quote(a) for a in sys.argv[1:]) + "\n" + exact
    return exact



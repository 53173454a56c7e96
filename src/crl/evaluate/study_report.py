"""REPORT.md of a ``crl reproduce`` run: the paper's question answered with our numbers, every
table, the figures, what was reduced against the paper's scale, and how to run it again."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from crl.evaluate import plots
from crl.errors import UserError
from crl.evaluate import between_runs
from crl.evaluate.paper import PAPER, arm_method, is_rae_arm
from crl.evaluate.runner import read_trials
from crl.evaluate.tables import _finite, _table, method_name, notes, suite_sections
from crl.finetune.selection import SELECTION_RULE, read_scores, select
from crl.jsonio import strict_dumps
from crl.evaluate.suites import SCENES, SUITES
from crl.files import atomic_write_text
from crl.learning_curves import CURVE_WINDOW
from crl.provenance import git_commit, machine, versions
from crl.run_files import FIGURES_DIR, METRICS_CSV, METRICS_JSON, PROBE_JSON, REPORT_MD, STUDY_JSON
from crl.sim.shapes import seen_shapes
from crl.sim.weather import seen_weathers


def paper_unseen_difference() -> dict[str, float]:
    """The paper's CRL minus SAC + RAE, averaged over table 5's unseen rows (pp)."""
    rows = [v for v in PAPER["table5_shapes"].values() if not v["seen"]]
    return {"success_rate": sum(r["crl"][0] - r["sac_rae"][0] for r in rows) / len(rows),
            "spl": sum(r["crl"][1] - r["sac_rae"][1] for r in rows) / len(rows)}


def answer(docs: dict[str, dict]) -> list[str]:
    """Does CRL beat RAE on unseen shapes, by how much, and is it more than the uncertainty?"""
    doc = docs.get("shapes")
    methods = [arm_method(label) for label in doc["labels"]] if doc else []
    if doc is None or not is_rae_arm(doc["labels"][0]) or "crl" not in methods or "unseen" not in doc["pooled"]:
        return ["The shapes suite with both rae and crl policies did not run, so this run cannot answer it."]
    pooled = doc["pooled"]["unseen"]
    rae, crl = doc["labels"][0], doc["labels"][methods.index("crl")]
    results, comparison = pooled["results"], pooled["comparisons"][crl]
    paper = paper_unseen_difference()
    lines = []
    for metric, name in (("success_rate", "Success rate"), ("spl", "SPL")):
        c = comparison[metric]
        crl_mean, rae_mean = results[crl][metric]["mean"], results[rae][metric]["mean"]
        seeds = c.get("over_seeds", {})
        spread = (f"over {seeds['groups']} seeds the difference is {100 * seeds['mean']:+.1f} ± "
                  f"{100 * seeds['std']:.1f} pp (mean ± std)" if seeds.get("groups", 0) > 1
                  else "one seed only, so no seed-to-seed spread at this preset")
        lines.append(f"- **{name}** on the unseen shapes ({', '.join(pooled['scenarios'])}; "
                     f"{c['trials']} UAV trials per method): CRL {100 * crl_mean:.1f}% vs RAE {100 * rae_mean:.1f}%, "
                     f"difference **{100 * c['difference']:+.1f} pp**, 95% bootstrap interval "
                     f"[{100 * c['ci_low']:+.1f}, {100 * c['ci_high']:+.1f}] pp (paired, episodes resampled); "
                     f"{spread}. The paper: {paper[metric]:+.1f} pp (table 5, mean of its unseen rows).")
    lines.append("- **How those trials ended**, which says whether obstacles (where shape could matter) are what "
                 "separates the methods: " + "; ".join(
                     f"{name} {outcome_summary(results[label]['outcomes'])}" for name, label in (("RAE", rae), ("CRL", crl))) + ".")
    sr = comparison["success_rate"]
    if not _finite(sr["difference"]):
        verdict = "No difference could be computed."
    elif sr["ci_low"] > 0:
        verdict = (f"Here CRL beats RAE on unseen shapes by {100 * sr['difference']:.1f} pp of success, and the "
                   "95% interval excludes zero: the difference is larger than its trial-to-trial uncertainty.")
    elif sr["ci_high"] < 0:
        verdict = (f"Here CRL does worse than RAE on unseen shapes, by {100 * -sr['difference']:.1f} pp of success, "
                   "and the 95% interval excludes zero: this run does not reproduce the paper's claim.")
    else:
        verdict = (f"Here the success difference ({100 * sr['difference']:+.1f} pp) lies inside its 95% interval "
                   "around zero: at this scale the run cannot tell CRL from RAE on unseen shapes, so it neither "
                   "confirms nor refutes the paper's claim.")
    seeds = sr.get("over_seeds", {})
    if seeds.get("groups", 0) > 1 and _finite(seeds.get("std")) and abs(sr["difference"]) <= seeds["std"]:
        verdict += " The seed-to-seed spread is as large as the difference itself."
    return lines + ["", f"**Verdict.** {verdict}"]


def pp(value: float | None, signed: bool = True) -> str:
    if not _finite(value):
        return "—"
    return f"{100 * value:+.1f}" if signed else f"{100 * value:.1f}"


def interval_cell(e: dict, signed: bool = True) -> str:
    return f"{pp(e['value'], signed)} [{pp(e['low'], signed)}, {pp(e['high'], signed)}]"


def study_stages(stages) -> list:
    """The study suite's evaluations, one per study scene; the first is the primary analysis."""
    return [s for s in stages if s.kind == "evaluate" and s.config.suite == between_runs.STUDY_SUITE]


def study_statistics(stages, selection: str, stage=None) -> dict[str, dict]:
    """The between-run statistics of one study evaluation (the primary by default), for the selected policies
    and (if flown) the last ones."""
    stage = stage or next(iter(study_stages(stages)), None)
    if stage is None or not (Path(stage.config.out) / "trials.csv").is_file():
        return {}
    trials = read_trials(Path(stage.config.out) / "trials.csv")
    runs = finetune_runs(stages)
    labels = list(dict.fromkeys(t["policy"] for t in trials))
    main = [label for label in labels if not label.endswith("-last")]
    reference = next((label for label in main if is_rae_arm(label)), None)
    treatment = next((label for label in main if arm_method(label) == "crl"), None)
    if reference is None or treatment is None:
        return {}
    options = dict(confidence=stage.config.confidence, resamples=stage.config.bootstrap_resamples,
                   seed=stage.config.seed)
    out = {selection: between_runs.study(trials, runs, reference, treatment, **options)}
    if f"{reference}-last" in labels and f"{treatment}-last" in labels:
        out["last"] = between_runs.study(trials, runs, f"{reference}-last", f"{treatment}-last", **options)
    return out


def study_section(cfg, stages, statistics: dict[str, dict]) -> list[str]:
    """The study's question, its decision rule (stated before any number), the per-run table and the endpoints."""
    lines = ["## The study: does CRL generalise better to unseen shapes than RAE?", "",
             "**Decision rule, fixed before the run** (`crl.evaluate.between_runs.DECISION_RULE`): "
             + between_runs.DECISION_RULE, "",
             f"**Checkpoint selection, fixed before the run** (`crl.finetune.selection`): {SELECTION_RULE}. "
             f"This report tests the `{cfg.selection}` policy of every run; the last policy is reported beside it.", ""]
    primary = statistics.get(cfg.selection)
    if not primary or "error" in primary:
        reason = (primary or {}).get("error", f"the {between_runs.UNSEEN} suite with rae and crl arms did not run")
        return lines + [f"This run cannot answer it: {reason}.", ""]
    arms = list(primary["arms"])
    lines += [f"Design: {len(primary['per_run']) // len(arms)} runs per arm (pretrain seeds "
              f"{', '.join(map(str, cfg.pretrain_seeds))} x finetune seeds {', '.join(map(str, cfg.finetune_seeds))}; "
              f"every arm trains on the same finetune seeds), each tested on the same {primary['layouts']} layouts in "
              "three scenes: cube (seen), unseen shapes (one of triangle, cylinder, pentahedron, cuboid per obstacle) "
              f"and no obstacles. Runs are paired across arms by (pretrain seed, finetune seed): "
              f"{'yes' if primary['paired'] else 'no'}.", ""]
    lines += _endpoint_lines(primary, "selected")
    lines += ["### Per run (success rates in %, differences in pp)", "",
              *_table(["Arm", "Pretrain seed", "Finetune seed", "Selected (episode: validation success)",
                       "SR cube", "SR unseen", "SR no obstacles", "Unseen - cube", "f_obs", "Flip rate (%)"],
                      [[method_name(r["arm"]), r["pretrain_seed"], r["finetune_seed"],
                        _selected_cell(stages, r, cfg.selection), pp(r["sr_cube"], False), pp(r["sr_unseen"], False),
                        pp(r["sr_no_obstacles"], False), pp(r["shape_gap"]), pp(r["f_obs"]), pp(r["flip_rate"], False)]
                       for r in primary["per_run"]]), ""]
    lines += ["### Per arm (two-level 95% intervals)", "", *_arm_table(primary["arms"], ARM_COLUMNS, runs=True), ""]
    last = statistics.get("last")
    if last and "error" not in last and cfg.selection != "last":
        lines += ["### Sensitivity: the last policy of every run", "", *_endpoint_lines(last, "last"),
                  *_arm_table(last["arms"], ("sr_cube", "sr_unseen", "f_obs", "flip_rate")), ""]
    return lines


ARM_COLUMNS = {"sr_cube": ("SR cube (%)", False), "sr_unseen": ("SR unseen (%)", False),
               "sr_no_obstacles": ("SR no obstacles (%)", False), "shape_gap": ("Unseen - cube (pp)", True),
               "f_obs": ("f_obs (pp)", True), "flip_rate": ("Flip rate (%)", False)}
"""An arm's between-run estimates as the report's tables show them: (header, signed)."""


def _arm_table(arms: dict[str, dict], columns, runs: bool = False) -> list[str]:
    """One row per arm: its name, (its run count,) and each of ``columns`` with its two-level interval."""
    header = ["Arm", *(["Runs"] if runs else []), *(ARM_COLUMNS[c][0] for c in columns)]
    return _table(header, [[method_name(label), *([a["runs"]] if runs else []),
                            *(interval_cell(a[c], ARM_COLUMNS[c][1]) for c in columns)] for label, a in arms.items()])


def secondary_sections(stages, selection: str) -> tuple[list[str], dict[str, dict]]:
    """The study again in each secondary scene: the same policies and layouts, a world where obstacles decide
    more. The decision rule reads the primary scene; these say whether its answer holds where shapes matter more."""
    lines, statistics = [], {}
    for stage in study_stages(stages)[1:]:
        scene, result = stage.config.scene, study_statistics(stages, selection, stage)
        primary = result.get(selection)
        if not primary or "error" in primary:
            continue
        statistics[scene] = result
        world = ", ".join(f"{k} {v}" for k, v in SCENES.get(scene).items()) or "the base world"
        lines += [f"### Secondary analysis: the `{scene}` scene ({world}; the same policies, starts and goals)", "",
                  *_endpoint_lines(primary, "selected"), *_arm_table(primary["arms"], ARM_COLUMNS), ""]
    return lines, statistics


def _endpoint_lines(result: dict, which: str) -> list[str]:
    did, main, seen = result["did"], result["main_effect"], result["seen_effect"]
    rows = [["**DiD** (primary): [CRL unseen - cube] - [RAE unseen - cube]", interval_cell(did),
             f"[{pp(did['one_level_low'])}, {pp(did['one_level_high'])}]"],
            ["Main effect (secondary): CRL - RAE on unseen shapes", interval_cell(main),
             f"[{pp(main['one_level_low'])}, {pp(main['one_level_high'])}]"],
            ["CRL - RAE on the cube (seen)", interval_cell(seen),
             f"[{pp(seen['one_level_low'])}, {pp(seen['one_level_high'])}]"]]
    verdict = result["verdict"]
    text = f"**Verdict ({which} policies).** DiD: {verdict['primary']}. Main effect: {verdict['secondary']}."
    if verdict["caveat"]:
        text += f" Note: {verdict['caveat']}."
    return [*_table(["Endpoint", "pp [95% two-level interval]", "Episodes-only interval (runs fixed; for contrast)"],
                    rows), "", text, ""]


def finetune_runs(stages) -> dict[str, between_runs.Run]:
    """Finetune run folder -> its arm and seeds, from the folder names the plan gave them."""
    runs = {}
    for stage in stages:
        run = between_runs.parse_run_name(Path(stage.config.out).name) if stage.kind == "finetune" else None
        if run is not None:
            runs[str(Path(stage.config.out))] = run
    return runs


def _selected_cell(stages, row: dict, selection: str) -> str:
    for folder, run in finetune_runs(stages).items():
        if (run.arm, run.pretrain_seed, run.finetune_seed) == (
                row["arm"].removesuffix("-last"), row["pretrain_seed"], row["finetune_seed"]):
            try:
                score = select(read_scores(folder), selection)
            except UserError:
                return "—"
            return f"{score.episode}: {100 * score.success_rate:.0f}%"
    return "—"


def outcome_summary(outcomes: dict[str, float]) -> str:
    """'arrived 83%, obstacle 2%, ...', largest first, leaving out outcomes under 0.5 %."""
    parts = sorted(outcomes.items(), key=lambda item: -item[1])
    return ", ".join(f"{name.replace('_', ' ')} {100 * share:.0f}%" for name, share in parts if share >= 0.005)


def stage_table(stages, result) -> list[str]:
    rows = []
    for stage in stages:
        status = "skipped (finished before)" if stage.id in result.skipped else "ran"
        if getattr(result, "notes", {}).get(stage.id):  # resumed, or redone because its outputs were damaged
            status += f": {result.notes[stage.id]}"
        seconds = result.seconds.get(stage.id)
        rows.append([stage.id, stage.describe, f"{seconds:.0f} s" if seconds is not None else "—",
                     f"{stage.estimate_s:.0f} s", status])
    total = sum(result.seconds.values())
    rows.append(["**total**", "", f"{total:.0f} s ({total / 3600:.2f} h)",
                 f"{sum(s.estimate_s for s in stages):.0f} s", ""])
    return _table(["Stage", "What", "Took", "Estimated", "This run"], rows)


def probe_table(stages) -> list[str]:
    rows = []
    for stage in stages:
        path = Path(stage.config.out) / PROBE_JSON if stage.kind == "pretrain" else None
        if path is None or not path.is_file():
            continue
        p = json.loads(path.read_text())
        optional = [p.get(k) for k in ("d_min_obstacle_r2", "surface_distance_r2", "bearing_r2")]
        rows.append([stage.id.removeprefix("pretrain-"), f"{p['invariance_ratio']:.3f}",
                     f"{p['shape_probe_accuracy']:.3f} (chance {p['shape_chance']:.3f})", f"{p['d_min_r2']:.3f}",
                     *["—" if v is None else f"{v:.3f}" for v in optional], f"{p['mean_abs_correlation']:.3f}"])
    if not rows:
        return []
    return _table(["Encoder", "Invariance ratio (lower: more shape-invariant)", "Shape probe accuracy",
                   "d_min R²", "d_min R², obstacle rows", "Surface distance R²", "Bearing R²",
                   "Mean abs. feature correlation"], rows)


def write_report(cfg, stages, result, reductions, command: str) -> Path:
    """Write ``REPORT.md`` (and the combined figures) into the run folder."""
    out = Path(cfg.out)
    figures = out / FIGURES_DIR
    figures.mkdir(parents=True, exist_ok=True)
    docs = {}
    for stage in stages:
        if stage.kind == "evaluate" and stage.config.suite not in docs:  # a suite's tables: its primary scene
            docs[stage.config.suite] = json.loads((Path(stage.config.out) / METRICS_JSON).read_text())

    def rel(path: Path) -> str:
        return os.path.relpath(path, out)

    statistics = study_statistics(stages, cfg.selection)
    secondary, secondary_statistics = secondary_sections(stages, cfg.selection)
    if statistics:
        atomic_write_text(out / STUDY_JSON, strict_dumps({**statistics, "secondary_scenes": secondary_statistics},
                                                         indent=1))
    lines = [f"# crl reproduce: preset `{cfg.preset}`", "",
             "Reproduction of Lin, Han, Wu et al., *Improving Generalization in Collision Avoidance for Multiple "
             "UAVs via Causal Representation Learning* (Sensors 2025) in a PyBullet simulator instead of AirSim. "
             "Every number in the tables below is ours unless its column is headed **Paper**; the paper's numbers "
             "are printed beside ours for reference only (other simulator, other scenes).", "",
             f"Written {time.strftime('%Y-%m-%d %H:%M:%S')}.", "", *study_section(cfg, stages, statistics),
             *secondary]
    if "shapes" in docs:
        lines += ["## Does CRL beat RAE on unseen shapes? (table 5's suite, episodes resampled)", "", *answer(docs), ""]
    lines += ["## What ran", "", *stage_table(stages, result), "",
              f"Wall clock of this call: {result.wall_s:.0f} s ({result.wall_s / 3600:.2f} h) with --jobs {cfg.jobs}, "
              f"torch on {cfg.torch_threads or 'all'} thread(s) per stage; of every stage, first start to last "
              f"finish across calls: {result.span_s:.0f} s ({result.span_s / 3600:.2f} h).",
              "",
              "Estimates come from a model of measured per-unit CPU costs (one free core); see "
              "`crl.reproduce.SECONDS`.", ""]
    lines += ["## Reduced against the paper's scale", ""]
    if reductions:
        lines += _table(["Setting", "Paper's scale", "This run"],
                        [[f"`{name}`", f"`{paper!r}`", f"`{ours!r}`"] for name, paper, ours in reductions])
    else:
        lines.append("Nothing: this run is at the paper's scale.")
    lines.append("")
    probes = probe_table(stages)
    if probes:
        lines += ["## Encoders after pretraining (probes on the validation split)", "", *probes, ""]
    lines += ["## Tables", ""]
    if docs:
        lines += [f"- {n}" for n in notes(next(iter(docs.values())))] + [""]
    for suite in SUITES:
        if suite in docs:
            lines += suite_sections(docs[suite], level=3, with_notes=False)

    lines += ["## Figures", ""]
    scale_docs = [docs[s] for s in ("scale-uavs", "scale-obstacles") if s in docs]
    if scale_docs:
        path = plots.plot_scalability(scale_docs, figures / plots.SCALABILITY_PNG)
        lines += ["Figure 7: success rate against the number of UAVs and of obstacles (bands: 95% bootstrap "
                  "intervals).", "", f"![scalability]({rel(path)})", ""]
    for suite, caption in (("shapes", "Figure 8: one episode's trajectories in perspective and three views, one "
                                      "colour per UAV (the first unseen shape, episode 0)."),):
        path = Path(docs[suite]["config"]["out"]) / plots.TRAJECTORIES_PNG if suite in docs else None
        if path is not None and path.is_file():
            lines += [caption, "", f"![trajectories]({rel(path)})", ""]
    for suite in ("shapes", "weather"):
        path = Path(docs[suite]["config"]["out"]) / plots.DISTANCE_SPEED_PNG if suite in docs else None
        if path is not None and path.is_file():
            lines += [f"Figure 9 ({suite}): extra distance and average velocity of the successful trials.", "",
                      f"![distance and speed, {suite}]({rel(path)})", ""]
    runs = [s for s in stages if s.kind == "finetune" and (Path(s.config.out) / METRICS_CSV).is_file()]
    if runs:
        path = plots.plot_learning_curves([s.config.out for s in runs], figures / plots.LEARNING_CURVES_PNG,
                                          labels=[s.id.removeprefix("finetune-") for s in runs])
        lines += ["Learning curves of the finetuned policies (training episodes; line: moving mean of "
                  f"{CURVE_WINDOW}).", "", f"![learning curves]({rel(path)})", ""]

    collect = next(s.config for s in stages if s.kind == "collect")
    evaluation = next((s.config for s in stages if s.kind == "evaluate"), None)
    lines += ["## Running it again", "", "```", command, "```", "",
              "The same stages one by one (the configs this run wrote):", "", "```",
              *(s.command for s in stages), "```", "",
              f"- Seeds (streams salted apart, `crl.seeds`): collection seed {collect.seed}; pretrain seeds "
              f"{', '.join(map(str, cfg.pretrain_seeds))}; finetune seeds {', '.join(map(str, cfg.finetune_seeds))} "
              f"(training scenes, warm-up actions, validation scenes); test base seed "
              f"{evaluation.seed if evaluation else '—'} with {cfg.eval_seeds} evaluation seed(s) "
              "(every method meets the same layouts, none of them a training, validation or collection layout).",
              "- Versions: " + ", ".join(f"{k} {v}" for k, v in versions().items() if k != "platform"),
              f"- Commit: {git_commit() or 'unknown'}; machine: {machine()}.",
              f"- Shapes seen in training: {', '.join(seen_shapes())}; weather seen: {', '.join(seen_weathers())}.", ""]
    return atomic_write_text(out / REPORT_MD, "\n".join(lines).rstrip() + "\n")

"""REPORT.md of a ``crl reproduce`` run: the paper's question answered with our numbers, every
table, the figures, what was reduced against the paper's scale, and how to run it again.

The study's sections come from ``report_study``, the designs a pilot projects from ``report_designs``."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from crl.config import ReproduceConfig
from crl.evaluate import between_runs, plots
from crl.evaluate.paper import PAPER, arm_method, is_rae_arm
from crl.evaluate.suites import SUITES
from crl.evaluate.tables import _finite, _table, method_name, notes, suite_sections
from crl.files import atomic_write_text
from crl.jsonio import strict_dumps
from crl.learning_curves import CURVE_WINDOW
from crl.provenance import git_commit, machine, versions
from crl.reproduce.report_designs import design_section
from crl.reproduce.report_study import own_encoder_section, secondary_sections, study_section, study_statistics
from crl.reproduce.running import ReproduceResult
from crl.reproduce.stages import Stage
from crl.run_files import FIGURES_DIR, METRICS_JSON, REPORT_MD, STUDY_JSON
from crl.sim.shapes import seen_shapes
from crl.sim.weather import seen_weathers


def paper_unseen_difference() -> dict[str, float]:
    """The paper's CRL minus SAC + RAE, averaged over table 5's unseen rows (pp)."""
    rows = [v for v in PAPER["table5_shapes"].values() if not v["seen"]]
    return {"success_rate": sum(r["crl"][0] - r["sac_rae"][0] for r in rows) / len(rows),
            "spl": sum(r["crl"][1] - r["sac_rae"][1] for r in rows) / len(rows)}


def answer(doc: dict | None) -> list[str]:
    """Table 5's suite (``Suite.unseen_question``): CRL against RAE on unseen shapes with episodes resampled
    (within-run only: no verdict)."""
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
                     f"[{100 * c['ci_low']:+.1f}, {100 * c['ci_high']:+.1f}] pp "
                     "(paired, episodes resampled: within-run only); "
                     f"{spread}. The paper: {paper[metric]:+.1f} pp (table 5, mean of its unseen rows).")
    lines.append("- **How those trials ended**, which says whether obstacles (where shape could matter) are what "
                 "separates the methods: " + "; ".join(
                     f"{name} {outcome_summary(results[label]['outcomes'])}"
                     for name, label in (("RAE", rae), ("CRL", crl))) + ".")
    sr = comparison["success_rate"]
    if not _finite(sr["difference"]):
        reading = "No difference could be computed."
    else:
        excludes = sr["ci_low"] > 0 or sr["ci_high"] < 0
        reading = (f"None from this section. Its interval ({100 * sr['difference']:+.1f} pp "
                   f"[{100 * sr['ci_low']:+.1f}, {100 * sr['ci_high']:+.1f}]) is within-run only: it resamples the "
                   "episodes of these training runs and holds the runs fixed, so "
                   + ("its excluding 0 says that these networks differ, not that the methods do. "
                      if excludes else "it cannot speak for the methods either way. ")
                   + "The study's gated verdict above, with runs and layouts resampled, is the answer.")
    seeds = sr.get("over_seeds", {})
    if seeds.get("groups", 0) > 1 and _finite(seeds.get("std")) and abs(sr["difference"]) <= seeds["std"]:
        reading += " The seed-to-seed spread is as large as the difference itself."
    return lines + ["", f"**Verdict.** {reading}"]


def answer_figure(result: dict | None, path: Path, rel) -> list[str]:
    """The study's answer as a picture (``plots.plot_study_answer``), with its caption; nothing without a study."""
    if not result or "error" in result:
        return []
    protocol = f" ({result['protocol']})" if result.get("protocol") else ""
    plots.plot_study_answer(result, path, title=f"Success rate per run and per arm{protocol}")
    return [f"The answer at a glance{protocol}: each run's success rate (dots) per arm and scene, the arm's mean with "
            "its crossed 95% interval (runs and layouts resampled), and the anchors' means as reference lines.", "",
            f"![the study's answer]({rel(path)})", ""]


def add_rliable(statistics: dict[str, dict], selection: str) -> dict[str, dict]:
    """The selected policies' study result with rliable's outputs added (kept in study.json), where each arm has
    at least two runs."""
    result = statistics.get(selection)
    if result and "error" not in result and len(result["per_run"]) >= 2 * len(result["arms"]):
        result["rliable"] = between_runs.rliable_summary(result)
    return statistics


def aggregate_section(result: dict | None, path: Path, rel) -> list[str]:
    """rliable's outputs on the study's runs (``between_runs.rliable_summary``): IQM per arm, the probability of
    improvement and performance profiles, each with a stratified bootstrap interval over runs."""
    summary = (result or {}).get("rliable")
    if summary is None:
        return []
    rows = [[method_name(arm), entry["runs"], f"{100 * entry['iqm']['value']:.1f} [{100 * entry['iqm']['low']:.1f}, "
             f"{100 * entry['iqm']['high']:.1f}]"] for arm, entry in summary["arms"].items()]
    lines = ["### rliable's outputs (Agarwal et al. 2021): runs resampled within each scene", "",
             f"Scores: each run's success rate on {', '.join(summary['tasks'])} (rliable's tasks); "
             f"{100 * summary['confidence']:.0f}% stratified bootstrap intervals ({summary['resamples']} resamples) "
             "over runs, the test layouts held fixed, so they are narrower than the crossed intervals above, "
             "which the verdict reads.", "", *_table(["Arm", "Runs", "IQM success rate (%)"], rows), ""]
    if "improvement" in summary:
        p = summary["improvement"]
        lines += [f"Probability of improvement P({method_name(p['of'])} > {method_name(p['over'])}) = "
                  f"{p['value']:.3f} [{p['low']:.3f}, {p['high']:.3f}] (0.5: neither is better).", ""]
    plots.plot_performance_profiles(summary, path)
    return lines + ["Performance profiles: the share of runs x scenes above each success rate.", "",
                    f"![performance profiles]({rel(path)})", ""]


def study_with_figures(cfg: ReproduceConfig, stages: list[Stage], statistics: dict[str, dict], figures: Path,
                       prefix: str, rel, pilot: dict | None = None, title: str = "") -> list[str]:
    """One study's section of REPORT.md: its statistics, the answer figure and rliable's outputs (figures named
    with ``prefix``), the same for this run's study and for one beside it."""
    result = statistics.get(cfg.selection)
    return [*study_section(cfg, stages, statistics, pilot, title=title),
            *answer_figure(result, figures / f"{prefix}{plots.ANSWER_PNG}", rel),
            *aggregate_section(result, figures / f"{prefix}{plots.PROFILES_PNG}", rel)]


def outcome_summary(outcomes: dict[str, float]) -> str:
    """'arrived 83%, obstacle 2%, ...', largest first, leaving out outcomes under 0.5 %."""
    parts = sorted(outcomes.items(), key=lambda item: -item[1])
    return ", ".join(f"{name.replace('_', ' ')} {100 * share:.0f}%" for name, share in parts if share >= 0.005)


def stage_table(stages: list[Stage], result: ReproduceResult) -> list[str]:
    rows = []
    for stage in stages:
        status = "skipped (finished before)" if stage.id in result.skipped else "ran"
        if diverged := stage.protocol.divergence(stage.config):
            status += f": {diverged}"
        if getattr(result, "notes", {}).get(stage.id):  # resumed, or redone because its outputs were damaged
            status += f": {result.notes[stage.id]}"
        seconds = result.seconds.get(stage.id)
        rows.append([stage.id, stage.describe, f"{seconds:.0f} s" if seconds is not None else "—",
                     f"{stage.estimate_s:.0f} s", status])
    total = sum(result.seconds.values())
    rows.append(["**total**", "", f"{total:.0f} s ({total / 3600:.2f} h)",
                 f"{sum(s.estimate_s for s in stages):.0f} s", ""])
    lines = _table(["Stage", "What", "Took", "Estimated", "This run"], rows)
    diverged = [stage.id.removeprefix("finetune-") for stage in stages if stage.protocol.divergence(stage.config)]
    return lines + ["", f"Runs that diverged (training stopped at a non-finite loss; instability is a result): "
                        f"{', '.join(diverged) if diverged else 'none'}."]


def probe_table(stages: list[Stage]) -> list[str]:
    rows = []
    for stage in stages:
        p = stage.protocol.probes(stage.config)
        if p is None:
            continue
        optional = [p.get(k) for k in ("d_min_obstacle_r2", "surface_distance_r2", "bearing_r2")]
        rows.append([stage.id.removeprefix("pretrain-"), f"{p['invariance_ratio']:.3f}",
                     f"{p['shape_probe_accuracy']:.3f} (chance {p['shape_chance']:.3f})", f"{p['d_min_r2']:.3f}",
                     *["—" if v is None else f"{v:.3f}" for v in optional], f"{p['mean_abs_correlation']:.3f}"])
    if not rows:
        return []
    return _table(["Encoder", "Invariance ratio (lower: more shape-invariant)", "Shape probe accuracy",
                   "d_min R²", "d_min R², obstacle rows", "Surface distance R²", "Bearing R²",
                   "Mean abs. feature correlation"], rows)


def write_report(cfg: ReproduceConfig, stages: list[Stage], result: ReproduceResult,
                 reductions: list[tuple[str, Any, Any]], command: str, pilot: dict | None = None,
                 designs: list[dict] | None = None, budget_s: float | None = None,
                 beside: tuple[ReproduceConfig, list[Stage], dict[str, dict]] | None = None) -> Path:
    """Write ``REPORT.md`` (and the combined figures) into the run folder. ``pilot``: endpoint ->
    ``between_runs.Components`` measured before this run (the detectable effects are stated from them);
    ``designs``: a ``between_runs.design_table`` to print, with the one chosen within ``budget_s``; ``beside``:
    ``study.read_beside`` of a study under another protocol, its own section with its own gates."""
    out = Path(cfg.out)
    figures = out / FIGURES_DIR
    figures.mkdir(parents=True, exist_ok=True)
    docs = _suite_documents(stages)

    def rel(path: Path) -> str:
        return os.path.relpath(path, out)

    statistics = add_rliable(study_statistics(stages, cfg.selection), cfg.selection)
    if beside:
        add_rliable(beside[2], beside[0].selection)
    secondary, secondary_statistics = secondary_sections(stages, cfg.selection)
    if statistics:
        planning = {"pilot": {k: (c.to_dict() if c else None) for k, c in pilot.items()}} if pilot else {}
        if designs:
            planning.update(designs=designs, budget_s=budget_s)
        if beside:
            planning["beside"] = {"path": cfg.beside, **beside[2]}
        atomic_write_text(out / STUDY_JSON, strict_dumps({**statistics, "secondary_scenes": secondary_statistics,
                                                          **planning}, indent=1))
    lines = [f"# crl reproduce: preset `{cfg.preset}`", "",
             "Reproduction of Lin, Han, Wu et al., *Improving Generalization in Collision Avoidance for Multiple "
             "UAVs via Causal Representation Learning* (Sensors 2025) in a PyBullet simulator instead of AirSim. "
             "Every number in the tables below is ours unless its column is headed **Paper**; the paper's numbers "
             "are printed beside ours for reference only (other simulator, other scenes).", "",
             f"Written {time.strftime('%Y-%m-%d %H:%M:%S')}.", "",
             *study_with_figures(cfg, stages, statistics, figures, "", rel, pilot=pilot),
             *own_encoder_section(stages), *design_section(designs or [], budget_s), *secondary]
    if beside:
        other_cfg, other_stages, other = beside
        protocol = other[other_cfg.selection].get("protocol") or "another protocol"
        lines += study_with_figures(other_cfg, other_stages, other, figures, "beside-", rel, title=(
            f"## The same question under {protocol}, beside it (the study in `{cfg.beside}`, recomputed "
            "from its trials.csv under the rules and gates above)"))
    asked = [suite for suite in docs if SUITES.get(suite).unseen_question]
    if asked:
        lines += ["## Does CRL beat RAE on unseen shapes? (table 5's suite, episodes resampled)", "",
                  *answer(docs[asked[0]]), ""]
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

    lines += _figures_section(docs, stages, figures, rel)
    lines += _running_again(cfg, stages, command)
    return atomic_write_text(out / REPORT_MD, "\n".join(lines).rstrip() + "\n")

def _suite_documents(stages: list[Stage]) -> dict[str, dict]:
    """Each evaluated suite's metrics.json (its primary scene's: the first stage of the suite)."""
    docs = {}
    for stage in stages:
        suite = stage.protocol.suite(stage.config)
        if suite is not None and suite not in docs:
            docs[suite] = json.loads((Path(stage.config.out) / METRICS_JSON).read_text())
    return docs


def _figures_section(docs: dict[str, dict], stages: list[Stage], figures: Path, rel) -> list[str]:
    """Figures 7-9 from the suites that ran and the finetuned runs' learning curves, drawn into ``figures``."""
    lines = ["## Figures", ""]
    def feeding(figure: str) -> list[str]:
        return [suite for suite in docs if figure in SUITES.get(suite).figures]

    scale_docs = [docs[s] for s in feeding("scalability")]
    if scale_docs:
        path = plots.plot_scalability(scale_docs, figures / plots.SCALABILITY_PNG)
        lines += ["Figure 7: success rate against the number of UAVs and of obstacles (bands: 95% bootstrap "
                  "intervals).", "", f"![scalability]({rel(path)})", ""]
    for suite in feeding("trajectories")[:1]:
        path = Path(docs[suite]["config"]["out"]) / plots.TRAJECTORIES_PNG
        if path.is_file():
            lines += ["Figure 8: one episode's trajectories in perspective and three views, one colour per UAV (the "
                      "first unseen shape, episode 0).", "", f"![trajectories]({rel(path)})", ""]
    for suite in feeding("distance_speed"):
        path = Path(docs[suite]["config"]["out"]) / plots.DISTANCE_SPEED_PNG
        if path.is_file():
            lines += [f"Figure 9 ({suite}): extra distance and average velocity of the successful trials.", "",
                      f"![distance and speed, {suite}]({rel(path)})", ""]
    runs = [s for s in stages if s.protocol.logs_episodes(s.config)]
    if runs:
        labels = [s.id.removeprefix("finetune-") for s in runs]
        arms = [s.run.arm if s.run is not None else label for s, label in zip(runs, labels)]
        path = plots.plot_learning_curves([s.config.out for s in runs], figures / plots.LEARNING_CURVES_PNG,
                                          labels=labels, groups=arms)
        lines += ["Learning curves of the finetuned policies, one colour per arm (training episodes; thin: each "
                  f"run's moving mean of {CURVE_WINDOW} episodes; bold: the arm's mean over its runs).", "",
                  f"![learning curves]({rel(path)})", ""]
    return lines


def _running_again(cfg: ReproduceConfig, stages: list[Stage], command: str) -> list[str]:
    """The command, each stage's own, and what a rerun must keep: seeds, versions, commit, the seen conditions."""
    seeds = {}  # the first stage's of each role: the collection's, the first evaluation's
    for stage in stages:
        if stage.protocol.seed_role is not None:
            seeds.setdefault(stage.protocol.seed_role, stage.config.seed)
    return ["## Running it again", "", "```", command, "```", "",
            "The same stages one by one (the configs this run wrote):", "", "```",
            *(s.command for s in stages), "```", "",
            f"- Seeds (streams salted apart, `crl.seeds`): collection seed {seeds['collection']}; pretrain seeds "
            f"{', '.join(map(str, cfg.pretrain_seeds))}; finetune seeds {', '.join(map(str, cfg.finetune_seeds))} "
            f"(training scenes, warm-up actions, validation scenes); test base seed "
            f"{seeds.get('test', '—')} with {cfg.eval_seeds} evaluation seed(s) "
            "(every method meets the same layouts, none of them a training, validation or collection layout).",
            "- Versions: " + ", ".join(f"{k} {v}" for k, v in versions().items() if k != "platform"),
            f"- Commit: {git_commit() or 'unknown'}; machine: {machine()}.",
            f"- Shapes seen in training: {', '.join(seen_shapes())}; weather seen: {', '.join(seen_weathers())}.", ""]


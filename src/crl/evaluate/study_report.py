"""REPORT.md of a ``crl reproduce`` run: the paper's question answered with our numbers, every
table, the figures, what was reduced against the paper's scale, and how to run it again."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from crl.evaluate import plots
from crl.evaluate.paper import PAPER
from crl.evaluate.tables import _finite, _table, notes, suite_sections
from crl.evaluate.suites import SUITES
from crl.files import atomic_write_text
from crl.learning_curves import CURVE_WINDOW
from crl.provenance import git_commit, machine, versions
from crl.run_files import FIGURES_DIR, METRICS_CSV, METRICS_JSON, PROBE_JSON, REPORT_MD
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
    if doc is None or doc["labels"][0] != "rae" or "crl" not in doc["labels"] or "unseen" not in doc["pooled"]:
        return ["The shapes suite with both rae and crl policies did not run, so this run cannot answer it."]
    pooled = doc["pooled"]["unseen"]
    results, comparison = pooled["results"], pooled["comparisons"]["crl"]
    paper = paper_unseen_difference()
    lines = []
    for metric, name in (("success_rate", "Success rate"), ("spl", "SPL")):
        c = comparison[metric]
        crl, rae = results["crl"][metric]["mean"], results["rae"][metric]["mean"]
        seeds = c.get("over_seeds", {})
        spread = (f"over {seeds['groups']} seeds the difference is {100 * seeds['mean']:+.1f} ± "
                  f"{100 * seeds['std']:.1f} pp (mean ± std)" if seeds.get("groups", 0) > 1
                  else "one seed only, so no seed-to-seed spread at this preset")
        lines.append(f"- **{name}** on the unseen shapes ({', '.join(pooled['scenarios'])}; "
                     f"{c['trials']} UAV trials per method): CRL {100 * crl:.1f}% vs RAE {100 * rae:.1f}%, "
                     f"difference **{100 * c['difference']:+.1f} pp**, 95% bootstrap interval "
                     f"[{100 * c['ci_low']:+.1f}, {100 * c['ci_high']:+.1f}] pp (paired, episodes resampled); "
                     f"{spread}. The paper: {paper[metric]:+.1f} pp (table 5, mean of its unseen rows).")
    lines.append("- **How those trials ended**, which says whether obstacles (where shape could matter) are what "
                 "separates the methods: " + "; ".join(
                     f"{label.upper()} {outcome_summary(results[label]['outcomes'])}" for label in ("rae", "crl")) + ".")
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
        bearing = p.get("bearing_r2")
        rows.append([stage.id.removeprefix("pretrain-"), f"{p['invariance_ratio']:.3f}",
                     f"{p['shape_probe_accuracy']:.3f} (chance {p['shape_chance']:.3f})", f"{p['d_min_r2']:.3f}",
                     "—" if bearing is None else f"{bearing:.3f}", f"{p['mean_abs_correlation']:.3f}"])
    if not rows:
        return []
    return _table(["Encoder", "Invariance ratio (lower: more shape-invariant)", "Shape probe accuracy",
                   "d_min R²", "Bearing R²", "Mean abs. feature correlation"], rows)


def write_report(cfg, stages, result, reductions, command: str) -> Path:
    """Write ``REPORT.md`` (and the combined figures) into the run folder."""
    out = Path(cfg.out)
    figures = out / FIGURES_DIR
    figures.mkdir(parents=True, exist_ok=True)
    docs = {}
    for stage in stages:
        if stage.kind == "evaluate":
            docs[stage.config.suite] = json.loads((Path(stage.config.out) / METRICS_JSON).read_text())

    def rel(path: Path) -> str:
        return os.path.relpath(path, out)

    lines = [f"# crl reproduce: preset `{cfg.preset}`", "",
             "Reproduction of Lin, Han, Wu et al., *Improving Generalization in Collision Avoidance for Multiple "
             "UAVs via Causal Representation Learning* (Sensors 2025) in a PyBullet simulator instead of AirSim. "
             "Every number in the tables below is ours unless its column is headed **Paper**; the paper's numbers "
             "are printed beside ours for reference only (other simulator, other scenes).", "",
             f"Written {time.strftime('%Y-%m-%d %H:%M:%S')}.", "",
             "## Does CRL beat RAE on unseen shapes?", "", *answer(docs), ""]
    lines += ["## What ran", "", *stage_table(stages, result), "",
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
              f"- Seeds: collection base seed {collect.seed} (episode k from (seed, k)); training seeds "
              f"{', '.join(str(s) for s in range(cfg.seeds))} for pretrain and finetune; evaluation base seed "
              f"{evaluation.seed if evaluation else '—'} with {cfg.eval_seeds} evaluation seed(s) "
              "(every method meets the same episodes).",
              "- Versions: " + ", ".join(f"{k} {v}" for k, v in versions().items() if k != "platform"),
              f"- Commit: {git_commit() or 'unknown'}; machine: {machine()}.",
              f"- Shapes seen in training: {', '.join(seen_shapes())}; weather seen: {', '.join(seen_weathers())}.", ""]
    return atomic_write_text(out / REPORT_MD, "\n".join(lines).rstrip() + "\n")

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
from crl.evaluate.trials_file import read_trials
from crl.evaluate.tables import _finite, _table, method_name, notes, suite_sections
from crl.finetune.selection import SELECTION_RULE, read_scores, select
from crl.jsonio import strict_dumps
from crl.evaluate.suites import SCENES, SUITES
from crl.files import atomic_write_text
from crl.learning_curves import CURVE_WINDOW
from crl.provenance import git_commit, machine, versions
from crl.run_files import DIVERGED_JSON, FIGURES_DIR, METRICS_CSV, METRICS_JSON, PROBE_JSON, REPORT_MD, STUDY_JSON
from crl.sim.shapes import seen_shapes
from crl.sim.weather import seen_weathers


def paper_unseen_difference() -> dict[str, float]:
    """The paper's CRL minus SAC + RAE, averaged over table 5's unseen rows (pp)."""
    rows = [v for v in PAPER["table5_shapes"].values() if not v["seen"]]
    return {"success_rate": sum(r["crl"][0] - r["sac_rae"][0] for r in rows) / len(rows),
            "spl": sum(r["crl"][1] - r["sac_rae"][1] for r in rows) / len(rows)}


def answer(docs: dict[str, dict]) -> list[str]:
    """Table 5's suite: CRL against RAE on unseen shapes with episodes resampled (within-run only: no verdict)."""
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
                     f"[{100 * c['ci_low']:+.1f}, {100 * c['ci_high']:+.1f}] pp (paired, episodes resampled: within-run only); "
                     f"{spread}. The paper: {paper[metric]:+.1f} pp (table 5, mean of its unseen rows).")
    lines.append("- **How those trials ended**, which says whether obstacles (where shape could matter) are what "
                 "separates the methods: " + "; ".join(
                     f"{name} {outcome_summary(results[label]['outcomes'])}" for name, label in (("RAE", rae), ("CRL", crl))) + ".")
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


def paper_endpoints() -> dict[str, float]:
    """The paper's own main effect (CRL - SAC + RAE on table 5's unseen rows) and DiD (that minus the same on its
    seen rows, cube and sphere), in pp."""
    rows = PAPER["table5_shapes"].values()
    gain = {seen: [r["crl"][0] - r["sac_rae"][0] for r in rows if r["seen"] == seen] for seen in (True, False)}
    main = sum(gain[False]) / len(gain[False])
    return {"main_effect": main, "did": main - sum(gain[True]) / len(gain[True]),
            "cube": PAPER["table5_shapes"]["cube"]["crl"][0] - PAPER["table5_shapes"]["cube"]["sac_rae"][0]}


def study_design(cfg, primary: dict | None) -> between_runs.Design:
    """The design that ran: the configured seeds and the layouts the study shared."""
    layouts = primary["layouts"] if primary and "layouts" in primary else cfg.eval_seeds * cfg.eval_episodes
    return between_runs.Design(len(cfg.pretrain_seeds), len(cfg.finetune_seeds), layouts)


def detectable_lines(design: between_runs.Design, components: dict, source: str, confidence: float = 0.95) -> list[str]:
    """Each endpoint's minimum detectable effect at 80% power for ``design``, from ``components`` (a pilot's, or
    the study's own spread), or that it is not known."""
    paper = paper_endpoints()
    what = {"main_effect": ("**Primary: the main effect** SR_CRL(unseen) - SR_RAE(unseen), the paper's claim "
                            f"(table 5: CRL {paper['main_effect']:+.1f} pp on unseen shapes on average, "
                            f"{paper['cube']:+.1f} pp on the cube)"),
            "did": ("**Secondary: the DiD** [SR_CRL(unseen) - SR_CRL(cube)] - [SR_RAE(unseen) - SR_RAE(cube)], the "
                    f"paper's explanation, a gain specific to unseen shapes (the paper's own: {paper['did']:+.1f} pp)")}
    lines = []
    for name, text in what.items():
        parts = components.get(name)
        if parts is None:
            detectable = ("minimum detectable effect not known: no pilot was given and this design's own spread "
                          "cannot be measured (fewer than 2 runs or 2 layouts, or arms not paired)")
        else:
            mde = between_runs.minimum_detectable_effect(parts, design, confidence)
            width = between_runs.half_width(parts, design, confidence)
            bound = " at least (a variance part was not measured)" if parts.lower_bound else ""
            detectable = (f"minimum detectable effect at {100 * between_runs.POWER:.0f}% power{bound}: "
                          f"**{pp(mde, False)} pp** (expected 95% half-width {pp(width, False)} pp), {source}")
        lines.append(f"- {text}; {detectable}.")
    return lines


def study_section(cfg, stages, statistics: dict[str, dict], pilot: dict | None = None) -> list[str]:
    """The study's endpoints, their detectable effects, decision rules and gates (all before any number), the
    validity anchors, then the endpoints and the verdict, the variance decomposition, per run and per arm.
    ``pilot``: endpoint -> ``between_runs.Components`` measured before the run (``between_runs.components_of`` of
    a pilot's study result); without it the detectable effects come from this study's own spread."""
    primary = statistics.get(cfg.selection)
    ran = primary and "error" not in primary
    design = study_design(cfg, primary if ran else None)
    if pilot:
        components, source = pilot, "from the pilot's variance components"
    else:
        components = between_runs.components_of(primary) if ran else {}
        source = "from this study's own spread (computed after the run; a pilot states it before)"
    lines = ["## The study: does CRL generalise better to unseen shapes than RAE?", "",
             "### Endpoints, decision rules and gates, fixed before the run", "",
             f"Design: {design.pretrain_seeds} pretrain seed(s) x {design.finetune_seeds} finetune seed(s) = "
             f"{design.runs_per_arm} run(s) per arm, each flying the same {design.layouts} layouts.", "",
             *detectable_lines(design, components, source), "",
             "**Decision rule, fixed before the run** (`crl.evaluate.between_runs.DECISION_RULE`): "
             + between_runs.DECISION_RULE, "",
             f"**Gates, fixed before the run** (`crl.evaluate.between_runs.GATE_RULE`): {between_runs.GATE_RULE}", "",
             f"**Checkpoint selection, fixed before the run** (`crl.finetune.selection`): {SELECTION_RULE}. This report tests the "
             f"`{cfg.selection}` policy of every run; the last policy is reported beside it.", ""]
    if not ran:
        reason = (primary or {}).get("error", f"the {between_runs.STUDY_SUITE} suite with rae and crl arms did not run")
        return lines + [f"**Verdict.** No verdict: {reason}.", ""]
    arms = list(primary["arms"])
    worlds = primary.get("worlds") or []
    lines += [f"This run: {len(primary['per_run']) // len(arms)} runs per arm, tested on {primary['layouts']} shared "
              f"layouts in the scenes {', '.join(primary.get('scenarios', []))}"
              + (f", in the world{'s' if len(worlds) > 1 else ''} {', '.join(f'`{w}`' for w in worlds)}" if worlds else "")
              + (" (**transfer**: flown in another world than the one the policies were trained in)"
                 if primary.get("transfer") else "")
              + f". Runs are paired across arms by (pretrain seed, finetune seed): "
              f"{'yes' if primary['paired'] else 'no'}.", ""]
    lines += anchor_lines(primary)
    lines += _endpoint_lines(primary, "selected")
    lines += ["### Where the variance is (method of moments on runs crossed with layouts)", "",
              *component_table(primary, design), ""]
    sphere = all("sphere_gap" in r for r in primary["per_run"])
    lines += ["### Per run (success rates in %, differences in pp)", "",
              *_table(["Arm", "Pretrain seed", "Finetune seed", "Selected (episode: validation success)",
                       "SR cube", "SR unseen", "SR no obstacles", "Unseen - cube", "f_obs",
                       *(["Sphere - cube"] if sphere else []), "Flip rate (%)"],
                      [[method_name(r["arm"]), r["pretrain_seed"], r["finetune_seed"],
                        _selected_cell(stages, r, cfg.selection), pp(r["sr_cube"], False), pp(r["sr_unseen"], False),
                        pp(r["sr_no_obstacles"], False), pp(r["shape_gap"]), pp(r["f_obs"]),
                        *([pp(r["sphere_gap"])] if sphere else []), pp(r["flip_rate"], False)]
                       for r in primary["per_run"]]), ""]
    columns = [c for c in ARM_COLUMNS if all(c in a for a in primary["arms"].values())]
    lines += ["### Per arm (crossed 95% intervals: runs and layouts resampled)", "",
              *_arm_table(primary["arms"], columns, runs=True), ""]
    last = statistics.get("last")
    if last and "error" not in last and cfg.selection != "last":
        lines += ["### Sensitivity: the last policy of every run", "", *_endpoint_lines(last, "last"),
                  *_arm_table(last["arms"], ("sr_cube", "sr_unseen", "f_obs", "flip_rate")), ""]
    return lines


ARM_COLUMNS = {"sr_cube": ("SR cube (%)", False), "sr_unseen": ("SR unseen (%)", False),
               "sr_no_obstacles": ("SR no obstacles (%)", False), "shape_gap": ("Unseen - cube (pp)", True),
               "f_obs": ("f_obs (pp)", True), "sphere_gap": ("Sphere - cube (pp)", True),
               "flip_rate": ("Flip rate (%)", False)}
"""An arm's between-run estimates as the report's tables show them: (header, signed)."""


def _arm_table(arms: dict[str, dict], columns, runs: bool = False) -> list[str]:
    """One row per arm: its name, (its run count,) and each of ``columns`` with its crossed interval."""
    header = ["Arm", *(["Runs"] if runs else []), *(ARM_COLUMNS[c][0] for c in columns)]
    return _table(header, [[method_name(label), *([a["runs"]] if runs else []),
                            *(interval_cell(a[c], ARM_COLUMNS[c][1]) if c in a else "—" for c in columns)]
                           for label, a in arms.items()])


ANCHOR_ROLES = {between_runs.RANDOM_ARM: "lower: SAC on a frozen randomly initialised encoder, the same budget",
                between_runs.SEEKER: "lower: flies straight at the goal, blind to obstacles",
                between_runs.SCRIPTED: "upper: the hand-written avoider"}


def anchor_lines(result: dict) -> list[str]:
    """The validity anchors beside the two arms, the separation check and which anchors were not flown."""
    anchors = result.get("anchors", {"rows": {}, "missing": list(ANCHOR_ROLES)})
    columns = ("sr_cube", "f_obs", "sphere_gap", "flip_rate")
    header = ["Policy", "Anchor", "Runs", *(ARM_COLUMNS[c][0] for c in columns)]
    rows = [[method_name(row["label"]), ANCHOR_ROLES[name], row["runs"],
             *(interval_cell(row[c], ARM_COLUMNS[c][1]) if c in row else "—" for c in columns)]
            for name, row in anchors["rows"].items()]
    rows += [[method_name(label), "the study's arm", arm["runs"],
              *(interval_cell(arm[c], ARM_COLUMNS[c][1]) if c in arm else "—" for c in columns)]
             for label, arm in result["arms"].items()]
    lines = ["### Validity anchors (read before the verdict)", "",
             "f_obs = SR(no obstacles) - SR(cube): what obstacles decide at all; sphere - cube: a seen shape against "
             "the cube, which should be near 0 where shapes block alike; flip rate: the share of (layout, UAV) trials "
             "whose success differs between cube and unseen shapes. Crossed 95% intervals (a built-in policy is one "
             "run: layouts only).", "", *_table(header, rows), ""]
    separation = anchors.get("separation")
    if separation is None:
        lines.append("Separation check (SAC + RAE - random encoder on cube, at least "
                     f"{100 * between_runs.SEPARATION:.0f} pp): not checked, the random-encoder arm was not flown.")
    else:
        verdict = ("the world discriminates" if anchors["discriminating"] else
                   "**the world is not discriminating**: it cannot tell a trained representation from none, and the "
                   "verdict is withheld")
        lines.append(f"Separation check: SAC + RAE - random encoder on cube {interval_cell(separation)} pp against the "
                     f"{100 * between_runs.SEPARATION:.0f} pp required: {verdict}.")
    if anchors["missing"]:
        lines.append("Anchors not flown in this evaluation: " + ", ".join(
            f"{name} ({ANCHOR_ROLES[name].partition(':')[0]})" for name in anchors["missing"]) + ".")
    return lines + [""]


def component_table(result: dict, design: between_runs.Design) -> list[str]:
    """Per endpoint: its variance components as standard deviations (pp) and shares of this design's variance,
    the expected half-width and the minimum detectable effect."""
    parts = between_runs.components_of(result)
    names = {"main_effect": "Main effect (primary)", "did": "DiD (secondary)"}
    names.update({f"{e}:{label}": f"{method_name(label)}: {e.removeprefix('sr_').replace('_', ' ')} SR"
                  for label in result["arms"] for e in ("sr_cube", "sr_unseen")})
    rows, notes = [], []
    for key, name in names.items():
        c = parts.get(key)
        if c is None:
            rows.append([name, *["—"] * 8])
            continue
        shares = c.shares()

        def cell(value, share):
            return "not measured" if value is None else f"{pp(value ** 0.5, False)} ({100 * share:.0f}%)"

        rows.append([name, cell(c.pretrain, shares["pretrain"]), cell(c.finetune, shares["finetune"]),
                     cell(c.run, shares["run"]), cell(c.layout, shares["layout"]),
                     cell(c.within_run, shares["within_run"]), pp(c.finetune_within_pretrain ** 0.5, False),
                     pp(between_runs.half_width(c, design), False),
                     pp(between_runs.minimum_detectable_effect(c, design), False)])
        notes += [f"{name}: {note}." for note in c.notes]
    measured = parts["main_effect"].measured if parts.get("main_effect") else None
    freedom = (f" Measured on {measured.pretrain_seeds} pretrain x {measured.finetune_seeds} finetune seeds x "
               f"{measured.layouts} layouts: the pretrain part rests on {measured.pretrain_seeds - 1} degree(s) of "
               f"freedom, the finetune part on {measured.finetune_seeds - 1}, a run's own on "
               f"{(measured.pretrain_seeds - 1) * (measured.finetune_seeds - 1)}; on 2, the true variance may be 4 "
               "times smaller or 40 times larger (95%), so projections from few seeds are rough."
               if measured else "")
    lines = ["Standard deviations in pp (share of this design's variance): pretrain seed; finetune seed (shared by "
             "every encoder trained with it); a run's own (pretrain x finetune); layout (shared by every run); "
             "within-run (run x layout and the UAVs of a layout). Negative moment estimates are set to 0 and said so."
             + freedom, "", *_table(["Endpoint", "Pretrain seed", "Finetune seed", "Run's own", "Layout", "Within-run",
                          "Finetune within pretrain (sd)", "Expected 95% half-width (pp)",
                          f"MDE at {100 * between_runs.POWER:.0f}% power (pp)"], rows)]
    return lines + ([""] + [f"- {n}" for n in notes] if notes else [])


ENDPOINT_NAMES = {"main_effect": "main effect", "did": "DiD"}


def design_section(rows: list[dict], budget_s: float | None = None, endpoint: str = "main_effect",
                   limit: int = 15) -> list[str]:
    """The pilot's design table (``between_runs.design_table``): the designs no cheaper one beats on ``endpoint``'s
    half-width (up to twice the budget, at most ``limit``), the one ``between_runs.best_design`` picks within
    ``budget_s`` first. Main effect and DiD columns."""
    if not rows:
        return []
    best = between_runs.best_design(rows, budget_s, endpoint) if budget_s is not None else None
    order = sorted(rows, key=lambda r: (r["seconds"], r["endpoints"].get(endpoint, {}).get("half_width", 1.0)))
    frontier, narrowest = [], float("inf")
    for row in order:  # designs no cheaper design beats
        width = row["endpoints"].get(endpoint, {}).get("half_width", float("inf"))
        if width < narrowest:
            frontier.append(row)
            narrowest = width
    if budget_s is not None:
        frontier = [r for r in frontier if r["seconds"] <= 2 * budget_s]
    shown = ([best] if best else []) + [r for r in frontier if r is not best][-limit:]
    names = [name for name in ("main_effect", "did") if any(name in r["endpoints"] for r in rows)]
    header = ["Pretrain x finetune seeds", "Layouts", "Runs per arm", "Wall (--jobs 2)",
              *(f"{ENDPOINT_NAMES[n]}: half-width / MDE (pp)" for n in names), ""]
    table = []
    for row in shown:
        cells = []
        for n in names:
            e = row["endpoints"].get(n)
            cells.append("—" if e is None else f"{pp(e['half_width'], False)} / {pp(e['mde'], False)}"
                         + (" (lower bound)" if e["lower_bound"] else ""))
        table.append([f"{row['pretrain_seeds']} x {row['finetune_seeds']}", row["layouts"], row["runs_per_arm"],
                      f"{row['seconds'] / 3600:.2f} h", *cells, "**chosen**" if row is best else ""])
    lines = ["### Designs from the pilot's variance components", "",
             "Expected 95% half-widths and minimum detectable effects (80% power) for candidate designs, the "
             "narrowest for its cost first" + (f"; the chosen one minimises the {ENDPOINT_NAMES[endpoint]}'s "
                                                f"half-width within {budget_s / 3600:.2f} h" if budget_s else "") + ".",
             "", *_table(header, table), ""]
    if budget_s is not None and best is None:
        lines += [f"No design fits in {budget_s / 3600:.2f} h.", ""]
    return lines


def pilot_lines(pilot: dict, plan: dict) -> list[str]:
    """A pilot's report (the table to commit beside the study): its endpoints, where their variance is, and the
    designs it projects (``between_runs.plan_from_pilot``), the chosen one first."""
    if "error" in pilot:
        return [f"The pilot cannot size the study: {pilot['error']}.", ""]
    measured = between_runs.components_of(pilot).get("main_effect")
    if measured is None:
        return ["The pilot cannot size the study: its main effect's variance could not be decomposed (fewer than "
                "2 runs or 2 layouts, or arms not paired).", ""]
    design = measured.measured
    chosen = plan.get("chosen")
    lines = ["## Pilot: where the variance is and what designs buy", "",
             f"Pilot: {design.pretrain_seeds} pretrain x {design.finetune_seeds} finetune seeds per arm, "
             f"{design.layouts} shared layouts; {method_name(pilot['treatment'])} against "
             f"{method_name(pilot['reference'])}.", "", *_endpoint_lines(pilot, "pilot"),
             "### Where the variance is (method of moments on runs crossed with layouts)", "",
             *component_table(pilot, design), "", *design_section(plan["designs"], plan.get("budget_s"))]
    if chosen:
        e = chosen["endpoints"]
        lines += [f"Chosen: {chosen['pretrain_seeds']} pretrain x {chosen['finetune_seeds']} finetune seeds, "
                  f"{chosen['layouts']} layouts ({chosen['seconds'] / 3600:.2f} h with --jobs 2): main effect half-width "
                  f"{pp(e['main_effect']['half_width'], False)} pp, detectable {pp(e['main_effect']['mde'], False)} pp"
                  + (f"; DiD {pp(e['did']['half_width'], False)} pp, detectable {pp(e['did']['mde'], False)} pp"
                     if "did" in e else "") + ".", ""]
    for name, need in plan.get("needed", {}).items():
        what = f"A {pp(need['target'], False)} pp half-width on the {ENDPOINT_NAMES[name]}"
        row, least = need["cheapest"], need["at_least"]
        if row:
            lines.append(f"- {what}: {row['pretrain_seeds']} x {row['finetune_seeds']} seeds, {row['layouts']} layouts, "
                         f"{row['seconds'] / 3600:.2f} h with --jobs 2 (the quickest candidate that reaches it).")
        elif least:
            lines.append(f"- {what}: no candidate design reaches it; any design needs at least "
                         f"{least['pretrain_seeds']} pretrain seeds, {least['finetune_seeds']} finetune seeds and "
                         f"{least['layouts']} layouts (each variance part alone within the target).")
    return lines + ([""] if plan.get("needed") else [])


def secondary_sections(stages, selection: str) -> tuple[list[str], dict[str, dict]]:
    """The study again in each secondary scene: the same policies and layouts, a world where obstacles decide
    more. The decision rule reads the primary scene; these say whether its answer holds where shapes matter more.
    Policies flown in a world other than their training world are labelled transfer."""
    lines, statistics = [], {}
    for stage in study_stages(stages)[1:]:
        scene, result = stage.config.scene, study_statistics(stages, selection, stage)
        primary = result.get(selection)
        if not primary or "error" in primary:
            continue
        statistics[scene] = result
        world = ", ".join(f"{k} {v}" for k, v in SCENES.get(scene).items()) or "the base world"
        transfer = (" **Transfer**: these policies were trained in another world than the one flown here, so this is "
                    "a robustness probe, not a test in the training world." if primary.get("transfer") else "")
        lines += [f"### Secondary analysis: the `{scene}` scene ({world}; the same policies, starts and goals)", "",
                  *([transfer.strip(), ""] if transfer else []), *_endpoint_lines(primary, "selected"),
                  *_arm_table(primary["arms"], [c for c in ARM_COLUMNS
                                                if all(c in a for a in primary["arms"].values())]), ""]
    return lines, statistics


def _endpoint_lines(result: dict, which: str) -> list[str]:
    rows = []
    for key, name in (("main_effect", "**Main effect** (primary): CRL - RAE on unseen shapes"),
                      ("did", "**DiD** (secondary): [CRL unseen - cube] - [RAE unseen - cube]"),
                      ("seen_effect", "CRL - RAE on the cube (seen)")):
        e = result[key]
        rows.append([name, interval_cell(e), f"[{pp(e['one_level_low'])}, {pp(e['one_level_high'])}]",
                     f"[{pp(e.get('nested_low'))}, {pp(e.get('nested_high'))}]"])
    verdict = result["verdict"]
    if verdict.get("given"):
        text = f"**Verdict ({which} policies).** Main effect: {verdict['primary']}. DiD: {verdict['secondary']}."
    else:
        text = (f"**Verdict ({which} policies).** No verdict: " + "; ".join(verdict.get("reasons", [])) + ".")
    reference, treatment = result["reference"], result["treatment"]
    return [*_table(["Endpoint", "pp [95% crossed interval]", "Within-run only (episodes resampled, runs fixed)",
                     "Nested (layouts drawn afresh within each run: the former interval, for contrast)"], rows), "", text, "",
            between_runs.gap_reading({method_name(k): v for k, v in result["arms"].items()}, method_name(reference),
                                     method_name(treatment)), ""]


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


def divergence(stage) -> str | None:
    """Where a finetune stage's training stopped at a non-finite loss (``diverged.json``), else None."""
    path = Path(stage.config.out) / DIVERGED_JSON
    if stage.kind != "finetune" or not path.is_file():
        return None
    record = json.loads(path.read_text())
    return f"diverged in episode {record['episode']} (update {record['updates']}); its validated best is tested"


def stage_table(stages, result) -> list[str]:
    rows = []
    for stage in stages:
        status = "skipped (finished before)" if stage.id in result.skipped else "ran"
        if divergence(stage):
            status += f": {divergence(stage)}"
        if getattr(result, "notes", {}).get(stage.id):  # resumed, or redone because its outputs were damaged
            status += f": {result.notes[stage.id]}"
        seconds = result.seconds.get(stage.id)
        rows.append([stage.id, stage.describe, f"{seconds:.0f} s" if seconds is not None else "—",
                     f"{stage.estimate_s:.0f} s", status])
    total = sum(result.seconds.values())
    rows.append(["**total**", "", f"{total:.0f} s ({total / 3600:.2f} h)",
                 f"{sum(s.estimate_s for s in stages):.0f} s", ""])
    lines = _table(["Stage", "What", "Took", "Estimated", "This run"], rows)
    diverged = [stage.id.removeprefix("finetune-") for stage in stages if divergence(stage)]
    return lines + ["", f"Runs that diverged (training stopped at a non-finite loss; instability is a result): "
                        f"{', '.join(diverged) if diverged else 'none'}."]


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


def write_report(cfg, stages, result, reductions, command: str, pilot: dict | None = None,
                 designs: list[dict] | None = None, budget_s: float | None = None) -> Path:
    """Write ``REPORT.md`` (and the combined figures) into the run folder. ``pilot``: endpoint ->
    ``between_runs.Components`` measured before this run (the detectable effects are stated from them);
    ``designs``: a ``between_runs.design_table`` to print, with the one chosen within ``budget_s``."""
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
        planning = {"pilot": {k: (c.to_dict() if c else None) for k, c in pilot.items()}} if pilot else {}
        if designs:
            planning.update(designs=designs, budget_s=budget_s)
        atomic_write_text(out / STUDY_JSON, strict_dumps({**statistics, "secondary_scenes": secondary_statistics,
                                                          **planning}, indent=1))
    lines = [f"# crl reproduce: preset `{cfg.preset}`", "",
             "Reproduction of Lin, Han, Wu et al., *Improving Generalization in Collision Avoidance for Multiple "
             "UAVs via Causal Representation Learning* (Sensors 2025) in a PyBullet simulator instead of AirSim. "
             "Every number in the tables below is ours unless its column is headed **Paper**; the paper's numbers "
             "are printed beside ours for reference only (other simulator, other scenes).", "",
             f"Written {time.strftime('%Y-%m-%d %H:%M:%S')}.", "", *study_section(cfg, stages, statistics, pilot),
             *design_section(designs or [], budget_s), *secondary]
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

"""What a pilot says to run, for REPORT.md and PILOT.md: the design table from its variance components with the
design chosen within the budget, and the pilot's own report."""

from __future__ import annotations

from crl.evaluate import between_runs
from crl.evaluate.tables import _table, method_name
from crl.reproduce.report_study import component_table, endpoint_lines, pp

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
             f"{method_name(pilot['reference'])}.", "", *endpoint_lines(pilot, "pilot"),
             "### Where the variance is (method of moments on runs crossed with layouts)", "",
             *component_table(pilot, design), "", *design_section(plan["designs"], plan.get("budget_s"))]
    if chosen:
        e = chosen["endpoints"]
        lines += [f"Chosen: {chosen['pretrain_seeds']} pretrain x {chosen['finetune_seeds']} finetune seeds, "
                  f"{chosen['layouts']} layouts ({chosen['seconds'] / 3600:.2f} h with --jobs 2): "
                  "main effect half-width "
                  f"{pp(e['main_effect']['half_width'], False)} pp, detectable {pp(e['main_effect']['mde'], False)} pp"
                  + (f"; DiD {pp(e['did']['half_width'], False)} pp, detectable {pp(e['did']['mde'], False)} pp"
                     if "did" in e else "") + ".", ""]
    for name, need in plan.get("needed", {}).items():
        what = f"A {pp(need['target'], False)} pp half-width on the {ENDPOINT_NAMES[name]}"
        row, least = need["cheapest"], need["at_least"]
        if row:
            lines.append(f"- {what}: {row['pretrain_seeds']} x {row['finetune_seeds']} seeds, "
                         f"{row['layouts']} layouts, "
                         f"{row['seconds'] / 3600:.2f} h with --jobs 2 (the quickest candidate that reaches it).")
        elif least:
            lines.append(f"- {what}: no candidate design reaches it; any design needs at least "
                         f"{least['pretrain_seeds']} pretrain seeds, {least['finetune_seeds']} finetune seeds and "
                         f"{least['layouts']} layouts (each variance part alone within the target).")
    return lines + ([""] if plan.get("needed") else [])

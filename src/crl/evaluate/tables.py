"""Markdown tables in the paper's layout (tables 5-8) from an evaluation's metrics document.

Ours beside the paper's: success rate and SPL with a 95% bootstrap interval and the difference
against the first policy with an arrow (as the paper prints "74.4 (↑ 6.8)"), extra distance and
average velocity as mean/std, a seen/unseen column, and the paper's own numbers in columns
headed "paper" (AirSim, their scenes), never mixed with ours.
"""

from __future__ import annotations

import math

from crl.config import SimConfig, from_dict
from crl.evaluate.paper import PAPER, TABLE7_BASELINES, arm_method, paper_row, paper_success_at, split_arm
from crl.evaluate.suites import SUITES
from crl.finetune.methods import METHODS
from crl.pretrain.objectives import OBJECTIVES
from crl.sim.builtin_policies import BUILT_IN_POLICIES

OUTCOME_NAMES = {"arrived": "Arrived", "obstacle": "Obstacle", "uav": "UAV", "floor": "Floor",
                 "out_of_volume": "Out of volume", "timeout": "Timeout"}


def method_name(label: str) -> str:
    """A policy label as tables name it: the registered objective's or finetune method's label, else itself.
    An arm's label (``crl-frozen``, ``crl-frozen-last``) adds what it trains after the method's name."""
    method, rest = split_arm(label)
    if rest and (method in OBJECTIVES or method in METHODS):
        return f"{method_name(method)}, {rest.replace('-last', ', last')}"
    if label in OBJECTIVES:
        return OBJECTIVES.get(label).label or label
    if label in METHODS:
        return METHODS.get(label).label
    if label in BUILT_IN_POLICIES:
        return label.capitalize()
    return label


def first_column(suite: str) -> str:
    return SUITES.get(suite).first_column if suite in SUITES else "Scenario"


def title(suite: str) -> str:
    return SUITES.get(suite).title if suite in SUITES else suite


def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def percent(value, digits: int = 1) -> str:
    return f"{100 * value:.{digits}f}" if _finite(value) else "—"


def arrow(difference) -> str:
    """``(↑ 6.8)`` for a difference of +0.068 (in percentage points)."""
    if not _finite(difference):
        return ""
    symbol = "↑" if difference > 0 else "↓" if difference < 0 else "="
    return f" ({symbol} {abs(100 * difference):.1f})"


def mean_std_cell(stat: dict, digits: int = 3) -> str:
    if not _finite(stat.get("mean")):
        return "—"
    return f"{stat['mean']:.{digits}f}/{stat['std']:.{digits}f}"


def rate_cell(stat: dict, comparison: dict | None) -> str:
    """Mean in % with its bootstrap interval, and the arrow against the reference policy."""
    if not _finite(stat.get("mean")):
        return "—"
    cell = f"{percent(stat['mean'])} [{percent(stat['ci_low'])}, {percent(stat['ci_high'])}]"
    return cell + (arrow(comparison["difference"]) if comparison else "")


def seen_cell(seen) -> str:
    return {True: "Seen", False: "Unseen"}.get(seen, "—")


def _row(cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _table(header: list[str], rows: list[list]) -> list[str]:
    return [_row(header), _row(["---"] * len(header)), *(_row(r) for r in rows)]


def _paper_cells(row: list[float] | None) -> list[str]:
    if row is None:
        return ["—"] * 4
    sr, spl, ed, ed_std, av, av_std = row
    return [f"{sr:.1f}", f"{spl:.1f}", f"{ed:.3f}/{ed_std:.3f}", f"{av:.3f}/{av_std:.3f}"]


def main_table(doc: dict) -> list[str]:
    """The paper-layout table: one row per scenario and method."""
    suite, labels = doc["suite"], doc["labels"]
    header = [first_column(suite), "Seen/Unseen", "Method", "Success rate (%)", "SPL (%)", "Extra distance (m)",
              "Average velocity (m/s)", "Paper: success (%)", "Paper: SPL (%)", "Paper: extra distance (m)",
              "Paper: velocity (m/s)"]
    rows = []
    for scenario in doc["scenarios"]:
        for label in labels:
            result = scenario["results"][label]
            comparison = scenario["comparisons"].get(label, {})
            paper = paper_row(suite, scenario["name"], label)
            if paper is None and suite.startswith("scale"):
                quoted = paper_success_at(suite, scenario["count"], label)
                paper = None if quoted is None else [quoted] + [math.nan] * 5
            paper_cells = _paper_cells(paper) if paper is None or _finite(paper[1]) else [f"{paper[0]:.1f}"] + ["—"] * 3
            transfer = " (transfer)" if label in scenario.get("transfer", ()) else ""  # flown outside its world
            rows.append([scenario["label"], seen_cell(scenario["seen"]), method_name(label) + transfer,
                         rate_cell(result["success_rate"], comparison.get("success_rate")),
                         rate_cell(result["spl"], comparison.get("spl")),
                         mean_std_cell(result["extra_distance"]), mean_std_cell(result["avg_velocity"]),
                         *paper_cells])
    if suite == "cuboids":  # table 7's techniques this evaluation did not fly: the paper's row alone
        for key, name in TABLE7_BASELINES.items():
            if key not in {arm_method(label) for label in labels}:
                rows.append(["Four cuboids", "Unseen", f"{name} (not evaluated here)", "—", "—", "—", "—",
                             *_paper_cells(PAPER["table7_methods_four_cuboids"][key])])
    return _table(header, rows)


def comparison_table(doc: dict) -> list[str]:
    """Each method minus the reference on the same episodes: point, interval, seed-to-seed spread."""
    labels = doc["labels"]
    if len(labels) < 2:
        return []
    reference = method_name(labels[0])
    header = [first_column(doc["suite"]), "Method", f"Δ success vs {reference} (pp) [95% CI]",
              f"Δ SPL vs {reference} (pp) [95% CI]", "Δ success over seeds (pp, mean/std)", "Seeds",
              "Interval excludes 0 (within-run only: episodes resampled, training runs fixed)"]
    blocks = [(s["label"], s) for s in doc["scenarios"]]
    blocks += [(f"All {split}", pooled) for split, pooled in doc.get("pooled", {}).items()]
    rows = []
    for name, block in blocks:
        for label in labels[1:]:
            sr, spl = block["comparisons"][label]["success_rate"], block["comparisons"][label]["spl"]
            seeds = sr.get("over_seeds", {})
            spread = (f"{100 * seeds['mean']:+.1f}/{100 * seeds['std']:.1f}"
                      if _finite(seeds.get("mean")) and seeds.get("groups", 0) > 1 else "—")
            excludes = _finite(sr["ci_low"]) and (sr["ci_low"] > 0 or sr["ci_high"] < 0)
            rows.append([name, method_name(label), _difference_cell(sr), _difference_cell(spl), spread,
                         seeds.get("groups", "—"), "yes" if excludes else "no"])
    return _table(header, rows)


def _difference_cell(comparison: dict) -> str:
    if not _finite(comparison.get("difference")):
        return "—"
    return (f"{100 * comparison['difference']:+.1f} "
            f"[{100 * comparison['ci_low']:+.1f}, {100 * comparison['ci_high']:+.1f}]")


def seeds_table(doc: dict) -> list[str]:
    """Each metric per seed (training seed x evaluation seed), then mean/std over seeds."""
    header = [first_column(doc["suite"]), "Method", "Seeds", "Success rate (%)", "SPL (%)", "Extra distance (m)",
              "Average velocity (m/s)"]
    rows = []
    for scenario in doc["scenarios"]:
        for label in doc["labels"]:
            over = scenario["results"][label].get("over_seeds")
            if not over:
                continue
            sr, spl = over["success_rate"], over["spl"]
            rows.append([scenario["label"], method_name(label), sr["groups"],
                         f"{percent(sr['mean'])}/{percent(sr['std'])}", f"{percent(spl['mean'])}/{percent(spl['std'])}",
                         mean_std_cell(over["extra_distance"]), mean_std_cell(over["avg_velocity"])])
    return _table(header, rows)


def outcome_table(doc: dict) -> list[str]:
    """How the trials ended: arrival, each crash kind, the step limit (% of trials)."""
    header = [first_column(doc["suite"]), "Method", "Trials", *OUTCOME_NAMES.values()]
    rows = []
    for scenario in doc["scenarios"]:
        for label in doc["labels"]:
            result = scenario["results"][label]
            rows.append([scenario["label"], method_name(label), result["trials"],
                         *(percent(result["outcomes"][k]) for k in OUTCOME_NAMES)])
    return _table(header, rows)


def notes(doc: dict) -> list[str]:
    reference = method_name(doc["labels"][0])
    confidence = round(100 * doc["config"]["confidence"])
    return [
        f"Ours: {doc['seeds']} evaluation seed(s) x {doc['episodes_per_seed']} episodes per scenario, the same "
        f"episodes for every method ({doc['seed_rule']}).",
        f"Success rate and SPL: mean over UAV trials [{confidence}% percentile bootstrap interval, resampling whole "
        f"episodes]; (↑/↓ x): percentage points against {reference} on the same episodes. These intervals are "
        "within-run only: they hold the training runs fixed, so they compare these networks, not the methods (the "
        "study's crossed intervals resample runs and layouts).",
        "Extra distance (path minus straight start-goal distance) and average velocity (path / flight time): "
        "mean/std over the successful trials. Extra distance is the paper's definition, so the tables compare; a "
        "flight arrives within the arrival radius of its goal (sim.arrival_radius, 0.5 m by default), so it can be "
        "negative by up to that radius.",
        "Columns headed 'Paper' are the paper's own numbers (AirSim, 8 UAVs, 4 obstacles), printed for "
        "reference; they are not ours and were not measured here.",
    ]


def suite_sections(doc: dict, level: int = 2, with_notes: bool = True) -> list[str]:
    """Every table of one suite, headed, as markdown lines (``with_notes``: how to read them, below)."""
    h = "#" * level
    lines = [f"{h} {title(doc['suite'])}", "", *main_table(doc), ""]
    if with_notes:
        lines += [f"- {n}" for n in notes(doc)] + [""]
    comparison = comparison_table(doc)
    if comparison:
        lines += [f"{h}# Difference against {method_name(doc['labels'][0])}", "", *comparison, ""]
    if any(scenario["results"][label].get("over_seeds", {}).get("success_rate", {}).get("groups", 0) > 1
           for scenario in doc["scenarios"] for label in doc["labels"]):
        lines += [f"{h}# Over seeds", "", *seeds_table(doc), ""]
    lines += [f"{h}# How the trials ended (% of trials)", "", *outcome_table(doc), ""]
    return lines


def short_episode_note(doc: dict) -> str | None:
    """The evaluated world's ``SimConfig.short_episode_note`` (None for a document without its sim settings)."""
    return from_dict(SimConfig, doc["config"]["sim"]).short_episode_note() if "sim" in doc["config"] else None


def suite_markdown(doc: dict) -> str:
    short = short_episode_note(doc)
    lines = [f"# crl evaluate: {doc['suite']}", "", *([f"**Every trial times out**: {short}.", ""] if short else []),
             "Policies: " + ", ".join(f"{e['label']} = `{e['source']}`" for e in doc["policies"]), "",
             *suite_sections(doc)]
    lines += [f"![{name}]({name})" for name in doc.get("figures", [])]
    return "\n".join(lines).rstrip() + "\n"

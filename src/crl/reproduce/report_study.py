"""The study's part of REPORT.md: the between-run statistics of the study suite's trials
(``crl.evaluate.between_runs``), its endpoints, rules and gates stated before any number, the validity anchors,
the verdict, where the variance is, per run and per arm, and the same again in each secondary scene."""

from __future__ import annotations

import functools
from pathlib import Path

from crl.config import ReproduceConfig
from crl.errors import UserError
from crl.evaluate import between_runs
from crl.evaluate.paper import PAPER, arm_method, is_rae_arm
from crl.evaluate.suites import SCENES
from crl.evaluate.tables import _finite, _table, method_name
from crl.evaluate.trials_file import read_trials
from crl.finetune.algorithms import ALGORITHMS, get_algorithm
from crl.finetune.selection import SELECTION_RULE, read_scores, select
from crl.reproduce.plan import OWN_ENCODER
from crl.reproduce.stages import Stage
from crl.run_identity import Run


def pp(value: float | None, signed: bool = True) -> str:
    if not _finite(value):
        return "—"
    return f"{100 * value:+.1f}" if signed else f"{100 * value:.1f}"


def interval_cell(e: dict, signed: bool = True) -> str:
    return f"{pp(e['value'], signed)} [{pp(e['low'], signed)}, {pp(e['high'], signed)}]"



def study_stages(stages: list[Stage]) -> list[Stage]:
    """The study suite's evaluations, one per study scene; the first is the primary analysis."""
    return [s for s in stages if s.protocol.suite(s.config) == between_runs.STUDY_SUITE]


def _study_trials(stages: list[Stage], stage: Stage | None) -> tuple[list[dict], list[str], str, dict] | None:
    """One study evaluation's (the primary by default) trials, labels, reference arm (SAC + RAE) and bootstrap
    options; None where it did not run or flew no reference."""
    stage = stage or next(iter(study_stages(stages)), None)
    if stage is None or not (Path(stage.config.out) / "trials.csv").is_file():
        return None
    path = Path(stage.config.out) / "trials.csv"
    state = path.stat()
    trials = _trials_of(str(path), state.st_mtime_ns, state.st_size)
    labels = list(dict.fromkeys(t["policy"] for t in trials))
    reference = next((label for label in labels if not label.endswith("-last") and is_rae_arm(label)), None)
    options = dict(confidence=stage.config.confidence, resamples=stage.config.bootstrap_resamples,
                   seed=stage.config.seed)
    return None if reference is None else (trials, labels, reference, options)


@functools.lru_cache(maxsize=8)
def _trials_of(path: str, mtime_ns: int, size: int) -> list[dict]:
    """A study evaluation's trials, read (and their checksum verified) once for the report's several sections and
    the next study's design; the file's time and size are in the key, so a rewritten file is read again. Readers
    never change the rows."""
    return read_trials(Path(path))


def study_statistics(stages: list[Stage], selection: str, stage: Stage | None = None) -> dict[str, dict]:
    """The between-run statistics of one study evaluation (the primary by default), for the selected policies
    and (if flown) the last ones."""
    found = _study_trials(stages, stage)
    if found is None:
        return {}
    trials, labels, reference, options = found
    main = [label for label in labels if not label.endswith("-last")]
    treatment = next((label for label in main if arm_method(label) == "crl"), None)
    out = {selection: between_runs.study(trials, reference, treatment, **options)}
    if f"{reference}-last" in labels and f"{treatment}-last" in labels:
        out["last"] = between_runs.study(trials, f"{reference}-last", f"{treatment}-last", **options)
    protocol = protocol_label(t.get("algorithm", "") for t in trials if t["policy"] in (reference, treatment))
    return {key: {**result, "protocol": protocol} for key, result in out.items()}


def protocol_label(algorithms) -> str:
    """How the report names the protocol that trained the arms, from their trials' ``algorithm`` (empty in a
    trials.csv from before the column, when SAC was the only one)."""
    names = sorted({name or "sac" for name in algorithms})
    return " + ".join(get_algorithm(name).label if name in ALGORITHMS else name for name in names)


def paper_endpoints() -> dict[str, float]:
    """The paper's own main effect (CRL - SAC + RAE on table 5's unseen rows) and DiD (that minus the same on its
    seen rows, cube and sphere), in pp."""
    rows = PAPER["table5_shapes"].values()
    gain = {seen: [r["crl"][0] - r["sac_rae"][0] for r in rows if r["seen"] == seen] for seen in (True, False)}
    main = sum(gain[False]) / len(gain[False])
    return {"main_effect": main, "did": main - sum(gain[True]) / len(gain[True]),
            "cube": PAPER["table5_shapes"]["cube"]["crl"][0] - PAPER["table5_shapes"]["cube"]["sac_rae"][0]}


def study_design(cfg: ReproduceConfig, primary: dict | None) -> between_runs.Design:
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


def study_section(cfg: ReproduceConfig, stages: list[Stage], statistics: dict[str, dict],
                  pilot: dict | None = None, title: str = "") -> list[str]:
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
        components = between_runs.components_of(primary) if ran and primary else {}
        source = "from this study's own spread (computed after the run; a pilot states it before)"
    protocol = (primary or {}).get("protocol")
    lines = [title or ("## The study" + (f" ({protocol})" if protocol else "")
                       + ": does CRL generalise better to unseen shapes than RAE?"), "",
             "### Endpoints, decision rules and gates, fixed before the run", "",
             f"Design: {design.pretrain_seeds} pretrain seed(s) x {design.finetune_seeds} finetune seed(s) = "
             f"{design.runs_per_arm} run(s) per arm, each flying the same {design.layouts} layouts.", "",
             *detectable_lines(design, components, source), "",
             "**Decision rule, fixed before the run** (`crl.evaluate.between_runs.DECISION_RULE`): "
             + between_runs.DECISION_RULE, "",
             f"**Gates, fixed before the run** (`crl.evaluate.between_runs.GATE_RULE`): {between_runs.GATE_RULE}", "",
             f"**Checkpoint selection, fixed before the run** (`crl.finetune.selection`): {SELECTION_RULE}. "
             "This report tests the "
             f"`{cfg.selection}` policy of every run; the last policy is reported beside it.", ""]
    if not ran:
        reason = (primary or {}).get("error", f"the {between_runs.STUDY_SUITE} suite with rae and crl arms did not run")
        check = (primary or {}).get("world_check")
        return lines + (anchor_lines(check) if check else []) + [f"**Verdict.** No verdict: {reason}.", ""]
    assert primary is not None  # ran
    arms = list(primary["arms"])
    worlds = primary.get("worlds") or []
    lines += [f"This run: {len(primary['per_run']) // len(arms)} runs per arm, tested on {primary['layouts']} shared "
              f"layouts in the scenes {', '.join(primary.get('scenarios', []))}"
              + (f", in the world{'s' if len(worlds) > 1 else ''} {', '.join(f'`{w}`' for w in worlds)}"
                 if worlds else "")
              + (" (**transfer**: flown in another world than the one the policies were trained in)"
                 if primary.get("transfer") else "")
              + f". Runs are paired across arms by (pretrain seed, finetune seed): "
              f"{'yes' if primary['paired'] else 'no'}.", ""]
    lines += anchor_lines(primary)
    lines += endpoint_lines(primary, "selected")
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
        lines += ["### Sensitivity: the last policy of every run", "", *endpoint_lines(last, "last"),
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


ANCHOR_ROLES = {between_runs.RANDOM_ARM: "lower: a frozen randomly initialised encoder, the same training",
                between_runs.POSITIVE_CONTROL: "positive control: the reference encoder on depth averaged over blocks",
                between_runs.SEEKER: "lower: flies straight at the goal, blind to obstacles",
                between_runs.SCRIPTED: "upper: the hand-written avoider",
                between_runs.ORACLE: "upper: the privileged planner on the true state (the headroom)"}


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
    loss = anchors.get("control_loss")
    if loss is None:
        lines.append(f"Sensitivity gate (reference - positive control on cube, at least "
                     f"{100 * between_runs.CONTROL_LOSS:.0f} pp, interval above 0): not checked, the positive control "
                     "was not flown, so no verdict is given.")
    else:
        reading = ("the endpoint detects it" if anchors["sensitive"] else
                   "**the endpoint is not shown sensitive**: the verdict is withheld")
        lines.append(f"Sensitivity gate: reference - positive control on cube {interval_cell(loss)} pp against the "
                     f"{100 * between_runs.CONTROL_LOSS:.0f} pp required: {reading}.")
    difference = anchors.get("random_difference")
    if difference is not None:
        lines.append(f"Finding (no gate): reference - random encoder on cube {interval_cell(difference)} pp: "
                     + ("pretraining helps in this world." if difference["low"] > 0 else
                        "a random encoder does worse in this world." if difference["high"] < 0 else
                        "this endpoint does not tell pretraining from none in this world."))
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


def secondary_sections(stages: list[Stage], selection: str) -> tuple[list[str], dict[str, dict]]:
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
                  *([transfer.strip(), ""] if transfer else []), *endpoint_lines(primary, "selected"),
                  *_arm_table(primary["arms"], [c for c in ARM_COLUMNS
                                                if all(c in a for a in primary["arms"].values())]), ""]
    return lines, statistics


def endpoint_lines(result: dict, which: str) -> list[str]:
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
                     "Nested (layouts drawn afresh within each run: the former interval, for contrast)"], rows),
            "", text, "",
            between_runs.gap_reading({method_name(k): v for k, v in result["arms"].items()}, method_name(reference),
                                     method_name(treatment)), ""]


def finetune_runs(stages: list[Stage]) -> dict[str, Run]:
    """Finetune run folder -> the run the plan made it for."""
    return {str(Path(stage.config.out)): stage.run for stage in stages if stage.run is not None}


def _selected_cell(stages: list[Stage], row: dict, selection: str) -> str:
    for folder, run in finetune_runs(stages).items():
        if (run.arm, run.pretrain_seed, run.finetune_seed) == (
                row["arm"].removesuffix("-last"), row["pretrain_seed"], row["finetune_seed"]):
            try:
                score = select(read_scores(folder), selection)
            except UserError:
                return "—"
            return f"{score.episode}: {100 * score.success_rate:.0f}%"
    return "—"


def own_encoder_section(stages: list[Stage]) -> list[str]:
    """Each encoder of the researcher's own (``ReproduceConfig.encoders``) against SAC + RAE on the study's layouts,
    with the same crossed intervals; the decision rule and its gates stay CRL's."""
    found = _study_trials(stages, None)
    if found is None:
        return []
    trials, _, reference, options = found
    own = list(dict.fromkeys(t["policy"] for t in trials if t.get("objective") == OWN_ENCODER))
    rows = []
    for label in own:
        result = between_runs.study(trials, reference, label, **options)
        if "error" in result:
            rows.append([f"`{label}`", "—", "—", "—", "—", "—", result["error"]])
            continue
        arm = result["arms"][label]
        rows.append([f"`{label}`", str(arm["runs"]), _pct(arm["sr_cube"]), _pct(arm["sr_unseen"]),
                     _pp(result["seen_effect"]), _pp(result["main_effect"]), _pp(result["did"])])
    if not rows:
        return []
    return ["## Encoders of your own against SAC + RAE", "",
            "Each flew the study suite with the arms, on the same layouts; intervals are crossed (runs and layouts "
            f"resampled, {100 * options['confidence']:.0f} %). The gates and the decision rule above are the study's "
            "(CRL against SAC + RAE); these rows describe your encoders, they decide nothing.", "",
            *_table(["Arm", "Runs", "SR cube (%)", "SR unseen (%)", "Cube - SAC + RAE (pp)",
                     "Unseen - SAC + RAE (pp)", "DiD against SAC + RAE (pp)"], rows), ""]


def _pct(e: dict) -> str:
    return f"{100 * e['value']:.1f} [{100 * e['low']:.1f}, {100 * e['high']:.1f}]"


def _pp(e: dict) -> str:
    return f"{100 * e['value']:+.1f} [{100 * e['low']:+.1f}, {100 * e['high']:+.1f}]"

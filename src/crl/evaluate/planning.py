"""What an evaluation will fly: its policies parsed and checked against the rendered observations before any
episode, and the suite cut into (scenario, evaluation seed) tasks, with several workers also by policy file."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from crl.config import EvaluateConfig, SimConfig, from_dict
from crl.config.evaluate import PolicySpec
from crl.config.worlds import world_id
from crl.errors import UserError
from crl.evaluate.suites import Scenario, episode_seeds, suite_scenarios
from crl.finetune.policy_file import read_policy_file
from crl.finetune.selection import SELECTIONS, resolve_policy_source
from crl.integrations import sb3_source
from crl.nets import EncoderSpec
from crl.policy_source import BUILT_IN, make_policy, source_path
from crl.run_identity import Run


@dataclass(frozen=True)
class PolicyEntry:
    """One policy to evaluate: ``label`` names the method, ``index`` its training seed among its label."""

    label: str
    source: str
    index: int = 0
    world_id: str = ""
    """The world the policy was trained in; empty for built-in and SB3 policies, which fly any world as it is."""
    run: Run | None = None
    """The run it comes from, written into its trials: a structured entry's, else (``checked_policy``) the policy
    file's own record of its seeds and training."""

    @property
    def identity(self) -> Run:
        """``run``, or for a built-in or SB3 policy (no record of its own) a run of its own: label and index."""
        return self.run or Run(self.label, None, self.index)


def parse_policies(specs: list[str | PolicySpec]) -> list[PolicyEntry]:
    """``scripted``, ``random``, ``PATH``, ``sb3:PATH`` or ``LABEL=`` one of those; a PATH alone is labelled
    by its run folder. PATH may be a finetune run folder with ``:best`` or ``:last`` (``crl.finetune.selection``):
    the kept policy that rule selects, labelled ``RUN:best`` unless a label is given. A ``PolicySpec`` (from a
    config file) is the same with its run attached."""
    entries, counts = [], {}
    for spec in specs:
        if isinstance(spec, PolicySpec):
            label, source, run = spec.label, spec.source.strip(), spec.run
        else:
            label, _, source = spec.rpartition("=") if "=" in spec else ("", "", spec)
            source, run = source.strip(), None
        if not label:
            label = source if source in BUILT_IN else _label_for_path(Path(source_path(source)))
        label = label.strip()
        source = resolve_policy_source(source)
        if not label or not source:
            raise UserError(f"policy {spec!r} is not valid; "
                            f"give {', '.join(BUILT_IN)}, PATH, sb3:PATH (sb3-trusted:PATH) or LABEL=PATH")
        entries.append(PolicyEntry(label, source, counts.get(label, 0), run=run))
        counts[label] = counts.get(label, 0) + 1
    return entries


def _label_for_path(path: Path) -> str:
    # runs/repro/finetune/crl/policy.pt -> "crl": the run folder names the method better than the file.
    run, _, rule = str(path).rpartition(":")
    if rule in SELECTIONS and run:
        return f"{Path(run).name}:{rule}"
    return path.parent.name if path.parent.name not in ("", ".") else path.stem


def checked_policy(entry: PolicyEntry, sim: SimConfig) -> PolicyEntry:
    """``entry`` with the world its checkpoint was trained in (a file from before worlds: its stored sim's), after
    failing before any episode if the checkpoint is missing or was trained for other observations."""
    if entry.source in BUILT_IN:
        return entry
    if sb3_source(entry.source):
        make_policy(entry.source, sim, 0)  # loads the model and checks its observation space
        return entry
    if not Path(entry.source).is_file():
        raise UserError(
            f"policy checkpoint {entry.source!r} does not exist; pass {', '.join(BUILT_IN)} or the policy file "
            "that `crl finetune` wrote")
    payload = read_policy_file(entry.source)
    trained = EncoderSpec.from_dict(payload["spec"])
    rendered = EncoderSpec.from_sim(sim, feature_dim=trained.feature_dim)
    differs = trained.input_mismatches(rendered)
    if differs:
        raise UserError(
            f"policy {entry.source!r} was trained on {trained.describe()} but this evaluation renders "
            f"{rendered.describe()} (differs in {', '.join(differs)}); evaluate at the preset it was trained with "
            + (f"or pass --set sim.image_size={trained.image_size}"
               if "image_size" in differs else "or with its sim settings"))
    make_policy(entry.source, sim, 0)  # the whole file loads
    return dataclasses.replace(entry, world_id=world_id(from_dict(SimConfig, payload["sim"])),
                               run=checked_run(entry, payload))


def checked_run(entry: PolicyEntry, payload: dict) -> Run:
    """The entry's run, which must agree with the seed its policy file was trained with; without one, the run the
    file records (a file from before ``encoder_pretrain_seed``: no pretrain seed)."""
    metadata, trained = payload.get("metadata") or {}, payload.get("finetune") or {}
    seed = trained.get("seed")
    if entry.run is not None:
        if seed is not None and int(seed) != entry.run.finetune_seed:
            raise UserError(f"policy {entry.source!r} was trained with finetune seed {seed}, but its entry names run "
                            f"{entry.run.name!r} (finetune seed {entry.run.finetune_seed}); fix the entry's run")
        return entry.run
    return Run(entry.label, metadata.get("encoder_pretrain_seed"), int(seed or 0),
               objective=str(metadata.get("encoder_objective") or ""),
               encoder_mode=str(payload.get("encoder_mode", "")), algorithm=str(payload.get("algorithm", "")))


@dataclass(frozen=True)
class Task:
    scenario: Scenario
    sim: SimConfig
    eval_seed: int
    episodes: list[tuple[int, int]]
    policies: list[PolicyEntry]
    record_trajectory: bool


def source_groups(entries: list[PolicyEntry]) -> list[list[PolicyEntry]]:
    """Entries that name one file stay in one task, which flies it once (a best policy that is also the last)."""
    groups: dict[str, list[PolicyEntry]] = {}
    for entry in entries:
        groups.setdefault(entry.source, []).append(entry)
    return list(groups.values())


def plan_tasks(cfg: EvaluateConfig, entries: list[PolicyEntry], by_policy: bool = False) -> list[Task]:
    """One task per (scenario, seed); with ``by_policy``, one per (scenario, seed, policy file)."""
    scenarios = suite_scenarios(cfg.suite, cfg.uav_counts, cfg.obstacle_counts, cfg.scene)
    groups = source_groups(entries) if by_policy else [entries]
    tasks = []
    for s, scenario in enumerate(scenarios):
        sim = scenario.config(cfg.sim)
        for j in range(cfg.seeds):
            for group in groups:
                tasks.append(Task(scenario, sim, j, episode_seeds(cfg.seed, j, cfg.episodes), group,
                                  record_trajectory=(s == trajectory_scenario(scenarios) and j == 0)))
    return tasks


def trajectory_scenario(scenarios: list[Scenario]) -> int:
    """Figure 8 shows an unseen scene: the first unseen scenario of the suite, else the first."""
    return next((i for i, s in enumerate(scenarios) if s.seen is False), 0)

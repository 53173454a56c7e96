"""Checkpoint selection: which of a finetune run's kept policies to test.

Every validation keeps its policy (``policies/episode-NNNNN.pt``) and its episodes' rows in
``evaluations.csv``. The rule is fixed here, before anything runs, and is the same for every
method: **best** is the policy with the highest validation success rate, ties going to the
later one (more training for the same validation score); **last** is the final policy, reported
beside it as a sensitivity check. Validation flies seen scenes only (``FinetuneConfig``), so
selection never looks at a test condition.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from crl.checksums import verify_checksum
from crl.errors import UserError, csv_number
from crl.run_files import EVALUATIONS_CSV, POLICIES_DIR

SELECTIONS = ("best", "last")
SELECTION_RULE = ("best: highest mean validation success (seen scenes, validation seed stream), ties to the later "
                  "validation; last: the final policy")


@dataclass(frozen=True)
class ValidationScore:
    episode: int
    """Training episodes before this validation."""
    success_rate: float
    episodes: int


def validation_policy_path(run: str | Path, episode: int) -> Path:
    return Path(run) / POLICIES_DIR / f"episode-{episode:05d}.pt"


def validation_scores(rows: list[dict]) -> list[ValidationScore]:
    """evaluations.csv rows (one per validation episode) -> one score per validation, in episode order."""
    return _scores(((number + 1, row) for number, row in enumerate(rows, start=1)), EVALUATIONS_CSV)


RATES = ("success_rate", "collision_rate", "timeout_rate")
"""Each row's shares of its UAVs' outcomes: in [0, 1], summing to 1 (older logs have only the first)."""


def _scores(lines: Iterable[tuple[int, dict]], source: str) -> list[ValidationScore]:
    """``lines``: (line number, row); a cell that is not a finite number, a row whose outcome shares cannot be, or a
    validation whose episodes are not numbered 0, 1, ... once each (an edited episode number moves a row to another
    validation, which would select another policy) is one line naming ``source`` and the row."""
    grouped: dict[int, list[float]] = {}
    numbered: dict[int, list[int]] = {}
    for row_number, (line, row) in enumerate(lines, start=1):
        episode = csv_number(row, "episode", int, source, row_number, line)
        success = csv_number(row, "success_rate", float, source, row_number, line)
        rates = [success] + [csv_number(row, rate, float, source, row_number, line) for rate in RATES[1:]
                             if row.get(rate) is not None]
        if any(not 0.0 <= rate <= 1.0 for rate in rates) or (len(rates) == len(RATES) and abs(sum(rates) - 1) > 1e-6):
            raise UserError(f"{source}: row {row_number} (line {line}) has outcome shares "
                            f"{', '.join(f'{r:g}' for r in rates)} that are not shares of one set of UAVs; "
                            "the file was edited or damaged: restore it, or delete that validation's rows")
        grouped.setdefault(episode, []).append(success)
        if row.get("validation_episode") is not None:
            numbered.setdefault(episode, []).append(
                csv_number(row, "validation_episode", int, source, row_number, line))
    broken = [episode for episode, indices in numbered.items() if sorted(indices) != list(range(len(indices)))]
    if broken:
        raise UserError(f"{source}: the validation after episode {min(broken)} holds validation episodes "
                        f"{sorted(numbered[min(broken)])}, not 0, 1, ... once each; the file was edited or damaged: "
                        "restore it, or delete that validation's rows")
    return [ValidationScore(episode, sum(values) / len(values), len(values))
            for episode, values in sorted(grouped.items())]


def select(scores: list[ValidationScore], rule: str) -> ValidationScore:
    """The validation ``rule`` picks: ``best`` (ties to the later) or ``last``."""
    if rule not in SELECTIONS:
        raise UserError(f"unknown checkpoint selection {rule!r}; choose one of: {', '.join(SELECTIONS)}")
    if not scores:
        raise UserError("no validation to select from; finetune with --eval-episodes >= 1")
    if rule == "last":
        return max(scores, key=lambda s: s.episode)
    return max(scores, key=lambda s: (s.success_rate, s.episode))


def read_scores(run: str | Path) -> list[ValidationScore]:
    """The run's validations from its ``evaluations.csv``; a torn or non-numeric row is one line naming it."""
    path = Path(run) / EVALUATIONS_CSV
    if not path.is_file():
        raise UserError(f"finetune run {str(run)!r} has no evaluations.csv to select a checkpoint by")
    verify_checksum(path, EVALUATIONS_CSV, "it cannot select a policy; use a policy file of the run instead")
    try:
        text = path.read_bytes().decode()
    except UnicodeDecodeError as error:
        raise UserError(f"{str(path)!r} is not UTF-8 text (byte {error.start}); it is not a finetune log") from None
    reader = csv.DictReader(io.StringIO(text, newline=""))
    lines = [(reader.line_num, row) for row in reader]
    if text and not text.endswith("\n"):
        # finetune ends every row it writes with a line break: a row without one was cut short by a kill
        raise UserError(f"{str(path)!r}: its last row (line {reader.line_num}) has no line break, so it was cut "
                        "short while written (a killed run?); delete that row to select from the validations before it")
    missing = [column for column in ("episode", "success_rate") if column not in (reader.fieldnames or [])]
    if missing:
        raise UserError(f"{str(path)!r} has no {' or '.join(missing)} column; it is not a finetune log")
    return _scores(lines, repr(str(path)))


def selected_policy(run: str | Path, rule: str) -> tuple[Path, ValidationScore]:
    """The kept policy file ``rule`` selects in finetune run folder ``run``, and its validation score."""
    score = select(read_scores(run), rule)
    path = validation_policy_path(run, score.episode)
    if not path.is_file():
        raise UserError(f"finetune run {str(run)!r} kept no policy for its validation after episode "
                        f"{score.episode} ({str(path)!r} is missing); it was made before policies were kept")
    return path, score


def resolve_policy_source(source: str) -> str:
    """``RUN:best`` or ``RUN:last`` (a finetune run folder) -> the policy file; anything else unchanged."""
    run, _, rule = source.rpartition(":")
    if rule in SELECTIONS and run and Path(run).is_dir():
        return str(selected_policy(run, rule)[0])
    return source

"""The names of the files and folders every stage writes into its run folder, in one place.

Stages write them, and the stages, reports and tests that read another stage's output find them
here instead of restating the strings.
"""

import contextlib
from pathlib import Path

from crl.errors import UserError
from crl.files import claim_output_folder, read_outputs_marker
from crl.locks import folder_lock

CONFIG_YAML = "config.yaml"
"""The full config a run was made with (every stage)."""


def run_config_for_resume(run: str | Path) -> Path:
    """The run's ``config.yaml``, which ``--resume`` checks the settings against; a run without it is refused
    (its resume could silently change anything, e.g. continue a crl encoder as rae)."""
    path = Path(run) / CONFIG_YAML
    if not path.is_file():
        raise UserError(f"--resume: the run in {str(run)!r} has no {CONFIG_YAML}, so its settings can't be checked; "
                        f"put its {CONFIG_YAML} back, or start a new run in another --out")
    return path
CHECKPOINTS_DIR = "checkpoints"

# pretrain
ENCODER_PT = "encoder.pt"
LAST_CKPT = "last.ckpt"
"""Lightning's newest checkpoint, inside ``CHECKPOINTS_DIR``."""
PROBE_JSON = "probe.json"
DATA_FINGERPRINT_TXT = "data_fingerprint.txt"
"""The fingerprint of the dataset a pretrain run trained on (a resume may find the same data moved)."""

# finetune
POLICY_PT = "policy.pt"
LAST_PT = "last.pt"
"""The finetune checkpoint, inside ``CHECKPOINTS_DIR``."""
METRICS_CSV = "metrics.csv"
EVALUATIONS_CSV = "evaluations.csv"
POLICIES_DIR = "policies"
"""The policy of every validation, ``episode-NNNNN.pt`` (``crl.finetune.selection``)."""
LEARNING_CURVE_PNG = "learning_curve.png"
TENSORBOARD_DIR = "tensorboard"

# evaluate
TRIALS_CSV = "trials.csv"
METRICS_JSON = "metrics.json"
TABLE_MD = "table.md"
TRAJECTORIES_NPZ = "trajectories.npz"

# reproduce
REPORT_MD = "REPORT.md"
REPRODUCE_YAML = "reproduce.yaml"
STAGES_DIR = "stages"
CONFIGS_DIR = "configs"
FIGURES_DIR = "figures"
STUDY_JSON = "study.json"
DIVERGED_JSON = "diverged.json"
"""Written into a finetune run that stopped at a non-finite loss under ``keep_on_divergence``: where and why."""
PILOT_MD = "PILOT.md"
"""What a study's own spread says about the next one: its variance parts and the designs they project."""
"""The study's between-run statistics (``crl.evaluate.between_runs``), strict JSON."""


RUN_FOLDERS = {
    "pretrain run": ((CONFIG_YAML, DATA_FINGERPRINT_TXT, CHECKPOINTS_DIR, "logs", TENSORBOARD_DIR, ENCODER_PT,
                      f"{ENCODER_PT}.sha256", PROBE_JSON, "probe_correlation.png", "probe_reconstruction.png", "wandb"),
                     (CONFIG_YAML, CHECKPOINTS_DIR)),
    "finetune run": ((CONFIG_YAML, CHECKPOINTS_DIR, METRICS_CSV, EVALUATIONS_CSV, f"{EVALUATIONS_CSV}.sha256",
                      POLICIES_DIR, LEARNING_CURVE_PNG,
                      TENSORBOARD_DIR, POLICY_PT, f"{POLICY_PT}.sha256", DIVERGED_JSON, "wandb"),
                     (CONFIG_YAML, CHECKPOINTS_DIR)),
    "study": ((REPORT_MD, REPRODUCE_YAML, STAGES_DIR, CONFIGS_DIR, FIGURES_DIR, STUDY_JSON, PILOT_MD,
               "data", "pretrain", "finetune", "eval"), (REPRODUCE_YAML, STAGES_DIR)),
}
"""Per kind of run folder: the names crl writes at its top, and the ones that together say an older crl made it
(before folders carried a marker)."""


def claim_run_folder(out: str | Path, kind: str) -> None:
    """A run or study folder follows the output-folder rule (``crl.files.claim_output_folder``): new, empty, crl's
    marker for ``kind``, or a folder an older crl made (its signature files); a folder of other files is refused
    in one line, before anything is written into it."""
    folder = Path(out)
    names, signature = RUN_FOLDERS[kind]
    earlier = []
    if read_outputs_marker(folder) is None and all((folder / name).exists() for name in signature):
        earlier = [name for name in names if (folder / name).exists()]
    claim_output_folder(folder, kind, names, earlier=earlier, offers_overwrite=False)


def check_apart(out: str | Path, inputs: dict[str, str | Path]) -> None:
    """A run folder inside one of its inputs (``pretrain D --out D/shards/run``), or holding one, is refused: a
    later rewrite of either (``collect --overwrite``, a rerun) would reach into the other. ``inputs``: what each is
    called in the message, and its path."""
    folder = Path(out).expanduser().resolve()
    for what, path in inputs.items():
        given = Path(path).expanduser().resolve()
        relation = ("is" if folder == given else "is inside" if folder.is_relative_to(given)
                    else "holds" if given.is_relative_to(folder) else None)
        if relation:
            raise UserError(f"--out {str(out)!r} {relation} the {what} {str(path)!r}; choose an --out outside it")


@contextlib.contextmanager
def locked_run_folder(out: str | Path, kind: str):
    """Hold ``out``'s writer lock for the block and claim it as a ``kind`` folder (``claim_run_folder``): what a
    pretrain, finetune or study does at its first write."""
    with folder_lock(out, f"{kind} folder"):
        claim_run_folder(out, kind)
        yield

"""The names of the files and folders every stage writes into its run folder, in one place.

Stages write them, and the stages, reports and tests that read another stage's output find them
here instead of restating the strings.
"""

from pathlib import Path

from crl.errors import UserError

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

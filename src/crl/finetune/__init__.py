"""``crl finetune``: online SAC for all UAVs on one shared policy over a (pretrained) encoder.

``agent`` holds the SAC+AE networks and update rule, ``replay`` the buffers (latents for a
frozen encoder, depth frames otherwise), ``policy`` the policy files that evaluation and
collection load, and ``train`` the online loop (``finetune``).
"""

from crl.finetune.policy import TrainedPolicy, load_policy, save_policy
from crl.finetune.train import FinetuneResult, finetune, plot_learning_curve

__all__ = ["finetune", "FinetuneResult", "load_policy", "save_policy", "TrainedPolicy", "plot_learning_curve"]

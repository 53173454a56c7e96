"""Train Stable-Baselines3 SAC on crl's single-UAV Gymnasium env with a pretrained CRL encoder.

    pip install 'crl[rl]'
    python examples/sb3_sac_single_uav.py --encoder runs/crl/encoder.pt --steps 20000 --out runs/sb3_sac
    crl evaluate --policy sb3=sb3:runs/sb3_sac/model.zip --policy scripted --suite shapes

UAV 0 learns; the other UAVs fly crl's scripted policy. The encoder is frozen unless --trainable.
The run folder gets model.zip (load with SAC.load), TensorBoard logs indexed by environment
steps (with SB3's rollout/success_rate) and args.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import torch
from stable_baselines3 import SAC

import crl.sim  # noqa: F401  registers crl/SingleUAV-v0
from crl.integrations.sb3 import EncoderFeaturesExtractor


@dataclass
class Args:
    encoder: str | None = None
    """encoder.pt from `crl pretrain`; none trains an encoder from scratch (then pass --trainable)."""
    trainable: bool = False
    """Let SAC's gradients change the encoder (default: frozen, the paper's frozen-CRL arm)."""
    steps: int = 20_000
    """Environment steps of UAV 0."""
    out: str = "runs/sb3_sac"
    seed: int = 0
    image_size: int = 84
    num_uavs: int = 8
    max_steps: int = 150
    buffer_size: int = 20_000
    """Replay capacity in transitions: each holds two float32 depth stacks (~226 KB at 84 px)."""
    learning_starts: int = 500
    batch_size: int = 128
    learning_rate: float = 3e-4
    threads: int = 1
    """torch CPU threads: one, as crl finetune uses (the simulator and small networks alternate;
    more threads on a busy machine made encoder passes ~10x slower). 0: torch's default."""


def parse_args() -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for field in dataclasses.fields(Args):
        flag = "--" + field.name.replace("_", "-")
        if field.type == "bool":
            parser.add_argument(flag, action="store_true")
        else:
            kind = {"int": int, "float": float}.get(str(field.type), str)
            parser.add_argument(flag, type=kind, default=field.default)
    return Args(**vars(parser.parse_args()))


def main(args: Args) -> Path:
    if args.threads:
        torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "args.json").write_text(json.dumps(dataclasses.asdict(args), indent=2) + "\n")
    env = gymnasium.make("crl/SingleUAV-v0", image_size=args.image_size, num_uavs=args.num_uavs,
                         max_steps=args.max_steps, max_episode_steps=args.max_steps, seed=args.seed)
    policy_kwargs = {"features_extractor_class": EncoderFeaturesExtractor,
                     "features_extractor_kwargs": {"encoder_path": args.encoder, "frozen": not args.trainable},
                     "net_arch": [256, 256]}
    model = SAC("MultiInputPolicy", env, policy_kwargs=policy_kwargs, buffer_size=args.buffer_size,
                learning_starts=args.learning_starts, batch_size=args.batch_size, learning_rate=args.learning_rate,
                seed=args.seed, tensorboard_log=str(out / "tensorboard"), verbose=1)
    model.learn(total_timesteps=args.steps, log_interval=1)
    model.save(out / "model.zip")
    env.close()
    return out / "model.zip"


if __name__ == "__main__":
    print(main(parse_args()))

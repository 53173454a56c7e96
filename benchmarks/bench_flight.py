"""Flight against the limit of its parts: UAV-steps per second of an evaluation, a finetune's training flights and
its validation flights, each against the time its necessary parts take on the same work, all measured in this run.

The parts are what a flight cannot do without: the depth renders (PyBullet's ``getCameraImage``, timed as they
happen), the dynamics (``advance``, timed as it happens), the teacher's planning in an imitation run's training
flights (timed as it happens), and the encoder's and actor's forward passes on the UAVs still flying at each step
(the batch sizes recorded in flight, then timed again on the same thread count). ``parts / flight`` is the share of
the flight's time that is its parts; the rest is Python around the step (crash checks, stacking, tensors) and
network passes over UAVs that had already landed or crashed.

    python benchmarks/bench_flight.py FINETUNE_CONFIG [--episodes 4]

FINETUNE_CONFIG is a finished finetune stage's config (``configs/finetune-*.yaml`` of a ``crl reproduce`` folder,
e.g. the cpu study's); its ``policy.pt`` is what the evaluation flies, its encoder what the training flights use.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from crl.config import EvaluateConfig, FinetuneConfig, build, from_dict, load_yaml
from crl.evaluate.flying import run_task
from crl.evaluate.planning import parse_policies, plan_tasks
from crl.finetune.policy_file import load_policy
from crl.finetune.train import Finetuner
from crl.nets import torch_threads
from crl.sim import camera, dynamics


class Parts:
    """Seconds spent in each necessary part while a flight runs, and the batch sizes its networks needed."""

    def __init__(self):
        self.seconds = {"render": 0.0, "dynamics": 0.0, "teacher": 0.0}
        self.flying: list[int] = []  # UAVs flying at each policy step: the batch the networks need

    def timed(self, part: str, function):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                self.seconds[part] += time.perf_counter() - start
        return wrapper


@contextlib.contextmanager
def measured(parts: Parts, env_type, teacher=None):
    """Time the renders and the dynamics of every env, record each step's flying UAVs (and time the teacher)."""
    saved = {(camera.VariantScene, "zbuffer"): camera.VariantScene.zbuffer}
    saved.update({(cls, "advance"): cls.advance for cls in vars(dynamics).values()
                  if isinstance(cls, type) and "advance" in vars(cls)})
    saved[(env_type, "step")] = env_type.step
    for (cls, name), function in saved.items():
        if name == "step":
            def step(env, actions, _step=function):
                parts.flying.append(int(env.active.sum()))
                return _step(env, actions)
            setattr(cls, name, step)
        else:
            setattr(cls, name, parts.timed("render" if name == "zbuffer" else "dynamics", function))
    teacher_act = None
    if teacher is not None:
        teacher_act = teacher.act
        teacher.act = parts.timed("teacher", teacher_act)
    try:
        yield
    finally:
        for (cls, name), function in saved.items():
            setattr(cls, name, function)
        if teacher is not None:
            teacher.act = teacher_act


def network_seconds(encoder, actor, spec, batches: list[int], device: torch.device, threads: int) -> float:
    """The encoder and the actor's mean action on each batch size in turn, on ``threads`` torch threads."""
    depth = torch.zeros((max(batches), spec.stack, spec.image_size, spec.image_size), device=device) + 5.0
    small = torch.zeros((max(batches), 3), device=device)
    with torch.no_grad(), torch_threads(threads):
        actor(encoder(depth[:1]), small[:1], small[:1], compute_pi=False, compute_log_pi=False)  # warm
        start = time.perf_counter()
        for n in batches:
            if n:
                actor(encoder(depth[:n]), small[:n], small[:n], compute_pi=False, compute_log_pi=False)
        return time.perf_counter() - start


def report(name: str, seconds: float, uav_steps: int, parts: Parts, nets: float) -> float:
    limit = sum(parts.seconds.values()) + nets
    shares = ", ".join(f"{part} {value:.1f} s" for part, value in (*parts.seconds.items(), ("networks", nets))
                       if value)
    print(f"{name}: {uav_steps} UAV-steps in {seconds:.1f} s = {uav_steps / seconds:.0f}/s; parts {limit:.1f} s "
          f"({shares}) = {uav_steps / limit:.0f}/s; parts / flight {limit / seconds:.2f}")
    return limit / seconds


def evaluation_flight(cfg: FinetuneConfig, episodes: int) -> float:
    from crl.sim.env import MultiUAVEnv

    policy_path = Path(cfg.out) / "policy.pt"
    evaluate = build(EvaluateConfig, "cpu", suite="generalisation", policies=[f"bench={policy_path}"],
                     episodes=episodes, seeds=1, workers=1, out="unused")
    evaluate = dataclasses.replace(evaluate, sim=cfg.sim)
    task = plan_tasks(evaluate, parse_policies(evaluate.policies))[0]  # the cube scene: the policy's own
    task = dataclasses.replace(task, record_trajectory=False)
    run_task(dataclasses.replace(task, episodes=task.episodes[:1]))  # warm: numba's cached dynamics, torch's kernels
    parts = Parts()
    with measured(parts, MultiUAVEnv):
        start = time.perf_counter()
        result = run_task(task)
        seconds = time.perf_counter() - start
    policy = load_policy(policy_path, task.sim)
    nets = network_seconds(policy.encoder, policy.actor, policy.spec, parts.flying, torch.device("cpu"), 1)
    uav_steps = sum(parts.flying)
    assert len(result.trials) == episodes * task.sim.num_uavs
    return report(f"evaluation ({task.scenario.name}, {episodes} episodes)", seconds, uav_steps, parts, nets)


def training_flights(cfg: FinetuneConfig, episodes: int) -> tuple[float, float]:
    from crl.sim.env import MultiUAVEnv

    with tempfile.TemporaryDirectory() as scratch:
        runner = Finetuner(dataclasses.replace(cfg, out=str(Path(scratch) / "run")))
        runner.agent.actor.load_state_dict(load_policy(Path(cfg.out) / "policy.pt").actor.state_dict())
        runner.state.episode = runner.cfg.warmup_episodes  # a trained run's flights, the teacher's share decayed
        encoder, actor, spec = runner.agent.actor_encoder, runner.agent.actor, runner.agent.spec
        ratios = []
        for name, flights in (("training", "train"), ("validation", "validate")):
            parts = Parts()
            if flights == "train" and runner.algorithm.teacher:
                runner.algorithm.fly(runner, 0, False)  # builds the teacher
            with measured(parts, MultiUAVEnv, runner.teacher if flights == "train" else None):
                start = time.perf_counter()
                uav_steps = 0
                for k in range(episodes):
                    if flights == "train":
                        uav_steps += runner.algorithm.fly(runner, 1000 + k, False).uav_steps
                    else:
                        uav_steps += runner.rollout.run(2000 + k, learn=False).uav_steps
                seconds = time.perf_counter() - start
            nets = network_seconds(encoder, actor, spec, parts.flying, runner.device, runner.cfg.torch_threads)
            ratios.append(report(f"{name} flights ({runner.cfg.algorithm}, {episodes} episodes)", seconds, uav_steps,
                                 parts, nets))
        runner.close()
    return ratios[0], ratios[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", help="a finished finetune stage's config (configs/finetune-*.yaml)")
    parser.add_argument("--episodes", type=int, default=4)
    args = parser.parse_args()
    cfg = from_dict(FinetuneConfig, load_yaml(args.config))
    torch.set_num_threads(1)
    np.random.seed(0)
    evaluation = evaluation_flight(cfg, args.episodes)
    training, validation = training_flights(cfg, args.episodes)
    print(f"parts / flight: evaluation {evaluation:.2f}, training {training:.2f}, validation {validation:.2f} "
          "(goal >= 0.85)")


if __name__ == "__main__":
    main()

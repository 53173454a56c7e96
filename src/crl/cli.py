"""The ``crl`` command line: a thin layer that builds a config and calls a stage function.

Every command takes ``--preset`` and ``--config file.yaml``; flags override both. A UserError
is printed as one line and exits 2.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

import crl
from crl.errors import UserError

app = typer.Typer(
    name="crl",
    help="Causal representation learning of depth images for multi-UAV collision avoidance.",
    rich_markup_mode="rich",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
sim_app = typer.Typer(help="Look at the simulator.", no_args_is_help=True)
data_app = typer.Typer(help="Inspect, validate, view and pack paired datasets.", no_args_is_help=True)
app.add_typer(sim_app, name="sim")
app.add_typer(data_app, name="data")

PresetOption = typer.Option("paper", "--preset", help="Scale preset: smoke, cpu or paper.")
ConfigOption = typer.Option(None, "--config", help="YAML file of settings (between preset and flags).")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"crl {crl.__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """crl: collect paired depth data, pretrain the CRL encoder, finetune SAC, evaluate."""


# ---------------------------------------------------------------- sim
@sim_app.command("preview")
def sim_preview(
    out: Path = typer.Option(Path("preview.png"), "--out", help="PNG: every UAV's depth view and a top-down map."),
    video: Optional[Path] = typer.Option(None, "--video", help="Also write an MP4 of a scripted episode."),
    shape: Optional[str] = typer.Option(None, "--shape", help="Obstacle shape (cube, sphere, triangle, ...)."),
    weather: Optional[str] = typer.Option(None, "--weather", help="clear, rain, snow, dust or fog."),
    weather_intensity: Optional[float] = typer.Option(None, "--weather-intensity", help="0..1."),
    uavs: Optional[int] = typer.Option(None, "--uavs", help="Number of UAVs."),
    obstacles: Optional[int] = typer.Option(None, "--obstacles", help="Number of obstacles."),
    image_size: Optional[int] = typer.Option(None, "--image-size", help="Depth image side in pixels."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Scene seed."),
    preset: str = PresetOption,
    config: Optional[Path] = ConfigOption,
) -> None:
    """Write a picture of one scene (and optionally a video of a scripted episode)."""
    from crl.config import SimConfig, build
    from crl.sim.preview import preview

    sim = build(
        SimConfig, preset, config, shape=shape, weather=weather, weather_intensity=weather_intensity,
        num_uavs=uavs, num_obstacles=obstacles, image_size=image_size, seed=seed,
    )
    written = preview(sim, out, video)
    for path in written:
        typer.echo(f"wrote {path}")


# ---------------------------------------------------------------- collect + data (owner: data/collect)
@app.command("collect")
def collect_command(
    out: Optional[str] = typer.Option(None, "--out", help="Dataset folder, e.g. data/NAME (resumed if it exists)."),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="Episodes to collect."),
    episodes_per_shard: Optional[int] = typer.Option(None, "--episodes-per-shard", help="Episodes per shard file."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Parallel worker processes (or Ray CPUs)."),
    variants: Optional[str] = typer.Option(None, "--variants", help="Comma list, first is flown: cube,sphere,none ..."),
    policy: Optional[str] = typer.Option(None, "--policy", help="scripted, random or a policy checkpoint PATH."),
    weather: Optional[str] = typer.Option(None, "--weather", help="clear, rain, snow, dust or fog."),
    uavs: Optional[int] = typer.Option(None, "--uavs", help="Number of UAVs."),
    obstacles: Optional[int] = typer.Option(None, "--obstacles", help="Number of obstacles."),
    image_size: Optional[int] = typer.Option(None, "--image-size", help="Depth image side in pixels."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Base seed; episode k is seeded from (seed, k)."),
    compression: Optional[str] = typer.Option(None, "--compression", help="gzip, lzf, zstd or none."),
    backend: Optional[str] = typer.Option(None, "--backend", help="process or ray."),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="Ray cluster address (else RAY_ADDRESS)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Delete the dataset in --out and start over."),
    preset: str = PresetOption,
    config: Optional[Path] = ConfigOption,
) -> None:
    """Fly a behaviour policy and record every instant once per obstacle variant (paired HDF5 shards)."""
    from crl.collect import collect
    from crl.config import CollectConfig, build

    cfg = build(
        CollectConfig, preset, config, out=out, episodes=episodes, episodes_per_shard=episodes_per_shard,
        workers=workers, variants=variants, policy=policy, seed=seed, compression=compression, backend=backend,
        ray_address=ray_address, overwrite=True if overwrite else None,
        **{"sim.weather": weather, "sim.num_uavs": uavs, "sim.num_obstacles": obstacles, "sim.image_size": image_size},
    )
    try:
        result = collect(cfg)
    except KeyboardInterrupt:  # typer would turn it into an exit code that main() drops
        typer.echo(f"interrupted: complete shards are kept; rerun the same command to resume {cfg.out}", err=True)
        sys.exit(130)
    typer.echo(result.summary())


DatasetArgument = typer.Argument(..., help="Dataset folder or packed .h5 file.")


@data_app.command("info")
def data_info(path: Path = DatasetArgument) -> None:
    """Rows, episodes, variants, image size, size on disk, compression ratio and config."""
    from crl.data import info

    typer.echo(info(path).describe())


@data_app.command("check")
def data_check(path: Path = DatasetArgument) -> None:
    """Validate schema, checksums, counts, ordering and pairing; exit 1 naming each problem."""
    from crl.data import check

    report = check(path)
    for problem in report.problems:
        typer.echo(f"problem: {problem}", err=True)
    if not report.ok:
        typer.echo(f"{path}: {len(report.problems)} problem(s)", err=True)
        sys.exit(1)  # not typer.Exit: app(standalone_mode=False) in main() returns its code instead of exiting
    typer.echo(f"{path}: ok ({report.files_checked} file(s), {report.rows_checked} rows)")


@data_app.command("view")
def data_view(
    path: Path = DatasetArgument,
    out: Path = typer.Option(Path("pairs.png"), "--out", help="PNG to write."),
    rows: Optional[str] = typer.Option(None, "--rows", help="Comma list of dataset rows (default: spread)."),
    count: int = typer.Option(4, "--count", help="How many rows when --rows is not given."),
) -> None:
    """Write a PNG of paired frames, the variants of each row side by side."""
    from crl.data import view

    try:
        chosen = [int(r) for r in rows.split(",")] if rows else None
    except ValueError:
        raise UserError(f"--rows {rows!r} must be a comma list of integers, e.g. 0,10,20") from None
    typer.echo(f"wrote {view(path, out, chosen, count)}")


@data_app.command("pack")
def data_pack(
    path: Path = typer.Argument(..., help="Dataset folder."),
    out: Path = typer.Argument(..., help="The .h5 file to write."),
) -> None:
    """Join a dataset folder's shards into one self-contained .h5 for sharing."""
    from crl.data import pack

    typer.echo(f"wrote {pack(path, out)}")


# ---------------------------------------------------------------- pretrain (owner: pretrain)
from typer.core import TyperGroup  # noqa: E402


class _CommandOrDataGroup(TyperGroup):
    """``crl pretrain DATA ...`` trains; ``crl pretrain probe ...`` runs the sub-command.

    Click would read ``probe`` as DATA, so a first word naming a sub-command is parsed without
    the group's positional argument; otherwise options may follow DATA.
    """

    def parse_args(self, ctx, args):
        if args and args[0] in self.commands:
            positional = [p for p in self.params if p.name == "data"]
            self.params = [p for p in self.params if p.name != "data"]
            try:
                rest = super().parse_args(ctx, args)
            finally:
                self.params = self.params + positional
            ctx.params["data"] = None
            return rest
        ctx.allow_interspersed_args = True  # options may follow DATA, as in any command
        return super().parse_args(ctx, args)


pretrain_app = typer.Typer(
    cls=_CommandOrDataGroup, invoke_without_command=True,
    help="Train the CRL encoder (or an ablation) on a paired dataset; probe an encoder.",
)
app.add_typer(pretrain_app, name="pretrain")


@pretrain_app.callback()
def pretrain_command(
    ctx: typer.Context,
    data: Optional[Path] = typer.Argument(None, help="Dataset folder or packed .h5 from `crl collect`."),
    out: Optional[Path] = typer.Option(None, "--out", help="Run folder: checkpoints, logs, encoder.pt, probes."),
    objective: Optional[str] = typer.Option(None, "--objective", help="crl (rec+inv+decor), rae, inv or decor."),
    max_epochs: Optional[int] = typer.Option(None, "--max-epochs"),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", help="-1: no step limit."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", help="Pairs per batch."),
    lr: Optional[float] = typer.Option(None, "--lr", help="Adam learning rate."),
    seed: Optional[int] = typer.Option(None, "--seed"),
    variants: Optional[str] = typer.Option(None, "--variants", help="Comma-separated variants to pair (default: all)."),
    feature_dim: Optional[int] = typer.Option(None, "--feature-dim"),
    rec_weight: Optional[float] = typer.Option(None, "--rec-weight", help="Weight of the reconstruction MSE."),
    latent_weight: Optional[float] = typer.Option(None, "--latent-weight", help="Weight of 0.5||h||^2."),
    beta: Optional[float] = typer.Option(None, "--beta", help="Weight of the CRL term (inv + lambda * decor)."),
    inv_weight: Optional[float] = typer.Option(None, "--inv-weight", help="Weight of L_inv inside the CRL term."),
    decor_lambda: Optional[float] = typer.Option(None, "--decor-lambda", help="lambda: weight of L_decor."),
    decoder_weight_decay: Optional[float] = typer.Option(None, "--decoder-weight-decay"),
    instance_norm: Optional[bool] = typer.Option(
        None, "--instance-norm/--batch-norm", help="Per-instance (paper eq. 9) or per-dimension batch standardising.",
    ),
    num_workers: Optional[int] = typer.Option(None, "--num-workers", help="DataLoader worker processes (-1: 0 on the CPU, 2 on a GPU)."),
    accelerator: Optional[str] = typer.Option(None, "--accelerator", help="auto, cpu or gpu."),
    devices: Optional[str] = typer.Option(None, "--devices", help="auto, a count, or indices such as 0,1."),
    num_nodes: Optional[int] = typer.Option(None, "--num-nodes"),
    strategy: Optional[str] = typer.Option(None, "--strategy", help="auto, ddp, ... (Lightning's)."),
    precision: Optional[str] = typer.Option(None, "--precision", help="32-true, 16-mixed, bf16-mixed, ..."),
    resume: Optional[str] = typer.Option(None, "--resume", help="A .ckpt to continue, or 'last' for --out's."),
    preset: str = PresetOption,
    config: Optional[Path] = ConfigOption,
) -> None:
    """Train the encoder: crl pretrain DATA --out runs/NAME."""
    if ctx.invoked_subcommand is not None:
        return
    from crl.config import PretrainConfig, build
    from crl.pretrain import pretrain

    if data is None:
        raise UserError("missing DATA: give a dataset folder or packed .h5, e.g. crl pretrain data/cpu --out runs/crl")
    cfg = build(
        PretrainConfig, preset, config, data=str(data), out=None if out is None else str(out), objective=objective,
        max_epochs=max_epochs, max_steps=max_steps, batch_size=batch_size, lr=lr, seed=seed, variants=variants,
        feature_dim=feature_dim, rec_weight=rec_weight, latent_weight=latent_weight, beta=beta,
        inv_weight=inv_weight, decor_lambda=decor_lambda, decoder_weight_decay=decoder_weight_decay,
        instance_norm=instance_norm, num_workers=num_workers, accelerator=accelerator, devices=devices,
        num_nodes=num_nodes, strategy=strategy, precision=precision, resume=resume,
    )
    result = pretrain(cfg)
    typer.echo(f"wrote {result.encoder_path} (step {result.global_step})")
    if result.probe is not None:
        typer.echo(f"probes: {result.probe.summary()}")


@pretrain_app.command("probe")
def pretrain_probe(
    encoder: Path = typer.Argument(..., help="encoder.pt from `crl pretrain`."),
    data: Path = typer.Argument(..., help="Dataset folder or packed .h5."),
    out: Optional[Path] = typer.Option(None, "--out", help="Folder for probe.json and PNGs (default: beside ENCODER)."),
    split: str = typer.Option("val", "--split", help="train, val or all (the split the encoder was trained with)."),
    max_samples: int = typer.Option(4096, "--max-samples", help="Instants to embed at most."),
) -> None:
    """Probe an encoder: invariance ratio, shape and d_min/bearing linear probes, pictures."""
    from crl.pretrain import probe

    result = probe(encoder, data, out, split=split, max_samples=max_samples)
    typer.echo(f"probes: {result.summary()}")
    for path in result.files:
        typer.echo(f"wrote {path}")



# ---------------------------------------------------------------- finetune (owner: finetune)
@app.command("finetune")
def finetune_command(
    out: Optional[str] = typer.Option(None, "--out", help="Run folder, e.g. runs/NAME: checkpoints, logs, policy.pt."),
    encoder: Optional[str] = typer.Option(None, "--encoder", help="encoder.pt from `crl pretrain` (frozen, slow, online-crl)."),
    encoder_mode: Optional[str] = typer.Option(
        None, "--encoder-mode", help="frozen, slow, scratch (SAC+RAE) or online-crl (default: frozen; scratch for baselines)."),
    method: Optional[str] = typer.Option(
        None, "--method", help="crl, or a table 7 baseline on SAC+RAE: rae, autoaugment, drac or se."),
    online_objective: Optional[str] = typer.Option(
        None, "--online-objective", help="online-crl: crl, rae, inv or decor (default: the encoder's objective)."),
    drac_coef: Optional[float] = typer.Option(None, "--drac-coef", help="drac: weight of its regularisers (0.1)."),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="Training episodes (all UAVs fly each)."),
    updates_per_episode: Optional[int] = typer.Option(None, "--updates-per-episode", help="SAC updates after each episode."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size"),
    replay_capacity: Optional[int] = typer.Option(None, "--replay-capacity", help="Transitions kept (all UAVs share it)."),
    warmup_episodes: Optional[int] = typer.Option(None, "--warmup-episodes", help="Episodes of uniform random actions first."),
    lr: Optional[float] = typer.Option(None, "--lr", help="Actor/critic learning rate."),
    encoder_lr: Optional[float] = typer.Option(None, "--encoder-lr", help="The slow mode's encoder learning rate."),
    hidden_dim: Optional[int] = typer.Option(None, "--hidden-dim", help="Width of the actor and critic MLPs."),
    variants: Optional[str] = typer.Option(None, "--variants", help="online-crl: comma list of intervention shapes, e.g. cube,sphere."),
    eval_every: Optional[int] = typer.Option(None, "--eval-every", help="Greedy evaluation every N episodes (0: at the end)."),
    eval_episodes: Optional[int] = typer.Option(None, "--eval-episodes", help="Episodes per evaluation (0: none)."),
    checkpoint_every: Optional[int] = typer.Option(None, "--checkpoint-every", help="Checkpoint every K episodes."),
    save_replay: Optional[bool] = typer.Option(None, "--save-replay/--no-save-replay", help="Keep the replay with checkpoints."),
    shape: Optional[str] = typer.Option(None, "--shape", help="Training obstacles: cube (default), sphere, ..."),
    weather: Optional[str] = typer.Option(None, "--weather", help="Training weather: clear, rain, snow, dust or fog."),
    uavs: Optional[int] = typer.Option(None, "--uavs", help="Number of UAVs."),
    seed: Optional[int] = typer.Option(None, "--seed"),
    device: Optional[str] = typer.Option(None, "--device", help="cpu, cuda, cuda:N or auto."),
    threads: Optional[int] = typer.Option(None, "--threads", help="torch CPU threads (default 1; 0: torch's choice)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last checkpoint."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the progress bar."),
    preset: str = PresetOption,
    config: Optional[Path] = ConfigOption,
) -> None:
    """Train the shared SAC policy online in the simulator: crl finetune --out runs/NAME --encoder ENCODER."""
    from crl.config import FinetuneConfig, build
    from crl.finetune import finetune

    cfg = build(
        FinetuneConfig, preset, config, out=out, encoder=encoder, encoder_mode=encoder_mode, method=method,
        online_objective=online_objective, drac_coef=drac_coef,
        episodes=episodes, updates_per_episode=updates_per_episode, batch_size=batch_size,
        replay_capacity=replay_capacity, warmup_episodes=warmup_episodes, lr=lr, encoder_lr=encoder_lr,
        hidden_dim=hidden_dim, intervention_variants=variants, eval_every=eval_every, eval_episodes=eval_episodes,
        checkpoint_every=checkpoint_every, save_replay=save_replay, seed=seed, device=device, torch_threads=threads,
        resume=True if resume else None,
        **{"sim.shape": shape, "sim.weather": weather, "sim.num_uavs": uavs},
    )
    typer.echo(finetune(cfg, show_progress=progress).summary())



# ---------------------------------------------------------------- evaluate + reproduce (owner: evaluate)
@app.command("evaluate")
def evaluate_command(
    policy: Optional[list[str]] = typer.Option(
        None, "--policy", help="scripted, random, a policy.pt, RUN:best or RUN:last (a finetune run folder's kept policy "
                               "by validation), or LABEL=...; repeat for more (the first is the reference).",
    ),
    suite: Optional[str] = typer.Option(None, "--suite", help="shapes, weather, cuboids, scale-uavs or scale-obstacles."),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="Episodes per scenario and seed."),
    seeds: Optional[int] = typer.Option(None, "--seeds", help="Evaluation seeds (episode sets)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Base seed of the episode seeds."),
    out: Optional[str] = typer.Option(None, "--out", help="Folder for trials.csv, metrics.json, table.md and plots."),
    video: Optional[str] = typer.Option(None, "--video", help="Also write an MP4 of the first policy's first episode."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Parallel processes."),
    learning_curves: Optional[list[str]] = typer.Option(
        None, "--learning-curves", help="A finetune run folder (or CSV log) to plot; repeat for more.",
    ),
    plots: Optional[bool] = typer.Option(None, "--plots/--no-plots", help="Write the PNG figures."),
    uavs: Optional[int] = typer.Option(None, "--uavs", help="Number of UAVs (scale-uavs varies it)."),
    obstacles: Optional[int] = typer.Option(None, "--obstacles", help="Number of obstacles (scale-obstacles varies it)."),
    image_size: Optional[int] = typer.Option(None, "--image-size", help="Depth image side; must match the policies."),
    preset: str = PresetOption,
    config: Optional[Path] = ConfigOption,
) -> None:
    """Fly policies through a scenario suite on the same episodes; write trials, metrics, a table and plots."""
    from crl.config import EvaluateConfig, build
    from crl.evaluate import evaluate

    cfg = build(
        EvaluateConfig, preset, config, policies=policy or None, suite=suite, episodes=episodes, seeds=seeds, seed=seed,
        out=out, video=video, workers=workers, learning_curves=learning_curves or None, plots=plots,
        **{"sim.num_uavs": uavs, "sim.num_obstacles": obstacles, "sim.image_size": image_size},
    )
    result = evaluate(cfg)
    typer.echo(result.summary())
    for path in result.files:
        typer.echo(f"wrote {path}")


@app.command("reproduce")
def reproduce_command(
    out: Optional[str] = typer.Option(None, "--out", help="Run folder: data, encoders, policies, evaluations, REPORT.md."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the plan and its estimated time; run nothing."),
    pretrain_seeds: Optional[str] = typer.Option(None, "--pretrain-seeds", help="Comma list: one encoder per seed and objective."),
    finetune_seeds: Optional[str] = typer.Option(
        None, "--finetune-seeds", help="Comma list: one policy per seed on each encoder (the same for every arm)."),
    jobs: Optional[int] = typer.Option(None, "--jobs", help="Stages run at once, each in its own process."),
    selection: Optional[str] = typer.Option(None, "--selection", help="Policy tested per run: best (validation) or last."),
    objectives: Optional[str] = typer.Option(None, "--objectives", help="Comma list of rae, crl, inv, decor."),
    suites: Optional[str] = typer.Option(None, "--suites", help="Comma list of suites to evaluate."),
    eval_episodes: Optional[int] = typer.Option(None, "--eval-episodes", help="Episodes per scenario and seed."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Collection and evaluation processes."),
    preset: str = PresetOption,
    config: Optional[Path] = ConfigOption,
) -> None:
    """The whole study: collect, pretrain four objectives, finetune each, evaluate every suite, REPORT.md."""
    from crl.config import ReproduceConfig, build
    from crl.reproduce import reproduce

    cfg = build(
        ReproduceConfig, preset, config, out=out, dry_run=True if dry_run else None, pretrain_seeds=pretrain_seeds,
        finetune_seeds=finetune_seeds, jobs=jobs, selection=selection, objectives=objectives, suites=suites, eval_episodes=eval_episodes, workers=workers,
    )
    typer.echo(reproduce(cfg, echo=typer.echo).summary())



def main() -> None:
    """Entry point: user errors become one line on stderr and exit code 2."""
    try:
        # Without standalone mode click returns (not raises) the code of typer.Exit and Ctrl-C.
        code = app(standalone_mode=False)
        sys.exit(code if isinstance(code, int) else 0)
    except UserError as error:
        typer.echo(f"error: {error}", err=True)
        sys.exit(2)
    except typer.Exit as exit_:
        sys.exit(exit_.exit_code)
    except typer.Abort:
        typer.echo("aborted", err=True)
        sys.exit(130)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except Exception as error:  # click usage errors carry their own exit code
        import click

        if isinstance(error, click.exceptions.ClickException):
            error.show()
            sys.exit(error.exit_code)
        raise

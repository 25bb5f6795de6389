"""Command line for the affordance-map pipeline: collect | label | train | evaluate (and view, inspect, demo).

Each command parses its options and calls one library function in ``l2m.pipeline``.
"""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Learning to Move with Affordance Maps (Qi et al., ICLR 2020), as an MCAP data pipeline.",
)


def fail(message: str) -> None:
    """Print a one-line error and exit non-zero."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


@app.command()
def collect(
    out: Path = typer.Option(..., "--out", help="output directory: one MCAP log per map and block of walks, plus collect.json"),
    maps: str = typer.Option("train", help="map seeds: train, test, A-B or A,B,C"),
    walks_per_map: int = typer.Option(20, help="walks on each map"),
    walks_per_file: int = typer.Option(20, help="walks per MCAP file (one work unit)"),
    resolution: str = typer.Option("96x72", help="camera image WxH"),
    workers: int = typer.Option(1, help="processes"),
    seed: int = typer.Option(0, help="base seed of starts, goals and sensor noise"),
    policy: str = typer.Option("random", help="walk policy: random (a random goal in the first view) or active (the least certain path of --model to one)"),
    model: Path = typer.Option(None, "--model", help="seed model checkpoint for --policy active"),
    quiet: bool = typer.Option(False, help="no progress bar"),
) -> None:
    """Walk the sim's maps and log every walk to MCAP (resumable: finished files are skipped)."""
    from l2m.datasets.errors import DatasetError
    from l2m.pipeline.collect import CollectConfig, CollectError
    from l2m.pipeline.collect import collect as run_collect

    try:
        config = CollectConfig(
            maps=maps, walks_per_map=walks_per_map, walks_per_file=walks_per_file, resolution=resolution,
            seed=seed, policy=policy, model=None if model is None else str(model), workers=workers,
        )
    except ValueError as exc:
        fail(str(exc))
    try:
        report = run_collect(config, out, quiet=quiet)
    except (CollectError, DatasetError, OSError) as exc:
        fail(str(exc))
    typer.echo(
        f"collected {report['walks']} walks, {report['frames']} frames ({report['damage_events']} damage events, "
        f"{report['bumps']} bumps) in {len(report['files'])} files under {out} "
        f"({report['files_skipped']} already there; {report['frames_per_s']:.0f} frames/s)"
    )


@app.command()
def label(
    logs: Path = typer.Option(..., "--logs", help="directory of MCAP walk logs written by collect"),
    out: Path = typer.Option(..., "--out", help="dataset directory: data/*.parquet, manifest.json, README.md, label.json"),
    workers: int = typer.Option(1, help="processes (one log per unit)"),
    quiet: bool = typer.Option(False, help="no progress bar"),
) -> None:
    """Back-project walk outcomes into per-pixel labels: MCAP logs -> Parquet shards (resumable)."""
    from l2m.pipeline.label import LabelError
    from l2m.pipeline.label import label as run_label
    from l2m.pipeline.labels.backproject import LabelConfig

    try:
        report = run_label(LabelConfig(), logs, out, workers, quiet=quiet)
    except (LabelError, OSError) as exc:
        fail(str(exc))
    if quiet:  # otherwise the progress display has shown them as they happened
        for item in report["truncated"]:
            typer.echo(f"warning: {item['warning']}", err=True)
    quality = ", ".join(f"{k} {report[k]:.3f}" for k in ("precision_navigable", "precision_non_navigable") if report[k] is not None)
    typer.echo(
        f"labelled {report['frames']} frames of {report['walks']} walks into {report['shards']} shards under {out} "
        f"({report['shards_skipped']} already there; {report['frames_per_s']:.0f} frames/s); "
        f"navigable {100 * report['fraction_navigable']:.1f}%, non-navigable {100 * report['fraction_non_navigable']:.1f}% of pixels; {quality}"
    )
    if report["failed"]:
        for item in report["failed"] if quiet else ():
            typer.echo(f"error: {item['error']}", err=True)
        fail(f"{len(report['failed'])} of {report['logs']} logs failed: {', '.join(item['log'] for item in report['failed'])}")


@app.command()
def train(
    dataset: Path = typer.Option(..., "--dataset", help="dataset directory written by label (manifest.json, data/*.parquet)"),
    out: Path = typer.Option(..., "--out", help="run directory: last.pt, best.pt and train.json (one line per epoch)"),
    arch: str = typer.Option("unet-small", help="network: unet-small (~0.5 M parameters) or unet-resnet18 (the paper's)"),
    epochs: int = typer.Option(10, help="passes over the training maps"),
    batch_size: int = typer.Option(32, help="frames per optimiser step"),
    lr: float = typer.Option(2e-3, help="peak AdamW learning rate (linear warm-up, then cosine decay)"),
    seed: int = typer.Option(0, help="seed of the weights, the data order and the flips"),
    workers: int = typer.Option(0, help="processes decoding shards (0 = in the training process: fastest on 2 cores)"),
    threads: int = typer.Option(0, help="torch compute threads (0 = one per core; 1 is faster when other processes keep the cores busy)"),
    resume: bool = typer.Option(False, "--resume", help="continue OUT/last.pt after a kill; ends with the weights of an uninterrupted run"),
    quiet: bool = typer.Option(False, help="no progress bar"),
) -> None:
    """Train the navigability model on a dataset's shards (split by map; a checkpoint after every epoch)."""
    from l2m.datasets.errors import DatasetError
    from l2m.pipeline.train import TrainConfig, TrainError
    from l2m.pipeline.train import train as run_train

    config = TrainConfig(arch=arch, epochs=epochs, batch_size=batch_size, lr=lr, seed=seed, workers=workers, threads=threads, resume=resume)
    try:
        report = run_train(config, dataset, out, quiet=quiet)
    except (TrainError, DatasetError, OSError) as exc:
        fail(str(exc))
    best = report["best"]
    typer.echo(
        f"trained {report['arch']} ({report['parameters']:,} parameters, {report['dtype']}) for {report['epochs']} epochs "
        f"on {report['train_frames']} frames of {len(report['train_maps'])} maps; best epoch {best['epoch']}: "
        f"val loss {best['val_loss']:.4f}, masked accuracy {best['val_acc']:.3f}, "
        f"non-navigable IoU vs ground truth {best['val_iou_gt']:.3f} on {len(report['val_maps'])} held-out maps; "
        f"{report['checkpoint']}"
    )


@app.command()
def loop(
    out: Path = typer.Option(..., "--out", help="loop directory: round-K/{logs,dataset,model}/ and loop.json"),
    rounds: int = typer.Option(4, help="active rounds after the seed round"),
    frames_per_round: int = typer.Option(20_000, help="frames of active walks per round"),
    seed_frames: int = typer.Option(0, help="frames of random walks for the seed model (0 = --frames-per-round)"),
    maps: str = typer.Option("train", help="map seeds: train, A-B or A,B,C"),
    resolution: str = typer.Option("96x72", help="camera image WxH"),
    walks_per_file: int = typer.Option(2, help="walks per MCAP file: the step in which a round nears its frame budget"),
    seed: int = typer.Option(0, help="base seed (round K walks with seed + K)"),
    arch: str = typer.Option("unet-small", help="network of every round's model"),
    epochs: int = typer.Option(10, help="training epochs per round (each round trains from scratch on all frames so far)"),
    batch_size: int = typer.Option(32, help="frames per optimiser step"),
    threads: int = typer.Option(0, help="torch compute threads for training (0 = one per core)"),
    workers: int = typer.Option(1, help="processes for collect and label"),
    quiet: bool = typer.Option(False, help="no progress bar"),
) -> None:
    """Active sampling loop: a seed model from random walks, then rounds of active walks, retraining on all data (resumable)."""
    from l2m.datasets.errors import DatasetError
    from l2m.models import ModelError
    from l2m.pipeline.collect import CollectError
    from l2m.pipeline.loop import LoopConfig, LoopError, round_table
    from l2m.pipeline.loop import loop as run_loop
    from l2m.pipeline.train import TrainConfig, TrainError

    try:
        config = LoopConfig(
            rounds=rounds, frames_per_round=frames_per_round, seed_frames=seed_frames, maps=maps, resolution=resolution,
            walks_per_file=walks_per_file, seed=seed, workers=workers,
            train=TrainConfig(arch=arch, epochs=epochs, batch_size=batch_size, threads=threads),
        )
        report = run_loop(config, out, quiet=quiet)
    except (LoopError, CollectError, TrainError, ModelError, DatasetError, ValueError, OSError) as exc:
        fail(str(exc))
    typer.echo(round_table(report))
    typer.echo(f"wrote {out / 'loop.json'}; the last model is {out / report['rounds'][-1]['checkpoint']}")


@app.command("compare-sampling")
def compare_sampling(
    out: Path = typer.Option(..., "--out", help="directory: active/ and random/ loops, eval/ with the one report"),
    scale: float = typer.Option(0.05, help="budget as a fraction of the paper's 100k frames"),
    maps: str = typer.Option("train", help="map seeds the walks sample"),
    resolution: str = typer.Option("96x72", help="camera image WxH"),
    epochs: int = typer.Option(5, help="training epochs of every model"),
    threads: int = typer.Option(0, help="torch compute threads for training (0 = one per core)"),
    eval_maps: str = typer.Option("test", help="map seeds of the evaluation"),
    runs: int = typer.Option(5, help="exploration episodes per map"),
    exploration_steps: int = typer.Option(2000, help="steps per exploration episode"),
    navigation_steps: int = typer.Option(1000, help="steps per navigation trial"),
    workers: int = typer.Option(1, help="processes"),
    quiet: bool = typer.Option(False, help="no progress bar"),
) -> None:
    """The paper's comparison: random at 20 % and 100 % of a budget, active at 40 % and 100 %, in one report."""
    from l2m.datasets.errors import DatasetError
    from l2m.models import ModelError
    from l2m.pipeline.collect import CollectError
    from l2m.pipeline.compare_sampling import CompareConfig
    from l2m.pipeline.compare_sampling import compare_sampling as run_compare
    from l2m.pipeline.evaluate import EvalConfig, EvaluateError
    from l2m.pipeline.loop import LoopError
    from l2m.pipeline.train import TrainConfig, TrainError

    try:
        config = CompareConfig(
            scale=scale, maps=maps, resolution=resolution, workers=workers,
            train=TrainConfig(epochs=epochs, threads=threads),
            eval=EvalConfig(maps=eval_maps, runs=runs, exploration_steps=exploration_steps, navigation_steps=navigation_steps),
        )
        run_compare(config, out, quiet=quiet)
    except (LoopError, CollectError, TrainError, EvaluateError, ModelError, DatasetError, ValueError, OSError) as exc:
        fail(str(exc))
    typer.echo(f"wrote {out / 'eval' / 'report.md'} ({config.budget} frames budget)")


@app.command()
def evaluate(
    model: list[str] = typer.Option(None, "--model", help="checkpoint written by train (best.pt), needed by the affordance agents and segmentation; or NAME=CKPT, repeated: every affordance agent once per model, the first gives the headline"),
    out: Path = typer.Option(..., "--out", help="directory: report.json, report.md, PNG plots, episodes/ and replays/"),
    maps: str = typer.Option("test", help="map seeds: test, train, A-B or A,B,C"),
    task: str = typer.Option("all", help="exploration, navigation, segmentation or all"),
    runs: int = typer.Option(5, help="exploration episodes per map"),
    exploration_steps: int = typer.Option(2000, help="steps per exploration episode (it also ends at 100 damage)"),
    navigation_steps: int = typer.Option(1000, help="steps per navigation trial"),
    resolution: str = typer.Option("96x72", help="camera image WxH"),
    replays: bool = typer.Option(True, help="write one MCAP replay per episode"),
    replay_every: int = typer.Option(1, help="log every k-th step to the replays (~11 kB per logged step at 96x72)"),
    workers: int = typer.Option(1, help="processes (one episode per unit)"),
    quiet: bool = typer.Option(False, help="no progress bar"),
) -> None:
    """Evaluate the planner stack with and without affordance maps on held-out maps (resumable: finished episodes are skipped)."""
    from l2m.models.unet import ModelError
    from l2m.pipeline.evaluate import TASKS, EvalConfig, EvaluateError, parse_models
    from l2m.pipeline.evaluate import evaluate as run_evaluate
    from l2m.sim.maps import MapSpecError

    if task != "all" and task not in TASKS:
        fail(f"--task must be exploration, navigation, segmentation or all, got {task!r}")
    try:
        config = EvalConfig(
            maps=maps, tasks=TASKS if task == "all" else (task,), runs=runs, exploration_steps=exploration_steps,
            navigation_steps=navigation_steps, resolution=resolution, replays=replays, replay_every=replay_every,
        )
        report = run_evaluate(config, parse_models(model or []), out, workers=workers, quiet=quiet)
    except (EvaluateError, ModelError, MapSpecError, OSError) as exc:
        fail(str(exc))
    typer.echo(f"wrote {out / 'report.md'} and {out / 'report.json'}")
    seg = report["segmentation"].get("all")
    for key in ("exploration_dense_ratio", "exploration_sparse_ratio", "navigation_success_ratio"):
        value = report[key]
        typer.echo(f"  {key}: {'n/a' if value is None else f'{value:.2f}'}")
    if seg:
        typer.echo(f"  segmentation IoU (non-navigable): {seg['iou']:.3f} (precision {seg['precision']:.3f}, recall {seg['recall']:.3f})")


@app.command()
def inspect(path: Path = typer.Argument(..., help="an MCAP walk log, or a dataset directory written by label")) -> None:
    """Print a log's topics, schemas, message counts, duration, walks and events; or verify and summarise a dataset."""
    from l2m.datasets.errors import DatasetError
    from l2m.pipeline.views.inspect_log import inspect_log

    if path.is_dir():
        from l2m.pipeline.views.inspect_dataset import inspect_dataset

        try:
            typer.echo("\n".join(inspect_dataset(path).lines()))
        except DatasetError as exc:
            fail(str(exc))
        return
    try:
        summary = inspect_log(path)
    except DatasetError as exc:
        fail(str(exc))
    if not summary.complete:
        fail(f"{path}: truncated MCAP ({summary.cut}); readable: {summary.readable()}")
    typer.echo("\n".join(summary.lines()))


@app.command()
def view(
    out: Path = typer.Option(..., "--out", help="directory for the PNGs"),
    map_spec: str = typer.Option(None, "--map", "--maps", help="map seed(s) to picture: SEED, train, test, A-B or A,B,C"),
    dataset: Path = typer.Option(None, "--dataset", help="a labelled dataset: picture labelled frames (or, with --model, predictions)"),
    model: list[str] = typer.Option(None, "--model", help="a checkpoint: picture its predictions on held-out frames of --dataset; or NAME=CKPT, repeated: the models side by side on the same frames"),
    frames: int = typer.Option(8, help="frames to picture from a dataset"),
) -> None:
    """Write pictures of maps, labelled frames or a model's predictions.

    --map: a top-down map and a first-person walk (RGB | depth | ground truth).
    --dataset: labelled frames, navigable green, non-navigable red (the paper's Fig. 3).
    --model with --dataset: predictions beside the labels and the ground truth;
    several --model NAME=CKPT: every model's prediction side by side (the paper's Fig. 8).
    """
    from l2m.datasets.errors import DatasetError

    if map_spec is None and dataset is None:
        fail("say what to view: --map SEED, --dataset DIR, or --model CKPT --dataset DIR")
    if model and dataset is None:
        fail("--model needs --dataset: the frames to predict on")
    written = []
    if map_spec is not None:
        from l2m.pipeline.views.world_map import view_map
        from l2m.sim.maps import MapSpecError, parse_map_spec

        try:
            seeds = parse_map_spec(map_spec)
        except MapSpecError as exc:
            fail(str(exc))
        for seed in seeds:
            written += view_map(seed, out)
    try:
        if model:
            from l2m.pipeline.evaluate import EvaluateError, parse_models
            from l2m.pipeline.views.compare_models import render_model_comparison
            from l2m.pipeline.views.predictions import ViewError, render_predictions

            try:
                models = parse_models(model)
                if isinstance(models, dict):
                    written += render_model_comparison(models, dataset, out, n=frames)
                else:
                    written += render_predictions(models, dataset, out, n=frames)
            except (EvaluateError, ViewError) as exc:
                fail(str(exc))
        elif dataset is not None:
            from l2m.pipeline.views.label_frames import render_label_frames

            written += render_label_frames(dataset, out, n=frames)
    except (DatasetError, OSError) as exc:
        fail(str(exc))
    for path in written:
        typer.echo(f"wrote {path}")


@app.command()
def demo(
    out: Path = typer.Option(Path("runs/demo"), "--out", help="directory for every stage's output"),
    workers: int = typer.Option(2, help="processes for collect, label and evaluate"),
    quiet: bool = typer.Option(False, help="no progress bars"),
) -> None:
    """Run the whole pipeline on small defaults (collect, label, train, evaluate; resumable) and print the headline."""
    from dataclasses import replace

    from l2m.pipeline.demo import DemoConfig, DemoError, headline_table
    from l2m.pipeline.demo import demo as run_demo

    try:
        result = run_demo(replace(DemoConfig(), workers=workers), out, quiet=quiet, say=typer.echo)
    except (DemoError, ValueError, OSError) as exc:
        fail(str(exc))
    typer.echo(f"\nreport: {result['report_md']}\n")
    typer.echo(headline_table(result["report_md"]))


if __name__ == "__main__":
    app()

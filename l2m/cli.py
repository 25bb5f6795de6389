"""Command line for the affordance-map pipeline: collect | label | train | evaluate (and train-rl, play, view, inspect, demo, reproduce).

Each command parses its options and calls one library function in ``l2m.pipeline``.
A stage's options are generated from its config dataclass (:mod:`l2m.options`),
so a default and its help text live in the dataclass only. Every error a user
can cause is an ``L2MError`` (or an OSError); :func:`main` catches them once and
prints one line, ``error: ...``, with exit code 2.
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer

import l2m
from l2m.errors import ConfigError, L2MError
from l2m.lazy_group import Typer
from l2m.options import with_config

# The configs by import path: a stage's module (torch, numba, Ray) is imported only
# when its command runs or shows its help, so `--help` and `inspect` answer at once.
CollectConfig = "l2m.pipeline.collect:CollectConfig"
CompareConfig = "l2m.pipeline.compare_sampling:CompareConfig"
DemoConfig = "l2m.pipeline.demo:DemoConfig"
EvalConfig = "l2m.pipeline.evaluation.protocol:EvalConfig"
LabelConfig = "l2m.pipeline.labels.backproject:LabelConfig"
LoopConfig = "l2m.pipeline.loop:LoopConfig"
PlayConfig = "l2m.pipeline.play:PlayConfig"
ReproduceConfig = "l2m.pipeline.reproduce:ReproduceConfig"
RLTrainConfig = "l2m.pipeline.rl.config:RLTrainConfig"
LeRobotExportConfig = "l2m.pipeline.export_lerobot:LeRobotExportConfig"
Ros2ExportConfig = "l2m.pipeline.ros2.config:Ros2ExportConfig"
Ros2ImportConfig = "l2m.pipeline.ros2.config:Ros2ImportConfig"
TrainConfig = "l2m.pipeline.train_config:TrainConfig"

try:  # typer >= 0.20 carries its own copy of click
    from typer._click.exceptions import ClickException, NoArgsIsHelpError
except ImportError:  # pragma: no cover
    from click.exceptions import ClickException, NoArgsIsHelpError

USAGE_EXIT = 2  # bad input of any kind: an option, a file, a directory

app = Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts hold units in brackets, [m], which rich would read as markup
    help="Learning to Move with Affordance Maps (Qi et al., ICLR 2020), as an MCAP data pipeline.",
)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"learning-to-move {l2m.__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", is_eager=True, callback=_print_version, help="print the version and exit"),
) -> None:
    pass

QUIET = typer.Option(False, "--quiet", help="no progress bar")
LIVE_TOKEN = typer.Option(
    None, "--live-token", metavar="TOKEN",
    help="the token clients must put in the URL (ws://localhost:PORT/?token=TOKEN); play makes one and prints it if not given",
)
LIVE_HELP = (
    "stream to Foxglove (Open connection -> ws://localhost:PORT): PORT alone serves 127.0.0.1 (this machine only); "
    "HOST:PORT with 0.0.0.0 or a LAN address shows it to your network, an explicit choice"
)


@app.command()
@with_config(CollectConfig)
def collect(
    out: Path = typer.Option(..., "--out", help="output directory: one MCAP log per map and block of walks, plus collect.json"),
    quiet: bool = QUIET,
    *,
    config: CollectConfig,
) -> None:
    """Walk the sim's maps and log every walk to MCAP (resumable: finished files are skipped)."""
    from l2m.pipeline.collect import collect as run_collect

    report = run_collect(config, out, quiet=quiet)
    typer.echo(
        f"collected {report['walks']} walks, {report['frames']} frames ({report['damage_events']} damage events, "
        f"{report['bumps']} bumps) in {len(report['files'])} files under {out} "
        f"({report['files_skipped']} already there; {report['frames_per_s']:.0f} frames/s)"
    )


@app.command()
@with_config(LabelConfig)
def label(
    logs: Path = typer.Option(..., "--logs", help="directory of MCAP walk logs written by collect"),
    out: Path = typer.Option(..., "--out", help="dataset directory: data/*.parquet, manifest.json, README.md, label.json"),
    out_format: str = typer.Option("raw", "--format", help="raw: the training shards only; hub: also OUT/hub/, a copy with PNG images that the Hugging Face Hub's viewer shows"),
    quiet: bool = QUIET,
    *,
    config: LabelConfig,
) -> None:
    """Back-project walk outcomes into per-pixel labels: MCAP logs -> Parquet shards (resumable)."""
    from l2m.pipeline.label import LabelError, failure_line
    from l2m.pipeline.label import label as run_label

    if out_format not in ("raw", "hub"):
        raise ConfigError(f"--format must be raw or hub, got {out_format!r}")
    report = run_label(config, logs, out, quiet=quiet)
    if out_format == "hub" and report["shards"]:
        from l2m.datasets.hub_copy import write_hub_copy

        typer.echo(f"wrote the Hub viewer's copy {write_hub_copy(out, report)}")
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
        if quiet and len(report["failed"]) > 1:  # one failure is told in full by the last line
            for item in report["failed"]:
                typer.echo(f"error: {item['error']}", err=True)
        raise LabelError(failure_line(report["failed"], report["logs"]))


@app.command()
@with_config(TrainConfig)
def train(
    dataset: Path = typer.Option(..., "--dataset", help="dataset directory written by label (manifest.json, data/*.parquet)"),
    out: Path = typer.Option(..., "--out", help="run directory: last.pt, best.pt, train.json (one line per epoch), curve.png, tb/ (TensorBoard)"),
    quiet: bool = QUIET,
    *,
    config: TrainConfig,
) -> None:
    """Train the navigability model on a dataset's shards (split by map; a checkpoint after every epoch)."""
    from l2m.pipeline.train import train as run_train

    report = run_train(config, dataset, out, quiet=quiet)
    best = report["best"]
    kept = "ema_" if report["best_weights"] == "ema" else ""  # the metrics of the weights best.pt holds
    typer.echo(
        f"trained {report['arch']} ({report['parameters']:,} parameters, {report['dtype']} on {report['device']}) for {report['epochs']} epochs "
        f"on {report['train_frames']} frames of {len(report['train_maps'])} maps; best.pt: epoch {best['epoch']}, "
        f"{'moving-average' if kept else 'raw'} weights, val loss {best[kept + 'val_loss']:.4f}, "
        f"non-navigable IoU vs ground truth {best[kept + 'val_iou_gt']:.3f} on {len(report['val_maps'])} held-out maps; "
        f"{report['checkpoint']}; curve {report['curve']}; TensorBoard scalars {report['tensorboard']}"
    )


@app.command()
@with_config(LoopConfig)
def loop(
    out: Path = typer.Option(..., "--out", help="loop directory: round-K/{logs,dataset,model}/ and loop.json"),
    quiet: bool = QUIET,
    *,
    config: LoopConfig,
) -> None:
    """Active sampling loop: a seed model from random walks, then rounds of active walks, each retrained on all data (resumable)."""
    from l2m.pipeline.loop import loop as run_loop
    from l2m.pipeline.loop import round_table

    report = run_loop(config, out, quiet=quiet)
    typer.echo(round_table(report))
    typer.echo(f"wrote {out / 'loop.json'}; the last model is {out / report['rounds'][-1]['checkpoint']}")


@app.command("compare-sampling")
@with_config(CompareConfig)
def compare_sampling(
    out: Path = typer.Option(..., "--out", help="directory: active/ and random/ loops, eval/ with the one report"),
    quiet: bool = QUIET,
    *,
    config: CompareConfig,
) -> None:
    """The paper's comparison: random at 20 % and 100 % of a budget, active at 40 % and 100 % (and random at 40 %, active-40's equal-frames control), in one report."""
    from l2m.pipeline.compare_sampling import compare_sampling as run_compare

    run_compare(config, out, quiet=quiet)
    where = out / "eval" if config.replicates == 1 else out / "pooled"
    typer.echo(f"wrote {where / 'report.md'} ({config.budget} frames budget, {config.replicates} replicate(s))")


@app.command("pool-sampling")
def pool_sampling(
    dirs: list[Path] = typer.Argument(..., metavar="DIR", help="finished compare-sampling --out folders, one replicate each (results only will do: eval/report.json, eval/episodes/, the loops' loop.json)"),
    out: Path = typer.Option(..., "--out", help="directory: the pooled report.json, report.md and plots"),
) -> None:
    """Pool compare-sampling replicates run apart (other machines, other sessions) into one report, as --replicates does in one run.

    Replicate r of `compare-sampling --replicates R` is `compare-sampling --seed r --train-seed r` on its own; each
    folder must be one replicate of one comparison (the same options but the seeds, the same code).
    """
    from l2m.pipeline.compare_sampling import pool_replicates

    pool_replicates(dirs, out)
    typer.echo(f"wrote {out / 'report.md'} ({len(dirs)} replicates)")


MODEL_HELP = "; or NAME=CKPT, repeated: several models side by side, the first is the headline's"


@app.command()
@with_config(EvalConfig)
def evaluate(
    model: list[str] = typer.Option(None, "--model", help="checkpoint written by train (best.pt); needed by the affordance agents and segmentation" + MODEL_HELP),
    out: Path = typer.Option(..., "--out", help="directory: report.json, report.md, PNG plots, episodes/ and replays/"),
    live: str = typer.Option(None, "--live", metavar="[HOST:]PORT", help=LIVE_HELP + "; one episode at a time (--workers 1)"),
    live_token: str = LIVE_TOKEN,
    human: Path = typer.Option(None, "--human", help="a `play --out` directory: its results join the report as human rows"),
    rl_model: list[Path] = typer.Option([], "--rl-model", help="a train-rl ppo.zip (repeatable, one per task): adds agent ppo or ppo-nav"),
    quiet: bool = QUIET,
    *,
    config: EvalConfig,
) -> None:
    """Evaluate the planner stack with and without affordance maps on held-out maps (resumable: finished episodes are skipped)."""
    from l2m.pipeline.evaluate import evaluate as run_evaluate
    from l2m.pipeline.evaluation.protocol import parse_models

    report = run_evaluate(config, parse_models(model or []), out, quiet=quiet, live=live, live_token=live_token, human=human, rl_models=tuple(rl_model))
    typer.echo(f"wrote {out / 'report.md'} and {out / 'report.json'}")
    seg = report["segmentation"].get("all")
    for key in ("exploration_dense_ratio", "exploration_sparse_ratio", "navigation_success_ratio"):
        value = report[key]
        typer.echo(f"  {key}: {'n/a' if value is None else f'{value:.2f}'}")
    if seg:
        typer.echo(f"  segmentation IoU (non-navigable): {seg['iou']:.3f} (precision {seg['precision']:.3f}, recall {seg['recall']:.3f})")


@app.command("train-rl")
@with_config(RLTrainConfig)
def train_rl(
    out: Path = typer.Option(..., "--out", help="run directory: ppo.zip, checkpoints/, tb/ (TensorBoard), train_rl.json"),
    resume: bool = typer.Option(False, "--resume", help="continue OUT from its newest checkpoint or ppo.zip (step count, optimiser); its recipe must match, steps may grow, n_workers change"),
    quiet: bool = QUIET,
    *,
    config: RLTrainConfig,
) -> None:
    """Train the PPO baseline (stable-baselines3) on l2m/Explore-v0 or l2m/Navigate-v0 (the rl extra: pip install '.[rl]')."""
    from l2m.pipeline.train_rl import train_rl as run_train_rl

    report = run_train_rl(config, out, resume=resume, quiet=quiet)
    ret = report["mean_episode_return"]
    typer.echo(
        f"trained PPO ({report['task']}) to {report['samples']:,} env steps ({report['samples_this_run']:,} in this run, "
        f"{report['wall_s']:.0f} s, {report['env_steps_per_s']} steps/s); mean return of the last {report['episodes_in_mean']} "
        f"episodes: {'n/a' if ret is None else f'{ret:.3f}'}; {report['model']}"
    )


@app.command()
@with_config(PlayConfig)
def play(
    out: Path = typer.Option(Path("runs/human"), "--out", help="directory: episodes/ (result JSON, .actions) and replays/, as evaluate's"),
    live: str = typer.Option(None, "--live", metavar="[HOST:]PORT", help=LIVE_HELP + "; play streams no ground truth"),
    live_token: str = LIVE_TOKEN,
    actions: Path = typer.Option(None, "--actions", help="drive from this file, one of forward/left/right a line (the scripted human)"),
    *,
    config: PlayConfig,
) -> None:
    """Drive the agent yourself (the human baseline): Foxglove's Teleop panel, the keyboard (w/a/d, x ends), or an action file."""
    from l2m.pipeline.play import play as run_play

    result = run_play(config, out, live=live, live_token=live_token, actions_file=actions, say=typer.echo)
    human = result["human"]
    outcome = f"explored {result['explored_area']:.1f} m²" if config.task == "exploration" else f"reached: {result['reached']}"
    typer.echo(
        f"{result['agent']}: {human['commands']} commands ({human['ended']}), {outcome}, damage {result['damage']:.0f}; "
        f"ignored client messages: {human['rejected'] or 'none'}"
    )


@app.command("import-ros2")
@with_config(Ros2ImportConfig)
def import_ros2(
    bags: list[Path] = typer.Argument(..., help="rosbag2 directories (metadata.yaml + .mcap) or .mcap files"),
    out: Path = typer.Option(..., "--out", help="output directory: one walk log per bag, plus import-ros2.json"),
    quiet: bool = QUIET,
    *,
    config: Ros2ImportConfig,
) -> None:
    """Import a robot's rosbag2 (RGB-D camera, odometry, feedback) as walk logs that label, train and view read (resumable)."""
    from l2m.pipeline.ros2.import_bag import import_ros2 as run_import

    r = run_import(config, bags, out, quiet=quiet)
    typer.echo(
        f"imported {r.get('frames', 0)} frames of {r.get('walks', 0)} walks from {len(r['bags'])} bags into {out} "
        f"({r['logs_skipped']} already there); dropped {r.get('unpaired_rgb', 0)} colour and {r.get('unpaired_depth', 0)} depth images "
        f"unpaired, {r.get('no_pose', 0)} frames without a pose; {r.get('bumps', 0)} bumps, {r.get('takeovers', 0)} takeovers, "
        f"{r.get('damage_events', 0)} damage messages; {r['frames_per_s']:.0f} frames/s"
    )


@app.command("export-ros2")
@with_config(Ros2ExportConfig)
def export_ros2(
    logs: list[Path] = typer.Argument(..., help="MCAP walk logs"),
    out: Path = typer.Option(..., "--out", help="output directory: one rosbag2 directory per log"),
    *,
    config: Ros2ExportConfig,
) -> None:
    """Export walk logs as rosbag2 directories of standard ROS 2 messages (ros2 bag play, Foxglove's ROS 2 panels)."""
    from l2m.pipeline.ros2.export_bag import export_ros2 as run_export

    r = run_export(config, logs, out)
    typer.echo(f"exported {r['frames']} frames into {len(r['bags'])} bags under {out} ({r['bags_skipped']} already there)")


@app.command("export-lerobot")
@with_config(LeRobotExportConfig)
def export_lerobot(
    logs: list[Path] = typer.Argument(..., help="MCAP walk logs (collect's); their walks become the episodes, in this order"),
    out: Path = typer.Option(..., "--out", help="the dataset folder: meta/info.json, meta/*.jsonl, data/chunk-000/episode_*.parquet"),
    *,
    config: LeRobotExportConfig,
) -> None:
    """Export walk logs as one dataset in LeRobot's layout (v2.1: one Parquet file per walk, images as PNG features)."""
    from l2m.pipeline.export_lerobot import export_lerobot as run_export

    r = run_export(config, logs, out)
    done = "already there" if r["skipped"] else f"written; {r['walks_without_action']} walks without an action left out"
    typer.echo(f"{r['episodes']} episodes, {r['frames']} frames in {out} ({done})")


@app.command()
def inspect(
    path: Path = typer.Argument(..., help="an MCAP file (walk log, replay or any other), a folder of them, a dataset directory written by label, or a rosbag2"),
    as_json: bool = typer.Option(False, "--json", help="print the summary as one JSON object"),
) -> None:
    """Summarise an MCAP file like `mcap info` (and its walks and events), a folder of logs, a rosbag2 (like `ros2 bag info`, with the import-ros2 options it needs), or verify a dataset."""
    import json

    from l2m.pipeline.views.inspect_path import inspect_path

    summary = inspect_path(path)
    typer.echo(json.dumps(summary.to_json()) if as_json else "\n".join(summary.lines()))


@app.command()
def view(
    out: Path = typer.Option(..., "--out", help="directory for the PNGs"),
    map_spec: str = typer.Option(None, "--map", "--maps", help="map seed(s) to picture: SEED, train, test, A-B or A,B,C"),
    dataset: Path = typer.Option(None, "--dataset", help="a labelled dataset: picture labelled frames (or, with --model, predictions)"),
    model: list[str] = typer.Option(None, "--model", help="a checkpoint: picture its predictions on held-out frames of --dataset" + MODEL_HELP + " (the paper's Fig. 8)"),
    frames: int = typer.Option(8, help="frames to picture from a dataset"),
) -> None:
    """Write pictures of maps, labelled frames or a model's predictions.

    --map: a top-down map and a first-person walk (RGB | depth | ground truth).
    --dataset: labelled frames, navigable green, non-navigable red (the paper's Fig. 3).
    --model with --dataset: predictions beside the labels and the ground truth;
    several --model NAME=CKPT: every model's prediction side by side on the same frames (the paper's Fig. 8).
    """
    from l2m.sim.maps import parse_map_spec

    if map_spec is None and dataset is None:
        raise ConfigError("say what to view: --map SEED, --dataset DIR, or --model CKPT --dataset DIR")
    if model and dataset is None:
        raise ConfigError("--model needs --dataset: the frames to predict on")
    if frames < 1:
        raise ConfigError(f"--frames must be >= 1, got {frames}")
    seeds = parse_map_spec(map_spec) if map_spec is not None else []
    written = []
    if seeds:
        from l2m.pipeline.views.world_map import view_map

        for seed in seeds:
            written += view_map(seed, out)
    if model:
        from l2m.pipeline.evaluation.protocol import parse_models
        from l2m.pipeline.views.compare_models import render_model_comparison
        from l2m.pipeline.views.predictions import render_predictions

        models = parse_models(model)
        if isinstance(models, dict):
            written += render_model_comparison(models, dataset, out, n=frames)
        else:
            written += render_predictions(models, dataset, out, n=frames)
    elif dataset is not None:
        from l2m.pipeline.views.label_frames import render_label_frames

        written += render_label_frames(dataset, out, n=frames)
    for path in written:
        typer.echo(f"wrote {path}")


@app.command()
@with_config(DemoConfig, only=("workers", "ray", "overwrite"))
def demo(
    out: Path = typer.Option(Path("runs/demo"), "--out", help="directory for every stage's output"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bars"),
    *,
    config: DemoConfig,
) -> None:
    """Run the whole pipeline on small defaults (collect, label, train, evaluate; resumable) and print the headline."""
    from l2m.pipeline.demo import demo as run_demo
    from l2m.pipeline.demo import headline_table

    result = run_demo(config, out, quiet=quiet, say=typer.echo)
    typer.echo(f"\nreport: {result['report_md']}\n")
    typer.echo(headline_table(result["report_md"]))


@app.command()
@with_config(ReproduceConfig)
def reproduce(
    out: Path = typer.Option(..., "--out", help="directory: logs/, dataset/, model/, eval/ (full protocol), compare/ (compare-sampling), reproduce.json, paper.md"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bars"),
    *,
    config: ReproduceConfig,
) -> None:
    """The paper's experiments at --scale times its sizes (1.0: 100k frames), resumable, into one report OUT/paper.md.

    collect -> label -> train the main model on ~scale x 100k random frames; the full protocol on it (exploration and
    navigation, each affordance agent beside its geometric twin; PPO rows for --rl-models, the human row for --human);
    compare-sampling at the same scale (random 20/40/100 %, active 40/100 % of the budget); then paper.md, each
    figure of the paper beside ours with its 95 % interval and p-value. Run it again to resume after a stop; another
    recipe into the same OUT is refused. The time it takes: README, "One command for the reproduction".
    """
    from l2m.pipeline.reproduce import reproduce as run_reproduce

    typer.echo(run_reproduce(config, out, quiet=quiet, say=typer.echo))


def one_line(exc: BaseException) -> str:
    """An error's message as one line (an OSError names its file)."""
    if isinstance(exc, ClickException):
        text = exc.format_message()
    elif isinstance(exc, OSError) and exc.filename is not None:
        text = f"{exc.filename}: {exc.strerror or exc}"
    else:
        text = str(exc) or type(exc).__name__
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


def main(argv: list[str] | None = None) -> None:
    """Run the command line: every bad input ends in one ``error:`` line on stderr and exit code 2.

    SIGTERM stops a command as Ctrl-C does (:mod:`l2m.pipeline.signals`): one line, exit 128 + the signal.
    """
    from l2m.pipeline.signals import Interrupted, exit_code, on_stop_signals

    try:
        with on_stop_signals():
            code = app.lazy_group().main(args=argv, standalone_mode=False)
    except Interrupted as exc:
        typer.echo(f"interrupted ({exc}): what was complete is saved; run the same command again to resume", err=True)
        code = exit_code(exc)
    except NoArgsIsHelpError as exc:
        exc.show()
        code = 0
    except (ClickException, L2MError, OSError) as exc:  # ClickException: an option typer could not parse
        typer.echo(f"error: {one_line(exc)}", err=True)
        code = USAGE_EXIT
    sys.exit(code or 0)


if __name__ == "__main__":
    main()

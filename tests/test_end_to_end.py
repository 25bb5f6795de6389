"""The whole pipeline, tiny: 2 train maps at 64x48, a few walks, one epoch, short episodes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from l2m.pipeline.collect import CollectConfig
from l2m.pipeline.demo import DemoConfig, demo, headline_table
from l2m.pipeline.evaluate import EvalConfig
from l2m.pipeline.labels.backproject import LabelConfig
from l2m.pipeline.train import TrainConfig

ROOT = Path(__file__).resolve().parents[1]

TINY = DemoConfig(
    collect=CollectConfig(maps="0,1", walks_per_map=5, walks_per_file=5, resolution="64x48"),
    label=LabelConfig(),
    train=TrainConfig(epochs=1, batch_size=8),
    evaluate=EvalConfig(
        maps="1000,1001", runs=1, exploration_steps=25, navigation_steps=25, segmentation_frames=3, resolution="64x48", coverage_every=5
    ),
    workers=1,
)


def test_tiny_pipeline_end_to_end_and_resume(tmp_path):
    lines = []
    result = demo(TINY, tmp_path, quiet=True, say=lines.append)
    assert [line.split(":")[0] for line in lines] == ["collect", "label", "train", "evaluate"]
    report = json.loads((tmp_path / "eval" / "report.json").read_text())
    for key in ("exploration_dense_ratio", "exploration_sparse_ratio", "navigation_success_ratio"):
        assert key in report
    assert report["segmentation"]["all"]["frames"] > 0
    assert "exploration_dense_ratio" in headline_table(result["report_md"])
    assert (tmp_path / "model" / "best.pt").exists()
    assert list((tmp_path / "eval").rglob("*.mcap")), "every episode leaves a replay"

    # Run again: every stage finds its work done and the outputs keep their bytes.
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file() and p.suffix in (".mcap", ".parquet", ".pt")}
    demo(TINY, tmp_path, quiet=True, say=lambda line: None)
    after = {p: p.read_bytes() for p in before}
    assert before == after


def test_demo_help_lists_its_options():
    res = subprocess.run([sys.executable, str(ROOT / "cli.py"), "demo", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "--out" in res.stdout

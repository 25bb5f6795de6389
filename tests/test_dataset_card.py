"""A dataset the Hugging Face Hub takes as is: the card's YAML and loading code (run by HF `datasets`), the viewer's
PNG copy (a round trip of every image), the license and citation, and no path of the machine that made it."""

from __future__ import annotations

import io
import json
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from l2m.datasets.hub_copy import HUB_DIR, IMAGE_COLUMNS, write_hub_copy
from l2m.datasets.shards import decode_table, open_dataset
from l2m.pipeline.label import label
from l2m.pipeline.labels.backproject import LabelConfig
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def labelled(walk_logs, tmp_path_factory):
    """A dataset labelled from absolute paths, one of its logs truncated (its warning names the log), and its Hub copy."""
    logs = tmp_path_factory.mktemp("card_logs").resolve()
    sources = sorted(walk_logs.glob("*.mcap"))
    for log in sources[:-1]:
        shutil.copy(log, logs / log.name)
    data = sources[-1].read_bytes()
    (logs / sources[-1].name).write_bytes(data[: int(len(data) * 0.7)])
    out = tmp_path_factory.mktemp("card_dataset").resolve() / "dataset"
    report = label(LabelConfig(), logs, out, quiet=True)
    assert report["truncated"]  # its warning is in label.json and in the shard's metadata
    write_hub_copy(out, report)
    return logs, out


def front_matter(card: Path) -> dict:
    text = card.read_text()
    assert text.startswith("---\n")
    return yaml.safe_load(text.split("---\n")[1])


def python_block(card: Path) -> str:
    blocks = re.findall(r"^```python\n(.*?)^```", card.read_text(), flags=re.M | re.S)
    assert len(blocks) == 1, "the card shows one python block"
    return blocks[0]


def run_in(folder: Path, code: str) -> subprocess.CompletedProcess:
    # In the dataset's folder, not the checkout's top level, where our datasets/ would shadow Hugging Face's.
    return subprocess.run([sys.executable, "-c", code], cwd=folder, capture_output=True, text=True, timeout=240)


@pytest.mark.parametrize("copy", ["training", "hub"])
def test_the_cards_loading_code_runs_as_is_from_the_datasets_folder(labelled, copy):
    _, out = labelled
    folder = out if copy == "training" else out / HUB_DIR
    result = run_in(folder, python_block(folder / "README.md"))
    assert result.returncode == 0, result.stderr[-2000:]
    info = open_dataset(out)
    shown = result.stdout
    assert "DatasetDict" in shown and "train:" in shown and "validation:" in shown and "label counts" in shown
    rows = sum(int(n) for n in re.findall(r"num_rows: (\d+)", shown))
    assert rows == info.num_rows


def test_the_front_matter_says_what_the_hub_needs(labelled):
    _, out = labelled
    meta = front_matter(out / "README.md")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert meta["license"] == project["license"].lower() == "mit"
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert meta["size_categories"] == ["n<1K"] and "image-segmentation" in meta["task_categories"]
    names = [f["name"] for f in meta["dataset_info"]["features"]]
    assert names == pq.read_schema(next((out / "data").glob("*.parquet"))).names
    (config,) = meta["configs"]
    files = {split["split"]: split["path"] for split in config["data_files"]}
    info = open_dataset(out)
    assert sorted(files["train"] + files["validation"]) == sorted(f.path for f in info.files)
    assert all(re.fullmatch(r"data/[^/]+\.parquet", p) for p in files["train"] + files["validation"])
    card = (out / "README.md").read_text()
    assert "@inproceedings{qi2020learning" in card and "2001.02364" in card and "Learning to Move with Affordance Maps" in card
    hub = front_matter(out / HUB_DIR / "README.md")
    assert {f["name"]: f.get("dtype") for f in hub["dataset_info"]["features"]}["rgb"] == "image"


@pytest.mark.parametrize("copy", ["training", "hub"])
def test_the_cards_features_are_what_hf_datasets_reads_from_the_shards(labelled, copy):
    _, out = labelled
    folder = out if copy == "training" else out / HUB_DIR
    code = ("import glob, json, pyarrow.parquet as pq; from datasets import Features\n"
            "schema = pq.read_schema(sorted(glob.glob('data/*.parquet'))[0])\n"
            "features = Features.from_arrow_schema(schema) if b'huggingface' not in schema.metadata else "
            "Features.from_dict(json.loads(schema.metadata[b'huggingface'])['info']['features'])\n"
            "print(json.dumps(features._to_yaml_list()))\n")
    result = run_in(folder, code)
    assert result.returncode == 0, result.stderr[-2000:]
    expected = [dict(sorted(f.items())) for f in json.loads(result.stdout.strip().splitlines()[-1])]
    assert [dict(sorted(f.items())) for f in front_matter(folder / "README.md")["dataset_info"]["features"]] == expected


def test_hf_datasets_reads_the_hub_copys_images_as_images(labelled):
    _, out = labelled
    code = ("import os; from datasets import load_dataset, Image\n"
            "d = load_dataset(os.getcwd())\n"
            "print(sorted(n for n, f in d['train'].features.items() if isinstance(f, Image)))\n")
    result = run_in(out / HUB_DIR, code)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().splitlines()[-1] == str(sorted(IMAGE_COLUMNS))


def test_every_image_of_the_hub_copy_decodes_to_the_training_shards_values(labelled):
    _, out = labelled
    info = open_dataset(out)
    for shard in info.files:
        raw = pq.read_table(info.shard_path(shard))
        hub = pq.read_table(out / HUB_DIR / shard.path)
        frames = decode_table(raw, info.width, info.height)
        decoded = {name: np.stack([np.asarray(Image.open(io.BytesIO(v["bytes"]))) for v in hub.column(name).to_pylist()]) for name in IMAGE_COLUMNS}
        assert np.array_equal(decoded["rgb"], frames["rgb"])
        assert np.array_equal(decoded["label"], frames["label"])
        assert np.array_equal(decoded["gt_navigability"].astype(bool), frames["gt_navigability"])
        depth_mm = np.stack([np.frombuffer(b, "<u2").reshape(info.height, info.width) for b in raw.column("depth").to_pylist()])
        assert np.array_equal(decoded["depth"], depth_mm)
        assert hub.drop(list(IMAGE_COLUMNS)).equals(raw.drop(list(IMAGE_COLUMNS)))


def test_the_hub_copy_is_rewritten_only_when_its_shard_changes(labelled):
    _, out = labelled
    shards = sorted((out / HUB_DIR / "data").glob("*.parquet"))
    before = {p: p.stat().st_mtime_ns for p in shards}
    write_hub_copy(out, json.loads((out / "label.json").read_text()))
    assert {p: p.stat().st_mtime_ns for p in shards} == before


def test_no_file_of_the_dataset_holds_a_path_of_the_machine_that_made_it(labelled):
    logs, out = labelled
    files = [p for p in out.rglob("*") if p.is_file()]
    assert len(files) >= 6
    for path in files:
        data = path.read_bytes()
        for where in (str(logs), str(out), str(out.parent)):
            assert where.encode() not in data, f"{path.relative_to(out)} holds {where}"

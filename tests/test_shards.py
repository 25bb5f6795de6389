"""The shard format: round trip, manifest verification, the streaming torch loader, foreign readers."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import duckdb
import numpy as np
import polars as pl
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest
import torch
from l2m.datasets.errors import DatasetError, ShardError
from l2m.datasets.manifest import ShardFile, sha256_file, write_manifest
from l2m.datasets.shards import (
    ROW_GROUP_ROWS,
    ShardWriter,
    decode_table,
    label_quality,
    open_dataset,
    read_counts,
    shard_name,
    split_maps,
)
from l2m.datasets.torch_data import ShardDataset
from torch.utils.data import DataLoader

ROOT = Path(__file__).resolve().parents[1]
W, H = 16, 12
K = [8.0, 0.0, 8.0, 0.0, 8.0, 6.0, 0.0, 0.0, 1.0]


def synthetic_walk(map_seed: int, walk: int, frames: int) -> dict:
    """A walk whose every frame is unique: rgb[0, 0] holds (map, walk, step)."""
    rng = np.random.default_rng([map_seed, walk])
    rgb = rng.integers(0, 256, (frames, H, W, 3), dtype=np.uint8)
    rgb[:, 0, 0] = np.stack([np.full(frames, map_seed), np.full(frames, walk), np.arange(frames)], axis=-1)
    label = rng.integers(0, 3, (frames, H, W), dtype=np.uint8)
    return dict(
        walk_id=f"m{map_seed:04d}-w{walk:04d}",
        map_seed=map_seed,
        steps=np.arange(frames),
        log_time_ns=1_000 + np.arange(frames) * 100_000_000,
        rgb=rgb,
        depth_m=np.round(rng.uniform(0, 30, (frames, H, W)), 3).astype(np.float32),
        label=label,
        weight=np.where(label > 0, rng.uniform(0.5, 10, (frames, H, W)), 0).astype(np.float32),
        pose=rng.normal(size=(frames, 3)),
        source_log=f"m{map_seed:04d}.mcap",
        gt_navigability=rng.random((frames, H, W)) < 0.5,
    )


def write_dataset(root: Path, maps=(0, 1, 2, 3, 4), walks=3, frames=100) -> dict[int, list[dict]]:
    """One shard per map, each with ``walks`` walks: more rows than a row group, so shards hold several."""
    written = {}
    entries = []
    for m in maps:
        rel = shard_name(f"m{m:04d}.mcap")
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        written[m] = [synthetic_walk(m, w, frames) for w in range(walks)]
        with ShardWriter(path, width=W, height=H, K=K, label_config={"test": True}) as writer:
            for walk in written[m]:
                writer.write_walk(**walk)
        counts = read_counts(path)
        entries.append(ShardFile(rel, counts["rows"], path.stat().st_size, sha256_file(path), tuple(counts["walks"]), tuple(counts["map_seeds"]), counts["row_groups"], f"m{m:04d}.mcap"))
    write_manifest(root, entries, width=W, height=H, K=K, label_config={"test": True})
    return written


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("shards")
    return root, write_dataset(root)


def test_rows_round_trip_through_a_shard(dataset):
    root, written = dataset
    path = root / shard_name("m0002.mcap")
    rows = decode_table(pq.read_table(path), W, H)
    walks = written[2]
    for key in ("rgb", "label", "weight", "pose", "gt_navigability"):
        np.testing.assert_array_equal(rows[key], np.concatenate([w[key] for w in walks]), err_msg=key)
    np.testing.assert_allclose(rows["depth"], np.concatenate([w["depth_m"] for w in walks]), atol=5e-4)  # millimetres
    assert rows["walk_id"] == [w["walk_id"] for w in walks for _ in range(100)]
    assert rows["step"].tolist() == list(range(100)) * 3 and set(rows["map_seed"].tolist()) == {2}
    shard = pq.ParquetFile(path)
    assert shard.num_row_groups == 2 and shard.metadata.row_group(0).num_rows == ROW_GROUP_ROWS
    meta = shard.schema_arrow.metadata
    assert meta[b"l2m.schema_version"] == b"1" and json.loads(meta[b"l2m.K"]) == K
    assert shard.metadata.row_group(0).column(4).compression == "ZSTD"


def test_counts_and_label_quality_from_the_footer(dataset):
    root, written = dataset
    counts = read_counts(root / shard_name("m0001.mcap"))
    label = np.concatenate([w["label"] for w in written[1]])
    gt = np.concatenate([w["gt_navigability"] for w in written[1]])
    assert counts["label_pixels"] == [int((label == v).sum()) for v in range(3)]
    assert counts["label_gt_navigable_pixels"] == [int(((label == v) & gt).sum()) for v in range(3)]
    q = label_quality(counts["label_pixels"], counts["label_gt_navigable_pixels"])
    nav, non = label == 1, label == 2
    assert q["precision_navigable"] == pytest.approx((nav & gt).sum() / nav.sum(), abs=1e-6)
    assert q["precision_non_navigable"] == pytest.approx((non & ~gt).sum() / non.sum(), abs=1e-6)
    assert q["recall_non_navigable"] == pytest.approx((non & ~gt).sum() / ((nav | non) & ~gt).sum(), abs=1e-6)
    assert label_quality([10, 0, 0], [5, 0, 0])["precision_navigable"] is None


def test_a_corrupted_shard_is_refused_by_name(dataset, tmp_path):
    root, _ = dataset
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "data").mkdir()
    for p in (root / "data").iterdir():
        (bad / "data" / p.name).write_bytes(p.read_bytes())
    (bad / "manifest.json").write_bytes((root / "manifest.json").read_bytes())
    victim = bad / shard_name("m0003.mcap")
    blob = bytearray(victim.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    victim.write_bytes(bytes(blob))
    with pytest.raises(ShardError, match=r"1 bad shard\(s\): data/shard-m0003.parquet: sha256 differs") as err:
        open_dataset(bad)
    assert "\n" not in str(err.value) and isinstance(err.value, DatasetError)
    result = subprocess.run([sys.executable, str(ROOT / "cli.py"), "inspect", str(bad)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode != 0 and "data/shard-m0003.parquet: sha256 differs" in result.stderr
    (bad / shard_name("m0001.mcap")).unlink()
    with pytest.raises(ShardError, match=r"2 bad shard\(s\): data/shard-m0001.parquet: missing; data/shard-m0003.parquet"):
        open_dataset(bad)


def test_another_schema_version_is_refused(dataset, tmp_path):
    root, _ = dataset
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["schema_version"] = "2"
    other = tmp_path / "other"
    other.mkdir()
    (other / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ShardError, match="schema version 2, this code reads version 1"):
        open_dataset(other)
    with pytest.raises(ShardError, match="no manifest.json"):
        open_dataset(tmp_path)


def test_loader_workers_read_every_row_exactly_once_per_epoch(dataset):
    root, written = dataset
    train, val = split_maps(open_dataset(root).map_seeds)
    ds = ShardDataset(root, maps=train, shuffle=True, seed=3)
    expected = Counter((m, w, s) for m in train for w in range(3) for s in range(100))

    def epoch_rows(epoch: int) -> list[tuple[int, int, int]]:
        ds.set_epoch(epoch)
        seen = []
        for batch in DataLoader(ds, batch_size=50, num_workers=2):  # batches: per-frame IPC would dominate the test
            assert batch["rgbd"].shape[1:] == (4, H, W) and batch["rgbd"].dtype == torch.float32
            assert batch["label"].dtype == torch.uint8 and batch["weight"].dtype == torch.float32 and batch["gt"].dtype == torch.uint8
            seen += [tuple(int(round(v * 255)) for v in rgb) for rgb in batch["rgbd"][:, :3, 0, 0].tolist()]
        return seen

    orders = [epoch_rows(0), epoch_rows(1)]
    for seen in orders:
        assert Counter(seen) == expected, "every selected row once, and no other map's"
    assert orders[0] != orders[1], "a new order each epoch"
    assert epoch_rows(0) == orders[0], "the same order for the same seed and epoch"
    assert ds.num_rows == sum(expected.values())


def test_loader_decodes_inputs_and_keeps_file_order_unshuffled(dataset):
    root, written = dataset
    frames = list(ShardDataset(root, maps=[4], shuffle=False))
    walk = written[4][1]
    f = frames[100 + 7]  # walk 1, step 7
    np.testing.assert_allclose(f["rgbd"][:3].numpy(), walk["rgb"][7].transpose(2, 0, 1) / 255.0, atol=1e-6)
    np.testing.assert_allclose(f["rgbd"][3].numpy(), walk["depth_m"][7], atol=5e-4)
    np.testing.assert_array_equal(f["label"].numpy(), walk["label"][7])
    np.testing.assert_array_equal(f["gt"].numpy(), walk["gt_navigability"][7])


def test_split_by_map_is_deterministic_and_never_empty():
    assert split_maps([4, 0, 2, 1, 3]) == ([0, 1, 3, 4], [2])
    train, val = split_maps(list(range(60)))
    assert len(val) == 12 and not set(train) & set(val) and sorted(train + val) == list(range(60))
    assert split_maps([7, 8]) == ([7], [8]) and split_maps([5]) == ([5], [])
    assert split_maps(range(10), 0.0) == (list(range(10)), [])


def test_pyarrow_polars_and_duckdb_read_the_shards_as_is(dataset):
    root, written = dataset
    pattern = str(root / "data" / "*.parquet")
    table = pads.dataset(root / "data", format="parquet").to_table()
    assert table.num_rows == 1500
    frame = pl.read_parquet(pattern)
    assert frame.height == 1500 and sorted(frame["map_seed"].unique().to_list()) == [0, 1, 2, 3, 4]
    assert set(frame["label"].bin.size().to_list()) == {W * H}
    rows = duckdb.sql(f"SELECT map_seed, count(*), min(octet_length(rgb)), max(len(pose)) FROM '{pattern}' GROUP BY 1 ORDER BY 1").fetchall()
    assert rows == [(m, 300, W * H * 3, 3) for m in range(5)]
    first = duckdb.sql(f"SELECT label FROM '{root / shard_name('m0000.mcap')}' LIMIT 1").fetchall()[0][0]
    np.testing.assert_array_equal(np.frombuffer(first, np.uint8).reshape(H, W), written[0][0]["label"][0])

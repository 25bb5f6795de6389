"""The model-boundary encoding (l2m.datasets.encoding): the depth rule, and one observation through every path."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from l2m.datasets.encoding import (
    DEPTH_MM_MAX,
    NAVIGABLE,
    NON_NAVIGABLE,
    RGBD_CHANNELS,
    UNKNOWN,
    depth_from_mm,
    depth_to_mm,
    rgbd_input,
)
from l2m.datasets.manifest import ShardFile, sha256_file, write_manifest
from l2m.datasets.mcap import codec
from l2m.datasets.shards import ShardWriter, read_counts, shard_name
from l2m.datasets.torch_data import ShardDataset
from l2m.models import IN_CHANNELS
from l2m.models import loss as model_loss
from l2m.pipeline.nav.agents import make_agent
from l2m.sim.camera import PinholeCamera
from l2m.sim.types import Observation

W, H = 16, 12
CAMERA = PinholeCamera(width=W, height=H)


def test_depth_rounds_half_up_to_millimetres() -> None:
    depth = np.array([0.0, 0.0004, 0.0005, 0.0015, 1.2344, 1.2345, 1.2346, 29.9996], np.float32)
    # The float32 products are 0.4, 0.5, 1.5, 1234.4, 1234.5, 1234.6, ...: halves go up (1234.5 -> 1235, not
    # half-to-even's 1234, which the old inference path used)
    assert depth_to_mm(depth).tolist() == [0, 0, 1, 2, 1234, 1235, 1235, 30000]
    assert depth_to_mm(depth).dtype == np.dtype("<u2")


def test_depth_saturates_and_non_finite_or_negative_is_no_reading() -> None:
    depth = np.array([65.535, 65.5354, 65.536, 70.0, 1e30, np.nan, np.inf, -np.inf, -0.2, -1e30], np.float32)
    assert depth_to_mm(depth).tolist() == [65535, 65535, 65535, 65535, 65535, 0, 0, 0, 0, 0]
    assert depth_to_mm(np.array([1e300, np.nan], np.float64)).tolist() == [DEPTH_MM_MAX, 0]


def test_every_millimetre_survives_a_second_quantisation() -> None:
    mm = np.arange(DEPTH_MM_MAX + 1, dtype=np.uint16)
    assert np.array_equal(depth_to_mm(depth_from_mm(mm)), mm)  # so re-encoding a read-back depth changes nothing
    assert depth_from_mm(mm).dtype == np.float32


def test_the_mcap_depth_message_holds_the_same_millimetres() -> None:
    depth = noisy_observation().depth
    msg = codec.decode_image(codec.MessageEncoder(CAMERA).depth(depth, 0), "/camera/depth", "test")
    assert msg.encoding == "16UC1"
    assert np.array_equal(codec.image_array(msg), depth_to_mm(depth))


def test_models_constants_equal_the_encoding() -> None:
    assert IN_CHANNELS == RGBD_CHANNELS  # models may not import datasets: its copies are checked here
    assert (model_loss.NAVIGABLE, model_loss.NON_NAVIGABLE) == (NAVIGABLE, NON_NAVIGABLE) and UNKNOWN == 0


def noisy_observation() -> Observation:
    """Sensor-like depth with noise, plus every special value: NaN, +-inf, 0, negative and beyond 65.535 m."""
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = (rng.uniform(0.3, 30.0, (H, W)) * (1.0 + 0.02 * rng.standard_normal((H, W)))).astype(np.float32)
    depth[0, :6] = [np.nan, np.inf, -np.inf, 0.0, -0.5, 0.0005]
    depth[1, :4] = [65.535, 65.6, 100.0, 1e6]
    return Observation(rgb=rgb, depth=depth, odometry=(0.0, 0.0, 0.0))


def training_input(tmp_path, obs: Observation) -> torch.Tensor:
    """The observation as training sees it: one frame written with ShardWriter, read back through ShardDataset."""
    rel = shard_name("m0000.mcap")
    path = tmp_path / rel
    path.parent.mkdir(parents=True)
    with ShardWriter(path, width=W, height=H, K=CAMERA.K.ravel(), label_config={"test": True}) as writer:
        writer.write_walk(
            walk_id="m0000-w0000", map_seed=0, steps=[0], log_time_ns=[0], rgb=obs.rgb[None], depth_m=obs.depth[None],
            label=np.zeros((1, H, W), np.uint8), weight=np.zeros((1, H, W), np.float32), pose=np.zeros((1, 3)),
            source_log="m0000.mcap", gt_navigability=np.ones((1, H, W), bool),
        )
    counts = read_counts(path)
    entry = ShardFile(rel, counts["rows"], path.stat().st_size, sha256_file(path), tuple(counts["walks"]), tuple(counts["map_seeds"]), counts["row_groups"], "m0000.mcap")
    write_manifest(tmp_path, [entry], width=W, height=H, K=CAMERA.K.ravel(), label_config={"test": True})
    (frame,) = list(ShardDataset(tmp_path))
    return frame["rgbd"]


def agent_input(obs: Observation) -> np.ndarray:
    """What the evaluated affordance agent hands its model for this observation."""
    seen = []

    def affordance(rgbd: np.ndarray) -> np.ndarray:
        seen.append(rgbd.copy())
        return np.zeros(rgbd.shape[:2], np.float32)

    agent = make_agent("frontier+affordance", affordance=affordance, seed=0)
    agent.reset(CAMERA, obs.odometry)
    with np.errstate(invalid="ignore"):  # the mapper sees the raw NaN / inf depth; only the model input matters here
        agent.act(obs, None)
    (rgbd,) = seen
    return rgbd


def test_training_and_agent_paths_give_the_same_tensor_bit_for_bit(tmp_path) -> None:
    obs = noisy_observation()
    train = training_input(tmp_path, obs).numpy()  # (4, H, W)
    agent = agent_input(obs)  # (H, W, 4)
    assert train.dtype == agent.dtype == np.float32
    assert train.shape == (RGBD_CHANNELS, H, W) and agent.shape == (H, W, RGBD_CHANNELS)
    assert np.array_equal(train.transpose(1, 2, 0).view(np.uint32), agent.view(np.uint32))  # bit for bit, NaN-free
    assert np.array_equal(agent, rgbd_input(obs.rgb, obs.depth))
    # and the values are the rule's: millimetre steps, special values mapped, rgb / 255
    assert agent[0, :6, 3].tolist() == pytest.approx([0.0, 0.0, 0.0, 0.0, 0.0, 0.001])
    assert agent[1, :4, 3].tolist() == pytest.approx([65.535] * 4)
    assert np.array_equal(agent[..., :3], obs.rgb.astype(np.float32) * np.float32(1 / 255))
    assert not np.array_equal(agent[..., 3], obs.depth)  # the quantisation did happen


def test_rgbd_input_refuses_mismatched_images() -> None:
    with pytest.raises(ValueError, match=r"expected rgb \(H, W, 3\) uint8"):
        rgbd_input(np.zeros((H, W, 3), np.float32), np.zeros((H, W), np.float32))
    with pytest.raises(ValueError, match="expected rgb"):
        rgbd_input(np.zeros((H, W, 3), np.uint8), np.zeros((H, W + 1), np.float32))

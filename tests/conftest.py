"""Shared builders for the tests."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def walk_logs(tmp_path_factory):
    """Small collected MCAP walk logs, built once per session: 3 maps x 2 files x 3 walks at 64x48 (~340 frames)."""
    from l2m.pipeline.collect import CollectConfig, collect

    out = tmp_path_factory.mktemp("walk_logs")
    collect(CollectConfig(maps="0-2", walks_per_map=6, walks_per_file=3, resolution="64x48"), out, quiet=True)
    return out


@pytest.fixture(scope="module")
def one_thread():
    """One intra-op torch thread: on a shared 2-core machine two OpenMP threads can wait on each other 100x longer than they compute."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def write_foreign_mcap():
    """A function writing a valid MCAP that is not a walk log (one JSON /chatter message) to a path."""
    from mcap.writer import Writer

    def write(path):
        with open(path, "wb") as f:
            writer = Writer(f)
            writer.start()
            channel = writer.register_channel("/chatter", "json", writer.register_schema("Chat", "jsonschema", b"{}"))
            writer.add_message(channel, 1, b"{}", 1)
            writer.finish()
        return path

    return write

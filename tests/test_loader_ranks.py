"""Multi-rank training (issue 9): 2 gloo ranks x 2 spawned DataLoader workers over shards of
uneven size: the same number of batches on every rank, no pair twice in an epoch, and a run
stopped at step N resumes exactly (torchdata's StatefulDataLoader)."""

from __future__ import annotations

import json
import os
import socket
import time
from datetime import timedelta
from pathlib import Path

import pytest

WORLD, WORKERS, BATCH, STOP_AT = 2, 2, 4, 3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _keys(batch) -> list[list]:
    return [[e, int(t), int(k)] for e, t, k in zip(batch["episode_id"], batch["t"], batch["k_frames"])]


def _rank_main(rank: int, root: str, port: int, out: str) -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch
    import torch.distributed as dist
    from torchdata.stateful_dataloader import StatefulDataLoader

    from uniskill_data import PairDataset

    torch.set_num_threads(1)
    dist.init_process_group(
        "gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=WORLD, timeout=timedelta(seconds=90)
    )

    # Workers fork from a forkserver that imported torch once: not "fork" (a gloo rank has
    # threads), and not "spawn" (every worker would import torch again, seconds each).
    import multiprocessing

    multiprocessing.set_forkserver_preload(["uniskill_data.loader"])

    def loader():  # a fresh dataset each time, as a restarted job builds it
        ds = PairDataset(root, mode="fixed", seed=7, shuffle_buffer=16, with_depth=False)
        ds.set_epoch(1)
        return StatefulDataLoader(
            ds, batch_size=BATCH, num_workers=WORKERS, multiprocessing_context="forkserver", timeout=120
        )

    reference = [_keys(b) for b in loader()]  # one whole epoch, uninterrupted
    head = reference[:STOP_AT]
    stopped = loader()
    it = iter(stopped)
    assert [_keys(next(it)) for _ in range(STOP_AT)] == head
    state = stopped.state_dict()
    del it, stopped
    resumed = loader()
    resumed.load_state_dict(state)
    tail = [_keys(b) for b in resumed]
    counts = [None] * WORLD
    dist.all_gather_object(counts, len(reference))  # every rank reaches this: none ran out first
    Path(out, f"rank{rank}.json").write_text(json.dumps({"reference": reference, "head": head, "tail": tail, "counts": counts}))
    dist.destroy_process_group()


@pytest.fixture(scope="module")
def uneven(tmp_path_factory):
    from tests.conftest import pipeline_dict
    from tests.fixtures.videos import write_video
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline

    root = tmp_path_factory.mktemp("ranks")
    for i, n in enumerate([30, 62, 41, 91, 33]):  # dense pairs: shards of 9 to 69 pairs
        write_video(root / "in" / f"c{i}.mp4", n, fps=20, size=(32, 32))
    data = pipeline_dict(root / "in", pairs={"stride": 1}, frames={"size": 16, "format": "png"}, shards={"max_bytes": 1024})
    m = run_build(load_pipeline(data=data), root / "ds", workers=1, progress=False)
    assert len({s.pairs for s in m.shards}) == len(m.shards) == 5 and m.totals.pairs % WORLD == 1
    return root / "ds", m


@pytest.mark.timeout(240)
def test_two_ranks_two_workers_equal_batches_no_duplicates_exact_resume(uneven, tmp_path):
    pytest.importorskip("torchdata", reason="torchdata (StatefulDataLoader) is not installed")
    import torch.multiprocessing as mp

    root, m = uneven
    os.environ["OMP_NUM_THREADS"] = "1"
    ctx = mp.start_processes(
        _rank_main, args=(str(root), _free_port(), str(tmp_path)), nprocs=WORLD, join=False, start_method="spawn"
    )
    deadline = time.monotonic() + 200
    while not ctx.join(timeout=5):
        if time.monotonic() > deadline:
            for p in ctx.processes:
                p.kill()
            pytest.fail("ranks did not finish in 200 s")
    results = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in range(WORLD)]
    per_rank = m.totals.pairs // WORLD  # balance="drop": one pair of the odd total is left out
    seen = []
    for r, res in enumerate(results):
        pairs = [p for b in res["reference"] for p in b]
        assert len(pairs) == per_rank, f"rank {r} yielded {len(pairs)} pairs, not {per_rank}"
        assert res["counts"] == [len(results[0]["reference"])] * WORLD  # same batch count on every rank
        assert res["head"] + res["tail"] == res["reference"], f"rank {r}: resume after step {STOP_AT} differs"
        seen += [tuple(p) for p in pairs]
    assert len(set(seen)) == len(seen) == WORLD * per_rank, "a pair came twice in one epoch"

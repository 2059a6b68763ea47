"""Issue 14: a fit across processes (torch.distributed, gloo on 127.0.0.1) equals the fit of one
process on the same recordings, faults end every process with an error, and checkpoints move
between the two."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import torchfuzzy as tf
from torchfuzzy import distributed as D
from torchfuzzy.datasets import fractional_hammerstein

from .dist_helpers import run_ranks

pytestmark = pytest.mark.skipif(
    not torch.distributed.is_available() or not torch.distributed.is_gloo_available(),
    reason="torch.distributed with gloo is not available in this torch build",
)

SMALL = {"max_order": 2, "max_delay": 1, "max_iter": 4, "sim_max_iter": 3, "progress": False}
CONFIGS = {
    # LM with variable projection, a fixed rule base, the simulation stage on full runs, output
    # products asked for (their α start profiled on every process's recordings)
    "lm": {"rules": 3, "guard": False, "output_products": True},
    # rule growth, input features, the guard, torch optimisers, windowed free runs
    "optimisers": {"input_features": "auto", "solver": "lbfgs", "sim_solver": "adam",
                   "sim_window": 64},
    # the paper's SKFCM growth (its K-means split and collapse checks) on one-step scores
    "skfcm": {"rule_score": "one_step", "max_rules": 4, "focus": "prediction"},
    # the long-recording paths on short ones (LONG below): the structure search's FFT runs
    # and shared QR factor, windowed free runs in the rules' score, the simulation stage, the
    # separate orders (one α derivative per channel on the windows), the refit and α's
    # standard error
    "long": {"rules": 2, "refit": True, "separate_orders": True},
}
LONG = {"simulation": {"AUTO_MIN_ROWS": 100, "AUTO_WIDTH": 48, "AUTO_MAX_WINDOWS": 3},
        "structure": {"DENSE_MAX": 1000, "TAIL_MAX": 40}}


def _thresholds(config: str) -> None:
    """Lower the long-data thresholds in this process (the "long" configuration)."""
    if config == "long":
        from torchfuzzy.identification import simulation, structure

        for module, values in (("simulation", simulation), ("structure", structure)):
            for name, value in LONG[module].items():
                setattr(values, name, value)


def recordings(n: int = 4) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Recordings of one fractional Hammerstein plant, of different lengths."""
    out = []
    for i in range(n):
        u, y, _ = fractional_hammerstein(
            260 + 40 * i, alpha=0.5, nonlinearity="tanh", seed=i + 1
        )
        out.append((u, y))
    return out


def _summary(model: tf.FractionalTSModel, history) -> dict:
    return {
        "state": {k: v.detach().clone() for k, v in model.state_dict().items()},
        "n_rules": int(model.n_rules),
        "records": [(r["stage"], r["cost"], r["holdout"], r["alpha"]) for r in history.records],
        "structure": history.structure,
        "guard": history.guard,
        "alpha_uncertainty": history.alpha_uncertainty,
    }


def _fit_shard(rank: int, world: int, config: str) -> dict:
    _thresholds(config)
    mine = D.shard(recordings())
    assert len(mine) == len(range(*D.shard_bounds(4, world, rank)))
    model, history = tf.identify(mine, **SMALL, **CONFIGS[config])
    return _summary(model, history)


def _close(a: float, b: float, rel: float = 1e-9) -> bool:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
        return a == b
    return abs(a - b) <= rel * max(abs(a), abs(b), 1e-300)


def _assert_same_fit(one: dict, other: dict) -> None:
    assert other["n_rules"] == one["n_rules"]
    for name, value in one["state"].items():
        got = other["state"][name]
        assert got.shape == value.shape, name
        if value.is_floating_point() and value.numel():
            scale = value.abs().max().clamp_min(1e-300)
            assert float((got - value).abs().max() / scale) <= 1e-9, name
    assert len(other["records"]) == len(one["records"])
    for (s1, *v1), (s2, *v2) in zip(one["records"], other["records"]):
        assert s1 == s2
        assert all(_close(a, b) for a, b in zip(v1, v2)), (s1, v1, v2)
    assert _structures_close(one["structure"], other["structure"])
    assert _structures_close(one["guard"], other["guard"])
    assert _structures_close(one["alpha_uncertainty"], other["alpha_uncertainty"])


def _structures_close(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_structures_close(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_structures_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return _close(a, b)
    return a == b


@pytest.mark.parametrize("config", list(CONFIGS))
def test_two_processes_fit_what_one_process_fits(config, tmp_path, monkeypatch):
    """Every quantity summed over samples is all-reduced, so the decisions (structure, rule
    count, early stops, the guard) and the numbers agree to rounding."""
    torch.set_num_threads(1)
    if config == "long":
        from torchfuzzy.identification import simulation, structure

        for name, value in LONG["simulation"].items():
            monkeypatch.setattr(simulation, name, value)
        for name, value in LONG["structure"].items():
            monkeypatch.setattr(structure, name, value)
    model, history = tf.identify(recordings(), **SMALL, **CONFIGS[config])
    one = _summary(model, history)
    results, _ = run_ranks(_fit_shard, 2, config, tmp=tmp_path, timeout=120, wall=600)
    for status, *rest in results:
        assert status == "ok", rest
    ranks = [value for _, value in results]
    _assert_same_fit(one, ranks[0])
    # every rank returns the same model, bit for bit
    for name, value in ranks[0]["state"].items():
        assert torch.equal(value, ranks[1]["state"][name]), name


def _fit_with_bad_shard(rank: int, world: int) -> None:
    recs = D.shard(recordings())
    if rank == 1:
        u, y = recs[0]
        y = y.clone()
        y[7] = float("nan")
        recs[0] = (u, y)
    tf.identify(recs, **SMALL)


def test_a_process_that_raises_stops_the_others_with_an_error(tmp_path):
    results, seconds = run_ranks(_fit_with_bad_shard, 2, tmp=tmp_path, timeout=30, wall=180)
    assert results[1][0] == "error" and "recording 2" in results[1][1] and "NaN" in results[1][1]
    # rank 0 does not hang: its next collective reports the lost peer (or times out)
    assert results[0][0] == "error" and "PeerLostError" in results[0][1], results[0]
    assert "another process of the fit failed" in results[0][1]
    assert seconds < 180


def _dies_mid_fit(rank: int, world: int) -> None:
    def callback(record: dict) -> None:
        if rank == 1 and record["stage"] == "prediction" and record["iteration"] == 1:
            os._exit(3)  # killed: no exception, no goodbye

    tf.identify(D.shard(recordings()), callback=callback, **SMALL, rules=2, guard=False)


def test_a_process_that_dies_mid_fit_stops_the_others(tmp_path):
    results, seconds = run_ranks(_dies_mid_fit, 2, tmp=tmp_path, timeout=30, wall=180)
    assert results[1] == ("died",)
    assert results[0][0] == "error" and "PeerLostError" in results[0][1], results[0]
    assert seconds < 180


class _Stop(Exception):
    pass


def _interrupt(at: int):
    def callback(record: dict) -> None:
        if record["stage"] == "prediction" and record["iteration"] == at:
            raise _Stop

    return callback


CKPT = {"rules": 2, "guard": False}


def _checkpoint_in_two(rank: int, world: int, path: str) -> None:
    try:
        tf.identify(D.shard(recordings()), checkpoint=path, callback=_interrupt(2),
                    **SMALL, **CKPT)
    except _Stop:
        return None
    raise AssertionError("the callback did not interrupt the fit")


def _resume_in_two(rank: int, world: int, path: str) -> dict:
    return _summary(*tf.identify(D.shard(recordings()), resume=path, progress=False))


def test_checkpoints_move_between_two_processes_and_one(tmp_path):
    """A distributed fit's checkpoint (written by rank 0) resumes in one process, and a
    single process's checkpoint resumes on two, both to the uninterrupted fit."""
    torch.set_num_threads(1)
    whole = _summary(*tf.identify(recordings(), **SMALL, **CKPT))

    two = tmp_path / "two.ckpt"
    results, _ = run_ranks(_checkpoint_in_two, 2, str(two), tmp=tmp_path, wall=600)
    assert [r[0] for r in results] == ["ok", "ok"], results
    _assert_same_fit(whole, _summary(*tf.identify(recordings(), resume=two, progress=False)))

    one = tmp_path / "one.ckpt"
    with pytest.raises(_Stop):
        tf.identify(recordings(), checkpoint=one, callback=_interrupt(2), **SMALL, **CKPT)
    (tmp_path / "resumed").mkdir()
    results, _ = run_ranks(_resume_in_two, 2, str(one), tmp=tmp_path / "resumed", wall=600)
    assert results[0][0] == "ok", results[0]
    _assert_same_fit(whole, results[0][1])


def test_shards_are_contiguous_blocks_in_order_and_never_empty():
    blocks = [D.shard_bounds(10, 4, r) for r in range(4)]
    assert blocks == [(0, 2), (2, 5), (5, 7), (7, 10)]
    assert D.shard([1, 2, 3]) == [1, 2, 3]  # no group: everything
    with pytest.raises(ValueError, match="3 recording\\(s\\) for 4 processes"):
        D.shard_bounds(3, 4, 0)


def test_without_a_group_the_collectives_are_the_identity():
    x = torch.randn(5, 3, dtype=torch.float64)
    assert D.all_sum(x) is x and D.all_max(x) is x and D.gather_rows(x) is x
    assert torch.equal(D.row_mean(x), x.mean(0))
    assert D.all_any(True) and not D.all_any(False)
    assert D.world_size() == 1 and D.rank() == 0


def _collectives(rank: int, world: int) -> dict:
    """all_sum inside jacfwd, jacrev and vmap, against the same sums formed in one process."""
    gen = torch.Generator().manual_seed(rank)
    X = torch.randn(6, 3, dtype=torch.float64, generator=gen)
    p = torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64)
    with D.sharded(torch.distributed.group.WORLD):

        def f(q):
            return torch.linalg.solve(D.all_sum((X * q).T @ X) + torch.eye(3), q)

        jf = torch.func.jacfwd(f)(p)
        # each rank's reverse-mode gradient is its share; summed they are the gradient
        q = p.clone().requires_grad_()
        share = f(q).sum() / world
        share.backward()
        D.sum_gradients([q])
        batched = torch.func.vmap(lambda v: D.all_sum(v * rank))(torch.ones(4, 2))
        return {"jf": jf, "grad": q.grad, "vmap": batched, "rows": D.gather_rows(X)}


def test_all_sum_is_differentiable_in_both_modes_and_under_vmap(tmp_path):
    results, _ = run_ranks(_collectives, 2, tmp=tmp_path, wall=120)
    assert [r[0] for r in results] == ["ok", "ok"], results
    Xs = [torch.randn(6, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(r))
          for r in range(2)]
    p = torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64)

    def f(q):
        return torch.linalg.solve(sum((X * q).T @ X for X in Xs) + torch.eye(3), q)

    for _, got in results:
        torch.testing.assert_close(got["jf"], torch.func.jacfwd(f)(p), rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(
            got["grad"], torch.func.grad(lambda q: f(q).sum())(p), rtol=1e-12, atol=1e-12
        )
        assert torch.equal(got["vmap"], torch.ones(4, 2))  # 0 + 1
        assert torch.equal(got["rows"], torch.cat(Xs))


def _write_csvs(folder: Path) -> list[Path]:
    paths = []
    for i, (u, y) in enumerate(recordings(5)):
        path = folder / f"run{i}.csv"
        np.savetxt(path, np.c_[u.numpy(), y.numpy()], delimiter=",", header="u,y", comments="")
        paths.append(path)
    return paths


def test_the_cli_under_torchrun_writes_what_one_process_writes(tmp_path):
    files = _write_csvs(tmp_path)
    args = [*map(str, files[:4]), "--test", str(files[4]), "--max-order", "2",
            "--max-delay", "1", "--max-iter", "4", "--sim-max-iter", "3", "--no-plots"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    one = subprocess.run(
        [sys.executable, "-m", "torchfuzzy", "fit", *args, "--out", str(tmp_path / "one")],
        capture_output=True, text=True, timeout=600, env=env,
    )
    assert one.returncode == 0, one.stderr
    two = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node=2",
         "-m", "torchfuzzy", "fit", *args, "--out", str(tmp_path / "two")],
        capture_output=True, text=True, timeout=600, env=env,
    )
    assert two.returncode == 0, two.stderr[-3000:]
    assert "[process 0]" in two.stdout and "[process 1]" in two.stdout
    a = json.loads((tmp_path / "one" / "metrics.json").read_text())
    b = json.loads((tmp_path / "two" / "metrics.json").read_text())
    for key in ("run_id", "fit_seconds", "files", "environment"):
        a.pop(key, None)
        b.pop(key, None)
    assert _structures_close(a, b), (a, b)
    assert [r["name"] for r in b["recordings"]["train"]] == list(map(str, files[:4]))


def test_a_bad_file_on_one_process_fails_the_cli_run_and_leaves_no_files(tmp_path):
    files = _write_csvs(tmp_path)
    lines = files[3].read_text().splitlines()
    lines[9] = "nan,nan"
    files[3].write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node=2",
         "-m", "torchfuzzy", "fit", *map(str, files[:4]), "--out", str(out),
         "--max-order", "2", "--max-iter", "2", "--sim-max-iter", "1"],
        capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert done.returncode != 0
    text = done.stdout + done.stderr
    assert f"{files[3]}, line 10, column 1: non-finite value nan" in text  # rank 1's own error
    assert "another process of the fit failed" in text  # rank 0 stops, not hangs
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in files)

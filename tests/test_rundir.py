"""An output folder appears whole or not at all, with one writer at a time (issue 16).

The folder-level tests drive :class:`RunDir` with a fake run (a few small files). The process-level
ones kill real fits: forked from this process (torch already imported, so each costs a fit, not
an interpreter start) and killed with SIGKILL right before or after each rename a fit makes (every
file it commits and the final swap), then two fits race for one folder, and a ``python -m
torchfuzzy fit`` gets SIGTERM and SIGINT.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import torchfuzzy._rundir as rundir
from torchfuzzy._rundir import RunDir
from torchfuzzy.cli import main
from torchfuzzy.experiment import RUN_FILES

FIT = ["--na", "2", "--nb", "2", "--nk", "1", "--alpha0", "0.5", "--max-iter", "1",
       "--sim-max-iter", "1", "--offset", "none", "--no-guard", "--no-baselines"]
POSIX = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork and POSIX signals")


def fake_run(out: Path, *, overwrite: bool = True, text: str = "new") -> str:
    with RunDir(out, overwrite=overwrite, run_files=RUN_FILES) as run:
        (run.tmp / "metrics.json").write_text(text)
        (run.tmp / "model.pt").write_text(text)
    return run.run_id


def leftovers(out: Path) -> list[str]:
    """What a run leaves beside its folder: lock files, staging or old folders."""
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


# -- the folder ----------------------------------------------------------------------------------
def test_a_run_appears_at_the_swap_and_leaves_nothing_beside(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b" / "run"
    with RunDir(out, overwrite=False, run_files=RUN_FILES) as run:
        (run.tmp / "metrics.json").write_text("x")
        assert not out.exists() and run.tmp.parent == out.parent
        assert run.tmp.name == f".run.tmp-{run.run_id}"
        holder = json.loads(run.lock_path.read_text())
        assert holder["pid"] == os.getpid() and holder["run_id"] == run.run_id
    assert (out / "metrics.json").read_text() == "x"
    assert leftovers(out) == []


def test_an_error_keeps_the_earlier_run_and_removes_what_it_created(tmp_path: Path) -> None:
    out = tmp_path / "new" / "run"
    with pytest.raises(KeyboardInterrupt), RunDir(out, overwrite=True, run_files=RUN_FILES) as run:
        (run.tmp / "model.pt").write_text("half")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []  # not even the parent it made
    fake_run(out, text="old")
    with pytest.raises(RuntimeError), RunDir(out, overwrite=True, run_files=RUN_FILES) as run:
        (run.tmp / "model.pt").write_text("half")
        raise RuntimeError("the fit failed")
    assert (out / "model.pt").read_text() == "old" and leftovers(out) == []


def test_an_earlier_run_is_replaced_only_with_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "run"
    fake_run(out, text="old")
    with pytest.raises(FileExistsError, match=r"already exists .*--force \(overwrite=True"):
        fake_run(out, overwrite=False)
    assert (out / "metrics.json").read_text() == "old"
    fake_run(out, overwrite=True)
    assert (out / "metrics.json").read_text() == "new" and leftovers(out) == []


def test_an_empty_folder_is_used_and_a_foreign_one_never_replaced(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    fake_run(empty, overwrite=False)
    assert (empty / "metrics.json").read_text() == "new"
    home = tmp_path / "home"
    home.mkdir()
    (home / "thesis.tex").write_text("mine")
    (home / "model.pt").write_text("mine")
    with pytest.raises(FileExistsError, match=r"a torchfuzzy run does not write \(thesis\.tex\)"):
        fake_run(home, overwrite=True)
    assert sorted(p.name for p in home.iterdir()) == ["model.pt", "thesis.tex"]
    with pytest.raises(FileExistsError, match="is not a directory"):
        fake_run(home / "thesis.tex")


def test_an_old_crash_temp_file_is_part_of_a_run_and_a_file_added_meanwhile_is_kept(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run"
    fake_run(out, text="old")
    (out / ".model.pt.tmp-4242").write_text("half")  # atomic_write's, from before staging
    fake_run(out)
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "model.pt"]
    with pytest.raises(FileExistsError, match=r"does not write \(notes\.txt\)"):
        with RunDir(out, overwrite=True, run_files=RUN_FILES) as run:
            (run.tmp / "metrics.json").write_text("newer")
            (out / "notes.txt").write_text("mine")  # put there while the run ran
    assert (out / "notes.txt").read_text() == "mine" and leftovers(out) == []
    assert (out / "metrics.json").read_text() == "new"


def test_a_symlinked_folder_is_swapped_at_its_target(tmp_path: Path) -> None:
    target = tmp_path / "disk" / "run"
    fake_run(target, text="old")
    link = tmp_path / "run"
    link.symlink_to(target)
    fake_run(link)
    assert link.is_symlink() and (target / "metrics.json").read_text() == "new"


def test_a_second_writer_is_refused_with_the_holder_named(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with RunDir(out, overwrite=True, run_files=RUN_FILES) as first:
        pattern = rf"{out} is being written by another torchfuzzy run \(pid {os.getpid()} on "
        with pytest.raises(BlockingIOError, match=pattern + rf".*run {first.run_id} since"):
            fake_run(out)
        (first.tmp / "metrics.json").write_text("first")
    assert (out / "metrics.json").read_text() == "first" and leftovers(out) == []


def test_leftovers_of_crashed_runs_are_taken_over(tmp_path: Path) -> None:
    out = tmp_path / "run"
    fake_run(out, text="old")
    # A dead run's lock (flock is gone with its process), a staging folder and a stray file.
    dead = {"pid": 999_999_999, "host": socket.gethostname(), "run_id": "x", "since": "then"}
    (tmp_path / ".run.lock").write_text(json.dumps(dead))
    stale = tmp_path / ".run.tmp-20200101T000000Z-abcdef"
    stale.mkdir()
    (stale / "model.pt").write_text("half")
    other = tmp_path / ".run.tmp-not-a-run-id"
    other.mkdir()
    fake_run(out)
    assert (out / "metrics.json").read_text() == "new"
    assert leftovers(out) == [".run.tmp-not-a-run-id"]  # only what a run could have written goes


def test_a_crash_between_the_fallback_renames_is_rolled_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without an atomic exchange the swap is two renames; a kill between them leaves no folder,
    and the next writer puts the earlier run back before doing anything else."""
    monkeypatch.setattr(rundir, "_exchange", lambda a, b: False)
    out = tmp_path / "run"
    fake_run(out, text="old")
    fake_run(out, text="new")  # the fallback swap itself
    assert (out / "metrics.json").read_text() == "new" and leftovers(out) == []
    run_id = "20200101T000000Z-abcdef"
    os.rename(out, tmp_path / f".run.old-{run_id}")
    (tmp_path / f".run.tmp-{run_id}").mkdir()
    with pytest.raises(FileExistsError, match="already exists"):
        fake_run(out, overwrite=False)
    assert (out / "metrics.json").read_text() == "new" and leftovers(out) == []


# -- real fits, killed ---------------------------------------------------------------------------
def test_a_fit_that_fails_leaves_no_empty_folder(data_csv: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "new" / "run"
    assert main(["fit", str(data_csv), "--out", str(out), *FIT, "--rules", "60"]) == 2
    assert "rules=60" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def whole_run(out: Path) -> tuple[str, int]:
    """(run id, rules) of a folder whose every file belongs to one run."""
    metrics = json.loads((out / "metrics.json").read_text())
    history = json.loads((out / "history.json").read_text())
    assert history["run_id"] == metrics["run_id"]
    on_disk = {p.name for p in out.iterdir()} - {"metrics.json"}
    assert on_disk == set(metrics["files"]), "files of another run, or missing ones"
    for name, digest in metrics["files"].items():
        assert hashlib.sha256((out / name).read_bytes()).hexdigest() == digest, name
    return metrics["run_id"], metrics["n_rules"]


def fork_cli(argv: list[str], log: Path, kill_at: int | None = None, after: bool = False) -> int:
    """``main(argv)`` in a forked child, which SIGKILLs itself at its ``kill_at``-th rename
    (``os.replace``, ``os.rename`` or the swap's exchange), before it or just ``after`` it."""
    pid = os.fork()
    if pid:
        return pid
    code = 70
    try:
        torch.set_num_threads(1)
        sys.stdout = open(os.devnull, "w")
        sys.stderr = open(log, "w")
        calls = [0]

        def deadly(real):
            def call(*args):
                calls[0] += 1
                if calls[0] == kill_at and not after:
                    os.kill(os.getpid(), signal.SIGKILL)
                result = real(*args)
                if calls[0] == kill_at:
                    os.kill(os.getpid(), signal.SIGKILL)
                return result

            return call

        if kill_at is not None:
            os.replace = deadly(os.replace)
            os.rename = deadly(os.rename)
            rundir._exchange = deadly(rundir._exchange)
        code = main(argv)
    finally:
        sys.stderr.flush()
        os._exit(code)


def wait(pid: int) -> int:
    """The exit status, or minus the signal that ended the process."""
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


@POSIX
def test_fit_force_killed_at_every_rename_leaves_one_whole_run(
    data_csv: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    assert main(["fit", str(data_csv), "--out", str(out), *FIT, "--rules", "2"]) == 0
    before = whole_run(out)
    assert before[1] == 2
    argv = ["fit", str(data_csv), "--out", str(out), *FIT, "--rules", "3", "--force"]
    log = tmp_path / "log"
    point = 1
    while (code := wait(fork_cli(argv, log, kill_at=point))) != 0:
        assert code == -signal.SIGKILL, log.read_text()
        # never a 3-rule model beside a 2-rule metrics.json: the earlier run, whole
        assert whole_run(out) == before, point
        point += 1
    renames = point - 1  # rules.md, rules.csv, model.pt, history.json, 4 figures, metrics.json
    assert renames == 9 + 1  # and the swap
    done = whole_run(out)
    assert done[1] == 3 and leftovers(out) == []
    # Killed right after the swap: the new run is in place, whole; the earlier one, set aside
    # in the staging folder, goes with the next writer.
    assert wait(fork_cli(argv, log, kill_at=renames, after=True)) == -signal.SIGKILL
    swapped = whole_run(out)
    assert swapped[1] == 3 and swapped != done and len(leftovers(out)) == 2  # staging, lock
    assert main(argv) == 0
    assert whole_run(out) not in (done, swapped) and leftovers(out) == []


@POSIX
def test_two_concurrent_fits_one_wins_the_other_is_told_who(
    data_csv: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    pids, logs = {}, {}
    for rules in ("2", "3"):
        logs[rules] = tmp_path / f"log{rules}"
        argv = ["fit", str(data_csv), "--out", str(out), *FIT, "--rules", rules, "--force"]
        pids[rules] = fork_cli(argv, logs[rules])
    codes = {rules: wait(pid) for rules, pid in pids.items()}
    assert sorted(codes.values()) == [0, 2], codes
    winner = next(r for r, c in codes.items() if c == 0)
    loser = next(r for r, c in codes.items() if c == 2)
    assert whole_run(out)[1] == int(winner) and leftovers(out) == []
    err = logs[loser].read_text().strip().splitlines()
    assert len(err) == 1 and err[0].startswith("torchfuzzy: error: "), err
    assert f"being written by another torchfuzzy run (pid {pids[winner]} on" in err[0]


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@POSIX
@pytest.mark.parametrize(("sig", "code", "word"), [(signal.SIGTERM, 143, "terminated"),
                                                    (signal.SIGINT, 130, "interrupted")])
def test_a_signal_ends_a_cli_fit_with_one_line_and_nothing_left(
    data_csv: Path, tmp_path: Path, sig: int, code: int, word: str
) -> None:
    # The default settings search structures and rules: long enough to be caught mid-fit.
    out = tmp_path / "sub" / "run"
    cmd = [sys.executable, "-m", "torchfuzzy", "fit", str(data_csv), "--out", str(out)]
    # A shell that starts the suite in the background without job control (nohup … &) hands
    # its children SIGINT ignored, which Python respects: the fit would then run to its end and
    # exit 0. The child gets the default disposition, as from a terminal.
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)
    lock = out.parent / ".run.lock"
    deadline = time.monotonic() + 120
    while not (lock.exists() and lock.stat().st_size) and proc.poll() is None:
        assert time.monotonic() < deadline, "the fit never took its lock"
        time.sleep(0.02)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    lines = err.strip().splitlines()
    assert lines == [f"torchfuzzy: {word}; nothing was left half-written (an output keeps what it "
                     "held before)"], err
    assert not (tmp_path / "sub").exists()  # no folder, no staging, no lock

"""The thread-count policy of the CLIs (cli/threads.py): hand-computed cases and the --threads option."""

from __future__ import annotations

import pytest

from cli.threads import apply_threads, default_threads, resolve_threads, running_others, running_own


@pytest.fixture(autouse=True)
def _no_omp_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)


@pytest.mark.parametrize(("cpus", "busy", "workers", "expected"), [
    (2, 0, 0, 2),   # quiet 2-core machine: one thread per core
    (2, 1, 0, 1),   # one competing job: the free core only
    (2, 5, 0, 1),   # overloaded: never below one
    (16, 3, 4, 9),  # DataLoader workers hold a core each
    (4, 0, 8, 1),
])
def test_default_threads_counts_busy_cpus_and_workers(cpus: int, busy: int, workers: int, expected: int) -> None:
    assert default_threads(workers, cpus=cpus, busy=busy) == expected


def test_running_others_reads_the_instant_count_not_the_lagging_average(tmp_path) -> None:
    loadavg = tmp_path / "loadavg"
    loadavg.write_text("0.02 0.10 0.30 3/412 9876\n")  # averages near 0, but 3 tasks running now (this one included)
    assert running_others(str(loadavg), samples=3, interval_s=0.0) == 2
    loadavg.write_text("4.80 3.10 1.20 1/412 9876\n")  # the last command's workers are still in the average
    assert running_others(str(loadavg), samples=1) == 0
    loadavg.write_text("garbage\n")
    assert running_others(str(loadavg)) is None
    assert running_others(str(tmp_path / "absent")) is None


def test_omp_num_threads_wins_over_the_estimate(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert default_threads(0, cpus=16, busy=0) == 3


def test_explicit_threads_and_bad_values(capsys) -> None:
    from cli.threads import usable_cpus

    assert resolve_threads(1, workers=100) == 1
    assert resolve_threads(10_000, prog="lcps-x") == usable_cpus()  # capped, with a note
    assert f"lcps-x: note: --threads 10000 is more than the {usable_cpus()} CPU(s)" in capsys.readouterr().err


def test_worker_counts_are_capped_to_the_usable_cpus(capsys) -> None:
    from cli.threads import resolve_workers, usable_cpus

    assert resolve_workers(0) == 0 and resolve_workers(1) == 1
    assert resolve_workers(1000, prog="lcps-y") == usable_cpus()
    assert f"lcps-y: note: --workers 1000 is more than the {usable_cpus()} CPU(s)" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--workers 0: expected at least 1"):
        resolve_workers(0, minimum=1)
    assert resolve_threads(None) >= 1
    with pytest.raises(ValueError, match="--threads 0"):
        resolve_threads(0)


def test_apply_threads_sets_torch_and_opencv() -> None:
    import cv2
    import torch

    before_torch, before_cv = torch.get_num_threads(), cv2.getNumThreads()
    try:
        apply_threads(1)
        assert torch.get_num_threads() == 1
        assert cv2.getNumThreads() == 1
    finally:
        torch.set_num_threads(before_torch)
        cv2.setNumThreads(before_cv)


def test_threads_option_on_the_cli(tmp_path) -> None:
    from typer.testing import CliRunner

    from cli.prep import app

    bad = CliRunner().invoke(app, ["synth", "--out", str(tmp_path / "d"), "--threads", "0"])
    assert bad.exit_code == 1 and "--threads 0" in bad.output
    ok = CliRunner().invoke(app, ["synth", "--out", str(tmp_path / "d"), "--preset", "test", "--scenes", "scene-0061",
                                  "--keyframes", "1", "--threads", "1"])
    assert ok.exit_code == 0, ok.output


def test_running_others_does_not_count_this_process_s_own_threads(tmp_path) -> None:
    # A library's pool spinning in this process (numpy's OpenBLAS after its start) is no other job.
    loadavg = tmp_path / "loadavg"
    loadavg.write_text("0.50 0.40 0.30 3/412 9876\n")
    tasks = tmp_path / "task"
    for tid, state in (("100", "R"), ("101", "R"), ("102", "S")):
        (tasks / tid).mkdir(parents=True)
        (tasks / tid / "stat").write_text(f"{tid} (python 3) {state} 1 100 100 0 -1 4194560\n")  # a name with a space
    assert running_own(str(tasks)) == 2
    assert running_others(str(loadavg), samples=3, interval_s=0.0, tasks=str(tasks)) == 1
    assert running_own(str(tmp_path / "absent")) == 1  # unreadable: the caller only
    assert running_own() >= 1  # this process, for real



def test_lcps_prep_sizes_the_thread_pools_before_numpy_starts(tmp_path) -> None:
    # numpy's OpenBLAS pool is sized at numpy's import: lcps-prep must have chosen its threads first.
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import cli.prep\n"
        "seen = []\n"
        "def record(threads, torch=True, numpy_blas=None):\n"
        "    seen.append(('numpy' in sys.modules, numpy_blas))\n"
        "    raise SystemExit(0)\n"
        "cli.prep.apply_threads = record\n"
        "for command in (['nuscenes', '--root', 'r', '--out', 'o'], ['semantickitti', '--root', 'r', '--out', 'o']):\n"
        "    try:\n"
        "        cli.prep.app(command)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print(seen)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path.parent,
                         env={**__import__("os").environ, "PYTHONPATH": str(__import__("pathlib").Path(__file__).resolve().parents[2])})
    assert out.stdout.strip() == "[(False, 1), (False, 1)]", out.stdout + out.stderr

"""`make demo` on a quiet machine vs beside one CPU-bound process that this script starts itself.

Runs the Makefile's demo target (generate, prep, inspect, overlay, train, eval, predict, score) into a
temporary folder three ways:

1. quiet: the CLIs choose their threads (cli/threads.py: usable CPUs - busy CPUs - workers);
2. loaded: the same, with one competing CPU-bound process (a Python busy loop) running throughout;
3. loaded, torch's default policy (OMP_NUM_THREADS = every usable CPU), the behaviour before
   the thread policy (skipped with --no-default-policy).

Target (the issue): loaded within 2x of quiet. On a machine shared with other jobs the quiet run
is not quiet; the script prints the load average before each run so that the figures can be read,
and the seconds of each demo command in each run (make's SHELL set to a shell that times every
recipe line), so that one can see which command degrades.

    .venv/bin/python benchmarks/demo_load_bench.py [--steps 120] [--no-default-policy]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from cli.threads import usable_cpus  # noqa: E402

# CPU-bound, and gone with this script however it ends (it checks its parent every ~10^6 steps).
_BUSY_LOOP = "import os\nparent = os.getppid()\nwhile os.getppid() == parent:\n    for _ in range(1_000_000):\n        pass\n"


# make runs every recipe line as ``$(SHELL) -c LINE``; this shell times each line into $LCPS_PHASE_LOG.
_TIMING_SHELL = """#!/bin/bash
start=$EPOCHREALTIME
/bin/sh "$@"
rc=$?
printf '%s %s\\t%s\\n' "$start" "$EPOCHREALTIME" "$2" >> "$LCPS_PHASE_LOG"
exit $rc
"""


def _phase(line: str) -> str:
    """A short name for a recipe line: the command and its sub-command (``lcps-prep nuscenes``)."""
    words = line.split()
    if not words:
        return ""
    command = words[0].rsplit("/", 1)[-1]
    sub = words[1] if len(words) > 1 and command.startswith("lcps-") and not words[1].startswith("-") and "/" not in words[1] \
        and "." not in words[1] else ""
    return f"{command} {sub}".strip()


def run_demo(out: Path, steps: int, env: dict[str, str]) -> tuple[float, list[tuple[str, float]]]:
    """Seconds of ``make demo`` into ``out`` and of each of its commands (exits with its output on failure)."""
    shell, log = out.parent / f".{out.name}_shell.sh", out.parent / f".{out.name}_phases.log"
    shell.write_text(_TIMING_SHELL)
    shell.chmod(0o755)
    log.unlink(missing_ok=True)
    start = time.perf_counter()
    proc = subprocess.run(["make", "-s", "-C", str(REPO), "demo", f"DEMO_DIR={out}", f"DEMO_STEPS={steps}", f"SHELL={shell}"],
                          env={**env, "LCPS_PHASE_LOG": str(log)}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"make demo failed (exit {proc.returncode}):\n{proc.stdout[-4000:]}")
    seconds = time.perf_counter() - start
    phases = []
    for row in log.read_text().splitlines() if log.is_file() else []:
        times, _, line = row.partition("\t")
        t0, t1 = (float(t) for t in times.split())
        if _phase(line) not in ("rm", "echo", "true", ""):
            phases.append((_phase(line), t1 - t0))
    return seconds, phases


def timed(label: str, out: Path, steps: int, env: dict[str, str], competitor: bool) -> tuple[float, list[tuple[str, float]]]:
    hog = subprocess.Popen([sys.executable, "-c", _BUSY_LOOP]) if competitor else None
    try:
        if hog is not None:
            time.sleep(2.0)  # let it register in the load average's first samples
        load = os.getloadavg()[0]
        seconds, phases = run_demo(out, steps, env)
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    print(f"{label:<44} {seconds:8.1f} s   (load average at start {load:.2f})", flush=True)
    return seconds, phases


def print_phases(runs: dict[str, list[tuple[str, float]]]) -> None:
    """Seconds of each demo command per run, and each run's ratio to the first (where the time goes)."""
    names = list(runs)
    first = runs[names[0]]
    print(f"{'command':<22}" + "".join(f"{n:>16}" for n in names) + "".join(f"{n + ' / ' + names[0]:>22}" for n in names[1:]))
    for k, (phase, base) in enumerate(first):
        row = [runs[n][k][1] if k < len(runs[n]) else float("nan") for n in names]
        print(f"{phase:<22}" + "".join(f"{v:14.1f} s" for v in row) + "".join(f"{v / base:21.2f}x" for v in row[1:]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=120, help="DEMO_STEPS (training steps; the Makefile's default 120).")
    parser.add_argument("--no-default-policy", dest="default_policy", action="store_false",
                        help="skip the loaded run with torch's default thread count.")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # run the clean-up below when killed
    base_env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    work = Path(tempfile.mkdtemp(prefix="lcps_demo_load_"))
    print(f"make demo, DEMO_STEPS={args.steps}, {usable_cpus()} usable CPUs, competitor: one Python busy loop")
    try:
        quiet, quiet_phases = timed("quiet (thread policy)", work / "quiet", args.steps, base_env, competitor=False)
        loaded, loaded_phases = timed("1 competing process (thread policy)", work / "loaded", args.steps, base_env, competitor=True)
        print(f"loaded / quiet = {loaded / quiet:.2f}x (target <= 2x): {'ok' if loaded <= 2 * quiet else 'MISSED'}")
        phases = {"quiet": quiet_phases, "loaded": loaded_phases}
        if args.default_policy:
            env = {**base_env, "OMP_NUM_THREADS": str(usable_cpus())}
            old, phases["torch default"] = timed(f"1 competing process (OMP_NUM_THREADS={usable_cpus()})", work / "old",
                                                 args.steps, env, competitor=True)
            print(f"default policy loaded / quiet = {old / quiet:.2f}x")
        print_phases(phases)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

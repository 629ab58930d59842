#!/usr/bin/env python3
"""Ctrl-C at any moment: interrupt ``dkmp demo`` and ``dkmp simulate`` at delays spread over
0.05-3 s after they start and check each run.

A run passes if it exits with exactly 130, its stderr is the one line ``dkmp CMD: interrupted``
(tqdm's progress bar, which ``dkmp simulate`` always draws, aside) and its output directory is
left empty: no output, no temporary.  A run that ended before the signal was sent is counted
apart ("finished first"), not as a failure; the delays are chosen so that it does not happen.

    scripts/check-interrupts.py               # 50 runs: 25 delays x 2 commands
    scripts/check-interrupts.py --runs 10 --commands demo
    scripts/check-interrupts.py --target group  # the whole process group, as a terminal does

Exit status 0 if every run passed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

COMMANDS = {
    # --quiet: no progress bar; --epochs: training (with early stopping) lasts some 10 s
    "demo": ["demo", "--out", "{tmp}/out", "--demos", "12", "--quiet", "--threads", "1"]
    + ["--epochs", "1000000"],
    # --demos must be a multiple of 3; 12 takes far longer than 3 s
    "simulate": ["simulate", "--scenario", "phantom", "--demos", "12", "--seed", "0"]
    + ["--out", "{tmp}/x.h5"],
}
#: One redraw of a tqdm bar ("simulating phantom:  33%|###   | 1/3 [00:03<00:07, ...]").
PROGRESS = re.compile(r"^[^|\n]*:\s+\d+%\|.*\|[^|]*$")


@dataclass
class Run:
    command: str
    delay: float
    returncode: int | None = None
    stderr: str = ""
    left: tuple[str, ...] = ()
    finished_first: bool = False
    seconds: float = 0.0

    def problems(self) -> list[str]:
        if self.finished_first:
            return []
        found = []
        if self.returncode != 130:
            rc = self.returncode
            if rc is not None and rc < 0:
                found.append(f"rc {rc} (killed by {signal.Signals(-rc).name})")
            else:
                found.append(f"rc {rc}")
        if message_lines(self.stderr) != [f"dkmp {self.command}: interrupted"]:
            found.append("stderr")
        if self.left:
            found.append("left " + ", ".join(self.left))
        if found and self.startup():
            found.append("(during the interpreter's own startup)")
        return found

    def startup(self) -> bool:
        """Whether the signal came before any of dkmp ran: the interpreter ends by SIGINT and
        says nothing (no handler yet), or fails in its own initialization (Python's handler)."""
        return (self.returncode == -signal.SIGINT and not self.stderr) or (
            "Fatal Python error: init_" in self.stderr
        )


def message_lines(stderr: str) -> list[str]:
    """The lines of ``stderr`` without tqdm's redraws (separated by carriage returns)."""
    lines = []
    for line in stderr.split("\n"):
        kept = [part for part in line.split("\r") if part.strip() and not PROGRESS.match(part)]
        lines += kept
    return lines


def default_dkmp() -> str:
    """The ``dkmp`` beside this interpreter (the venv's), else the one on PATH."""
    beside = Path(sys.executable).with_name("dkmp")
    return str(beside) if beside.exists() else (shutil.which("dkmp") or "dkmp")


def run_once(dkmp: str, command: str, delay: float, target: str, timeout: float) -> Run:
    run = Run(command, delay)
    tmp = Path(tempfile.mkdtemp(prefix=f"check-interrupts-{command}-"))
    try:
        argv = [dkmp] + [a.format(tmp=tmp) for a in COMMANDS[command]]
        env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
        env.setdefault("MUJOCO_GL", "egl")
        start = time.monotonic()
        proc = subprocess.Popen(
            argv,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env=env,
            start_new_session=target == "group",  # its own group, to signal as a whole
        )
        time.sleep(max(0.0, start + delay - time.monotonic()))
        if proc.poll() is not None:
            run.finished_first = True
        elif target == "group":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            if target == "group":
                os.killpg(proc.pid, signal.SIGKILL)
            else:
                proc.kill()
            _, err = proc.communicate()
            err = err + b"\n(check-interrupts: no exit within the timeout; killed)"
        run.seconds = time.monotonic() - start
        run.returncode = proc.returncode
        run.stderr = err.decode(errors="replace")
        run.left = tuple(sorted(p.name for p in tmp.iterdir()))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return run


def delays(n: int, low: float, high: float) -> list[float]:
    if n == 1:
        return [low]
    return [round(low + (high - low) * k / (n - 1), 3) for k in range(n)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=50, help="runs in all (default 50)")
    parser.add_argument(
        "--commands",
        default="demo,simulate",
        help="comma-separated, of: " + ", ".join(COMMANDS) + " (default both)",
    )
    parser.add_argument("--min-delay", type=float, default=0.05, help="seconds (default 0.05)")
    parser.add_argument("--max-delay", type=float, default=3.0, help="seconds (default 3)")
    parser.add_argument(
        "--target",
        choices=("process", "group"),
        default="process",
        help="signal dkmp alone (default), or its whole process group as a terminal's Ctrl-C "
        "does (worker processes too)",
    )
    parser.add_argument("--dkmp", default=default_dkmp(), help="the dkmp to run")
    parser.add_argument("--timeout", type=float, default=60, help="seconds a run may take")
    args = parser.parse_args(argv)
    commands = [c for c in args.commands.split(",") if c]
    unknown = [c for c in commands if c not in COMMANDS]
    if unknown or not commands or args.runs < 1:
        parser.error(f"bad --commands or --runs: {unknown or args.runs}")

    n, extra = divmod(args.runs, len(commands))
    plan = [
        (c, d)
        for i, c in enumerate(commands)
        for d in delays(n + (i < extra), args.min_delay, args.max_delay)
    ]
    print(f"{args.dkmp}: {len(plan)} runs, SIGINT to the {args.target}", flush=True)
    print(f"{'command':<9} {'delay s':>7} {'rc':>4} {'took s':>6}  result", flush=True)
    runs = []
    for command, delay in plan:
        run = run_once(args.dkmp, command, delay, args.target, args.timeout)
        runs.append(run)
        problems = run.problems()
        result = "finished first" if run.finished_first else "; ".join(problems) or "ok"
        print(
            f"{command:<9} {delay:>7.3f} {run.returncode!s:>4} {run.seconds:>6.1f}  {result}",
            flush=True,
        )

    failed = [r for r in runs if r.problems()]
    first = [r for r in runs if r.finished_first]
    print()
    for command in commands:
        mine = [r for r in runs if r.command == command]
        bad = [r for r in mine if r.problems()]
        codes: dict[str, int] = {}
        for r in mine:
            if not r.finished_first:
                codes[str(r.returncode)] = codes.get(str(r.returncode), 0) + 1
        print(
            f"dkmp {command}: {len(mine)} runs, {len(bad)} failed, "
            f"{sum(r.finished_first for r in mine)} finished first; exit statuses "
            + ", ".join(f"{k}: {v}" for k, v in sorted(codes.items()))
        )
    for r in failed:
        print(f"\n--- dkmp {r.command} at {r.delay:.3f} s: {'; '.join(r.problems())}; stderr:")
        print("\n".join(message_lines(r.stderr)[-40:]) or "(empty)")
    if first:
        print(f"\n{len(first)} run(s) finished before the signal: use longer commands")
    print(f"\n{'FAIL' if failed else 'OK'}: {len(runs) - len(failed)} of {len(runs)} runs passed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

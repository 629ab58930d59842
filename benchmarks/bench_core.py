"""Core benchmark: EM fit, prediction latency (single and batched), network training time.

Run single-threaded (threads are pinned here, before numpy and torch load)::

    .venv/bin/python benchmarks/bench_core.py

Prints the machine, then medians over repeated runs and their ratio to the project's targets
and to the paper's reported CPU prediction times (3.4 ms phantom, 5.3 ms ex vivo).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from dkmp.endpoint import TrainingConfig  # noqa: E402
from dkmp.policy import DKMPConfig, DKMPPolicy  # noqa: E402
from dkmp.promp import ProMP  # noqa: E402
from dkmp.synthetic import toy_dataset  # noqa: E402

torch.set_num_threads(1)


def _cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _median_seconds(fn, repeats: int, number: int = 1) -> float:
    fn()  # warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - t0) / number)
    return statistics.median(times)


def _demos(rng: np.random.Generator, n: int, lengths: tuple[int, int]):
    promp = ProMP()
    mean = rng.normal(0, 0.05, promp.n_weights)
    a = rng.normal(0, 0.005, (promp.n_weights, 8))
    weights = rng.multivariate_normal(mean, a @ a.T + 1e-6 * np.eye(promp.n_weights), size=n)
    trajs, times = [], []
    for w in weights:
        t_len = int(rng.integers(lengths[0], lengths[1] + 1))
        t = np.linspace(0.0, t_len / 30.0, t_len)
        trajs.append(
            promp.trajectory(w, np.linspace(0, 1, t_len)) + rng.normal(0, 1e-3, (t_len, 3))
        )
        times.append(t)
    return trajs, times


def main() -> None:
    rng = np.random.default_rng(0)
    print(
        f"machine: {_cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__}, torch {torch.__version__}; 1 thread"
    )
    rows = []

    trajs, times = _demos(rng, 250, (100, 100))
    fit = ProMP()
    t_em = _median_seconds(lambda: fit.fit(trajs, times), repeats=7)
    rows.append(
        ("EM fit, 250 demos x 100 steps (same sampling)", t_em, 20e-3, f"{fit.n_iter_} iterations")
    )
    trajs_v, times_v = _demos(rng, 250, (60, 140))
    t_emv = _median_seconds(lambda: fit.fit(trajs_v, times_v), repeats=3)
    rows.append(
        (
            "EM fit, 250 demos x 60-140 steps (all different)",
            t_emv,
            None,
            f"{fit.n_iter_} iterations",
        )
    )

    ds = toy_dataset("phantom", 252, seed=0)
    train, val, test = ds.subset("train"), ds.subset("val"), ds.subset("test")
    config = DKMPConfig(training=TrainingConfig(progress=False, seed=0))
    t0 = time.perf_counter()
    policy = DKMPPolicy(config).fit(train, val)
    t_train = time.perf_counter() - t0
    s = policy.training_summary
    rows.append(
        (
            f"DKMP training on {len(train)} demos (EM + network)",
            t_train,
            None,
            f"{s['epochs_run']} epochs, best {s['best_epoch']}",
        )
    )

    one = test[0].landmarks
    t_one = _median_seconds(lambda: policy.predict(one), repeats=15, number=200)
    rows.append(
        (
            "one prediction, landmarks -> trajectory (100 steps)",
            t_one,
            0.1e-3,
            f"paper: 3.4 ms -> {3.4e-3 / t_one:.0f}x faster",
        )
    )
    batch = np.stack([test[i % len(test)].landmarks for i in range(1000)])
    t_batch = _median_seconds(lambda: policy.predict(batch), repeats=15)
    rows.append(("1000 predictions batched", t_batch, 5e-3, f"{t_batch / 1000 * 1e6:.1f} us each"))
    t_band = _median_seconds(lambda: policy.predict(one).cov, repeats=15, number=200)
    rows.append(("one prediction with covariance band", t_band, None, ""))

    print(f"\n| {'what':52s} | {'median':>10s} | {'target':>8s} | {'ratio':>6s} | notes")
    print(f"|{'-' * 54}|{'-' * 12}|{'-' * 10}|{'-' * 8}|------")
    for name, sec, target, note in rows:
        med = f"{sec * 1e3:.3f} ms" if sec < 1 else f"{sec:.2f} s"
        tgt = "" if target is None else (f"{target * 1e3:g} ms")
        ratio = "" if target is None else f"{sec / target:.2f}"
        print(f"| {name:52s} | {med:>10s} | {tgt:>8s} | {ratio:>6s} | {note}")
    print("\nratio = median / target (below 1 meets the target)")


if __name__ == "__main__":
    main()

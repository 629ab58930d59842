"""Core benchmark: ProMP fits against movement_primitives and MP_PyTorch, prediction latency,
and ``dkmp predict`` as a fresh process.  One table: operation, dkmp median, peer median,
ratio, goal.

Run single-threaded (threads are pinned here, before numpy and torch load)::

    pip install -e '.[bench]'          # movement_primitives 0.9.1, mp_pytorch 0.1.4
    .venv/bin/python benchmarks/bench_core.py

Peers that are not installed are reported as such and their rows keep dkmp's figure only.
Every figure is the median over repeated runs in this one process, so peer and dkmp see the
same machine state; ratios (peer / dkmp) are what to quote.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import json  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _machine import machine_line, median_seconds  # noqa: E402

from dkmp.data.synthetic import toy_dataset  # noqa: E402
from dkmp.model.endpoint import TrainingConfig  # noqa: E402
from dkmp.model.policy import DKMPConfig, DKMPPolicy  # noqa: E402
from dkmp.model.promp import ProMP  # noqa: E402

#: The paper's reported CPU time of one prediction (Sec. IV.B), phantom.
PAPER_PREDICTION_S = 3.4e-3


def _paired(ours, peer, repeats: int, number: int) -> tuple[float, float, float]:
    """Medians of ``ours`` (``number`` calls averaged) and ``peer`` (one call) timed in turn,
    and the median of their pairwise ratios: a comparison that holds when the machine's speed
    drifts (a busy neighbour on the other hyper-thread can halve it for seconds)."""
    ours(), peer()  # warm up
    a, b = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            ours()
        a.append((time.perf_counter() - t0) / number)
        t0 = time.perf_counter()
        peer()
        b.append(time.perf_counter() - t0)
    ratio = statistics.median(y / x for x, y in zip(a, b))
    return statistics.median(a), statistics.median(b), ratio


def _retraction_demos(rng, n: int, lengths: tuple[int, int], n_dims: int = 3, rate: float = 25.0):
    """Retraction-like demonstrations (5 cm movements, centimetre spread, 0.5 mm noise) from a
    known weight distribution, sampled at ``rate`` Hz with lengths drawn from ``lengths``."""
    promp = ProMP(n_dims=n_dims)
    s = np.linspace(0, 1, promp.n_basis)
    mean = np.concatenate([0.03 * s, 0.05 * s, 0.04 * np.sin(np.pi * s / 1.5)][:n_dims])
    modes = rng.normal(0, 0.01, (promp.n_weights, 5)) * np.tile(s, n_dims)[:, None]
    weights = rng.multivariate_normal(mean, modes @ modes.T + 1e-6 * np.eye(promp.n_weights), n)
    trajs, times = [], []
    for w in weights:
        t_len = int(rng.integers(lengths[0], lengths[1] + 1))
        z = np.linspace(0.0, 1.0, t_len)
        trajs.append(promp.trajectory(w, z) + rng.normal(0, 5e-4, (t_len, n_dims)))
        times.append(np.arange(t_len) / rate)
    return trajs, times


@dataclass
class Row:
    what: str
    dkmp: float
    peer: float | None = None
    peer_name: str = ""
    goal: str = ""
    met: bool | None = None
    note: str = ""
    ratio: float | None = None  # peer / dkmp; the median of pairwise ratios where paired


def _fmt_time(sec: float | None) -> str:
    if sec is None:
        return ""
    if sec < 1e-3:
        return f"{sec * 1e6:.1f} µs"
    return f"{sec * 1e3:.2f} ms" if sec < 1 else f"{sec:.2f} s"


def _peers():
    try:
        from movement_primitives.promp import ProMP as MPProMP
    except ImportError:
        MPProMP = None
    try:
        import torch

        torch.set_num_threads(1)
        from mp_pytorch.mp import MPFactory
    except ImportError:
        MPFactory = None
    return MPProMP, MPFactory


def _mp_fit(MPProMP, n_dims: int, trajs, times):
    def run():
        MPProMP(n_dims, n_weights_per_dim=10).imitate(times, trajs)

    return run


def _fit_rows(MPProMP, rng) -> list[Row]:
    rows = []
    cases = [
        ("EM fit, 250 demos x 100 steps, 3-D", _retraction_demos(rng, 250, (100, 100)), 3, 200),
        ("EM fit, 198 demos of 60-230 samples, 3-D", _retraction_demos(rng, 198, (60, 230)), 3, 40),
        (
            "EM fit, 6 demos x 100 samples, 2-D, own durations",
            _own_durations(rng),
            2,
            10,
        ),
    ]
    for what, (trajs, times), n_dims, goal in cases:
        fitted = ProMP(n_dims=n_dims).fit(trajs, times)

        def ours(n_dims=n_dims, trajs=trajs, times=times):
            ProMP(n_dims=n_dims).fit(trajs, times)

        note = f"{fitted.n_iter_} EM steps, {fitted.n_groups_} sampling group(s)"
        if MPProMP is None:
            rows.append(Row(what, median_seconds(ours, repeats=15), goal=f">= {goal}x peer"))
            continue
        t_dkmp, peer, ratio = _paired(ours, _mp_fit(MPProMP, n_dims, trajs, times), 7, 10)
        ref = MPProMP(n_dims, n_weights_per_dim=10)
        ref.imitate(times, trajs)
        z = np.linspace(0, 1, 100)
        diff = np.abs(fitted.distribution.mean_trajectory(z) - ref.mean_trajectory(z)).max()
        note += f"; means agree to {1e3 * diff:.2f} mm"
        unequal = n_dims == 3 and "60-230" in what
        if unequal:
            # The issue sets this case's goal for a fit resampled onto common phases (next
            # row), allowed if its mean stays within 0.1 mm of this exact-time fit.
            note += f"; exact times: the {goal}x goal applies to the resampled fit below"
        rows.append(
            Row(
                what,
                t_dkmp,
                peer,
                "movement_primitives EM",
                "" if unequal else f">= {goal}x peer",
                None if unequal else ratio >= goal,
                note,
                ratio,
            )
        )
        if unequal:
            resampled = ProMP().fit(trajs, times, n_phases=100)
            z = np.linspace(0, 1, 200)
            diff = np.abs(
                resampled.distribution.mean_trajectory(z) - fitted.distribution.mean_trajectory(z)
            ).max()

            def ours_resampled(trajs=trajs, times=times):
                ProMP().fit(trajs, times, n_phases=100)

            t_res, peer, ratio = _paired(
                ours_resampled, _mp_fit(MPProMP, n_dims, trajs, times), 7, 10
            )
            rows.append(
                Row(
                    what.replace("EM fit", "EM fit resampled at 100 phases"),
                    t_res,
                    peer,
                    "movement_primitives EM",
                    f">= {goal}x peer, mean <= 0.1 mm from exact",
                    ratio >= goal and diff <= 1e-4,
                    f"mean within {1e3 * diff:.3f} mm of the exact-time fit",
                    ratio,
                )
            )
    return rows


def _own_durations(rng):
    trajs, _ = _retraction_demos(rng, 6, (100, 100), n_dims=2)
    times = [np.linspace(0.0, d, 100) for d in rng.uniform(2.0, 8.0, 6)]
    return trajs, times


def _least_squares_row(MPFactory, rng) -> Row:
    trajs, times = _retraction_demos(rng, 250, (100, 100))
    ys, ts = np.stack(trajs), np.stack(times)
    promp = ProMP()
    t_dkmp = median_seconds(lambda: promp.project(ys, ts), repeats=15)
    peer = None
    if MPFactory is not None:
        import torch

        mp = MPFactory.init_mp(
            mp_type="promp",
            num_dof=3,
            tau=float(ts[0, -1]),
            mp_args={"num_basis": 10, "basis_bandwidth_factor": 2, "num_basis_outside": 0},
            dtype=torch.float64,
        )
        t_t, y_t = torch.as_tensor(ts), torch.as_tensor(ys)
        peer = median_seconds(lambda: mp.learn_mp_params_from_trajs(t_t, y_t), repeats=15)
    return Row(
        "least-squares weights, 250 demos x 100 steps",
        t_dkmp,
        peer,
        "MP_PyTorch",
        "",
        None,
        "per-demo ridge weights (DeepMP's targets)",
    )


def _prediction_rows(rng) -> tuple[list[Row], DKMPPolicy]:
    ds = toy_dataset("phantom", 252, seed=0)
    config = DKMPConfig(training=TrainingConfig(progress=False, seed=0, max_epochs=60))
    policy = DKMPPolicy(config).fit(ds.subset("train"), ds.subset("val"))
    test = ds.subset("test")
    one = test[0].landmarks
    t_one = median_seconds(lambda: policy.predict(one), repeats=25, number=400)
    # A thousand distinct scenes: the test scenes, each copy moved by a different 0.2 mm
    # jitter (no two rows equal, so nothing could be computed once for repeats).
    batch = np.stack([test[i % len(test)].landmarks for i in range(1000)])
    batch = batch + rng.normal(0.0, 2e-4, batch.shape)
    forward = _torch_forward(policy, batch)
    if forward is None:
        t_batch, t_forward = median_seconds(lambda: policy.predict(batch), repeats=25), None
        ratio = None
    else:
        t_batch, t_forward, ratio = _paired(lambda: policy.predict(batch), forward, 25, 1)
    floor, gflops, peak = _network_floor(policy, len(batch))
    rows = [
        Row(
            "one prediction, landmarks -> trajectory (100 steps)",
            t_one,
            PAPER_PREDICTION_S,
            "paper (its CPU)",
            "<= 40 µs",
            t_one <= 40e-6,
        ),
        Row(
            "1000 predictions batched, distinct scenes",
            t_batch,
            t_forward,
            "torch: the network's forward pass alone",
            "<= 2 ms",
            t_batch <= 2e-3,
            f"the network's float32 products alone take {1e3 * floor:.2f} ms ({gflops:.0f} "
            f"GFLOP/s; this core's 1024^3 sgemm: {peak:.0f} GFLOP/s): the floor",
            ratio,
        ),
        Row(
            "one prediction with its covariance band",
            _band_seconds(policy, one),
            None,
            "",
            "",
            None,
        ),
    ]
    return rows, policy


def _band_seconds(policy: DKMPPolicy, landmarks: np.ndarray) -> float:
    """One prediction with its covariance band (the band is computed on access)."""
    return median_seconds(lambda: policy.predict(landmarks).std, repeats=15, number=200)


def _torch_forward(policy: DKMPPolicy, batch: np.ndarray):
    """The endpoint network's forward pass in torch (the framework it is trained in) on the
    standardized features of ``batch``: the network alone, without validation, envelope or
    trajectories.  None without torch."""
    try:
        import torch
    except ImportError:
        return None
    from dkmp.landmarks import compute_features
    from dkmp.model.endpoint_train import EndpointNet

    torch.set_num_threads(1)
    module = EndpointNet.from_numpy(policy.net)
    x = policy.x_scaler.transform(compute_features(batch).reshape(len(batch), -1))
    x = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))

    def run() -> None:
        with torch.inference_mode():
            module(x)

    return run


def _network_floor(policy: DKMPPolicy, n: int) -> tuple[float, float, float]:
    """The endpoint network's float32 matrix products for ``n`` scenes, timed alone as the
    prediction runs them (blocks of ``BATCH_ROWS`` rows, written into the first columns of a
    buffer), their rate in GFLOP/s, and the rate of a large sgemm on this core: what no batched
    prediction with this network can go below here."""
    from dkmp.model.endpoint import BATCH_ROWS

    net = policy._fast_net
    rows = min(n, BATCH_ROWS)
    x = np.ones((n, net.layers[0].shape[0]), np.float32)
    buffers = np.ones((2, rows, net.head.shape[0]), np.float32)

    def products() -> None:
        for i in range(0, n, rows):
            h = x[i : i + rows]
            for k, w in enumerate(net._narrow):
                out = buffers[k % 2][: h.shape[0]]
                np.matmul(h, w, out=out[:, :-1])
                h = out
            h @ net.head

    seconds = median_seconds(products, repeats=25)
    flops = 2 * n * sum(w.shape[0] * w.shape[1] for w in (*net._narrow, net.head))
    big = np.ones((1024, 1024), np.float32)
    peak = 2 * 1024**3 / median_seconds(lambda: big @ big, repeats=9)
    return seconds, flops / seconds / 1e9, peak / 1e9


def _fresh_process_rows(policy: DKMPPolicy, repeats: int = 7) -> list[Row]:
    with tempfile.TemporaryDirectory() as tmp:
        model = Path(tmp) / "model"
        policy.save(model)
        lm = Path(tmp) / "landmarks.json"
        pts = toy_dataset("phantom", 9, seed=1).demos[0].landmarks
        names = ("start", "left", "right", "next", "grasp")
        lm.write_text(json.dumps({n: p.tolist() for n, p in zip(names, pts)}))
        args = ["predict", "--model", str(model), "--landmarks", str(lm)]
        # The child reports its own peak resident memory (VmHWM of its process image): the
        # rusage of a child forked from this large process would count this one's pages.
        wrapper = (
            "import atexit, runpy, sys\n"
            "def report():\n"
            "    for line in open('/proc/self/status'):\n"
            "        if line.startswith('VmHWM:'):\n"
            "            sys.stderr.write('peak_kib=' + line.split()[1] + '\\n')\n"
            "atexit.register(report)\n"
            f"sys.argv = ['dkmp'] + {args!r}\n"
            "runpy.run_module('dkmp.cli.main', run_name='__main__')\n"
        )
        walls, peaks = [], []
        for k in range(repeats + 1):
            t0 = time.perf_counter()
            proc = subprocess.run(
                [sys.executable, "-c", wrapper],
                stdout=subprocess.DEVNULL,
                capture_output=False,
                stderr=subprocess.PIPE,
                text=True,
            )
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                raise SystemExit(f"dkmp predict failed: {proc.stderr}")
            if k:  # the first run warms the file cache
                walls.append(wall)
                peak = [ln for ln in proc.stderr.splitlines() if ln.startswith("peak_kib=")]
                peaks.append(int(peak[-1].split("=")[1]) / 1024)
        probe = subprocess.run(
            [
                sys.executable,
                "-c",
                "import sys, dkmp.cli.main, dkmp.model.policy; "
                "print(','.join(m for m in ('torch', 'h5py') if m in sys.modules))",
            ],
            capture_output=True,
            text=True,
            check=True,
        )
    wall, peak = statistics.median(walls), statistics.median(peaks)
    heavy = probe.stdout.strip() or "neither torch nor h5py"
    return [
        Row(
            "`dkmp predict` as a fresh process: wall",
            wall,
            None,
            "",
            "<= 0.3 s",
            wall <= 0.3,
            f"imports {heavy}",
        ),
        Row(
            "`dkmp predict` as a fresh process: peak memory (MiB)",
            peak,
            None,
            "",
            "<= 100 MiB",
            peak <= 100,
        ),
    ]


def main() -> None:
    rng = np.random.default_rng(0)
    MPProMP, MPFactory = _peers()
    peers = []
    if MPProMP is not None:
        import movement_primitives

        peers.append(f"movement_primitives {getattr(movement_primitives, '__version__', '?')}")
    if MPFactory is not None:
        peers.append("MP_PyTorch (mp_pytorch)")
    print(
        machine_line(f"numpy {np.__version__}") + f"; peers: {', '.join(peers) or 'none installed'}"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the peers' own deprecation noise
        rows = _fit_rows(MPProMP, rng)
        rows.append(_least_squares_row(MPFactory, rng))
    pred_rows, policy = _prediction_rows(rng)
    rows += pred_rows + _fresh_process_rows(policy)

    head = f"| {'operation':54s} | {'dkmp':>10s} | {'peer':>10s} | {'ratio':>7s} | goal | met |"
    print(f"\n{head} notes")
    print(f"|{'-' * 56}|{'-' * 12}|{'-' * 12}|{'-' * 9}|------|-----|------")
    for r in rows:
        if "MiB" in r.what:
            ours, peer, ratio = f"{r.dkmp:.0f} MiB", "", ""
        else:
            ours, peer = _fmt_time(r.dkmp), _fmt_time(r.peer)
            value = (
                r.ratio if r.ratio is not None else (None if r.peer is None else r.peer / r.dkmp)
            )
            ratio = "" if value is None else f"{value:.0f}x" if value >= 10 else f"{value:.2f}x"
        met = "" if r.met is None else ("yes" if r.met else "NO")
        who = f" ({r.peer_name})" if r.peer is not None and r.peer_name else ""
        print(
            f"| {r.what:54s} | {ours:>10s} | {peer:>10s} | {ratio:>7s} | {r.goal} | {met} | "
            f"{r.note}{who}"
        )
    print(
        "\nratio = peer / dkmp (above 1: dkmp is faster), the median of pairwise ratios where "
        "the two ran in turn; 'met' checks the goal.  Quote these on an otherwise idle machine."
    )
    usage = resource.getrusage(resource.RUSAGE_SELF)
    print(f"benchmark process peak memory: {usage.ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()

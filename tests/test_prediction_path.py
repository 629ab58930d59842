"""Prediction needs numpy only: a robot PC can predict without torch (or h5py) installed."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import float_bounds as fb
import numpy as np

from dkmp.cli.args import default_threads
from dkmp.landmarks import GRASP, LANDMARK_NAMES

#: Run in a fresh interpreter where importing torch or h5py fails, as on a PC without them.
_BLOCKED = """
import sys
sys.modules["torch"] = None  # `import torch` now raises ImportError
sys.modules["h5py"] = None
"""


def _run(code: str, blocked: str = _BLOCKED) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", blocked + code], capture_output=True, text=True, timeout=60
    )


def test_prediction_modules_import_neither_torch_nor_h5py():
    probe = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys, dkmp.cli.main, dkmp.model.policy, dkmp.model.promp, dkmp.model.endpoint, "
            "dkmp.landmarks; "
            "heavy = ('torch', 'h5py', 'scipy', 'matplotlib'); "
            "print(sorted(m for m in heavy if m in sys.modules))",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert probe.stdout.strip() == "[]"


def test_dkmp_predict_runs_without_torch_and_h5py(trained_policy, tmp_path, landmarks):
    model = tmp_path / "model"
    trained_policy.save(model)
    lm = tmp_path / "lm.json"
    lm.write_text(json.dumps({n: p.tolist() for n, p in zip(LANDMARK_NAMES, landmarks)}))
    out = tmp_path / "pred.json"
    proc = _run(
        "from dkmp.cli.main import main\n"
        f"raise SystemExit(main(['predict', '--model', {str(model)!r}, '--landmarks', "
        f"{str(lm)!r}, '--out', {str(out)!r}]))\n"
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    pred = trained_policy.predict(landmarks)
    expected = pred.mean
    assert len(result["trajectory"]) == expected.shape[0]
    # Another process, the same path (JSON keeps every float): the float32 network and the
    # mean map may still round differently wherever the BLAS kernel does (tests/float_bounds).
    _, end_error = fb.endpoint_bound(trained_policy, landmarks[None])
    u = np.r_[pred.endpoint - pred.origin, landmarks[GRASP], 1.0][None]
    tol = fb.affine_mean_error(trained_policy, 2 * end_error, u).reshape(-1, 3)
    fb.assert_within(result["trajectory"][-1], expected[-1], tol[-1], "dkmp predict's end")


#: What ``dkmp predict`` has no use for: other commands' modules and the heavy libraries they
#: load (each would add to its start-up time).
_NOT_FOR_PREDICT = (
    "torch",
    "h5py",
    "scipy",
    "matplotlib",
    "mujoco",
    "PIL",
    "viser",
    "rosbags",
    "dkmp.data",
    "dkmp.experiments.methods",
    "dkmp.sim",
    "dkmp.data.importers",
    "dkmp.cli.data",
    "dkmp.cli.study",
    "dkmp.assist",
    "dkmp.gui",
)


def test_dkmp_predict_imports_only_what_it_needs(trained_policy, tmp_path, landmarks):
    model = tmp_path / "model"
    trained_policy.save(model)
    lm = tmp_path / "lm.json"
    lm.write_text(json.dumps({n: p.tolist() for n, p in zip(LANDMARK_NAMES, landmarks)}))
    proc = _run(
        "import contextlib, io, sys\n"
        "from dkmp.cli.main import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    code = main(['predict', '--model', {str(model)!r}, '--landmarks', {str(lm)!r}])\n"
        f"print(code, sorted(m for m in {_NOT_FOR_PREDICT!r} if m in sys.modules))\n",
        blocked="",
    )
    assert proc.stdout.strip() == "0 []", proc.stdout + proc.stderr


def test_training_without_torch_says_what_to_install(toy_phantom):
    proc = _run(
        "from dkmp.model.policy import DKMPPolicy\n"
        "from dkmp.data.synthetic import toy_dataset\n"
        "ds = toy_dataset('phantom', 30, seed=0)\n"
        "try:\n"
        "    DKMPPolicy().fit(ds.subset('train'), ds.subset('val'))\n"
        "except Exception as exc:\n"
        "    print(type(exc).__name__, exc)\n",
        blocked='import sys\nsys.modules["torch"] = None\n',
    )
    assert "DkmpError" in proc.stdout and "dkmp[train]" in proc.stdout, proc.stdout + proc.stderr


def test_default_training_threads_follow_the_environment():
    cores = len(os.sched_getaffinity(0))
    assert default_threads({}) == 1
    assert default_threads({"OMP_NUM_THREADS": "1"}) == 1
    assert default_threads({"OMP_NUM_THREADS": "2"}) == min(2, cores)
    assert default_threads({"OMP_NUM_THREADS": "512"}) == cores
    assert default_threads({"OMP_NUM_THREADS": "lots"}) == 1
    assert default_threads({"OMP_NUM_THREADS": "0"}) == 1

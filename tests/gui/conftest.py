"""Fixtures of the surgeon's screen: a small model trained quickly on a few simulated phantom
retractions (never the default model), its dataset as a recorded-scene file, apps that close
themselves, and headless Chromium.

Browser tests are skipped, with the reason, when Chromium or Playwright is missing — unless
``DKMP_REQUIRE_BROWSER=1`` (CI sets it), which turns the skip into a failure.
"""

from __future__ import annotations

import os

import pytest

viser = pytest.importorskip(
    "viser", reason="the gui extra is not installed (pip install 'dkmp[gui]')"
)

#: Demonstrations of the fixture model: the smallest set with the paper's split of 3 classes.
FIXTURE_DEMOS = 12
FIXTURE_SEED = 11


def _missing_browser() -> str | None:
    from dkmp.gui.browser import find_chromium

    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install 'dkmp[gui-test]')"
    if find_chromium() is None:
        return "no Chromium (apt-get install chromium, or set DKMP_CHROMIUM); CI installs it"
    return None


@pytest.fixture(scope="session")
def gui_data():
    from dkmp.sim.generate import generate_dataset

    return generate_dataset(
        "phantom", FIXTURE_DEMOS, seed=FIXTURE_SEED, n_workers=1, progress=False
    )


@pytest.fixture(scope="session")
def gui_policy(gui_data, fast_config):
    """DKMP on the fixture demonstrations (seconds); the first step of the assisted phantom
    surgery with seed 0 lies inside its training envelope."""
    from dkmp.model.policy import DKMPPolicy

    policy = DKMPPolicy(fast_config).fit(gui_data.subset("train"), gui_data.subset("val"))
    policy.training_summary["scenario"] = "phantom"
    return policy


@pytest.fixture(scope="session")
def gui_scene_file(gui_data, tmp_path_factory):
    """The fixture demonstrations as a dataset file (recorded scenes with point clouds)."""
    from dkmp.data import write_dataset

    path = tmp_path_factory.mktemp("gui") / "phantom.h5"
    write_dataset(path, gui_data)
    return path


@pytest.fixture()
def make_app(tmp_path):
    """``make_app(source, load_model, **options)`` → a SurgeonApp on a free port, closed after
    the test; its log goes to ``tmp_path/surgery.json``."""
    from dkmp.gui.app import SurgeonApp

    apps = []

    def make(source, load_model, **options):
        options.setdefault("log_path", tmp_path / "surgery.json")
        options.setdefault("port", 0)
        app = SurgeonApp(source, load_model, "fixture model", **options)
        apps.append(app)
        return app

    yield make
    for app in apps:
        app.close()


@pytest.fixture()
def browser():
    reason = _missing_browser()
    if reason is not None:
        if os.environ.get("DKMP_REQUIRE_BROWSER") == "1":
            pytest.fail(f"DKMP_REQUIRE_BROWSER=1 but {reason}")
        pytest.skip(reason)
    from dkmp.gui.browser import Browser

    with Browser() as b:
        yield b

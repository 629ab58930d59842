"""Teleoperation input: the script format and the velocity guide (no simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from dkmp.assist.teleop import (
    ACTIONS,
    KEYS,
    Command,
    ScriptInput,
    TeleopGuide,
    parse_script,
)
from dkmp.errors import InputError


def test_script_lines_become_commands():
    cmds = parse_script(["# comment", "", "start", "up  # lift", "wait 1.5", "end"])
    assert cmds == [Command("start"), Command("up"), Command("wait", 1.5), Command("end")]
    for bad, match in (
        (["jump"], "line 1: unknown action"),
        (["wait"], "line 1: expected 'wait SECONDS'"),
        (["wait -1"], "expected 'wait SECONDS'"),
        (["start now"], "takes no argument"),
    ):
        with pytest.raises(InputError, match=match):
            parse_script(bad)
    assert set(KEYS.values()) <= set(ACTIONS)


def test_script_waits_in_simulation_time():
    src = ScriptInput(parse_script(["up", "wait 1", "up", "end"]))
    assert [c.action for c in src.poll(0.0)] == ["up"]
    assert src.poll(0.5) == []
    assert [c.action for c in src.poll(1.0)] == ["up", "end"]
    assert src.exhausted


class _Session:
    def __init__(self, commands):
        self.commands = list(commands)

    def poll_during_retraction(self, force):
        return [self.commands.pop(0)] if self.commands else []

    class surgery:  # noqa: N801 (a stand-in)
        @staticmethod
        def held_position():
            return np.zeros(3)


def test_guide_steps_velocity_within_the_limits_and_ends():
    session = _Session([Command("up"), Command("up"), Command("right")] + [Command("stop")] * 0)
    guide = TeleopGuide(session, np.eye(3), max_speed=0.025, max_acceleration=0.1, speed_step=0.01)
    guide.begin(np.ones(3), 0.002)
    points = [guide.next_target(np.zeros(3), np.zeros(3)) for _ in range(400)]
    # Speeds from differences of points near 1 m: within ~1e-13 m/s of the guide's own.
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1) / 0.002
    assert steps.max() <= 0.95 * 0.025 + 1e-9  # below the executor's speed limit
    assert np.abs(np.diff(steps)).max() <= 0.1 * 0.002 + 1e-9  # within the acceleration limit
    v = (points[-1] - points[-2]) / 0.002
    assert v[2] > 0 and v[0] > 0 and v[1] == 0.0  # nothing ever added along y: exactly
    session.commands = [Command("end")]
    assert guide.next_target(np.zeros(3), np.zeros(3)) is None and guide.ending == "end"


def test_arrow_and_function_keys_are_skipped_and_only_a_lone_escape_quits():
    from dkmp.assist.teleop import key_actions

    assert key_actions("w\x1b[A") == ["cranial"]  # an arrow key does not quit
    assert key_actions("\x1b[1;5Cd\x1bOP") == ["right"]  # ctrl-arrow, F1
    assert key_actions("\x1b") == ["quit"]
    assert key_actions("a\x1bx") == ["left", "quit", "discard"]
    assert key_actions("") == []
